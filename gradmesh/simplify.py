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
face's pixels and channels (default), the same weighted by the square root
of the face's share of the image (``"area"``: a face of 1/1024 of the image
scores its RMS, one of 4/1024 twice its RMS; the root of the face's total
squared error, so large faces must be more accurate), the maximum, or the
95th percentile.
Faces covering more than ``cap`` pixel centres are scored on ``cap`` evenly
spaced pixels in raster order (default 96); no face gets more than
``max_corners`` corners (default 16).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np

from . import _simplify_kernels as K
from ._text import progress_bar
from .mesh import GradientMesh
from .names import INTERPOLANT_CODES, METRIC_CODES, METRICS

REMOVE, STRAIGHTEN = K.REMOVE, K.STRAIGHTEN
SCHEDULES = ("interleaved", "sequential")
DEFAULT_CAP = 96
# Scoring a face costs its samples times its corners, and an operation
# rescores about three faces per corner of the new face, so the cap sets the
# time.  Measured on the four photographs from cells 8 and 4 (sweeps 2-24,
# refit): 16 corners give the same PSNR per node as 24 (mean +0.00 to +0.18
# dB, worst -0.04) at 2.0-2.4x less CPU; 12 is faster still but the sweep
# then stops short of the strongest simplifications.
DEFAULT_MAX_CORNERS = 16
# Face costs remembered: hash slots (a power of two; 0 = 4 per node, 2^16 to
# 2^22), half of them used at most before the cache is emptied.
_CACHE_SLOTS = 0
# Operations between two returns to Python (progress bar updates).
_BATCH = 2048



@dataclass
class Snapshot:
    """One threshold's result."""

    threshold: float
    mesh: GradientMesh
    operations: int
    stop_cost: float  # cheapest remaining cost (inf if none is valid)
    seconds: float    # from the start of the sweep to this snapshot (and its refit)


