"""Numba kernels of the node position optimiser: trial-face checks, pixel counts, colouring.

The error of a trial face comes from the simplifier's scoring kernel
(:func:`gradmesh._simplify_kernels.face_costs`); these kernels only decide
which trial faces are admissible and how many pixel centres each covers.
"""

import numpy as np
from numba import njit, prange

from ._scan import polygon_spans, span_capacity


@njit(cache=True, error_model="numpy")
def _point_segment(px, py, ax, ay, bx, by):
    """Distance from point p to segment ab."""
    dx = bx - ax
    dy = by - ay
    ll = dx * dx + dy * dy
    t = 0.0
    if ll > 0.0:
        t = min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / ll))
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return np.sqrt(ex * ex + ey * ey)


@njit(cache=True, error_model="numpy")
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True, error_model="numpy")
def _segment_gap(p, a, b, c, d):
    """Distance between segments (p[a], p[b]) and (p[c], p[d]); 0 if they cross."""
    ax, ay, bx, by = p[a, 0], p[a, 1], p[b, 0], p[b, 1]
    cx, cy, dx, dy = p[c, 0], p[c, 1], p[d, 0], p[d, 1]
    if (_orient(ax, ay, bx, by, cx, cy) * _orient(ax, ay, bx, by, dx, dy) < 0.0
            and _orient(cx, cy, dx, dy, ax, ay) * _orient(cx, cy, dx, dy, bx, by) < 0.0):
        return 0.0
    return min(min(_point_segment(ax, ay, cx, cy, dx, dy), _point_segment(bx, by, cx, cy, dx, dy)),
               min(_point_segment(cx, cy, ax, ay, bx, by), _point_segment(dx, dy, ax, ay, bx, by)))


@njit(cache=True, error_model="numpy")
def _corner_ok(poly, a, b, c, gap):
    """At corner b of edges a-b and b-c: each far end at least ``gap`` from the other edge."""
    return (_point_segment(poly[c, 0], poly[c, 1], poly[a, 0], poly[a, 1], poly[b, 0], poly[b, 1])
            >= gap and _point_segment(poly[a, 0], poly[a, 1], poly[b, 0], poly[b, 1], poly[c, 0],
                                      poly[c, 1]) >= gap)


@njit(cache=True, error_model="numpy")
def moved_face_ok(poly, c, gap):
    """Whether a face stays simple, with margin ``gap``, after its corner ``c`` moved.

    Only the two edges at corner ``c`` changed, so only pairs with one of
    them are checked: every non-adjacent edge stays at least ``gap`` away
    from them, and at each corner of the two edges the far end of either
    edge stays ``gap`` away from the other edge (no fold, no sliver).  The
    signed shoelace area must stay positive.
    """
    n = poly.shape[0]
    area = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        area += poly[i, 0] * poly[j, 1] - poly[j, 0] * poly[i, 1]
    if not area > 0.0:
        return False
    for e in ((c - 1) % n, c):            # edge e runs e -> e + 1
        e1 = (e + 1) % n
        for i in range(n):
            i1 = (i + 1) % n
            if i == e:
                continue
            if i1 == e:                   # edge i ends where e starts
                if not _corner_ok(poly, i, e, e1, gap):
                    return False
            elif i == e1:                 # edge i starts where e ends
                if not _corner_ok(poly, e, e1, i1, gap):
                    return False
            elif _segment_gap(poly, e, e1, i, i1) < gap:
                return False
    return True


@njit(cache=True, error_model="numpy")
def _pixel_count(poly, height, width):
    """Pixel centres inside a polygon by the scanline rule (the rule the scoring kernel samples)."""
    ys = poly[:, 1].copy()
    spans = np.empty((span_capacity(ys, poly.shape[0], 1.0), 3), np.int64)
    ns = polygon_spans(poly[:, 0].copy(), ys, 1.0, 1.0, height, width, spans)
    total = 0
    for s in range(ns):
        total += spans[s, 2] - spans[s, 1]
    return total


@njit(cache=True, error_model="numpy")
def _polygon(loops, lo, hi, positions):
    poly = np.empty((hi - lo, 2))
    for i in range(hi - lo):
        poly[i, 0] = positions[loops[lo + i], 0]
        poly[i, 1] = positions[loops[lo + i], 1]
    return poly


@njit(cache=True, error_model="numpy", parallel=True)
def pixel_counts(offsets, loops, positions, height, width, count):
    """``count[j]``: pixel centres covered by face ``loops[offsets[j]:offsets[j + 1]]``."""
    for j in prange(offsets.shape[0] - 1):
        count[j] = _pixel_count(_polygon(loops, offsets[j], offsets[j + 1], positions), height,
                                width)


@njit(cache=True, error_model="numpy", parallel=True)
def trial_faces(offsets, loops, corner, positions, gap, height, width, ok, count):
    """Admissibility and pixel count of each trial face.

    ``loops[offsets[j]:offsets[j + 1]]`` is trial face j, whose corner
    ``corner[j]`` moved.  ``ok[j]``: :func:`moved_face_ok`; ``count[j]``: its
    pixel centres (0 where not ok).
    """
    for j in prange(offsets.shape[0] - 1):
        poly = _polygon(loops, offsets[j], offsets[j + 1], positions)
        ok[j] = moved_face_ok(poly, corner[j], gap)
        count[j] = _pixel_count(poly, height, width) if ok[j] else 0


@njit(cache=True, error_model="numpy")
def face_conflict_colors(offsets, loops, node_ptr, node_faces, movable):
    """Greedy colouring of the movable nodes: no two nodes of one colour share a face.

    Nodes are coloured in index order with the smallest colour no
    already-coloured node of a shared face has, so the result depends on
    the topology only.  Fixed nodes get -1.
    """
    n = node_ptr.shape[0] - 1
    color = np.full(n, -1, np.int64)
    stamp = np.full(n + 1, -1, np.int64)  # stamp[c] == v: colour c is taken for node v
    for v in range(n):
        if not movable[v]:
            continue
        for q in range(node_ptr[v], node_ptr[v + 1]):
            f = node_faces[q]
            for m in range(offsets[f], offsets[f + 1]):
                u = loops[m]
                if u != v and color[u] >= 0:
                    stamp[color[u]] = v
        c = 0
        while stamp[c] == v:
            c += 1
        color[v] = c
    return color
