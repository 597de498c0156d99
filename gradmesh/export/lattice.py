"""Cut a gradient mesh into lattice tiles whose shading matches it within a tolerance.

Vector formats cannot evaluate CMV coordinates; they shade linearly between
vertices (PDF type 5 lattices) or bilinearly inside patches (SVG mesh
gradients).  :func:`plan` samples the mesh's interpolant once on a fine grid
(``FINE`` points per pixel, the image corners included) and covers the image
with a quadtree of square tiles.  Each tile is a regular lattice keeping every
``2^l``-th grid point; the tile takes the coarsest step whose shading stays
within the tolerance at every grid point it covers, and a tile is split in
four where that costs fewer bytes (a cost model given by the writer).
Neighbouring tiles share their edge's positions exactly, so nothing leaks
between them.  The shading is as faithful as the grid: half-pixel steps at
most, edges of faces included.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _raster_kernels as RK
from ..mesh import GradientMesh
from ..raster import face_arrays
from . import _kernels as K

__all__ = ["FINE", "Lattice", "plan", "sample_grid", "tile_axis"]

# Grid points per mesh pixel.  Two puts every pixel centre and corner on the
# grid (a 1x view samples the lattice's own points) and gives 4x views
# half-pixel linear pieces.
FINE = 2
# Tile sides in grid steps: 8 to 128 pixels.
MIN_TILE, MAX_TILE = 16, 256
# Lattice steps in grid steps (0.5 to 64 pixels).
STEPS = np.array([1, 2, 4, 8, 16, 32, 64, 128], np.int64)

def sample_grid(mesh: GradientMesh, fine: int = FINE) -> np.ndarray:
    """The interpolant at ``(c / fine, r / fine)``, ``(fine H + 1, fine W + 1, k)`` float64.

    Clipped to [0, 1] as a display does.  The image border is on the grid:
    the mesh is enlarged about its centre by a relative 1e-7 (far below a
    colour level) so that border points fall inside a face.
    """
    h, w = fine * mesh.height + 1, fine * mesh.width + 1
    centre = np.array([mesh.width, mesh.height]) / 2.0
    # The render kernel samples (c + 0.5) / fine: shift by half a step.
    pos = (mesh.positions - centre) * (1 + 1e-7) + centre + 0.5 / fine
    out = np.zeros((h * w, mesh.n_channels))
    RK.render_kernel(face_arrays(mesh, pos), float(fine), float(fine), 0, h, w, out)
    return np.clip(out, 0.0, 1.0).reshape(h, w, mesh.n_channels)


def tile_axis(lo: int, hi: int, step: int) -> np.ndarray:
    """Kept grid indices of a tile side ``lo .. hi``: every ``step``-th, and ``hi``."""
    return np.append(np.arange(lo, hi, step), hi)


class Lattice(NamedTuple):
    """Tiles covering an image, each a regular lattice of 8-bit colours.

    Attributes
    ----------
    fine : int
        Grid points per mesh pixel.
    colors : (R, C, k) uint8
        The mesh's interpolant at grid point ``(c / fine, r / fine)``.
    tiles : (T, 5) int64
        ``r0, r1, c0, c1, step`` per tile: grid rows ``r0 .. r1`` and columns
        ``c0 .. c1`` (inclusive; neighbours share their edge), keeping every
        ``step``-th point and the last (:func:`tile_axis`).  In an order
        where each tile's right and lower neighbours come after it (top
        tiles row by row, the quadtree's leaves in Z order inside them);
        deterministic.
    error : float
        Largest difference of the tiles' shading from the interpolant at the
        grid points, 8-bit units.
    """

    fine: int
    colors: np.ndarray
    tiles: np.ndarray
    error: float


def _check_tolerance(tolerance) -> float:
    tol = float(tolerance)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
    return tol


def plan(mesh: GradientMesh, tolerance: float, mode: int, vertex_cost: float,
         tile_cost: float, fine: int = FINE) -> Lattice:
    """Tile the image with lattices within ``tolerance`` at the fewest estimated bytes.

    Parameters
    ----------
    mesh : GradientMesh
    tolerance : float
        Largest allowed difference between the shading and the mesh's
        interpolant (both clipped to [0, 1]) at any grid point, 8-bit units,
        > 0.  Below the 8-bit colours' own rounding (0.5) every tile keeps
        every grid point.
    mode : int
        ``_kernels.TRIANGLES`` (PDF) or ``_kernels.BILINEAR`` (SVG).
    vertex_cost, tile_cost : float
        Estimated bytes per kept point and per tile, which set where a tile
        is split.
    fine : int, optional

    Returns
    -------
    Lattice
    """
    tol = _check_tolerance(tolerance) / 255.0
    ref = sample_grid(mesh, fine)
    q = np.round(ref * 255.0).astype(np.uint8)
    nr, nc = ref.shape[0] - 1, ref.shape[1] - 1       # grid steps per side
    best, split, choice, errs = {}, {}, {}, {}
    size = MIN_TILE
    sizes = []
    while True:
        sizes.append(size)
        nty, ntx = -(-nr // size), -(-nc // size)
        err = np.full((nty, ntx, len(STEPS)), np.inf)
        K.tile_errors(ref, q, size, STEPS, mode, err)
        # Sides of each tile (border tiles are cut by the image) and the
        # points kept at each step.
        ey = np.minimum(size, nr - size * np.arange(nty))
        ex = np.minimum(size, nc - size * np.arange(ntx))
        cost = np.full(err.shape, np.inf)
        for li, s in enumerate(STEPS):
            if s > size:
                break
            n = np.outer(-(-ey // s) + 1, -(-ex // s) + 1)
            cost[..., li] = np.where(err[..., li] <= tol, vertex_cost * n + tile_cost, np.inf)
        # Nothing meets the tolerance (below the rounding): keep every point.
        none = ~np.isfinite(cost).any(axis=2)
        choice[size] = np.where(none, 0, np.argmin(cost, axis=2))
        leaf = np.where(none, vertex_cost * np.outer(ey + 1, ex + 1) + tile_cost,
                        cost.min(axis=2))
        errs[size] = np.take_along_axis(err, choice[size][..., None], 2)[..., 0]
        if len(sizes) > 1:
            child = best[size // 2]
            pad = np.zeros((2 * nty, 2 * ntx))
            pad[:child.shape[0], :child.shape[1]] = child
            children = pad.reshape(nty, 2, ntx, 2).sum(axis=(1, 3))
            split[size] = children < leaf
            best[size] = np.minimum(children, leaf)
        else:
            best[size] = leaf
        if size >= MAX_TILE or (nty == 1 and ntx == 1):
            break
        size *= 2
    tiles, worst = [], 0.0
    stack = [(sizes[-1], ty, tx) for ty in range(best[sizes[-1]].shape[0] - 1, -1, -1)
             for tx in range(best[sizes[-1]].shape[1] - 1, -1, -1)]
    while stack:
        size, ty, tx = stack.pop()
        if size > MIN_TILE and split[size][ty, tx]:
            h = size // 2
            for dy, dx in ((1, 1), (1, 0), (0, 1), (0, 0)):
                cy, cx = 2 * ty + dy, 2 * tx + dx
                if cy * h < nr and cx * h < nc:
                    stack.append((h, cy, cx))
            continue
        r0, c0 = ty * size, tx * size
        tiles.append((r0, min(r0 + size, nr), c0, min(c0 + size, nc),
                      STEPS[choice[size][ty, tx]]))
        worst = max(worst, errs[size][ty, tx])
    return Lattice(fine, q, np.array(tiles, np.int64).reshape(-1, 5), float(worst * 255.0))