class _State:
    """The engine's arrays (see ``gradmesh._simplify_kernels``)."""

    def __init__(self, topo, heap):
        self.topo, self.heap = topo, heap

    @staticmethod
    def empty_heap(n2: int) -> tuple:
        """Heap arrays for ``n2`` candidate ids, none queued."""
        return (np.zeros(n2), np.full(n2, -1, np.int64), np.zeros(n2, np.int64),
                np.ones(n2, np.bool_))

    @property
    def ops(self) -> int:
        return int(self.topo[6][K._OPS])

    def topology_copy(self) -> "_State":
        """A copy of the mesh state with an empty queue."""
        topo = tuple(a.copy() for a in self.topo)
        topo[6][K._HEAP] = 0
        return _State(topo, self.empty_heap(self.heap[0].shape[0]))

    def faces(self) -> list[list[int]]:
        """The live face loops."""
        fstart, flen, fpool, meta = self.topo[3], self.topo[4], self.topo[5], self.topo[6]
        live = np.flatnonzero(flen[:meta[K._NEXT_FACE]] > 0)
        return [fpool[fstart[f]:fstart[f] + flen[f]].tolist() for f in live]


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
        gradients are used unchanged while scoring.  A torn mesh keeps its
        torn chains: their nodes are never removed nor straightened away, and
        no removal leaves a kept node or an edge between two kept nodes inside
        the merged face, so the torn edges stay edges between two faces and
        stay torn; faces are scored with the node data (corner
        overrides are not seen), and a snapshot carries the tears without
        overrides: every sector holds the node's data until refitted.
    image : (H, W, k) array_like
        The image the mesh approximates, same size and channel count.
    metric : {"rms", "area", "max", "p95"}
    cap : int
        Pixel sample cap per scored face; 0 scores every pixel.
    max_corners : int
        No operation may create a face with more corners.
    schedule : {"interleaved", "sequential"}
        One queue for both operations, or all removals first and then
        straightening (the paper's order).
    interpolant : {"cmv", "mv"}, optional
        Interpolant used for scoring (default: the mesh's).  Neither it nor
        the mesh's may be ``"wachspress"``: merged faces are not convex.
    keep : (N,) bool array_like, optional
        Nodes never removed nor straightened away, like the image's corners
        (the shared border nodes of a tile, see :mod:`gradmesh.tiles`).

    Attributes
    ----------
    history : (n, 3) float64
        After :meth:`sweep`: every operation applied, in order, as
        ``(node, op, cost)`` (op 0 = removal, 1 = straightening); for the
        sequential schedule, the removals and then the last threshold's
        straightenings.
    """

    def __init__(self, mesh: GradientMesh, image, *, metric: str = "rms", cap: int = DEFAULT_CAP,
                 max_corners: int = DEFAULT_MAX_CORNERS, schedule: str = "interleaved",
                 interpolant: str | None = None, keep=None):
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
        if not (isinstance(cap, (int, np.integer)) and not isinstance(cap, bool) and cap >= 0):
            raise ValueError(f"cap must be an integer >= 0, got {cap!r}")
        if not (isinstance(max_corners, (int, np.integer)) and not isinstance(max_corners, bool)
                and max_corners >= 3):
            raise ValueError(f"max_corners must be an integer >= 3, got {max_corners!r}")
        interpolant = interpolant or mesh.interpolant
        if interpolant not in INTERPOLANT_CODES:
            raise ValueError(f"interpolant must be one of {sorted(INTERPOLANT_CODES)}, got {interpolant!r}")
        if "wachspress" in (interpolant, mesh.interpolant):
            # Removing a node leaves straight or reflex corners, where Wachspress
            # coordinates are not defined (and a Wachspress mesh not valid).
            raise ValueError("the wachspress interpolant needs strictly convex faces, which "
                             "simplification does not keep: simplify with cmv or mv")
        self.mesh = mesh
        self.image = np.ascontiguousarray(img)
        self.metric, self.cap, self.max_corners = metric, int(cap), int(max_corners)
        self.schedule, self.interpolant = schedule, interpolant
        self.pos = np.ascontiguousarray(mesh.positions, dtype=np.float64)
        x, y = self.pos[:, 0], self.pos[:, 1]
        W, H = mesh.width, mesh.height
        # Border side of each node: bit 0 left, 1 right, 2 top, 3 bottom.
        self.sides = ((x == 0) * 1 | (x == W) * 2 | (y == 0) * 4 | (y == H) * 8).astype(np.int64)
        corner = np.array([bin(s).count("1") >= 2 for s in self.sides], dtype=np.bool_)
        if keep is not None:
            keep = np.asarray(keep)
            if keep.shape != (mesh.n_nodes,) or keep.dtype != np.bool_:
                raise ValueError(f"keep must be a bool array of shape ({mesh.n_nodes},), got "
                                 f"{keep.dtype} {keep.shape}")
            corner |= keep
        # Torn chains stay: their nodes are never removed nor straightened away.
        corner[np.unique(mesh.tears)] = True
        nodes, offsets = mesh.flat_faces()
        self._flat = nodes.astype(np.int64), offsets.astype(np.int64)
        buflen = int(max(self.max_corners, np.diff(offsets).max())) + 1
        self._const = (self.pos, self.sides, corner, self.max_corners, buflen,
                       np.ascontiguousarray(mesh.colors, dtype=np.float64),
                       np.ascontiguousarray(mesh.gradients, dtype=np.float64), self.image,
                       INTERPOLANT_CODES[interpolant], METRIC_CODES[metric], self.cap)
        n = mesh.n_nodes
        self._scr = (np.zeros(n, np.int64), np.zeros((n, self._valence()), np.int64),
                     np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(1, np.int64))
        slots = _CACHE_SLOTS or 1 << max(16, min(22, int(np.ceil(np.log2(4 * n + 1)))))
        self._cache = (np.zeros(slots, np.int64), np.zeros(slots, np.int64),
                       np.zeros(slots, np.int64), np.zeros(slots), np.zeros(slots, np.bool_),
                       np.zeros(slots * 8, np.int64))
        self.history = np.zeros((0, 3))
        self.early_exit = True

    def _valence(self) -> int:
        nodes, _ = self._flat
        return int(np.bincount(nodes, minlength=self.mesh.n_nodes).max())

    def _initial_state(self) -> _State:
        n = self.mesh.n_nodes
        nodes, offsets = self._flat
        nfaces = len(offsets) - 1
        lens = np.diff(offsets)
        face_of = np.repeat(np.arange(nfaces), lens)
        order = np.argsort(nodes, kind="stable")
        nfc = np.bincount(nodes, minlength=n).astype(np.int64)
        nface = np.full((n, self._valence()), -1, np.int64)
        rank = np.arange(len(nodes)) - np.repeat(np.concatenate([[0], np.cumsum(nfc)[:-1]]), nfc)
        nface[nodes[order], rank] = face_of[order]
        fcap = nfaces + n + 1
        fstart = np.zeros(fcap, np.int64)
        flen = np.zeros(fcap, np.int64)
        fstart[:nfaces], flen[:nfaces] = offsets[:-1], lens
        fpool = np.zeros(2 * len(nodes) + 4 * self._const[4], np.int64)
        fpool[:len(nodes)] = nodes
        meta = np.zeros(8, np.int64)
        meta[K._NEXT_FACE], meta[K._POOL] = nfaces, len(nodes)
        topo = (np.ones(n, np.bool_), nface, nfc, fstart, flen, fpool, meta)
        return _State(topo, _State.empty_heap(2 * n))

    def _rescore_all(self, st: _State, ops, bound: float) -> None:
        # The candidates of every live, non-corner node, as K.rescore lists
        # them (node by node, removal first).
        live = np.flatnonzero(st.topo[0] & ~self._const[2])
        kinds = np.array([op for op in (REMOVE, STRAIGHTEN) if op in ops], np.int64)
        cands = np.ascontiguousarray((2 * live[:, None] + kinds[None, :]).ravel(), np.int64)
        K.score_candidates(st.topo, st.heap, self._cache, self._const, self._scr, cands,
                           float(bound), numba.get_num_threads())

    def _run(self, st: _State, limit: float, ops, bound: float, history, bar=None) -> float:
        """Apply operations while the cheapest costs at most ``limit``; return the cheapest left."""
        mask = np.array([REMOVE in ops, STRAIGHTEN in ops], np.bool_)
        while True:
            before = st.ops
            status, cost = K.run(st.topo, st.heap, self._cache, self._const, self._scr, mask,
                                 float(limit), bound, _BATCH, history,
                                 numba.get_num_threads())
            if bar is not None:
                bar.update(st.ops - before)
                bar.set_postfix_str(f"nodes {int(st.topo[0].sum())}, cost {cost:.2f}",
                                    refresh=False)
            if status == K.RUN_DONE:
                return float(cost)

    def _snapshot(self, st: _State) -> GradientMesh:
        loops = st.faces()
        used = np.unique(np.concatenate([np.asarray(l) for l in loops]))
        remap = np.full(self.mesh.n_nodes, -1, np.int64)
        remap[used] = np.arange(len(used))
        faces = sorted(_canonical(remap[l].tolist()) for l in loops)
        m = self.mesh
        return GradientMesh(self.pos[used], faces, width=m.width, height=m.height,
                            channels=m.channels, colors=m.colors[used],
                            gradients=m.gradients[used], interpolant=m.interpolant,
                            tears=remap[m.tears])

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
        # No operation above the last threshold is ever applied, so a face
        # whose error passes it need not be scored to the end.
        bound = ts[-1] if self.early_exit else np.inf
        t0 = time.perf_counter()
        st = self._initial_state()
        history = np.zeros((self.mesh.n_nodes + 1, 3))
        bar = None
        if progress:
            bar = progress_bar(self.mesh.n_nodes, "simplify", "op")
        try:
            self._rescore_all(st, first_ops, bound)
            out = []
            for t in ts:
                stop = self._run(st, t, first_ops, bound, history, bar)
                final = st
                if self.schedule == "sequential":
                    # The paper's second phase, on a copy: the removal phase
                    # goes on from the unstraightened state for the next
                    # threshold, exactly as a single run at it would.
                    final = st.topology_copy()
                    self._rescore_all(final, (STRAIGHTEN,), bound)
                    stop = min(stop, self._run(final, t, (STRAIGHTEN,), bound, history, bar))
                out.append(Snapshot(t, self._snapshot(final), final.ops, stop,
                                    time.perf_counter() - t0))
            self.history = history[:out[-1].operations].copy()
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
        ``metric``, ``cap``, ``max_corners``, ``schedule``, ``interpolant``,
        ``keep`` of :class:`Simplifier`.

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
