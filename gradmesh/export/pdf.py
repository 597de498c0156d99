"""Vector PDF export: the mesh as one free-form Gouraud-shaded triangle mesh.

Each face is cut into triangles fine enough that their linear colour
interpolation stays within the tolerance of the mesh's interpolant
(:func:`gradmesh.export.tessellate.tessellate`), and they go into PDF shadings
of type 4 (one per block of faces, written side by side by the threads)
painted in order with ``sh``: every vertex has edge flag 0 (each triangle
stands alone, which every viewer draws) and the colours are given directly
(no ``/Function``).  The page is the image, 1 px = 1 pt at 72 dpi.
"""

from __future__ import annotations

import os
import zlib

import numpy as np

from .._atomic import atomic_path
from ..mesh import GradientMesh
from ._kernels import pack_type4
from .tessellate import DEFAULT_TOLERANCE, map_blocks

__all__ = ["COLOR_SPACES", "BITS_PER_COORDINATE", "BITS_PER_COMPONENT", "shading_streams",
           "write_pdf"]

COLOR_SPACES = {1: "/DeviceGray", 3: "/DeviceRGB"}
# 24-bit coordinates resolve 2^-24 of the page (6e-5 px on 1024 px); equal
# vertex positions give equal codes, so shared edges stay shared.
BITS_PER_COORDINATE = 24
BITS_PER_COMPONENT = 16
# Pieces overlap by this much (mesh pixels) so that no viewer leaves a
# pixel unpainted between them: 1/256 px, 40 times the rounding of the
# 24-bit coordinates on a 1024 px page, and about 0.1 of an 8-bit level of
# colour shift at the steepest slopes of a photograph's mesh.
GROW = 1.0 / 256
# zlib level 4: measured on the 1024x1024 mesh's streams, 0.3% larger than
# level 6 at 40% of its time (level 3 and below: 7-9% larger).
_FLATE_LEVEL = 4


def check_channels(mesh: GradientMesh) -> None:
    """Vector export draws gray or RGB meshes only."""
    if mesh.n_channels not in COLOR_SPACES:
        raise ValueError(f"vector export needs a gray or RGB mesh, this one has channels "
                         f"{', '.join(mesh.channels)} (alpha is not exported)")


def shading_streams(mesh: GradientMesh,
                    tolerance: float = DEFAULT_TOLERANCE) -> tuple[list[bytes], int]:
    """The deflated vertex data of the type 4 shadings and their triangle count.

    One stream per block of :func:`~gradmesh.export.tessellate.map_blocks`
    (packed and deflated in its thread), painted in order.  Per vertex,
    big-endian: flag (8 bits, always 0), x and y (24 bits each,
    ``[0, 2^24 - 1]`` decoded to ``[0, W]`` and ``[0, H]`` in mesh pixels),
    then each colour component (16 bits, decoded to [0, 1]).
    """
    check_channels(mesh)
    rec = 1 + 2 * BITS_PER_COORDINATE // 8 + mesh.n_channels * BITS_PER_COMPONENT // 8
    w, h = float(mesh.width), float(mesh.height)

    def pack(face, xy, col):
        out = np.empty(3 * rec * len(face), np.uint8)
        pack_type4(xy, col, w, h, BITS_PER_COORDINATE, BITS_PER_COMPONENT, GROW, out)
        return zlib.compress(out, _FLATE_LEVEL), len(face)

    parts = map_blocks(mesh, tolerance, pack)
    return [p[0] for p in parts], sum(p[1] for p in parts)


def write_pdf(mesh: GradientMesh, path: str | os.PathLike,
              tolerance: float = DEFAULT_TOLERANCE,
              dpi: float = 72.0) -> dict:
    """Write the mesh as a one-page vector PDF (atomically).

    Parameters
    ----------
    mesh : GradientMesh
        Gray (1 channel) or RGB (3 channels).
    path : str or os.PathLike
    tolerance : float, optional
        Largest colour error of the triangles' shading, 8-bit units; see
        :func:`~gradmesh.export.tessellate.tessellate`.
    dpi : float, optional
        Image pixels per inch: the page is ``W * 72 / dpi`` by ``H * 72 / dpi``
        points (default 72: 1 px = 1 pt).

    Returns
    -------
    dict
        ``triangles`` and ``bytes`` (the file's size).
    """
    import pikepdf
    from pikepdf import Array, Dictionary, Name, Operator

    if not (np.isfinite(dpi) and dpi > 0):
        raise ValueError(f"dpi must be a positive number, got {dpi!r}")
    packed, n_tris = shading_streams(mesh, tolerance)
    k = mesh.n_channels
    pdf = pikepdf.new()
    shadings = Dictionary({f"/Sh{i}": pdf.make_stream(
        z, Filter=Name.FlateDecode, ShadingType=4, ColorSpace=Name(COLOR_SPACES[k]),
        BitsPerCoordinate=BITS_PER_COORDINATE, BitsPerComponent=BITS_PER_COMPONENT,
        BitsPerFlag=8, Decode=Array([0, mesh.width, 0, mesh.height] + [0, 1] * k))
        for i, z in enumerate(packed)})
    s = 72.0 / float(dpi)
    page = pdf.add_blank_page(page_size=(mesh.width * s, mesh.height * s))
    page.Resources = Dictionary(Shading=shadings)
    # Mesh pixels (y down) to page points (y up).
    page.Contents = pdf.make_stream(pikepdf.unparse_content_stream(
        [([], Operator("q")), ([s, 0, 0, -s, 0, mesh.height * s], Operator("cm"))]
        + [([Name(f"/Sh{i}")], Operator("sh")) for i in range(len(packed))]
        + [([], Operator("Q"))]))
    with atomic_path(path) as tmp:
        pdf.save(tmp, deterministic_id=True, compress_streams=True)
    return {"triangles": n_tris, "bytes": os.path.getsize(path)}
