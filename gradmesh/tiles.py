"""One large image vectorized tile by tile on a Dask cluster, with seamless borders.

The image is cut into square tiles (the last row and column smaller), each
vectorized on a worker by the pipeline of ``gradmesh vectorize`` (fit,
simplify, refit, optimise), and the tile meshes are stitched into one mesh.

Seams.  Before any tile runs, the nodes of every tile border inside the
image are fixed: positions at a regular spacing along each border (the
coarse cell of the start mesh, :attr:`TilePlan.step`) and halfway between
where the image needs more, colours and gradients from a least-squares fit
of a strip of the image around the whole border line (:func:`fit_seam`),
read from the file.  Vertical lines are
fitted first; a horizontal line keeps the crossing points of the vertical
ones.  Each tile then starts from its usual start mesh reshaped so that its
shared borders hold exactly those nodes, and keeps them through every step:
the simplifier does not remove them, the optimiser does not move them, and
every fit solves for the other nodes around their given data
(:class:`gradmesh.fit.Pins`).  Both tiles of a border therefore hold the same
chain of nodes with the same data: the stitched mesh has no crack and no
T-junction, and its interpolant is continuous across the seam (on a shared
edge the CMV interpolant depends on the edge's two end nodes only).

Workers read only their tile (and the seam strips) from the file with
:func:`gradmesh.io.read_region`; the client never reads pixels.  A finished
tile is saved in a work directory, so a rerun of an interrupted or failed
run computes only the missing tiles.  Results do not depend on the number of
workers: each tile is computed from its own pixels and the seam data alone,
and the stitch takes the tiles in raster order.

Classes
-------
Tile
    One tile's place in the image.
TilePlan
    The tiles and seam nodes of an image.
TileBorder
    A tile's pinned border nodes, and the start mesh reshaped to them.
Tiled
    What :func:`vectorize_tiled` gave.

Functions
---------
vectorize_tiled
    Vectorize one image file tile by tile on Dask.
plan_tiles
    The tiles and the seam spacing of an image for some options.
fit_seam
    The pinned nodes of one border line.
run_tile
    Vectorize one tile around its pinned border.
stitch
    Join tile meshes into one.
remove_work_dir
    Delete the saved tiles once the output is written.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import time
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager as ContextManager
from dataclasses import dataclass, fields, replace

import numpy as np

from ._atomic import atomic_write, remove_stale
from .fit import Pins
from .mesh import GradientMesh
from .pipeline import VectorizeOptions

__all__ = ["DEFAULT_TILE", "MIN_TILE", "Tile", "TilePlan", "TileBorder", "Tiled", "fit_seam",
           "plan_tiles", "remove_work_dir", "run_tile", "stitch", "tile_budget",
           "vectorize_tiled"]

#: Tile side of ``gradmesh vectorize --tiles`` in the examples, in pixels.
DEFAULT_TILE = 2048
#: Smallest tile side.
MIN_TILE = 64
# A tile whose task raised is run this many times in all before it is reported.
ATTEMPTS = 2
# Border nodes of a start mesh this close (px) to a seam node's position are
# that node (positions from different sums of the same numbers).
_SNAP = 1e-6


@dataclass(frozen=True)
class Tile:
    """Tile ``(row, col)`` of a :class:`TilePlan`: the pixels ``[x0, x1) x [y0, y1)``."""

    row: int
    col: int
    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def name(self) -> str:
        return f"r{self.row}c{self.col}"

    def __str__(self) -> str:
        return f"tile {self.name} (x {self.x0}-{self.x1}, y {self.y0}-{self.y1})"


@dataclass(frozen=True)
class TilePlan:
    """The tiles of a ``width x height`` image and the nodes of its seams.

    Attributes
    ----------
    width, height : int
    size : int
        Tile side in pixels.
    step : float
        Spacing of the seam nodes: a border of length L holds
        ``round(L / step)`` (at least 1) equal segments.
    finest : float
        The finest cell of the start mesh, in pixels.
    """

    width: int
    height: int
    size: int
    step: float
    finest: float = 4.0

    @property
    def rows(self) -> int:
        return -(-self.height // self.size)

    @property
    def cols(self) -> int:
        return -(-self.width // self.size)

    @property
    def strip(self) -> int:
        """Half width (px) of the strip :func:`fit_seam` fits: the finest cell, so the seam
        nodes get the local data the finest faces beside them would (measured against
        wider strips in docs/design.md)."""
        return max(2, int(round(self.finest)))

    def tiles(self) -> list[Tile]:
        """Every tile, in raster order."""
        s = self.size
        return [Tile(r, c, c * s, r * s, min((c + 1) * s, self.width), min((r + 1) * s, self.height))
                for r in range(self.rows) for c in range(self.cols)]

    def _along(self, start: int, stop: int) -> np.ndarray:
        """Seam node coordinates on ``[start, stop]`` (both ends included)."""
        length = stop - start
        n = max(1, round(length / self.step))
        return start + length * np.arange(n + 1) / n

    def seam_positions(self, vertical: bool, index: int) -> np.ndarray:
        """The nodes ``(m, 2) float64`` of the border line ``x = index * size`` (vertical)
        or ``y = index * size``, from one image border to the other."""
        s = self.size
        total = self.height if vertical else self.width
        parts = [self._along(a, min(a + s, total))[:-1] for a in range(0, total, s)]
        t = np.concatenate(parts + [np.array([float(total)])])
        line = np.full_like(t, float(index * s))
        return np.stack([line, t] if vertical else [t, line], axis=1)

    def seams(self) -> list[tuple[bool, int]]:
        """Every border line inside the image, ``(vertical, index)``, vertical ones first."""
        return ([(True, c) for c in range(1, self.cols)]
                + [(False, r) for r in range(1, self.rows)])

    def tile_seams(self, tile: Tile) -> list[tuple[bool, int]]:
        """The border lines of ``tile`` that are seams (left, right, top, bottom)."""
        out = []
        if tile.col > 0:
            out.append((True, tile.col))
        if tile.col < self.cols - 1:
            out.append((True, tile.col + 1))
        if tile.row > 0:
            out.append((False, tile.row))
        if tile.row < self.rows - 1:
            out.append((False, tile.row + 1))
        return out


def plan_tiles(width: int, height: int, size: int, options: VectorizeOptions) -> TilePlan:
    """The :class:`TilePlan` of an image for ``options``.

    The seam spacing is the coarse cell of a whole tile's start mesh (the
    quadtree's coarse grid, or the regular grid), so seam nodes sit where
    both tiles' start meshes have nodes anyway.

    Raises
    ------
    ValueError
        For a tile side below :data:`MIN_TILE`, a fixed ``grid`` (a grid of
        the whole image cannot be cut into tiles) or torn edges.
    """
    from .fit import DEFAULT_LEVELS, cell_for_nodes, grid_shape, quadtree_lattice

    if not (isinstance(size, int) and size >= MIN_TILE):
        raise ValueError(f"tile size must be an integer >= {MIN_TILE}, got {size!r}")
    if options.grid is not None:
        raise ValueError("a fixed grid (ROWSxCOLS) covers the whole image; give --cell for tiles")
    if options.tears != "off":
        raise ValueError("torn edges are not made in tiles (a seam node holds one colour); "
                         "use --tears off with --tiles")
    tw, th = min(size, width), min(size, height)
    budget = tile_budget(options, tw * th, width * height)
    if options.quadtree:
        rows, cols, _ = quadtree_lattice(th, tw, options.cell, DEFAULT_LEVELS, budget)
    else:
        cell = options.cell if budget is None else cell_for_nodes(th, tw, options.cell, budget)
        rows, cols = grid_shape(th, tw, cell)
    return TilePlan(width, height, size, min(tw / cols, th / rows), options.cell)


def tile_budget(options: VectorizeOptions, tile_pixels: int, image_pixels: int) -> int | None:
    """A tile's share of ``options.max_start_nodes``, by area (None without a budget), so
    the tiles start from about as many nodes as the whole image would."""
    if options.max_start_nodes is None:
        return None
    return max(4, math.ceil(options.max_start_nodes * tile_pixels / image_pixels))


def _strip_mesh(across: np.ndarray, along: np.ndarray, vertical: bool, width: int, height: int,
                channels) -> GradientMesh:
    """Two columns (vertical) or rows of quads: nodes ``3 i + j`` at ``along[i]``, ``across[j]``."""
    m = len(along)
    a, t = np.meshgrid(across, along)
    positions = np.stack([a.ravel(), t.ravel()] if vertical else [t.ravel(), a.ravel()], axis=1)
    i = np.arange(m - 1)[:, None] * 3 + np.arange(2)[None, :]
    quads = np.stack([i, i + 1, i + 4, i + 3], axis=-1).reshape(-1, 4)
    if not vertical:  # (x, y) swapped mirrors the loops: reverse them
        quads = quads[:, ::-1]
    return GradientMesh(positions, list(quads), width=width, height=height, channels=channels)


def fit_seam(path: str, plan: TilePlan, vertical: bool, index: int, *crossing: Pins,
             tol: float | None = None, finest: float = 2.0) -> Pins:
    """The pinned nodes of one border line, fitted to a strip of the image around it.

    The strip reaches :attr:`TilePlan.strip` pixels to each side (less at
    the image border); it is covered by two rows of quads whose middle nodes
    are the seam nodes, fitted by least squares (:func:`gradmesh.fit.fit_mesh`).
    With ``tol``, a segment whose two quads miss the strip by an RMS above
    ``tol`` is halved, while it is at least ``2 * finest`` long, and the strip
    refitted, as a quadtree splits its cells.

    Parameters
    ----------
    path : str
        The image file (read with :func:`gradmesh.io.read_region`).
    plan : TilePlan
    vertical : bool
        The line ``x = index * size``; else ``y = index * size``.
    index : int
    *crossing : Pins
        For a horizontal line, the vertical lines' pins: where they cross it
        their data are kept.
    tol : float, optional
        Split bound, in the image's units (None: no split).
    finest : float, optional
        Shortest segment, in pixels.

    Returns
    -------
    Pins
        Positions in image coordinates: :meth:`TilePlan.seam_positions` and
        the midpoints of the split segments, in order along the line.
    """
    from .fit import fit_mesh
    from .io import read_region

    nodes = plan.seam_positions(vertical, index)
    line = index * plan.size
    extent = plan.width if vertical else plan.height
    lo, hi = min(plan.strip, line), min(plan.strip, extent - line)
    if vertical:
        image = read_region(path, line - lo, 0, line + hi, plan.height)
    else:
        image = read_region(path, 0, line - lo, plan.width, line + hi)
    from .raster import render

    h, w, k = image.pixels.shape
    along = nodes[:, 1] if vertical else nodes[:, 0]
    pins = None
    if crossing:
        at = np.concatenate([p.positions for p in crossing])
        on = at[:, 1] == line
        if on.any():
            shift = np.array([0.0, line - lo])
            pins = Pins(at[on] - shift, np.concatenate([p.colors for p in crossing])[on],
                        np.concatenate([p.gradients for p in crossing])[on])
    while True:
        mesh = _strip_mesh(np.array([0.0, lo, lo + hi]), along, vertical, w, h, image.channels)
        fitted = fit_mesh(mesh, image.pixels, pins=pins)
        if tol is None:
            break
        # Squared error per pixel row (vertical) or column, then per segment.
        err = np.square(render(fitted) - image.pixels).sum(axis=(1, 2) if vertical else (0, 2))
        cum = np.concatenate([[0.0], np.cumsum(err)])
        first = np.searchsorted(np.arange(len(err)) + 0.5, along)
        count = np.maximum(np.diff(first), 1) * (w if vertical else h) * k
        rms = np.sqrt(np.diff(cum[first]) / count)
        split = (rms > tol) & (np.diff(along) >= 2 * finest)
        if not split.any():
            break
        along = np.sort(np.concatenate([along, 0.5 * (along[:-1] + along[1:])[split]]))
    middle = np.arange(1, 3 * len(along), 3)
    line_at = np.full(len(along), float(line))
    positions = np.stack([line_at, along] if vertical else [along, line_at], axis=1)
    return Pins(positions, fitted.colors[middle], fitted.gradients[middle])


class TileBorder:
    """The pinned nodes on a tile's shared borders, in the tile's coordinates.

    Parameters
    ----------
    tile : Tile
    plan : TilePlan
    seams : dict
        ``{(vertical, index): Pins}`` of every border line of the tile that
        is a seam (:meth:`TilePlan.tile_seams`), in image coordinates.
    k : int
        Channels.

    Attributes
    ----------
    pins : gradmesh.fit.Pins
        Every seam node of the tile, once, in tile coordinates.
    image_positions : (m, 2) float64
        The same nodes' positions in image coordinates, as the seams give them.
    """

    def __init__(self, tile: Tile, plan: TilePlan, seams: dict, k: int):
        self.width, self.height = tile.x1 - tile.x0, tile.y1 - tile.y0
        origin = np.array([tile.x0, tile.y0], float)
        self.sides = []   # (fixed axis, its value in the tile, sorted coordinates along)
        positions, colors, gradients, seen, exact = [], [], [], set(), []
        for vertical, index in plan.tile_seams(tile):
            p = seams[vertical, index]
            axis = 0 if vertical else 1
            lo, hi = (tile.y0, tile.y1) if vertical else (tile.x0, tile.x1)
            on = (p.positions[:, 1 - axis] >= lo) & (p.positions[:, 1 - axis] <= hi)
            local = p.positions[on] - origin
            self.sides.append((axis, float(index * plan.size - origin[axis]),
                               np.sort(local[:, 1 - axis])))
            for q, e, c, g in zip(local, p.positions[on], p.colors[on], p.gradients[on]):
                if (q[0], q[1]) not in seen:  # a crossing is on two lines
                    seen.add((q[0], q[1]))
                    positions.append(q)
                    exact.append(e)
                    colors.append(c)
                    gradients.append(g)
        self.image_positions = np.array(exact, float).reshape(-1, 2)
        self.pins = Pins(np.array(positions, float).reshape(-1, 2),
                         np.array(colors, float).reshape(-1, k),
                         np.array(gradients, float).reshape(-1, k, 2))

    def reshape(self, mesh: GradientMesh) -> GradientMesh:
        """``mesh`` (a start topology of the tile) with exactly the seam nodes on its shared borders.

        Seam positions missing from a border edge are inserted into it (a
        straight corner of the face); border nodes that are not seam nodes
        are removed by merging the two faces around them.  Data are zero:
        the caller fits.

        Raises
        ------
        ValueError
            If a border node to remove is not on exactly two faces, or a merge
            would not leave one simple face (neither happens on grid or
            quadtree starts).
        """
        pos = mesh.positions.tolist()
        loops = [f.tolist() for f in mesh.faces]
        for axis, value, targets in self.sides:
            along = 1 - axis
            on = [i for i, p in enumerate(pos) if p[axis] == value]
            for i in on:
                j = int(np.clip(np.searchsorted(targets, pos[i][along]), 1, len(targets) - 1))
                near = min((j - 1, j), key=lambda t: abs(targets[t] - pos[i][along]))
                if abs(targets[near] - pos[i][along]) <= _SNAP:
                    pos[i][along] = float(targets[near])
            have = {pos[i][along] for i in on}
            missing = [float(t) for t in targets if float(t) not in have]
            if missing:
                loops = [loop and self._insert(loop, pos, axis, value, missing) for loop in loops]
            wanted = {float(t) for t in targets}
            extra = sorted((i for i in on if pos[i][along] not in wanted),
                           key=lambda i: pos[i][along])
            if extra:
                _merge_away(loops, extra, pos)
        used = sorted({v for loop in loops if loop is not None for v in loop})
        remap = {v: i for i, v in enumerate(used)}
        faces = [[remap[v] for v in loop] for loop in loops if loop is not None]
        return GradientMesh(np.array(pos)[used], faces, width=mesh.width, height=mesh.height,
                            channels=mesh.channels)

    @staticmethod
    def _insert(loop: list, pos: list, axis: int, value: float, missing: list) -> list:
        """``loop`` with the ``missing`` border positions inserted into its edges on the side."""
        along = 1 - axis
        out = []
        n = len(loop)
        for i, u in enumerate(loop):
            out.append(u)
            v = loop[(i + 1) % n]
            if pos[u][axis] == value and pos[v][axis] == value:
                a, b = pos[u][along], pos[v][along]
                inside = sorted((t for t in missing if min(a, b) < t < max(a, b)), reverse=b < a)
                for t in inside:
                    p = [0.0, 0.0]
                    p[axis], p[along] = value, t
                    pos.append(p)
                    out.append(len(pos) - 1)
        return out


def _merge_away(loops: list, nodes: list, pos: list) -> None:
    """Remove border ``nodes`` one by one, each by merging its two faces (in place)."""
    faces_of: dict[int, set] = {}
    for f, loop in enumerate(loops):
        if loop is not None:
            for v in loop:
                faces_of.setdefault(v, set()).add(f)
    for p in nodes:
        fs = sorted(faces_of.get(p, ()))
        if len(fs) != 2:
            raise ValueError(f"border node at {tuple(pos[p])} is on {len(fs)} faces, not 2")
        a, b = fs
        merged = _union(loops[a], loops[b], p)
        for v in loops[b]:
            faces_of[v].discard(b)
        for v in loops[a]:
            faces_of[v].discard(a)
        loops[a], loops[b] = merged, None
        for v in merged:
            faces_of[v].add(a)


def _union(la: list, lb: list, drop: int) -> list:
    """The boundary loop of two faces sharing a chain, without the straight node ``drop``."""
    edges = {(u, la[(i + 1) % len(la)]) for i, u in enumerate(la)}
    edges |= {(u, lb[(i + 1) % len(lb)]) for i, u in enumerate(lb)}
    succ = {}
    for u, v in edges:
        if (v, u) in edges:
            continue  # shared by the two faces: inside the union
        if u in succ:
            raise ValueError("merging two faces would pinch the union")
        succ[u] = v
    before = next(u for u, v in succ.items() if v == drop)
    succ[before] = succ.pop(drop)
    start = min(succ)
    loop = [start]
    while succ[loop[-1]] != start:
        loop.append(succ[loop[-1]])
        if len(loop) > len(succ):
            break
    if len(loop) != len(succ):
        raise ValueError("merging two faces would leave a hole")
    return loop


def _peak_rss() -> int:
    """This process's peak resident set in bytes (Linux ``VmHWM``; 0 where unknown)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_tile(path: str, plan: TilePlan, tile: Tile, options: VectorizeOptions, scale: float,
             seams: dict) -> dict:
    """Vectorize one tile (on a worker): its mesh in image coordinates and its figures.

    Returns
    -------
    dict
        ``positions (n, 2)``, ``colors (n, k)``, ``gradients (n, k, 2)``,
        ``flat`` and ``offsets`` (the face loops, as
        :meth:`GradientMesh.flat_faces`), ``sse`` (squared error of its render
        against the tile's pixels), ``seconds`` and ``rss`` (the process's
        peak resident set), as numpy values.
    """
    from .io import read_region
    from .pipeline import vectorize_mesh
    from .raster import render

    t0 = time.perf_counter()
    image = read_region(path, tile.x0, tile.y0, tile.x1, tile.y1)
    border = TileBorder(tile, plan, seams, len(image.channels))
    pixels = image.pixels.shape[0] * image.pixels.shape[1]
    tile_options = replace(options, render=None, max_start_nodes=tile_budget(
        options, pixels, plan.width * plan.height))
    # The area cost weighs a face by its share of the image it is scored in:
    # in the whole image's units, a tile's costs are sqrt(image / tile) smaller.
    factor = math.sqrt(plan.width * plan.height / pixels) if options.metric == "area" else 1.0
    mesh, _ = vectorize_mesh(image, tile_options, scale, lambda line: None, border=border,
                             cost_factor=factor)
    sse = float(np.sum(np.square(render(mesh) - image.pixels)))
    positions = mesh.positions + np.array([tile.x0, tile.y0], float)
    # Seam nodes take their image coordinates as the seam fit gave them, so
    # both tiles of a seam name them by the same numbers.
    positions[border.pins.match(mesh)] = border.image_positions
    flat, offsets = mesh.flat_faces()
    return {"positions": positions, "colors": mesh.colors, "gradients": mesh.gradients,
            "flat": flat.astype(np.int64), "offsets": offsets.astype(np.int64),
            "sse": np.float64(sse), "seconds": np.float64(time.perf_counter() - t0),
            "rss": np.int64(_peak_rss())}


