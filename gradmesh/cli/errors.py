"""Bad arguments or input on the command line: the error, and the checks of output paths.

Every check runs before any work starts, so a bad output path costs nothing
and leaves nothing behind.
"""

from __future__ import annotations

import os

from .._text import quote


class UsageError(Exception):
    """Bad arguments or input: reported in one line, exit status 2."""


def check_output(path: str, exts: tuple[str, ...], what: str) -> None:
    """Refuse an output path that cannot be written as a file with one of ``exts``."""
    if not path.lower().endswith(exts):
        raise UsageError(f"{what} {quote(path)} must end in {' or '.join(exts)}")
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise UsageError(f"output directory {quote(d)} does not exist")
    if os.path.isdir(path):
        raise UsageError(f"{what} {quote(path)} is a directory")
    if os.path.exists(path) and not os.path.isfile(path):
        raise UsageError(f"{what} {quote(path)} exists and is not a regular file")
    if not os.access(d, os.W_OK | os.X_OK):
        raise UsageError(f"output directory {quote(d)} is not writable")


def check_out_dir(path: str) -> None:
    """An output directory that exists, or can be created, and is writable."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"--out-dir {quote(path)} exists and is not a directory")
    parent = os.path.abspath(path)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out-dir {quote(path)}: {quote(parent)} is not a writable directory")


def check_render_output(path: str, bits: int | None, what: str = "render output") -> None:
    """A rendered image path: a writable extension that holds ``bits`` (None: any)."""
    from ..io import check_output_type
    from ..names import RENDER_EXTENSIONS

    check_output(path, RENDER_EXTENSIONS, what)
    if bits is not None:
        try:
            check_output_type(path, bits)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
