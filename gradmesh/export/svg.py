"""SVG 2 export: the mesh as mesh gradients, which Inkscape opens and edits.

Each triangle of :func:`gradmesh.export.tessellate.tessellate` becomes a
``<meshgradient>`` of one patch whose fourth side has zero length (a Coons
patch with two equal corners shades its triangle linearly) and a ``<path>``
filled with it.  Browsers do not draw mesh gradients (they were dropped
from the SVG 2 candidate recommendation); for a file that every viewer
draws, export PDF.
"""

from __future__ import annotations

import os

import numpy as np

from .._atomic import atomic_write
from ..mesh import GradientMesh
from .pdf import GROW, check_channels
from .tessellate import DEFAULT_TOLERANCE, tessellate

__all__ = ["write_svg"]

# How far (px) each mesh gradient patch reaches beyond the path it fills.
PATCH_PAD = 1.0
NOTE = ("Gradient mesh exported by gradmesh as SVG 2 mesh gradients, which Inkscape draws and "
        "edits. Web browsers do not draw mesh gradients: use the PDF export for a portable "
        "file.")


def _num(v: np.ndarray) -> np.ndarray:
    """Coordinates as short decimal strings (1/1000 px)."""
    return np.char.mod("%.3f", v)


def write_svg(mesh: GradientMesh, path: str | os.PathLike,
              tolerance: float = DEFAULT_TOLERANCE) -> dict:
    """Write the mesh as an SVG 2 file of mesh gradients (atomically).

    Parameters
    ----------
    mesh : GradientMesh
        Gray (1 channel) or RGB (3 channels).
    path : str or os.PathLike
    tolerance : float, optional
        Largest colour error of the pieces' shading, 8-bit units; see
        :func:`~gradmesh.export.tessellate.tessellate`.

    Returns
    -------
    dict
        ``triangles`` and ``bytes`` (the file's size).
    """
    check_channels(mesh)
    tess = tessellate(mesh, tolerance)
    # The patch is the triangle scaled about its centroid until each side
    # has moved out by PATCH_PAD, with the same linear colours, so the
    # renderer's soft patch edge falls outside the path, which clips it.
    p, col = tess.points, tess.colors
    centre, mean = p.mean(axis=1, keepdims=True), col.mean(axis=1, keepdims=True)
    side = np.linalg.norm(p - p[:, [1, 2, 0]], axis=2).max(axis=1)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    scale = 1 + PATCH_PAD * 3 * side / (2 * area)
    # Less where the colours extrapolated that far would leave [0, 1]: clipped
    # corner colours would change the shading inside the path too.
    dev = col - mean
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(dev > 0, (1 - mean) / dev, np.where(dev < 0, -mean / dev, np.inf))
    scale = np.maximum(1.0, np.minimum(scale, room.min(axis=(1, 2))))[:, None, None]
    patch = centre + scale * (p - centre)
    rgb = np.round(np.clip(mean + scale * dev, 0, 1) * 255).astype(np.int64)
    if mesh.n_channels == 1:
        rgb = np.repeat(rgb, 3, axis=2)
    hexes = np.char.mod("#%06x", (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
    d = p - centre
    grown = p + GROW * d / np.linalg.norm(d, axis=2, keepdims=True)
    x, y = _num(grown[..., 0]), _num(grown[..., 1])
    px, py = _num(patch[..., 0]), _num(patch[..., 1])
    rel = patch - patch[:, [2, 0, 1]]           # side c runs from corner c - 1 to corner c
    rx, ry = _num(rel[..., 0]), _num(rel[..., 1])
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" version="2.0" width="{mesh.width}" '
             f'height="{mesh.height}" viewBox="0 0 {mesh.width} {mesh.height}">\n',
             f"<!-- {NOTE} -->\n<defs>\n"]
    for t in range(len(p)):
        parts.append(
            f'<meshgradient id="m{t}" gradientUnits="userSpaceOnUse" x="{px[t, 0]}" y="{py[t, 0]}">'
            f'<meshrow><meshpatch>'
            f'<stop path="l {rx[t, 1]},{ry[t, 1]}" stop-color="{hexes[t, 0]}"/>'
            f'<stop path="l {rx[t, 2]},{ry[t, 2]}" stop-color="{hexes[t, 1]}"/>'
            f'<stop path="l 0,0" stop-color="{hexes[t, 2]}"/>'
            f'<stop path="l {rx[t, 0]},{ry[t, 0]}" stop-color="{hexes[t, 2]}"/>'
            f'</meshpatch></meshrow></meshgradient>\n')
    # Anti-aliased edges of abutting paths let the background show through
    # every seam; a stroke with the same paint (the patch reaches under it)
    # covers them.
    parts.append(f'</defs>\n<g stroke-width="{PATCH_PAD:g}" stroke-linejoin="round">\n')
    for t in range(len(p)):
        parts.append(f'<path d="M{x[t, 0]},{y[t, 0]}L{x[t, 1]},{y[t, 1]}L{x[t, 2]},{y[t, 2]}Z" '
                     f'fill="url(#m{t})" stroke="url(#m{t})"/>\n')
    parts.append("</g>\n</svg>\n")
    with atomic_write(path, "w") as f:
        f.write("".join(parts))
    return {"triangles": len(p), "bytes": os.path.getsize(path)}