def stitch(plan: TilePlan, results: Iterable[tuple[Tile, dict]], channels) -> GradientMesh:
    """One mesh from the tiles' meshes (:func:`run_tile`), taken in the order given.

    Nodes on the tiles' shared borders are merged by exact position; the
    others are numbered tile by tile.  Only the meshes are held, never
    pixels.

    Raises
    ------
    ValueError
        If two tiles hold different data for one shared node, or the
        stitched mesh is not valid (see :meth:`GradientMesh.validate`).
    """
    index: dict[tuple, int] = {}
    positions, colors, gradients, faces = [], [], [], []
    n = 0
    for tile, r in results:
        p = r["positions"]
        on_seam = np.zeros(len(p), bool)
        for vertical, line in plan.tile_seams(tile):
            on_seam |= p[:, 0 if vertical else 1] == line * plan.size
        ids = np.empty(len(p), np.int64)
        fresh = []
        for i in range(len(p)):
            key = (float(p[i, 0]), float(p[i, 1]))
            if on_seam[i] and key in index:
                j = index[key]
                ids[i] = j
                c, g = colors[j], gradients[j]
                if not (np.array_equal(c, r["colors"][i]) and np.array_equal(g, r["gradients"][i])):
                    raise ValueError(f"{tile}: the shared node at {key} has other data than in "
                                     "the tile before")
                continue
            ids[i] = n
            if on_seam[i]:
                index[key] = n
            n += 1
            fresh.append(i)
        positions.extend(p[fresh])
        colors.extend(r["colors"][fresh])
        gradients.extend(r["gradients"][fresh])
        off = r["offsets"]
        loops = ids[r["flat"]]
        faces.extend(loops[off[f]:off[f + 1]] for f in range(len(off) - 1))
    k = len(channels)
    return GradientMesh(np.array(positions).reshape(-1, 2), faces, width=plan.width,
                        height=plan.height, channels=channels,
                        colors=np.array(colors).reshape(-1, k),
                        gradients=np.array(gradients).reshape(-1, k, 2))


