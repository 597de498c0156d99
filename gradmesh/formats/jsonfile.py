"""The JSON mesh file (versions 1 and 2), specified in ``docs/mesh-format.md``.

A mesh without tears is written as version 1, a torn mesh as version 2 (the
same keys, then its torn edges and corner overrides).

Functions
---------
to_dict, from_dict
    A mesh as the JSON document's Python data, and back (validated).
to_text
    The exact, deterministic text a file holds.
write, read
    The same through files (atomic write; ``read`` names the file in errors).
"""

from __future__ import annotations

import json
import os
import re

import numpy as np

from .._atomic import atomic_write
from .._text import quote
from ..mesh import GradientMesh

__all__ = ["FORMAT", "VERSION", "VERSIONS", "MAX_DEPTH", "to_dict", "from_dict", "to_text",
           "write", "read"]

FORMAT = "gradmesh"
#: The version written for a torn mesh (an untorn one is written as version 1).
VERSION = 2
VERSIONS = (1, 2)
# Key order of the file format; files are written in this order.
_KEYS_V1 = ("format", "version", "width", "height", "channels", "interpolant",
            "positions", "colors", "gradients", "faces")
_TEAR_KEYS = ("tears", "corners", "corner_colors", "corner_gradients")
_KEYS = {1: _KEYS_V1, 2: _KEYS_V1 + _TEAR_KEYS}
# Keys written one array per line.
_ROWS = ("positions", "colors", "gradients", "faces") + _TEAR_KEYS
# Deepest JSON nesting a mesh file may have (it needs 4: gradients); deeper
# documents are refused before parsing, which would recurse once per level.
MAX_DEPTH = 32


def to_dict(mesh: GradientMesh) -> dict:
    """The mesh as plain Python data: the JSON document, keys in file order (version 2
    for a torn mesh, else version 1)."""
    data = {
        "format": FORMAT,
        "version": 2 if mesh.is_torn else 1,
        "width": mesh.width,
        "height": mesh.height,
        "channels": list(mesh.channels),
        "interpolant": mesh.interpolant,
        "positions": mesh.positions.tolist(),
        "colors": mesh.colors.tolist(),
        "gradients": mesh.gradients.tolist(),
        "faces": [f.tolist() for f in mesh.faces],
    }
    if mesh.is_torn:
        for key in _TEAR_KEYS:
            data[key] = getattr(mesh, key).tolist()
    return data


def from_dict(data) -> GradientMesh:
    """Build and validate a mesh from :func:`to_dict` data.

    Raises
    ------
    ValueError
        For anything that is not a valid version-1 document: not a dict,
        missing or unknown keys, wrong format or version, wrong types or
        shapes, or an invalid mesh (see :meth:`GradientMesh.validate`).
    """
    if not isinstance(data, dict):
        raise ValueError(f"expected a JSON object at the top level, got {type(data).__name__}")
    version = data.get("version")
    if "version" in data and (type(version) is not int or version not in VERSIONS):
        raise ValueError(f"unsupported version {quote(version)}; this reader knows versions "
                         f"{', '.join(map(str, VERSIONS))}")
    keys = _KEYS.get(version, _KEYS_V1)
    missing = [k for k in keys if k not in data]
    if missing:
        raise ValueError(f"missing keys {missing}")
    unknown = sorted(set(data) - set(keys))
    if unknown:
        raise ValueError(f"unknown keys {quote(unknown)}"
                         + (" (torn edges need version 2)" if set(unknown) & set(_TEAR_KEYS)
                            else ""))
    if data["format"] != FORMAT:
        raise ValueError(f"format is {quote(data['format'])}, expected {FORMAT!r}")
    # Lists, as JSON gives them; in particular not null, which the
    # constructor would take as "all zeros" for colors and gradients.
    for key in keys[4:]:
        if key != "interpolant" and not isinstance(data[key], list):
            raise ValueError(f"{key} must be a list, got {type(data[key]).__name__}")
    tears = {key: data[key] for key in _TEAR_KEYS if key in data}
    return GradientMesh(data["positions"], data["faces"], width=data["width"],
                        height=data["height"], channels=data["channels"], colors=data["colors"],
                        gradients=data["gradients"], interpolant=data["interpolant"], **tears)


def to_text(mesh: GradientMesh) -> str:
    """The exact text :func:`write` writes.

    The text is deterministic: keys in a fixed order, one node or face per
    line, floats in Python's shortest round-trip ``repr``, UTF-8 with ``\\n``
    line endings, so save -> load -> save is byte-identical.
    """
    lines = []
    for key, value in to_dict(mesh).items():
        if key in _ROWS:
            rows = ",\n    ".join(map(json.dumps, value))
            lines.append(f'  "{key}": [\n    {rows}\n  ]')
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def write(mesh: GradientMesh, path: str | os.PathLike) -> int:
    """Write the mesh to ``path`` atomically; return the number of bytes written."""
    with atomic_write(path, "wb") as f:
        data = to_text(mesh).encode("utf-8")
        f.write(data)
    return len(data)


def parse(text: str) -> GradientMesh:
    """A mesh from the text of a file (see :func:`read`, which names the file in errors)."""
    _check_depth(text)
    return from_dict(json.loads(text, object_pairs_hook=_no_duplicate_keys))


def read(path: str | os.PathLike) -> GradientMesh:
    """Load and validate a JSON mesh file.

    Raises
    ------
    ValueError
        ``"cannot load gradient mesh '<path>': <problem>"`` if the file is
        missing or unreadable, not UTF-8 JSON, has duplicate keys, or is
        not a valid mesh (see :func:`from_dict`).
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            return parse(f.read())
    except json.JSONDecodeError as exc:
        reason = f"not valid JSON: {exc}"
    except RecursionError:  # a safety net: _check_depth should have refused the file
        reason = "JSON nested too deeply"
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        reason = str(exc)
    raise ValueError(f"cannot load gradient mesh {path!r}: {reason}") from None


def _check_depth(text: str) -> None:
    """Refuse JSON nested deeper than :data:`MAX_DEPTH` without parsing it.

    Strings are blanked first (brackets in them do not count), then the
    depth is the running count of opening minus closing brackets.
    """
    bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text).encode("utf-8", "replace")
    codes = np.frombuffer(bare, np.uint8)
    step = (np.isin(codes, (ord("["), ord("{"))).astype(np.int64)
            - np.isin(codes, (ord("]"), ord("}"))))
    if codes.size and np.cumsum(step).max() > MAX_DEPTH:
        raise ValueError(f"JSON nested deeper than {MAX_DEPTH} levels; a mesh file needs 4")


def _no_duplicate_keys(pairs: list) -> dict:
    """``json`` keeps the last of repeated keys silently; a mesh file must not have any."""
    data = dict(pairs)
    if len(data) != len(pairs):
        keys = [k for k, _ in pairs]
        raise ValueError(f"repeated keys {quote(sorted({k for k in keys if keys.count(k) > 1}))}")
    return data
