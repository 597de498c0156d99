"""SVG 2 export: the mesh as mesh gradients, which Inkscape opens and edits.

:func:`gradmesh.export.lattice.plan` cuts the image into square tiles, each a
regular lattice, less the rows and columns it can do without, whose bilinear
patches stay within the tolerance of the mesh's interpolant.  Each tile is one ``<meshgradient>``: a grid of Coons
patches with straight sides (one per lattice cell) filling a ``<rect>`` of the
tile.  The rectangles are drawn without anti-aliasing
(``shape-rendering="crispEdges"``) so the background does not show through the
seams between tiles.  Inkscape and other renderers built on cairo's mesh
patterns draw the file; web browsers do not draw mesh gradients (they were
dropped from the SVG 2 candidate recommendation): for a file that every
viewer draws, export PDF.  A path ending in ``.svgz`` gets the same drawing
gzip-compressed (the compressed SVG that Inkscape opens as it is), with
colours of 51 or 85 steps where the tolerance leaves room (``SVGZ_LEVELS``,
which divide 255, so each code is an exact 8-bit colour): fewer distinct hex
digits, which deflate 13-30 % smaller.
"""

from __future__ import annotations

import gzip
import os

import numpy as np

from .._atomic import atomic_write
from ..mesh import GradientMesh
from . import _kernels as K
from .lattice import Lattice, plan
from .pdf import color_levels, color_mesh

__all__ = ["DEFAULT_TOLERANCE", "NOTE", "SVGZ_LEVELS", "svg_lattice", "write_svg"]

NOTE = ("Gradient mesh exported by gradmesh as SVG 2 mesh gradients (one meshgradient of "
        "bilinear Coons patches per tile). Drawn by Inkscape (1.0 and later), which also edits "
        "them. Web browsers do not draw mesh gradients: use the PDF export for a portable file.")
# 8-bit units: each patch costs about 110 bytes of text, so the SVG trades
# fidelity for size sooner than the PDF (figures in docs/export.md).
DEFAULT_TOLERANCE = 8.0
# Estimated bytes of a patch (two stops of about 38 characters) and a tile
# (the meshgradient's and rect's tags), for the tile planner.
_PATCH_BYTES, _TILE_BYTES = 76.0, 190.0


# Colour code counts of ``.svgz`` output (``color_levels``): divisors of 255.
SVGZ_LEVELS = (51, 85)
# gzip level of ``.svgz`` output: 6 % smaller than the default 6 at 0.3 s for 6 MB of text.
_GZIP_LEVEL = 9


def svg_lattice(mesh: GradientMesh, tolerance: float = DEFAULT_TOLERANCE,
                levels: int = 255) -> Lattice:
    """The tiles :func:`write_svg` writes (bilinear patches), colour codes of ``levels`` steps
    (a divisor of 255)."""
    if 255 % levels:
        raise ValueError(f"SVG colour levels must divide 255, got {levels!r}")
    return plan(color_mesh(mesh), tolerance, K.BILINEAR, _PATCH_BYTES, _TILE_BYTES, prune=True,
                levels=levels)


def _num(v: float) -> str:
    """A grid coordinate (a multiple of 1/FINE pixel) as a short decimal."""
    return f"{v:.1f}".rstrip("0").rstrip(".")


