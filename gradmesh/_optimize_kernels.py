"""Numba kernels of the node position optimiser: face errors, trial-face checks, colouring."""

import numpy as np
from numba import njit

from ._raster_kernels import CMV, face_geometry, face_values, make_scratch
from ._scan import face_rows, polygon_spans_rows
from ._threads import in_threads
from .coords._cmv_kernels import BATCH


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
def _polygon(loops, lo, hi, positions):
    poly = np.empty((hi - lo, 2))
    for i in range(hi - lo):
        poly[i, 0] = positions[loops[lo + i], 0]
        poly[i, 1] = positions[loops[lo + i], 1]
    return poly


@njit(cache=True, error_model="numpy")
def _batch_sq_error(face, colors, gradients, image, px, py, m, scratch, wbuf, vals):
    """Squared error (8-bit units^2) of ``face``'s CMV interpolant summed over the
    pixel centres ``(px[:m], py[:m])``."""
    face_values(np.int64(CMV), face, colors, gradients, px[:m], py[:m], scratch, wbuf, vals)
    acc = 0.0
    for s in range(m):
        r = int(py[s])
        c = int(px[s])
        for ch in range(vals.shape[1]):
            d = (vals[s, ch] - image[r, c, ch]) * 255.0
            acc += d * d
    return acc


def face_sq_errors(offsets, loops, order, positions, colors, gradients, image, box, out):
    """Squared error (8-bit units^2) of each face's CMV interpolant, over part of its pixels.

    ``loops[offsets[j]:offsets[j + 1]]`` is face j (positive area); ``out[j]``
    sums ``(255 (value - image))^2`` over the channels and the pixel centres
    of face j (the scanline rule of the renderer) at rows ``box[j, 2] <= r <
    box[j, 3]`` and columns ``box[j, 0] <= c < box[j, 1]``; with a fifth
    column ``box[j, 4] = s > 1`` only those of every s-th row and column from
    ``(box[j, 2], box[j, 0])`` (a lattice of the box, so the faces of one
    star sample the same pixels).  Pixels are summed in raster order, so the
    result does not depend on ``order`` (a permutation of the faces that only
    splits the work between threads, see
    :func:`gradmesh._threads.balanced_order`).  The faces are split between
    Python threads (:func:`gradmesh._threads.in_threads`), not ``prange``: this
    is only called from Python, and a ``prange`` loop would compile the
    interpolation a second time.
    """
    in_threads(_face_sq_errors, order, offsets, loops, positions, colors, gradients, image, box,
               out)


@njit(cache=True, error_model="numpy", nogil=True)
def _face_sq_errors(order, offsets, loops, positions, colors, gradients, image, box, out):
    """``face_sq_errors`` of the faces ``order``."""
    H, W, k = image.shape
    for t in range(order.shape[0]):
        j = order[t]
        lo, hi = offsets[j], offsets[j + 1]
        n = hi - lo
        poly = _polygon(loops, lo, hi, positions)
        ys = poly[:, 1].copy()
        stride = box[j, 4] if box.shape[1] > 4 else 1
        r0, r1 = face_rows(ys, 1.0, max(box[j, 2], 0), min(box[j, 3], H))
        acc = 0.0
        if r1 > r0:
            spans = np.empty(((r1 - r0) * (n // 2 + 1), 3), np.int64)
            ns = polygon_spans_rows(poly[:, 0].copy(), ys, 1.0, 1.0, r0, r1, W, spans)
            # np.int64: with the literal code numba would compile the
            # interpolation again, beside the renderer's (int64) copy.
            face = face_geometry(np.int64(CMV), poly, loops[lo:hi])
            scratch = make_scratch(n)
            px = np.empty(BATCH)
            py = np.empty(BATCH)
            wbuf = np.empty((BATCH, n, 3))
            vals = np.empty((BATCH, k))
            m = 0
            for s in range(ns):
                if (spans[s, 0] - box[j, 2]) % stride:
                    continue
                c0 = max(spans[s, 1], box[j, 0])
                # The first lattice column at or after c0.
                for c in range(c0 + (box[j, 0] - c0) % stride, min(spans[s, 2], box[j, 1]),
                               stride):
                    if m == BATCH:
                        # np.int64(m): type inference first sees m as the
                        # literal 0 and would compile a copy for it.
                        acc += _batch_sq_error(face, colors, gradients, image, px, py,
                                               np.int64(m), scratch, wbuf, vals)
                        m = 0
                    px[m] = c + 0.5
                    py[m] = spans[s, 0] + 0.5
                    m += 1
            if m:
                acc += _batch_sq_error(face, colors, gradients, image, px, py, np.int64(m),
                                       scratch, wbuf, vals)
        out[j] = acc


def trial_faces(offsets, loops, corner, positions, gap, ok):
    """``ok[j]``: whether trial face ``loops[offsets[j]:offsets[j + 1]]``, whose corner
    ``corner[j]`` moved, is admissible (:func:`moved_face_ok`)."""
    in_threads(_trial_faces, np.arange(offsets.shape[0] - 1), offsets, loops, corner, positions,
               gap, ok)


@njit(cache=True, error_model="numpy", nogil=True)
def _trial_faces(faces, offsets, loops, corner, positions, gap, ok):
    for j in faces:
        ok[j] = moved_face_ok(_polygon(loops, offsets[j], offsets[j + 1], positions), corner[j], gap)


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
