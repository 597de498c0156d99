"""Cut a gradient mesh into lattice tiles whose shading matches it within a tolerance.

Vector formats cannot evaluate CMV coordinates; they shade linearly between
vertices (PDF type 5 lattices) or bilinearly inside patches (SVG mesh
gradients).  :func:`plan` samples the mesh's interpolant once on a fine grid
(``FINE`` points per pixel, the image corners included) and covers the image
with a quadtree of square tiles.  Each tile is a regular lattice keeping every
``2^l``-th grid point; the tile takes the coarsest step whose shading stays
within the tolerance at every grid point it covers, and a tile is split in
four where that costs fewer bytes (a cost model given by the writer).  On
request each chosen lattice then drops the rows, and then the columns, that
it can do without (one sweep each, a line at a time, still within the
tolerance).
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

__all__ = ["FINE", "Lattice", "plan", "sample_grid"]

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
    return np.clip(out, 0.0, 1.0, out=out).reshape(h, w, mesh.n_channels)


class Lattice(NamedTuple):
    """Tiles covering an image, each a lattice of colour codes.

    Attributes
    ----------
    fine : int
        Grid points per mesh pixel.
    colors : (R, C, k) uint8
        The mesh's interpolant at grid point ``(c / fine, r / fine)``, as
        codes of ``levels`` steps: colour ``code / levels``.
    levels : int
        255 for 8-bit colours.
    tiles : (T, 5) int64
        ``r0, r1, c0, c1, step`` per tile: grid rows ``r0 .. r1`` and columns
        ``c0 .. c1`` (inclusive; neighbours share their edge), and the step
        of the regular lattice its own was pruned from.  In an order where
        each tile's right and lower neighbours come after it (top tiles row
        by row, the quadtree's leaves in Z order inside them); deterministic.
    rows, row_start : (n,) int64, (T + 1,) int64
        Tile ``t`` keeps grid rows ``rows[row_start[t]:row_start[t + 1]]``
        (increasing, ``r0`` and ``r1`` included); likewise ``cols, col_start``.
    cols, col_start : (m,) int64, (T + 1,) int64
    error : float
        Largest difference of the tiles' shading from the interpolant at the
        grid points, 8-bit units.
    estimate : float
        The file's bytes by the planner's cost model (before pruning).
    """

    fine: int
    colors: np.ndarray
    levels: int
    tiles: np.ndarray
    rows: np.ndarray
    row_start: np.ndarray
    cols: np.ndarray
    col_start: np.ndarray
    error: float
    estimate: float

    def axes(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Grid rows and columns kept by tile ``t``."""
        return (self.rows[self.row_start[t]:self.row_start[t + 1]],
                self.cols[self.col_start[t]:self.col_start[t + 1]])


def _check_tolerance(tolerance) -> float:
    tol = float(tolerance)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
    return tol


def _quads(a: np.ndarray, nty: int, ntx: int) -> np.ndarray:
    """``a (cty, ctx, ...)`` of tiles half the size, zero-padded and grouped by parent:
    ``(nty, 2, ntx, 2, ...)``."""
    pad = np.zeros((2 * nty, 2 * ntx) + a.shape[2:])
    pad[:a.shape[0], :a.shape[1]] = a
    return pad.reshape((nty, 2, ntx, 2) + a.shape[2:])


def _size_errors(ref, q, levels, size, mode, tol, child, nty, ntx) -> np.ndarray:
    """Each tile's largest error at each of ``STEPS``, ``(nty, ntx, len(STEPS))`` (inf above
    ``size``).

    At steps up to half the tile, a tile keeps exactly the points its four
    quadrants keep (their sides are multiples of the step), so its error is
    the largest of theirs (``child``, the errors of the tiles half the
    size); only the step of the whole side is new.  Errors above ``tol``
    are lower bounds (see ``_kernels.tile_errors``), except at step 1,
    which is exact: it is the fallback when nothing meets the tolerance.
    """
    err = np.full((nty, ntx, len(STEPS)), np.inf)
    if child is None:
        new = np.flatnonzero(STEPS <= size)
        exact = np.empty((nty, ntx, 1))
        K.tile_errors(ref, q, levels, size, STEPS[:1], mode, np.inf, exact)
        err[..., :1] = exact
        new = new[1:]
    else:
        err[:] = _quads(child, nty, ntx).max(axis=(1, 3))
        new = np.flatnonzero(STEPS == size)
    if len(new):
        out = np.empty((nty, ntx, len(new)))
        K.tile_errors(ref, q, levels, size, STEPS[new], mode, tol, out)
        err[..., new] = out
    return err