@dataclass
class Tiled:
    """What :func:`vectorize_tiled` gave.

    Attributes
    ----------
    width, height : int
    channels : tuple of str
    bits : int
    tiles : int
        Tiles of the plan.
    reused : int
        Tiles taken from the work directory of an earlier run.
    failed : list of str
        One line per tile that failed, naming it (empty on success).
    nodes, faces : int
        Size of the stitched mesh (0 if a tile failed).
    psnr : float or None
        Of the stitched mesh's render against the image (None if a tile failed).
    seconds : float
    peak_rss : int
        Largest peak resident set of a worker process that ran a tile of
        this run, in bytes (0 if all were reused).
    tile_seconds : float
        The tiles' own times, summed over the tiles run now.
    mesh : GradientMesh or None
    """

    width: int
    height: int
    channels: tuple
    bits: int
    tiles: int
    reused: int
    failed: list
    nodes: int = 0
    faces: int = 0
    psnr: float | None = None
    seconds: float = 0.0
    peak_rss: int = 0
    tile_seconds: float = 0.0
    mesh: GradientMesh | None = None


def _key(source: str, options: VectorizeOptions, plan: TilePlan, tile: Tile, *extra) -> str:
    """What a saved tile was computed from: the file (path, size, time), the options, the tile."""
    from . import __version__

    st = os.stat(source)
    opts = tuple((f.name, getattr(options, f.name)) for f in fields(options)
                 if f.name not in ("render", "bits", "mesh_format", "exact", "file_loss"))
    text = repr((__version__, os.path.abspath(source), st.st_size, st.st_mtime_ns, opts, plan,
                 tile, extra))
    return hashlib.sha256(text.encode()).hexdigest()


