"""Greedy, CMV-scored simplification of a gradient mesh (CMV paper, Section 5.2).

Two operations, both scored by interpolating the changed faces with the
mesh's interpolant (CMV by default) from the surviving nodes' colours and
gradients and comparing with the image:

* **node removal**: all faces around a node merge into one face bounded by
  their outer edges (a border node: its two border edges become one straight
  edge; the four image corners always stay);
* **straightening**: a node on exactly two edges is dropped and its two edges
  become one straight edge; the cost is the worse of the two changed faces.

The cheapest valid operation is applied next (a heap with lazy invalidation:
after each operation only the nodes of the changed faces are rescored) until
the cheapest cost exceeds the threshold.  Ties go to the lower node index,
then removal before straightening.  A sweep over thresholds ``t1 < t2 < ...``
runs once: the state is snapshot each time the cheapest cost first exceeds
a threshold, which is exactly where a single run at that threshold stops.

Costs are in 8-bit units (0-255 scale) of the image values: RMS over the
face's pixels and channels (default), the maximum, or the 95th percentile.
Faces covering more than ``cap`` pixel centres are scored on ``cap`` evenly
spaced pixels in raster order (default 96); no face gets more than
``max_corners`` corners (default 24).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np

from . import _simplify_kernels as K
from ._raster_kernels import CMV, MV, WACHSPRESS
from ._threads import balanced_order
from .mesh import GradientMesh

REMOVE, STRAIGHTEN = 0, 1
METRICS = {"rms": K.RMS, "max": K.MAX, "p95": K.P95}
KINDS = {"cmv": CMV, "mv": MV, "wachspress": WACHSPRESS}
SCHEDULES = ("interleaved", "sequential")
DEFAULT_CAP = 96
DEFAULT_MAX_CORNERS = 24
_CACHE = 1 << 16  # face costs remembered (about 15 MB)


@dataclass
class Snapshot:
    """One threshold's result."""

    threshold: float
    mesh: GradientMesh
    operations: int
    stop_cost: float  # cheapest remaining cost (inf if none is valid)
    seconds: float    # from the start of the sweep to this snapshot (and its refit)


@dataclass
class _State:
    faces: dict            # face id -> list of node ids (positive area loop)
    node_faces: list       # node id -> set of face ids
    alive: np.ndarray      # node still in the mesh
    next_face: int
    ops: int = 0
    heap: list = field(default_factory=list)
    version: dict = field(default_factory=dict)  # (node, op) -> current version

    def topology_copy(self) -> "_State":
        """A copy of the mesh state with an empty queue."""
        return _State({f: list(l) for f, l in self.faces.items()},
                      [set(s) for s in self.node_faces], self.alive.copy(), self.next_face,
                      self.ops)


def _shoelace(xy: list, loop: list) -> float:
    """Twice the signed area of a loop of node indices into ``xy`` (list of tuples)."""
    s = 0.0
    x0, y0 = xy[loop[-1]]
    for u in loop:
        x1, y1 = xy[u]
        s += x0 * y1 - x1 * y0
        x0, y0 = x1, y1
    return s


def _seg_touch(a, b, c, d) -> bool:
    """Closed segments ab and cd share a point."""
    def orient(p, q, r):
        v = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return (v > 0) - (v < 0)

    def on(p, q, r):
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])
    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return ((o1 == 0 and on(a, b, c)) or (o2 == 0 and on(a, b, d))
            or (o3 == 0 and on(c, d, a)) or (o4 == 0 and on(c, d, b)))


def _canonical(loop: list) -> list:
    """Rotate a loop to start at its smallest node (deterministic output)."""
    i = loop.index(min(loop))
    return loop[i:] + loop[:i]