def plan(mesh: GradientMesh, tolerance: float, mode: int, vertex_cost,
         tile_cost: float, fine: int = FINE, margin: int = 0, levels=255,
         grid: np.ndarray | None = None, prune: bool = False) -> Lattice:
    """Tile the image with lattices within ``tolerance`` at the fewest estimated bytes.

    Parameters
    ----------
    mesh : GradientMesh
    tolerance : float
        Largest allowed difference between the shading and the mesh's
        interpolant (both clipped to [0, 1]) at any grid point, 8-bit units,
        > 0.  Below the colour codes' own rounding (``127.5 / levels``)
        every tile keeps every grid point.
    mode : int
        ``_kernels.TRIANGLES`` (PDF) or ``_kernels.BILINEAR`` (SVG).
    vertex_cost : float or sequence of float
        Estimated bytes per kept point, one per entry of ``levels``.
    tile_cost : float
        Estimated bytes per tile; with ``vertex_cost`` they set where a tile
        is split.
    fine : int, optional
    margin : int, optional
        Grid points the writer adds beyond each tile side inside the image
        (counted as kept points).
    levels : int or sequence of int, optional
        Colour codes run ``0 .. levels`` (<= 255): colour ``code / levels``.
        Fewer levels make smaller files and leave less of the tolerance to
        the shading.  With several, each is planned (with its
        ``vertex_cost``) and the plan of the fewest estimated bytes is kept
        (the first of equal ones); only that one is pruned and measured.
    grid : ndarray, optional
        ``sample_grid(mesh, fine)``, when already computed.
    prune : bool, optional
        Drop the rows, then the columns, of each chosen lattice that it can
        do without within the tolerance (one sweep each, a line at a time).
        Fewer points, but more of them near the tolerance: the shading's
        PSNR falls where the regular lattices had room to spare.

    Returns
    -------
    Lattice
    """
    tol = _check_tolerance(tolerance) / 255.0
    all_levels = list(levels) if np.ndim(levels) > 0 else [levels]
    costs = list(vertex_cost) if np.ndim(vertex_cost) > 0 else [vertex_cost]
    if len(costs) != len(all_levels):
        raise ValueError(f"vertex_cost needs one value per entry of levels, got {len(costs)} "
                         f"for {len(all_levels)}")
    for n in all_levels:
        if not (isinstance(n, (int, np.integer)) and 1 <= n <= 255):
            raise ValueError(f"levels must be integers from 1 to 255, got {n!r}")
    ref = sample_grid(mesh, fine) if grid is None else grid
    best = None
    for n, cost in zip(all_levels, costs):
        q = np.round(ref * n).astype(np.uint8)
        tiles, estimate = _tiles(ref, q, float(n), mode, tol, float(cost), tile_cost, margin)
        if best is None or estimate < best[3]:
            best = (n, q, tiles, estimate)
    n, q, tiles, estimate = best
    return _pruned(ref, q, n, tiles, mode, tol, fine, estimate, prune)


def _tiles(ref, q, levels, mode, tol, vertex_cost, tile_cost, margin):
    """The quadtree's tiles ``(T, 5)`` of the fewest estimated bytes, and that estimate."""
    nr, nc = ref.shape[0] - 1, ref.shape[1] - 1       # grid steps per side
    best, split, choice = {}, {}, {}
    size = MIN_TILE
    sizes, err = [], None
    while True:
        sizes.append(size)
        nty, ntx = -(-nr // size), -(-nc // size)
        err = _size_errors(ref, q, levels, size, mode, tol, err, nty, ntx)
        # Sides of each tile (border tiles are cut by the image) and the
        # points kept at each step, with the writer's margin inside the image.
        starts_y, starts_x = size * np.arange(nty), size * np.arange(ntx)
        ey = np.minimum(size, nr - starts_y)
        ex = np.minimum(size, nc - starts_x)
        my = margin * ((starts_y > 0).astype(int) + (starts_y + size < nr))
        mx = margin * ((starts_x > 0).astype(int) + (starts_x + size < nc))
        cost = np.full(err.shape, np.inf)
        for li, s in enumerate(STEPS):
            if s > size:
                break
            n = np.outer(-(-ey // s) + 1 + my, -(-ex // s) + 1 + mx)
            cost[..., li] = np.where(err[..., li] <= tol, vertex_cost * n + tile_cost, np.inf)
        # Nothing meets the tolerance (below the rounding): keep every point.
        none = ~np.isfinite(cost).any(axis=2)
        choice[size] = np.where(none, 0, np.argmin(cost, axis=2))
        leaf = np.where(none, vertex_cost * np.outer(ey + 1 + my, ex + 1 + mx) + tile_cost,
                        cost.min(axis=2))
        if len(sizes) > 1:
            children = _quads(best[size // 2], nty, ntx).sum(axis=(1, 3))
            split[size] = children < leaf
            best[size] = np.minimum(children, leaf)
        else:
            best[size] = leaf
        if size >= MAX_TILE or (nty == 1 and ntx == 1):
            break
        size *= 2
    tiles = []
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
    return np.array(tiles, np.int64).reshape(-1, 5), float(best[sizes[-1]].sum())


def _pruned(ref, q, levels, tiles, mode, tol, fine, estimate, prune) -> Lattice:
    """The tiles' regular lattices, without the rows and columns they can do without
    if ``prune`` (``_kernels.prune_tiles``), and their largest error."""
    n_rows = -(-(tiles[:, 1] - tiles[:, 0]) // tiles[:, 4]) + 1
    n_cols = -(-(tiles[:, 3] - tiles[:, 2]) // tiles[:, 4]) + 1
    row_start = np.concatenate([[0], np.cumsum(n_rows)])
    col_start = np.concatenate([[0], np.cumsum(n_cols)])
    rows, cols = np.empty(row_start[-1], np.int64), np.empty(col_start[-1], np.int64)
    counts, err = np.empty((len(tiles), 2), np.int64), np.empty(len(tiles))
    K.prune_tiles(ref, q, float(levels), tiles, mode, tol, tol if prune else -1.0, rows,
                  row_start, cols, col_start, counts, err)

    def kept(lines, start, n, count):
        used = np.arange(len(lines)) - np.repeat(start[:-1], n) < np.repeat(count, n)
        return lines[used], np.concatenate([[0], np.cumsum(count)])

    rows, row_start = kept(rows, row_start, n_rows, counts[:, 0])
    cols, col_start = kept(cols, col_start, n_cols, counts[:, 1])
    return Lattice(fine, q, levels, tiles, rows, row_start, cols, col_start,
                   float(err.max(initial=0.0) * 255.0), estimate)