def _load(path: str, key: str) -> dict | None:
    """A saved tile result whose key matches, else None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            return {name: z[name] for name in z.files if name != "key"}
    except (OSError, ValueError, KeyError):
        return None


def _save(path: str, key: str, result: dict) -> None:
    with atomic_write(path) as f:
        np.savez(f, key=np.array(key), **result)


def float_scale(path: str, info) -> float:
    """:func:`gradmesh.pipeline.value_scale` of a file, read in bands: 1 for integer
    samples; for float ones from every 4th row and column (a deterministic sample) of
    the finite samples (a tile with others fails on its own)."""
    from .io import read_region

    if info.bits != 32:
        return 1.0
    band = max(4, (1 << 24) // (info.width * len(info.channels) * 4) // 4 * 4)
    samples = [read_region(path, 0, y, info.width, min(y + band, info.height),
                           finite=False).pixels[::4, ::4].reshape(-1)
               for y in range(0, info.height, band)]
    values = np.concatenate(samples)
    values = values[np.isfinite(values)]
    if not values.size:
        return 1.0
    lo, hi = np.percentile(values, [0.1, 99.9])
    return float(hi - lo) if hi > lo else 1.0


def _tile_task(path, plan, tile, options, scale, threads, names, *seams):
    """Run on a worker: :func:`run_tile`, or the one-line reason it (or a seam) failed."""
    from .batch import _reason, use_threads

    use_threads(threads)
    bad = [s for s in seams if isinstance(s, str)]
    if bad:
        return f"its seam failed: {bad[0]}"
    try:
        return run_tile(path, plan, tile, options, scale, dict(zip(names, seams)))
    except Exception as exc:  # one bad tile is reported, the others go on
        return _reason(exc)


def _seam_task(path, plan, vertical, index, threads, split, *crossing):
    """Run on a worker: :func:`fit_seam`, or the one-line reason it failed."""
    from .batch import _reason, use_threads

    use_threads(threads)
    if any(isinstance(c, str) for c in crossing):
        return "a crossing seam failed"
    try:
        return fit_seam(path, plan, vertical, index, *crossing, tol=split[0], finest=split[1])
    except Exception as exc:
        return f"seam {'x' if vertical else 'y'} = {index * plan.size}: {_reason(exc)}"


def vectorize_tiled(path: str, options: VectorizeOptions, size: int = DEFAULT_TILE, *,
                    connect: Callable[[], ContextManager], work_dir: str,
                    on_start: Callable[[int, int], None] | None = None,
                    on_tile: Callable[[Tile, str | None], None] | None = None,
                    split_seams: bool = True) -> Tiled:
    """Vectorize one image file tile by tile on Dask and stitch the tiles into one mesh.

    Parameters
    ----------
    path : str
        The image, on storage every worker sees under this path.
    options : VectorizeOptions
        As for :func:`gradmesh.pipeline.vectorize_image` (``grid`` not
        allowed); the start budget ``max_start_nodes`` is shared among the
        tiles by area, so the tiles start from as many nodes as the whole
        image would.  ``render`` and the mesh format are the caller's.
    size : int
        Tile side in pixels (>= :data:`MIN_TILE`).
    connect : callable
        Returns a context manager giving a ``distributed.Client``, such as
        :func:`gradmesh.batch.connect`; called only if some tile is to be run.
    work_dir : str
        Where finished tiles are kept (created); a rerun with the same
        file and options takes the tiles found there.
    on_start : callable, optional
        ``on_start(to_run, reused)`` once the work is known.
    on_tile : callable, optional
        ``on_tile(tile, reason)`` as each tile finishes (reason None) or
        fails for good.
    split_seams : bool, optional
        Add seam nodes where the strip fit misses the image by more than the
        quadtree's split bound (:func:`fit_seam`); False keeps the regular
        spacing only.

    Returns
    -------
    Tiled
        With the stitched mesh, or ``failed`` naming every tile that failed
        (each run :data:`ATTEMPTS` times; a worker death is retried by the
        scheduler); the finished tiles stay in ``work_dir`` either way.

    Raises
    ------
    ValueError
        For an unreadable image header, a bad tile size or a ``grid``.
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    from .batch import _killed_reason, _numba_threads, _reason
    from .io import image_info
    from .metrics import psnr_from_rms255
    from .pipeline import quadtree_tol

    t0 = time.perf_counter()
    info = image_info(path)
    plan = plan_tiles(info.width, info.height, size, options)
    tiles = plan.tiles()
    source = os.path.abspath(path)
    os.makedirs(work_dir, exist_ok=True)
    files = {t: os.path.join(work_dir, t.name + ".npz") for t in tiles}
    remove_stale(list(files.values()))
    keys = {t: _key(source, options, plan, t, split_seams) for t in tiles}
    todo = [t for t in tiles if _load(files[t], keys[t]) is None]
    if on_start:
        on_start(len(todo), len(tiles) - len(todo))
    failed: dict[Tile, str] = {}
    rss, busy = 0, 0.0
    scale = float_scale(source, info)
    if todo:
        with connect() as client:
            threads = _numba_threads(client)
            split = ((quadtree_tol(options) * scale / 255.0, options.cell) if split_seams
                     else (None, options.cell))
            seams = {}
            for vertical, index in plan.seams():
                crossing = [] if vertical else [seams[v] for v in plan.seams() if v[0]]
                seams[vertical, index] = client.submit(_seam_task, source, plan, vertical, index,
                                                       threads, split, *crossing, pure=False)
            attempts = {t: 0 for t in todo}

            def submit(t):
                names = plan.tile_seams(t)
                attempts[t] += 1
                return client.submit(_tile_task, source, plan, t, options, scale, threads, names,
                                     *[seams[n] for n in names], pure=False)

            futures = {submit(t): t for t in todo}
            pending = as_completed(futures)
            for fut in pending:
                t = futures.pop(fut)
                try:
                    r = fut.result()
                except KilledWorker as exc:
                    r = _killed_reason(exc)
                except Exception as exc:  # lost connection, cancelled, ...
                    r = _reason(exc)
                fut.release()
                if isinstance(r, str):
                    if attempts[t] < ATTEMPTS:
                        again = submit(t)
                        futures[again] = t
                        pending.add(again)
                        continue
                    failed[t] = r
                else:
                    _save(files[t], keys[t], r)
                    rss = max(rss, int(r["rss"]))
                    busy += float(r["seconds"])
                if on_tile:
                    on_tile(t, failed.get(t))
    result = Tiled(info.width, info.height, info.channels, info.bits, len(tiles),
                   len(tiles) - len(todo), [f"{t}: {failed[t]}" for t in tiles if t in failed],
                   peak_rss=rss, tile_seconds=busy)
    if not failed:
        loaded = [(t, _load(files[t], keys[t])) for t in tiles]
        sse = sum(float(r["sse"]) for _, r in loaded)
        mesh = stitch(plan, loaded, info.channels)
        mse = sse / (info.width * info.height * len(info.channels))
        result.mesh, result.nodes, result.faces = mesh, mesh.n_nodes, mesh.n_faces
        result.psnr = psnr_from_rms255(255.0 * math.sqrt(mse), peak=scale)
    result.seconds = time.perf_counter() - t0
    return result


def remove_work_dir(work_dir: str) -> None:
    """Delete a work directory of :func:`vectorize_tiled` (after the output is written)."""
    shutil.rmtree(work_dir, ignore_errors=True)