def _mesh_gradient(lat: Lattice, index: int, bicubic: bool) -> str:
    rows, cols = lat.axes(index)
    r0, c0 = int(rows[0]), int(cols[0])
    f = lat.fine
    dx = [_num(v) for v in np.diff(cols) / f]
    dy = [_num(v) for v in np.diff(rows) / f]
    rgb = lat.colors[np.ix_(rows, cols)].astype(np.int64)
    rgb *= 255 // lat.levels      # codes to 8 bits (levels divide 255)
    if rgb.shape[2] == 1:
        rgb = np.repeat(rgb, 3, axis=2)
    hexes = np.char.mod("#%06x", (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
    kind = ' type="bicubic"' if bicubic else ""
    out = [f'<meshgradient id="m{index}" gradientUnits="userSpaceOnUse" x="{_num(c0 / f)}" '
           f'y="{_num(r0 / f)}"{kind}>']
    # Each stop gives the edge leaving a patch corner (top edge from the
    # top-left corner, then right, bottom, left) and that corner's colour;
    # edges shared with the patch above or to the left are not repeated.
    for i in range(len(rows) - 1):
        out.append("<meshrow>")
        for j in range(len(cols) - 1):
            out.append("<meshpatch>")
            if i == 0:
                out.append(f'<stop path="l{dx[j]},0" stop-color="{hexes[i, j]}"/>')
            out.append(f'<stop path="l0,{dy[i]}" stop-color="{hexes[i, j + 1]}"/>')
            out.append(f'<stop path="l-{dx[j]},0" stop-color="{hexes[i + 1, j + 1]}"/>')
            if j == 0:
                out.append(f'<stop path="l0,-{dy[i]}" stop-color="{hexes[i + 1, j]}"/>')
            out.append("</meshpatch>")
        out.append("</meshrow>")
    out.append("</meshgradient>\n")
    return "".join(out)


def write_svg(mesh: GradientMesh, path: str | os.PathLike,
              tolerance: float = DEFAULT_TOLERANCE, bicubic: bool = False) -> dict:
    """Write the mesh as an SVG 2 file of mesh gradients (atomically).

    Parameters
    ----------
    mesh : GradientMesh
        Gray or RGB; with an alpha channel last, the alpha is not exported.
    path : str or os.PathLike
    tolerance : float, optional
        Largest colour error of the patches' bilinear shading, 8-bit units;
        see :func:`~gradmesh.export.lattice.plan`.
    bicubic : bool, optional
        Mark the mesh gradients ``type="bicubic"`` (Inkscape's smoothed
        colour interpolation) instead of bilinear; the tiles are planned for
        bilinear patches either way.

    A ``path`` ending in ``.svgz`` is written gzip-compressed, with colours
    of ``color_levels(tolerance, SVGZ_LEVELS)`` steps (their rounding
    counted in the tolerance).

    Returns
    -------
    dict
        ``tiles``, ``patches``, ``error`` (8-bit units) and ``bytes``.
    """
    compressed = os.fspath(path).lower().endswith(".svgz")
    lat = svg_lattice(mesh, tolerance, color_levels(tolerance, SVGZ_LEVELS) if compressed else 255)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" version="2.0" width="{mesh.width}" '
             f'height="{mesh.height}" viewBox="0 0 {mesh.width} {mesh.height}">\n',
             f"<!-- {NOTE} -->\n<metadata>{NOTE}</metadata>\n<defs>\n"]
    rects, patches = [], 0
    f = lat.fine
    for i, tile in enumerate(lat.tiles):
        parts.append(_mesh_gradient(lat, i, bicubic))
        r0, r1, c0, c1 = (int(v) for v in tile[:4])
        rows, cols = lat.axes(i)
        patches += (len(rows) - 1) * (len(cols) - 1)
        rects.append(f'<rect x="{_num(c0 / f)}" y="{_num(r0 / f)}" width="{_num((c1 - c0) / f)}" '
                     f'height="{_num((r1 - r0) / f)}" fill="url(#m{i})"/>\n')
    parts.append('</defs>\n<g shape-rendering="crispEdges">\n')
    parts.extend(rects)
    parts.append("</g>\n</svg>\n")
    text = "".join(parts).encode()
    with atomic_write(path, "wb") as fh:
        fh.write(gzip.compress(text, _GZIP_LEVEL, mtime=0) if compressed else text)
    return {"tiles": len(lat.tiles), "patches": patches, "error": lat.error,
            "bytes": os.path.getsize(path)}
