"""Cut a gradient mesh into linearly shaded triangles that match it.

Vector formats cannot evaluate CMV coordinates; they shade triangles
linearly (PDF type 4) or patches bilinearly (SVG mesh gradients, where a
patch with one collapsed side is a linear triangle).  :func:`tessellate`
ear-clips each face into triangles and splits each triangle into four,
recursively and only where needed, until linear interpolation of the corner
colours is within a tolerance of the mesh's interpolant at the midpoints of
every edge, evaluated with the renderer's batched kernels.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _raster_kernels as RK
from ..mesh import GradientMesh
from . import _kernels as K

__all__ = ["Tessellation", "tessellate"]

_KINDS = {"cmv": RK.CMV, "mv": RK.MV, "wachspress": RK.WACHSPRESS}


class Tessellation(NamedTuple):
    """Linearly shaded triangles covering a mesh, face by face.

    Attributes
    ----------
    face : (S,) int64
        The face each triangle lies in (non-decreasing).
    points : (S, 3, 2) float64
        Triangle corners in mesh pixels (x right, y down).
    colors : (S, 3, k) float64
        The mesh's interpolated colour at each corner, clipped to [0, 1].
    """

    face: np.ndarray
    points: np.ndarray
    colors: np.ndarray


def tessellate(mesh: GradientMesh, tolerance: float = 0.5) -> Tessellation:
    """Split every face until its linear shading matches the mesh within ``tolerance``.

    Parameters
    ----------
    mesh : GradientMesh
    tolerance : float, optional
        Largest allowed difference, 8-bit units (1 = 1/255), between the
        triangles' linear interpolation of their corner colours and the
        mesh's interpolant, both clipped to [0, 1] as a display does.  Edge
        midpoints are tested against 3/4 of it: for a quadratic error (the
        leading term) the largest error in a triangle is at most 4/3 of the
        largest at its edge midpoints.  > 0.

    Returns
    -------
    Tessellation
        Deterministic: the same mesh and tolerance give the same arrays.
    """
    tolerance = float(tolerance)
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
    flat, offsets = mesh.flat_faces()
    corners = np.ascontiguousarray(mesh.positions[flat])
    tau, nrm, elen, wcor = RK.face_frames(corners, offsets)
    n_tris = int(offsets[-1]) - 2 * mesh.n_faces
    tris = np.empty((n_tris, 3), np.int64)
    tri_face = np.empty(n_tris, np.int64)
    K.triangulate(corners, offsets, tris, tri_face)
    k = mesh.n_channels
    args = (_KINDS[mesh.interpolant], corners, offsets, flat, tau, nrm, elen, wcor,
            np.ascontiguousarray(mesh.colors), np.ascontiguousarray(mesh.gradients), tris,
            tri_face, 0.75 * tolerance / 255.0)
    counts = np.empty(n_tris, np.int64)
    first = np.zeros(n_tris, np.int64)
    # Count, then fill: the second pass repeats the evaluations but keeps
    # the threads writing to disjoint, preallocated rows.
    K.subdivide(*args, False, first, counts, np.empty((0, 3, 2)), np.empty((0, 3, k)))
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    total = int(counts.sum())
    points, colors = np.empty((total, 3, 2)), np.empty((total, 3, k))
    K.subdivide(*args, True, first, counts, points, colors)
    return Tessellation(np.repeat(tri_face, counts), points, colors)
