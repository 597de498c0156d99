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

from concurrent.futures import ThreadPoolExecutor
from typing import Callable, NamedTuple, TypeVar

import numba
import numpy as np

from .. import _raster_kernels as RK
from ..mesh import GradientMesh
from ..names import INTERPOLANT_CODES
from . import _kernels as K

__all__ = ["DEFAULT_TOLERANCE", "Tessellation", "tessellate", "map_blocks"]

T = TypeVar("T")
# 8-bit units.  MuPDF's render at 4x is the same from tolerance 0.5 to 2 (its
# own pixel placement dominates) and the pieces rasterized exactly at 4x are
# at >= 52.6 dB on the bundled samples; 2 makes files 4x smaller and 4x
# faster to write than 0.5 (figures in the README).
DEFAULT_TOLERANCE = 2.0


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


# Face triangles are refined in blocks handed to threads as they free up
# (the depth of refinement varies widely between triangles).  The split
# depends only on the triangle count, so the output does not depend on the
# machine.
_BLOCKS = 64


def map_blocks(mesh: GradientMesh, tolerance: float,
               work: Callable[[np.ndarray, np.ndarray, np.ndarray], T]) -> list[T]:
    """Tessellate ``mesh`` block by block and return ``work(face, points, colors)`` of each.

    The blocks are consecutive runs of :func:`tessellate`'s rows, in order;
    ``work`` runs in the worker threads (it should release the GIL, as
    compiled kernels and zlib do, to run side by side).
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
    args = (INTERPOLANT_CODES[mesh.interpolant], corners, offsets, flat, tau, nrm, elen, wcor,
            np.ascontiguousarray(mesh.colors), np.ascontiguousarray(mesh.gradients), tris,
            tri_face)
    eff = 0.75 * tolerance / 255.0
    edges = np.linspace(0, n_tris, min(_BLOCKS, n_tris) + 1).astype(np.int64)

    def run(b):
        xy, col, tri, _ = K.refine_block(*args, edges[b], edges[b + 1], eff)
        return work(tri_face[tri], xy, col)

    # As many threads as numba's kernels use (batch workers limit them to one).
    with ThreadPoolExecutor(max_workers=numba.get_num_threads()) as pool:
        return list(pool.map(run, range(len(edges) - 1)))


def tessellate(mesh: GradientMesh, tolerance: float = DEFAULT_TOLERANCE) -> Tessellation:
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
    parts = map_blocks(mesh, tolerance, lambda face, xy, col: (face, xy, col))
    return Tessellation(*(np.concatenate([p[i] for p in parts]) for i in range(3)))
