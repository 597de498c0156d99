"""Mesh files: JSON (:mod:`.jsonfile`) and the compact ``.gmz`` (:mod:`.gmz`), by extension.

Both are specified in ``docs/mesh-format.md``.

Functions
---------
load_mesh, save_mesh
    Read or write a mesh file, the format chosen by the extension.
mesh_bytes
    The bytes a mesh file of a given format holds.
"""

from __future__ import annotations

import os

from ..mesh import GradientMesh
from ..names import MESH_EXTENSIONS
from . import gmz, jsonfile

__all__ = ["MESH_EXTENSIONS", "load_mesh", "save_mesh", "mesh_bytes", "gmz", "jsonfile"]


def _mesh_kind(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_EXTENSIONS:
        raise ValueError(f"mesh file {path!r} must end in {' or '.join(MESH_EXTENSIONS)}")
    return ext


def load_mesh(path: str | os.PathLike) -> GradientMesh:
    """Load and validate a mesh from a ``.json`` or ``.gmz`` file (by extension).

    Raises
    ------
    ValueError
        ``"cannot load gradient mesh '<path>': <problem>"`` for any unreadable
        or invalid file, or an unknown extension.
    """
    path = os.fspath(path)
    return (gmz if _mesh_kind(path) == ".gmz" else jsonfile).read(path)


def mesh_bytes(mesh: GradientMesh, fmt: str, exact: bool = False, image=None,
               file_loss: float = gmz.DEFAULT_FILE_LOSS) -> bytes:
    """The bytes of a mesh file of format ``fmt`` (``"json"`` or ``"gmz"``).

    ``exact`` (``.gmz``) stores float64 values losslessly instead of
    quantising them, which otherwise loses at most ``file_loss`` dB of PSNR
    against ``image`` (see :func:`gmz.quantise`); JSON is always lossless.
    """
    if fmt == "gmz":
        return gmz.encode(mesh, exact=exact, image=image, file_loss=file_loss)
    if fmt == "json":
        return jsonfile.to_text(mesh).encode("utf-8")
    raise ValueError(f"mesh format must be json or gmz, got {fmt!r}")


def save_mesh(mesh: GradientMesh, path: str | os.PathLike, exact: bool = False) -> int:
    """Write a mesh atomically as ``.json`` or ``.gmz`` (by extension).

    Parameters
    ----------
    mesh : GradientMesh
    path : str or os.PathLike
    exact : bool, optional
        For ``.gmz``: store float64 values losslessly instead of quantising
        them.  JSON is always lossless.

    Returns
    -------
    int
        The number of bytes written.
    """
    path = os.fspath(path)
    if _mesh_kind(path) == ".gmz":
        return gmz.write(mesh, path, exact=exact)
    return jsonfile.write(mesh, path)
