"""A slow, plain-Python greedy simplifier: the reference the compiled engine is tested against.

Same operations, validity rules and tie-breaking as ``gradmesh.simplify``
(see its module notes), written the direct way: faces as lists, node faces
as sets, a heap of (cost, node, op, version) with stale entries skipped.
Face costs come from the library's scoring kernel (tested on its own against
independent renders), so any difference is in the topology, the checks or
the queue.
"""

from __future__ import annotations

import heapq

import numpy as np

from gradmesh import _simplify_kernels as K
from gradmesh._raster_kernels import CMV, MV, WACHSPRESS

REMOVE, STRAIGHTEN = 0, 1
KINDS = {"cmv": CMV, "mv": MV, "wachspress": WACHSPRESS}
METRICS = {"rms": K.RMS, "area": K.AREA, "max": K.MAX, "p95": K.P95}


def _canonical(loop):
    i = loop.index(min(loop))
    return loop[i:] + loop[:i]


def _area2(xy, loop):
    s = 0.0
    x0, y0 = xy[loop[-1]]
    for u in loop:
        x1, y1 = xy[u]
        s += x0 * y1 - x1 * y0
        x0, y0 = x1, y1
    return s


def _touch(a, b, c, d):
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


class ReferenceSimplifier:
    def __init__(self, mesh, image, metric="rms", cap=96, max_corners=24, schedule="interleaved"):
        self.mesh, self.cap, self.max_corners, self.schedule = mesh, cap, max_corners, schedule
        self.image = np.ascontiguousarray(np.asarray(image, np.float64).reshape(
            mesh.height, mesh.width, -1))
        self.metric = METRICS[metric]
        self.pos = np.ascontiguousarray(mesh.positions)
        self.xy = [tuple(p) for p in self.pos.tolist()]
        W, H = mesh.width, mesh.height
        self.sides = [(x == 0) * 1 | (x == W) * 2 | (y == 0) * 4 | (y == H) * 8 for x, y in self.xy]
        self.corner = [bin(s).count("1") >= 2 for s in self.sides]

    def cost(self, loops):
        offsets = np.concatenate([[0], np.cumsum([len(l) for l in loops])]).astype(np.int64)
        flat = np.array([u for l in loops for u in l], np.int64)
        out = np.empty(len(loops))
        K.face_costs(offsets, flat, np.arange(len(loops), dtype=np.int64), self.pos,
                     np.ascontiguousarray(self.mesh.colors), np.ascontiguousarray(self.mesh.gradients),
                     self.image, KINDS[self.mesh.interpolant], self.metric, self.cap, out)
        return float(out.max())

    # -- candidates
    def removal(self, faces, nf, v):
        fids = nf[v]
        if len(fids) < 2:
            return None
        edges = set()
        for f in fids:
            l = faces[f]
            edges.update(zip(l, l[1:] + l[:1]))
        succ = {}
        for a, b in edges:
            if (b, a) not in edges:
                if a in succ:
                    return None
                succ[a] = b
        if not succ:
            return None
        start = min(succ)
        loop, u = [start], succ[start]
        while u != start:
            if u not in succ or len(loop) >= len(succ):
                return None
            loop.append(u)
            u = succ[u]
        if len(loop) != len(succ):
            return None
        if self.sides[v]:
            if v not in loop:
                return None
            i = loop.index(v)
            a, b = loop[i - 1], loop[(i + 1) % len(loop)]
            if not (self.sides[a] & self.sides[v] and self.sides[b] & self.sides[v]):
                return None
            loop = loop[:i] + loop[i + 1:]
        elif v in loop:
            return None
        if not 3 <= len(loop) <= self.max_corners:
            return None
        return [_canonical(loop)], sorted(fids)

    def straightening(self, faces, nf, v):
        fids = sorted(nf[v])
        if len(fids) != (1 if self.sides[v] else 2):
            return None
        nbrs = set()
        for f in fids:
            l = faces[f]
            i = l.index(v)
            nbrs.update((l[i - 1], l[(i + 1) % len(l)]))
        if len(nbrs) != 2 or (self.sides[v] and not all(self.sides[u] & self.sides[v] for u in nbrs)):
            return None
        a, b = sorted(nbrs)
        loops = []
        for f in fids:
            l = [u for u in faces[f] if u != v]
            if len(l) < 3 or _area2(self.xy, l) <= 0:
                return None
            for c, d in zip(l[-1:] + l[:-1], l):
                if {c, d} & {a, b}:
                    continue
                if _touch(self.xy[a], self.xy[b], self.xy[c], self.xy[d]):
                    return None
            loops.append(_canonical(l))
        return loops, fids

    # -- greedy
    def _initial(self):
        faces = {f: [int(u) for u in l] for f, l in enumerate(self.mesh.faces)}
        nf = [set() for _ in range(self.mesh.n_nodes)]
        for f, l in faces.items():
            for u in l:
                nf[u].add(f)
        return dict(faces=faces, nf=nf, alive=[True] * self.mesh.n_nodes, next=len(faces),
                    heap=[], ver={}, log=[])

    def _candidate(self, st, v, op):
        return (self.removal if op == REMOVE else self.straightening)(st["faces"], st["nf"], v)

    def _rescore(self, st, nodes, ops):
        for v in sorted(nodes):
            if not st["alive"][v] or self.corner[v]:
                continue
            for op in ops:
                st["ver"][v, op] = st["ver"].get((v, op), 0) + 1
                c = self._candidate(st, v, op)
                if c is not None:
                    heapq.heappush(st["heap"], (self.cost(c[0]), v, op, st["ver"][v, op]))

    def _apply(self, st, v, op):
        loops, fids = self._candidate(st, v, op)
        faces, nf = st["faces"], st["nf"]
        if op == REMOVE:
            inner = {u for f in fids for u in faces[f]}.difference(loops[0])
            for u in inner:
                st["alive"][u] = False
                nf[u] = set()
            g = st["next"]
            st["next"] += 1
            for f in fids:
                del faces[f]
            faces[g] = loops[0]
            for u in loops[0]:
                nf[u].difference_update(fids)
                nf[u].add(g)
            touched = set(loops[0])
        else:
            touched = set()
            for f, l in zip(fids, loops):
                faces[f] = l
                touched.update(l)
        st["alive"][v] = False
        nf[v] = set()
        return touched

    def _run(self, st, limit, ops):
        heap = st["heap"]
        while heap:
            cost, v, op, ver = heap[0]
            if not (st["alive"][v] and st["ver"].get((v, op)) == ver):
                heapq.heappop(heap)
                continue
            if cost > limit:
                return cost
            heapq.heappop(heap)
            st["log"].append((v, op, cost))
            self._rescore(st, self._apply(st, v, op), ops)
        return np.inf

    def sweep(self, thresholds):
        """Per threshold: (sorted canonical face loops in input node ids, stop cost, log)."""
        first = (REMOVE, STRAIGHTEN) if self.schedule == "interleaved" else (REMOVE,)
        st = self._initial()
        self._rescore(st, range(self.mesh.n_nodes), first)
        out = []
        for t in thresholds:
            stop = self._run(st, t, first)
            final = st
            if self.schedule == "sequential":
                final = dict(faces={f: list(l) for f, l in st["faces"].items()},
                             nf=[set(s) for s in st["nf"]], alive=list(st["alive"]),
                             next=st["next"], heap=[], ver={}, log=list(st["log"]))
                self._rescore(final, range(self.mesh.n_nodes), (STRAIGHTEN,))
                stop = min(stop, self._run(final, t, (STRAIGHTEN,)))
            out.append((sorted(_canonical(l) for l in final["faces"].values()), stop,
                        list(final["log"])))
        return out
