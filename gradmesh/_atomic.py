"""Atomic file replacement.

A reader of ``path`` sees either the old file or the complete new one, never
a half-written file, and an interrupted or failed write leaves nothing
behind.  Both helpers write to a temporary sibling of ``path`` (same
directory, so :func:`os.replace` is an atomic rename on one file system),
``fsync`` it, rename it into place, then ``fsync`` the directory so the
rename itself survives a crash.

Functions
---------
atomic_path
    Yield a temporary file name (same extension) for libraries that write to
    a path themselves, such as OpenImageIO.
atomic_write
    Yield an open file object.
remove_stale
    Delete the temporaries that killed writes of given paths left behind.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from collections.abc import Iterator
from typing import IO

__all__ = ["atomic_path", "atomic_write", "remove_stale"]

_TOKEN = 6  # random bytes in a temporary's name


def _create_sibling(path: str) -> str:
    """Create an empty, uniquely named file next to ``path`` and return its name.

    The name ends in ``path``'s extension because some writers (OpenImageIO)
    choose the file format from it.  ``os.open`` with mode ``0o666`` lets the
    umask decide the permissions, as a plain ``open(path, "w")`` would;
    :func:`tempfile.mkstemp` would leave the final file at ``0o600``.
    """
    directory, name = os.path.split(os.path.abspath(path))
    ext = os.path.splitext(name)[1]
    while True:
        tmp = os.path.join(directory, f".{name}.{secrets.token_hex(_TOKEN)}.tmp{ext}")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp


def _fsync_path(path: str, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path that replaces ``path`` when the block succeeds.

    Parameters
    ----------
    path : str or os.PathLike
        Final destination.  Its directory must exist.

    Yields
    ------
    str
        Name of an existing, empty temporary file in the same directory, with
        the same extension as ``path``.  The caller (or a library) writes the
        complete file there; overwriting or re-creating it is fine.

    Notes
    -----
    On normal exit the temporary file is flushed to disk and atomically
    renamed to ``path``.  On any exception, including ``KeyboardInterrupt``,
    it is removed and the exception propagates; ``path`` is untouched.
    """
    path = os.fspath(path)
    tmp = _create_sibling(path)
    try:
        yield tmp
        _fsync_path(tmp, os.O_RDONLY)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    # The rename is only durable once the directory entry is on disk.  Some
    # file systems refuse to fsync a directory; the data is in place anyway.
    with contextlib.suppress(OSError):
        _fsync_path(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a file that atomically replaces ``path`` when the block succeeds.

    Parameters
    ----------
    path : str or os.PathLike
        Final destination.  Its directory must exist.
    mode : str, optional
        A truncating write mode: ``"wb"`` (default), ``"w"``/``"wt"``, or
        either with ``"+"``.  Text mode always uses UTF-8 and ``"\\n"`` line
        endings, so the bytes written do not depend on the platform or
        locale.

    Yields
    ------
    file object
        Open on a temporary sibling of ``path``; see :func:`atomic_path` for
        what happens on success and on failure.

    Raises
    ------
    ValueError
        If ``mode`` is not a truncating write mode.
    """
    if "w" not in mode or any(c in mode for c in "rax"):
        raise ValueError(f"atomic_write needs a 'w' mode, got {mode!r}")
    text = {} if "b" in mode else {"encoding": "utf-8", "newline": "\n"}
    with atomic_path(path) as tmp, open(tmp, mode, **text) as f:
        yield f


def remove_stale(paths) -> int:
    """Delete the temporary siblings of ``paths`` that interrupted writes left.

    A process killed outright (SIGKILL, power loss) cannot remove its
    temporary file; a later run that writes the same paths calls this first.
    Only names of this module's pattern for exactly these paths are removed.
    Returns how many files were deleted.
    """
    by_dir: dict[str, set[str]] = {}
    for p in paths:
        directory, name = os.path.split(os.path.abspath(os.fspath(p)))
        by_dir.setdefault(directory, set()).add(name)
    pattern = re.compile(r"\.(.+)\.[0-9a-f]{%d}\.tmp(\.[^.]*)?" % (2 * _TOKEN))
    removed = 0
    for directory, names in by_dir.items():
        try:
            entries = os.listdir(directory)
        except OSError:
            continue
        for entry in entries:
            m = pattern.fullmatch(entry)
            if m and m.group(1) in names and (m.group(2) or "") == os.path.splitext(m.group(1))[1]:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(os.path.join(directory, entry))
                    removed += 1
    return removed