class Simplifier:
    """Greedy simplification of one mesh against one image.

    Parameters
    ----------
    mesh : GradientMesh
        A valid mesh, usually a fitted regular mesh.  Its node colours and
        gradients are used unchanged while scoring.
    image : (H, W, k) array_like
        The image the mesh approximates, same size and channel count.
    metric : {"rms", "max", "p95"}
    cap : int
        Pixel sample cap per scored face; 0 scores every pixel.
    max_corners : int
        No operation may create a face with more corners.
    schedule : {"interleaved", "sequential"}
        One queue for both operations, or all removals first and then
        straightening (the paper's order).
    interpolant : {"cmv", "mv", "wachspress"}, optional
        Interpolant used for scoring (default: the mesh's).
    """

    def __init__(self, mesh: GradientMesh, image, *, metric: str = "rms", cap: int = DEFAULT_CAP,
                 max_corners: int = DEFAULT_MAX_CORNERS, schedule: str = "interleaved",
                 interpolant: str | None = None):
        img = np.asarray(image, dtype=np.float64)
        if img.ndim == 2:
            img = img[:, :, None]
        if img.shape != (mesh.height, mesh.width, mesh.n_channels):
            raise ValueError(f"image of shape {img.shape} does not match the mesh "
                             f"({mesh.height}, {mesh.width}, {mesh.n_channels})")
        if not np.all(np.isfinite(img)):
            raise ValueError("image contains NaN or Inf")
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {sorted(METRICS)}, got {metric!r}")
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
        if not (isinstance(cap, (int, np.integer)) and cap >= 0):
            raise ValueError(f"cap must be an integer >= 0, got {cap!r}")
        if not (isinstance(max_corners, (int, np.integer)) and max_corners >= 3):
            raise ValueError(f"max_corners must be an integer >= 3, got {max_corners!r}")
        interpolant = interpolant or mesh.interpolant
        if interpolant not in KINDS:
            raise ValueError(f"interpolant must be one of {sorted(KINDS)}, got {interpolant!r}")
        self.mesh = mesh
        self.image = np.ascontiguousarray(img)
        self.metric, self.cap, self.max_corners = metric, int(cap), int(max_corners)
        self.schedule, self.interpolant = schedule, interpolant
        self.pos = np.ascontiguousarray(mesh.positions)
        self.xy = [tuple(p) for p in self.pos.tolist()]  # fast scalar access in Python
        self.colors = np.ascontiguousarray(mesh.colors)
        self.gradients = np.ascontiguousarray(mesh.gradients)
        x, y = self.pos[:, 0], self.pos[:, 1]
        W, H = mesh.width, mesh.height
        # Border side of each node: bit 0 left, 1 right, 2 top, 3 bottom.
        self.sides = ((x == 0) * 1 | (x == W) * 2 | (y == 0) * 4 | (y == H) * 8).astype(np.int64)
        self.corner = np.array([bin(s).count("1") >= 2 for s in self.sides])
        self._cache: dict = {}

    # ------------------------------------------------------------------
    # Candidates

    def _merged_loop(self, st: _State, fids) -> list | None:
        """Boundary loop of the union of faces, or None if it is not one simple loop."""
        edges = set()
        for f in fids:
            loop = st.faces[f]
            edges.update(zip(loop, loop[1:]))
            edges.add((loop[-1], loop[0]))
        succ = {}
        for a, b in edges:
            if (b, a) not in edges:
                if a in succ:
                    return None  # the union pinches at a node: not a simple loop
                succ[a] = b
        if not succ:
            return None
        start = min(succ)
        loop = [start]
        nxt = succ[start]
        while nxt != start:
            loop.append(nxt)
            nxt = succ.get(nxt)
            if nxt is None or len(loop) > len(succ):
                return None
        return loop if len(loop) == len(succ) else None  # more than one loop: a hole

    def _removal(self, st: _State, v: int):
        fids = st.node_faces[v]
        if len(fids) < 2:
            return None
        loop = self._merged_loop(st, fids)
        if loop is None:
            return None
        if self.sides[v]:
            # Border node: it stays on the union's boundary between its two
            # border neighbours; dropping it keeps the border straight only
            # if both lie on its side.
            if v not in loop:
                return None
            i = loop.index(v)
            a, b = loop[i - 1], loop[(i + 1) % len(loop)]
            if not (self.sides[a] & self.sides[v] and self.sides[b] & self.sides[v]):
                return None
            loop = loop[:i] + loop[i + 1:]
        elif v in loop:
            return None
        # The union of positively oriented faces bounded by one simple loop
        # is itself positive; only the corner cap remains to check.
        if not 3 <= len(loop) <= self.max_corners:
            return None
        return [_canonical(loop)], sorted(fids)

    def _swallowed(self, st: _State, fids, loop) -> set:
        """Nodes of the merged faces that end up inside the merged face.

        Besides the removed node these are chains of nodes on edges shared by
        two of the merged faces; they go with it.
        """
        inner = {u for f in fids for u in st.faces[f]}
        return inner.difference(loop)

    def _straightening(self, st: _State, v: int):
        fids = sorted(st.node_faces[v])
        if len(fids) != (1 if self.sides[v] else 2):
            return None
        nbrs = set()
        for f in fids:
            loop = st.faces[f]
            i = loop.index(v)
            nbrs.update((loop[i - 1], loop[(i + 1) % len(loop)]))
        if len(nbrs) != 2:
            return None
        if self.sides[v] and not all(self.sides[u] & self.sides[v] for u in nbrs):
            return None
        a, b = sorted(nbrs)
        xy = self.xy
        pa, pb = xy[a], xy[b]
        xlo, xhi = min(pa[0], pb[0]), max(pa[0], pb[0])
        ylo, yhi = min(pa[1], pb[1]), max(pa[1], pb[1])
        loops = []
        for f in fids:
            loop = [u for u in st.faces[f] if u != v]
            if len(loop) < 3 or _shoelace(xy, loop) <= 0:
                return None
            # The new edge ab must not touch any edge of the face not at a or b
            # (a bounding-box test first: most edges are far from ab).
            for c, d in zip(loop[-1:] + loop[:-1], loop):
                if c == a or c == b or d == a or d == b:
                    continue
                pc, pd = xy[c], xy[d]
                if (max(pc[0], pd[0]) < xlo or min(pc[0], pd[0]) > xhi
                        or max(pc[1], pd[1]) < ylo or min(pc[1], pd[1]) > yhi):
                    continue
                if _seg_touch(pa, pb, pc, pd):
                    return None
            loops.append(_canonical(loop))
        return loops, fids

    def _candidate(self, st, v, op):
        return self._removal(st, v) if op == REMOVE else self._straightening(st, v)

    # ------------------------------------------------------------------
    # Scoring

    def score(self, loops: list) -> np.ndarray:
        """Cost of each face loop (node index lists) against the image.

        A loop's cost depends on nothing else (node data stay fixed), and the
        same loops come back often (the unchanged face of a straightening,
        the union of two faces for every node on their shared chain), so the
        last ``_CACHE`` costs are kept.
        """
        cache = self._cache
        keys = [tuple(l) for l in loops]
        todo = list({k: None for k in keys if k not in cache})
        if todo:
            offsets = np.zeros(len(todo) + 1, np.int64)
            offsets[1:] = np.cumsum([len(l) for l in todo])
            flat = np.fromiter((u for l in todo for u in l), np.int64, offsets[-1])
            out = np.empty(len(todo))
            # Work grows with the corner count (so do the pixels, up to the cap).
            K.face_costs(offsets, flat, balanced_order(np.diff(offsets)), self.pos, self.colors,
                         self.gradients, self.image, KINDS[self.interpolant],
                         METRICS[self.metric], self.cap, out)
            cache.update(zip(todo, out.tolist()))
        costs = np.array([cache[k] for k in keys], dtype=np.float64)
        for _ in range(len(cache) - _CACHE):
            del cache[next(iter(cache))]  # oldest first (dicts keep insertion order)
        return costs

    def _rescore(self, st: _State, nodes, ops) -> None:
        """Recompute and push the candidates of ``nodes``; stale entries are skipped later."""
        cands, loops = [], []
        for v in sorted(nodes):
            if not st.alive[v] or self.corner[v]:
                continue
            for op in ops:
                key = (v, op)
                st.version[key] = st.version.get(key, 0) + 1
                c = self._candidate(st, v, op)
                if c is not None:
                    cands.append((v, op, len(loops), len(c[0])))
                    loops.extend(c[0])
        costs = self.score(loops)
        for v, op, j, cnt in cands:
            heapq.heappush(st.heap, (float(costs[j:j + cnt].max()), v, op, st.version[(v, op)]))

    def _apply(self, st: _State, v: int, op: int) -> set:
        loops, fids = self._candidate(st, v, op)
        touched = set()
        if op == REMOVE:
            for u in self._swallowed(st, fids, loops[0]):
                st.alive[u] = False
                st.node_faces[u] = set()
            nf = st.next_face
            st.next_face += 1
            for f in fids:
                del st.faces[f]
            st.faces[nf] = loops[0]
            for u in st.faces[nf]:
                st.node_faces[u].difference_update(fids)
                st.node_faces[u].add(nf)
            touched.update(loops[0])
        else:
            for f, loop in zip(fids, loops):
                st.faces[f] = loop
                touched.update(loop)
        st.alive[v] = False
        st.node_faces[v] = set()
        st.ops += 1
        return touched

    def _pop(self, st: _State):
        while st.heap:
            cost, v, op, ver = st.heap[0]
            if st.alive[v] and st.version.get((v, op)) == ver:
                return st.heap[0]
            heapq.heappop(st.heap)
        return None

    def _run(self, st: _State, limit: float, ops, bar=None):
        """Apply operations while the cheapest costs at most ``limit``; return the cheapest left."""
        while True:
            top = self._pop(st)
            if top is None or top[0] > limit:
                return np.inf if top is None else top[0]
            heapq.heappop(st.heap)
            touched = self._apply(st, top[1], top[2])
            self._rescore(st, touched, ops)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"nodes {int(st.alive.sum())}, cost {top[0]:.2f}", refresh=False)

    # ------------------------------------------------------------------
    # Public

    def _initial_state(self) -> _State:
        m = self.mesh
        node_faces = [set() for _ in range(m.n_nodes)]
        faces = {}
        for f, loop in enumerate(m.faces):
            faces[f] = [int(u) for u in loop]
            for u in faces[f]:
                node_faces[u].add(f)
        return _State(faces, node_faces, np.ones(m.n_nodes, bool), len(faces))

    def _snapshot(self, st: _State) -> GradientMesh:
        used = sorted({u for loop in st.faces.values() for u in loop})
        remap = np.full(self.mesh.n_nodes, -1, np.int64)
        remap[used] = np.arange(len(used))
        faces = sorted(_canonical([int(remap[u]) for u in loop]) for loop in st.faces.values())
        m = self.mesh
        return GradientMesh(self.pos[used], faces, width=m.width, height=m.height,
                            channels=m.channels, colors=self.colors[used],
                            gradients=self.gradients[used], interpolant=m.interpolant)

    def sweep(self, thresholds, progress: bool = False) -> list[Snapshot]:
        """Simplify for every threshold in one pass.

        Parameters
        ----------
        thresholds : sequence of float
            Strictly increasing, finite, >= 0.
        progress : bool
            Show a progress bar with nodes left and the current cost.

        Returns
        -------
        list of Snapshot
            One per threshold, in order; ``snapshot.mesh`` keeps the input
            node data (refit it with :func:`gradmesh.fit.fit_mesh`).
        """
        ts = [float(t) for t in thresholds]
        if not ts:
            raise ValueError("give at least one threshold")
        if not all(np.isfinite(t) and t >= 0 for t in ts):
            raise ValueError(f"thresholds must be finite and >= 0, got {ts}")
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"thresholds must be strictly increasing, got {ts}")
        first_ops = (REMOVE, STRAIGHTEN) if self.schedule == "interleaved" else (REMOVE,)
        t0 = time.perf_counter()
        st = self._initial_state()
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=self.mesh.n_nodes, desc="simplify", unit="op", delay=1.0, leave=False,
                       disable=None)
        try:
            self._rescore(st, range(self.mesh.n_nodes), first_ops)
            out = []
            for t in ts:
                stop = self._run(st, t, first_ops, bar)
                final = st
                if self.schedule == "sequential":
                    # The paper's second phase, on a copy: the removal phase
                    # goes on from the unstraightened state for the next
                    # threshold, exactly as a single run at it would.
                    final = st.topology_copy()
                    self._rescore(final, range(self.mesh.n_nodes), (STRAIGHTEN,))
                    stop = min(stop, self._run(final, t, (STRAIGHTEN,), bar))
                out.append(Snapshot(t, self._snapshot(final), final.ops, stop,
                                    time.perf_counter() - t0))
            return out
        finally:
            if bar is not None:
                bar.close()


def simplify(mesh: GradientMesh, image, thresholds, *, refit: bool = True, progress: bool = False,
             **options) -> list[Snapshot]:
    """Simplify a mesh for each threshold, optionally refitting node data.

    Parameters
    ----------
    mesh : GradientMesh
    image : (H, W, k) array_like
    thresholds : float or sequence of float
    refit : bool
        Solve the least squares for node colours and gradients again on each
        result's topology (:func:`gradmesh.fit.fit_mesh`).
    progress : bool
    **options
        ``metric``, ``cap``, ``max_corners``, ``schedule``, ``interpolant``
        of :class:`Simplifier`.

    Returns
    -------
    list of Snapshot
    """
    ts = [thresholds] if np.ndim(thresholds) == 0 else list(thresholds)
    snaps = Simplifier(mesh, image, **options).sweep(ts, progress=progress)
    if refit:
        from .fit import fit_mesh

        extra = 0.0
        for s in snaps:
            t = time.perf_counter()
            s.mesh = fit_mesh(s.mesh, image)
            extra += time.perf_counter() - t
            s.seconds += extra
    return snaps
