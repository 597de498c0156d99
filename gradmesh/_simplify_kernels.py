"""Numba kernels of the simplifier: face errors against the image and the greedy engine."""

import numpy as np
from numba import njit, prange

from ._raster_kernels import face_geometry, face_values, make_scratch
from ._scan import polygon_pixels
from ._sort import sort_ints
from ._threads import deal
from ._codes import METRIC_CODES

RMS, MAX, P95, AREA = (METRIC_CODES[m] for m in ("rms", "max", "p95", "area"))
# AREA: the RMS times sqrt(face pixels / (image pixels / AREA_SHARE)), i.e.
# the square root of the face's squared error per channel per 1/AREA_SHARE of
# the image: a face of that share scores its RMS, larger faces more.
AREA_SHARE = 1024.0
# Samples per phase of a face's error (the batched CMV kernel's width).
PHASE = 32


@njit(cache=True, error_model="numpy")
def face_costs(offsets, loops, order, positions, colors, gradients, image, kind, metric, cap, out):
    """Error of each candidate face against the image (see ``face_costs_bounded``)."""
    exact = np.empty(out.shape[0], np.bool_)
    face_costs_bounded(offsets, loops, order, positions, colors, gradients, image, kind, metric,
                       cap, np.inf, out, exact)


@njit(cache=True, error_model="numpy", parallel=True)
def face_costs_bounded(offsets, loops, order, positions, colors, gradients, image, kind, metric,
                       cap, bound, out, exact):
    """Error of interpolating each candidate face against the image, in 8-bit units.

    ``loops[offsets[j]:offsets[j + 1]]`` is candidate face j (positive area).
    Its pixels are found by the scanline rule, so a merged face scores exactly
    the union of its parts' pixels.  More than ``cap`` pixels (``cap > 0``)
    are thinned to ``cap`` evenly spaced ones in raster order: a deterministic
    sample stratified over the face's rows.  ``out[j]`` gets the RMS over
    pixels and channels, the maximum, or the 95th percentile of the absolute
    channel errors, or (AREA) the RMS times ``sqrt(cnt / (H W / AREA_SHARE))``
    for the face's ``cnt`` pixel centres; 0 for a face that covers no pixel
    centre.  Faces are
    visited in ``order`` (a permutation: see
    :func:`gradmesh._threads.balanced_order`).

    The samples are visited in ``g`` interleaved phases of at most ``PHASE``
    (phase p takes samples p, p + g, ...), each spread over the whole face.
    An RMS, area or max error that provably exceeds ``bound`` after a phase stops
    there: ``out[j]`` is then the error so far (the squared errors of the
    rest would be added to the same sum), a lower bound above ``bound``, and
    ``exact[j]`` is False.  The result does not depend on the bound
    otherwise (same sums in the same order).
    """
    H, W, k = image.shape
    for t in prange(order.shape[0]):
        j = order[t]
        nodes = loops[offsets[j]:offsets[j + 1]]
        n = nodes.shape[0]
        poly = np.empty((n, 2))
        for i in range(n):
            poly[i, 0] = positions[nodes[i], 0]
            poly[i, 1] = positions[nodes[i], 1]
        face = face_geometry(kind, poly, nodes)
        pix = polygon_pixels(poly[:, 0].copy(), poly[:, 1].copy(), 1.0, 1.0, H, W)
        cnt = pix.shape[0]
        take = cnt if cap <= 0 or cnt <= cap else cap
        exact[j] = True
        if take == 0:
            out[j] = 0.0
            continue
        scratch = make_scratch(n)
        px = np.empty(PHASE)
        py = np.empty(PHASE)
        qs = np.empty(PHASE, np.int64)
        wbuf = np.empty((PHASE, n, 3))
        vals = np.empty((PHASE, k))
        errs = np.empty(take * k if metric == P95 else 0)
        acc = 0.0
        worst = 0.0
        budget = bound * bound * (take * k)
        # The area cost's square is acc / (take k) * cnt / share.
        share = H * W / AREA_SHARE
        if metric == AREA:
            budget *= share / cnt
        g = (take + PHASE - 1) // PHASE
        done = 0
        for ph in range(g):
            m = 0
            for s in range(ph, take, g):
                q = pix[s if take == cnt else int((s + 0.5) * cnt / take)]
                r = q // W
                qs[m] = q
                px[m] = q - r * W + 0.5
                py[m] = r + 0.5
                m += 1
            face_values(kind, face, colors, gradients, px[:m], py[:m], scratch, wbuf, vals)
            for s in range(m):
                r = qs[s] // W
                c = qs[s] - r * W
                for ch in range(k):
                    d = abs(vals[s, ch] - image[r, c, ch]) * 255.0
                    acc += d * d
                    worst = max(worst, d)
                    if metric == P95:
                        errs[(done + s) * k + ch] = d
            done += m
            if ph + 1 < g and (((metric == RMS or metric == AREA) and acc > budget)
                               or (metric == MAX and worst > bound)):
                exact[j] = False
                break
        if metric == RMS:
            out[j] = np.sqrt(acc / (take * k))
        elif metric == AREA:
            out[j] = np.sqrt(acc / (take * k) * (cnt / share))
        elif metric == MAX:
            out[j] = worst
        else:
            errs.sort()
            out[j] = errs[min(errs.shape[0] - 1, int(np.ceil(0.95 * errs.shape[0])) - 1)]


# ----------------------------------------------------------------------
# The greedy engine: topology, validity checks, indexed heap and cost cache
# in flat arrays, so an operation costs no Python work.
#
# topo  = (alive (N,) bool, nface (N, D) int64, nfc (N,) int64,
#          fstart (F,) int64, flen (F,) int64, fpool (P,) int64, meta (8,) int64)
#   nface[v, :nfc[v]] are the faces at node v (valence never grows, so D is
#   the input's largest); face f is fpool[fstart[f]:fstart[f] + flen[f]],
#   flen 0 when gone.  meta: next face id, pool used, heap size, operations,
#   (unused), cache entries, cache pool used.
# heap  = (hcost (2N,) float64, hpos (2N,) int64, heap (2N,) int64,
#          hexact (2N,) bool)
#   candidate c = 2 v + op; ordered by (cost, c): ties go to the lower node,
#   then removal before straightening.  hexact is False for a cost that is
#   only a lower bound above every threshold still to come (scoring stopped
#   early): such a candidate is never applied, and is scored in full only
#   if it gets to the top, for the exact cost left at a snapshot.
# cache = (ckey (T,) int64, clen (T,) int64, coff (T,) int64, ccost (T,)
#          float64, cexact (T,) bool, cpool (Q,) int64)
#   open addressing on a hash of the loop, the loop itself kept to compare;
#   emptied whole when full (costs depend on the loop alone).
# const = (pos (N, 2), sides (N,) int64, corner (N,) bool, max_corners, buflen,
#          colors, gradients, image, kind, metric, cap)
#   buflen bounds any loop the checks build (max_corners or the largest
#   input face, plus one).
# scr   = (mark (N,) int64, nxt (N, D) int64, smark (N,) int64, succ (N,) int64,
#          stamp (1,) int64): node-indexed scratch, valid where a node's mark
#          equals the current stamp (shared by a state and its copies, so the
#          stamp lives here, not in meta).

_NEXT_FACE, _POOL, _HEAP, _OPS, _CCOUNT, _CPOOL = 0, 1, 2, 3, 5, 6
REMOVE, STRAIGHTEN = 0, 1
RUN_DONE, RUN_MORE = 0, 1
# Lower bounds scored in full together, at most.
REFINE = 256


# -- indexed binary heap ------------------------------------------------

@njit(cache=True, error_model="numpy", inline="always")
def _before(hcost, a, b):
    return hcost[a] < hcost[b] or (hcost[a] == hcost[b] and a < b)


@njit(cache=True, error_model="numpy")
def _sift_up(heap, hpos, hcost, i):
    c = heap[i]
    while i > 0:
        p = (i - 1) >> 1
        if not _before(hcost, c, heap[p]):
            break
        heap[i] = heap[p]
        hpos[heap[i]] = i
        i = p
    heap[i] = c
    hpos[c] = i


@njit(cache=True, error_model="numpy")
def _sift_down(heap, hpos, hcost, i, size):
    c = heap[i]
    while True:
        l = 2 * i + 1
        if l >= size:
            break
        if l + 1 < size and _before(hcost, heap[l + 1], heap[l]):
            l += 1
        if not _before(hcost, heap[l], c):
            break
        heap[i] = heap[l]
        hpos[heap[i]] = i
        i = l
    heap[i] = c
    hpos[c] = i


@njit(cache=True, error_model="numpy")
def heap_set(hp, meta, c, cost, exact):
    """Insert candidate c or change its cost."""
    hcost, hpos, heap, hexact = hp
    hexact[c] = exact
    i = hpos[c]
    if i < 0:
        i = meta[_HEAP]
        meta[_HEAP] += 1
        heap[i] = c
        hcost[c] = cost
        _sift_up(heap, hpos, hcost, i)
        return
    old = hcost[c]
    hcost[c] = cost
    if cost <= old:
        _sift_up(heap, hpos, hcost, i)
    else:
        _sift_down(heap, hpos, hcost, i, meta[_HEAP])


@njit(cache=True, error_model="numpy")
def heap_remove(hp, meta, c):
    hcost, hpos, heap, hexact = hp
    i = hpos[c]
    if i < 0:
        return
    hpos[c] = -1
    last = meta[_HEAP] - 1
    meta[_HEAP] = last
    if i == last:
        return
    d = heap[last]
    heap[i] = d
    hpos[d] = i
    _sift_up(heap, hpos, hcost, i)
    _sift_down(heap, hpos, hcost, hpos[d], last)


# -- geometry of the validity checks (same arithmetic as before) -------

@njit(cache=True, error_model="numpy", inline="always")
def _orient(px, py, qx, qy, rx, ry):
    v = (qx - px) * (ry - py) - (qy - py) * (rx - px)
    return 1 if v > 0 else (-1 if v < 0 else 0)


@njit(cache=True, error_model="numpy", inline="always")
def _on(px, py, qx, qy, rx, ry):
    return min(px, qx) <= rx <= max(px, qx) and min(py, qy) <= ry <= max(py, qy)


@njit(cache=True, error_model="numpy")
def seg_touch(ax, ay, bx, by, cx, cy, dx, dy):
    """Closed segments ab and cd share a point."""
    o1 = _orient(ax, ay, bx, by, cx, cy)
    o2 = _orient(ax, ay, bx, by, dx, dy)
    o3 = _orient(cx, cy, dx, dy, ax, ay)
    o4 = _orient(cx, cy, dx, dy, bx, by)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return ((o1 == 0 and _on(ax, ay, bx, by, cx, cy)) or (o2 == 0 and _on(ax, ay, bx, by, dx, dy))
            or (o3 == 0 and _on(cx, cy, dx, dy, ax, ay))
            or (o4 == 0 and _on(cx, cy, dx, dy, bx, by)))


@njit(cache=True, error_model="numpy")
def shoelace(pos, loop, n):
    """Twice the signed area of ``loop[:n]``."""
    s = 0.0
    x0 = pos[loop[n - 1], 0]
    y0 = pos[loop[n - 1], 1]
    for i in range(n):
        x1 = pos[loop[i], 0]
        y1 = pos[loop[i], 1]
        s += x0 * y1 - x1 * y0
        x0, y0 = x1, y1
    return s


@njit(cache=True, error_model="numpy")
def _canonical(buf, n):
    """Rotate ``buf[:n]`` in place to start at its smallest node."""
    m = 0
    for i in range(1, n):
        if buf[i] < buf[m]:
            m = i
    if m:
        tmp = buf[:n].copy()
        for i in range(n):
            buf[i] = tmp[(i + m) % n]


# -- candidates ---------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _stamp(scr):
    """A fresh mark for the node-indexed scratch arrays."""
    counter = scr[4]
    counter[0] += 1
    return counter[0]


@njit(cache=True, error_model="numpy")
def merged_loop(topo, scr, v, out):
    """Boundary loop of the union of the faces at v into ``out``; its length, or -1
    if it is not one simple loop (the union pinches at a node, or has a hole)."""
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    mark, nxt, smark, succ = scr[0], scr[1], scr[2], scr[3]
    nf = nfc[v]
    st = _stamp(scr)
    for s in range(nf):
        f = nface[v, s]
        lo, n = fstart[f], flen[f]
        for i in range(n):
            a = fpool[lo + i]
            if mark[a] != st:
                mark[a] = st
                nxt[a, :] = -1
            nxt[a, s] = fpool[lo + (i + 1) % n]
    count = 0
    start = -1
    for s in range(nf):
        f = nface[v, s]
        lo, n = fstart[f], flen[f]
        for i in range(n):
            a = fpool[lo + i]
            b = fpool[lo + (i + 1) % n]
            interior = False
            for t in range(nf):
                if t != s and nxt[b, t] == a:
                    interior = True
                    break
            if interior:
                continue
            if smark[a] == st:
                return -1  # two boundary edges leave a: the union pinches there
            smark[a] = st
            succ[a] = b
            count += 1
            if start < 0 or a < start:
                start = a
    if count == 0 or count > out.shape[0]:
        return -1
    m = 0
    u = start
    while True:
        out[m] = u
        m += 1
        u = succ[u]
        if u == start:
            break
        if smark[u] != st or m >= count:
            return -1
    return m if m == count else -1


@njit(cache=True, error_model="numpy")
def removal(topo, const, scr, v, out):
    """The merged face of removing node v into ``out``: its length, or -1."""
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    sides, corner, max_corners = const[1], const[2], const[3]
    if nfc[v] < 2:
        return -1
    n = merged_loop(topo, scr, v, out)
    if n < 0:
        return -1
    # Kept nodes and the edges between them (a torn chain) stay on the
    # boundary: a node on two faces that both hold v, or an edge two of them
    # share, would be interior to the union.  merged_loop marked every loop
    # node with the current stamp and its successor on the loop.
    smark, succ, st = scr[2], scr[3], scr[4][0]
    for s in range(nfc[v]):
        f = nface[v, s]
        lo, m = fstart[f], flen[f]
        for i in range(m):
            a = fpool[lo + i]
            b = fpool[lo + (i + 1) % m]
            if a == v or not corner[a]:
                continue
            if smark[a] != st or (b != v and corner[b] and succ[a] != b):
                return -1
    i = -1
    for j in range(n):
        if out[j] == v:
            i = j
            break
    if sides[v]:
        # A border node stays on the union's boundary between its two border
        # neighbours; dropping it keeps the border straight only if both lie
        # on its side.
        if i < 0:
            return -1
        a = out[i - 1 if i > 0 else n - 1]
        b = out[(i + 1) % n]
        if not ((sides[a] & sides[v]) and (sides[b] & sides[v])):
            return -1
        for j in range(i, n - 1):
            out[j] = out[j + 1]
        n -= 1
    elif i >= 0:
        return -1
    # The union of positively oriented faces bounded by one simple loop is
    # itself positive; only the corner cap remains to check.
    if n < 3 or n > max_corners:
        return -1
    _canonical(out, n)
    return n


@njit(cache=True, error_model="numpy")
def straightening(topo, const, scr, v, out0, out1):
    """Drop v from its two faces (one on the border): the new loops' lengths
    ``(n0, n1)`` (n1 = 0 for one face), or (-1, -1) if not valid."""
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    pos, sides = const[0], const[1]
    nf = nfc[v]
    if nf != (1 if sides[v] else 2):
        return -1, -1
    fa = nface[v, 0]
    fb = nface[v, 1] if nf == 2 else -1
    if fb >= 0 and fb < fa:
        fa, fb = fb, fa
    # The two neighbours of v over its faces (exactly two distinct).
    na, nb = -1, -1
    for s in range(nf):
        f = fa if s == 0 else fb
        lo, n = fstart[f], flen[f]
        for i in range(n):
            if fpool[lo + i] == v:
                for u in (fpool[lo + (i - 1 + n) % n], fpool[lo + (i + 1) % n]):
                    if u == na or u == nb:
                        continue
                    if na < 0:
                        na = u
                    elif nb < 0:
                        nb = u
                    else:
                        return -1, -1
                break
    if nb < 0:
        return -1, -1
    if sides[v] and not ((sides[na] & sides[v]) and (sides[nb] & sides[v])):
        return -1, -1
    a, b = min(na, nb), max(na, nb)
    ax, ay, bx, by = pos[a, 0], pos[a, 1], pos[b, 0], pos[b, 1]
    xlo, xhi = min(ax, bx), max(ax, bx)
    ylo, yhi = min(ay, by), max(ay, by)
    lens = np.zeros(2, np.int64)
    for s in range(nf):
        f = fa if s == 0 else fb
        out = out0 if s == 0 else out1
        lo, n = fstart[f], flen[f]
        m = 0
        for i in range(n):
            u = fpool[lo + i]
            if u != v:
                out[m] = u
                m += 1
        # np.int64(m): type inference first sees m as the literal 0 and
        # would compile copies of the callees for it.
        m = np.int64(m)
        if m < 3 or shoelace(pos, out, m) <= 0:
            return -1, -1
        # The new edge ab must not touch any edge of the face not at a or b
        # (a bounding-box test first: most edges are far from ab).
        for i in range(m):
            c = out[i - 1 if i > 0 else m - 1]
            d = out[i]
            if c == a or c == b or d == a or d == b:
                continue
            cx, cy, dx, dy = pos[c, 0], pos[c, 1], pos[d, 0], pos[d, 1]
            if max(cx, dx) < xlo or min(cx, dx) > xhi or max(cy, dy) < ylo or min(cy, dy) > yhi:
                continue
            if seg_touch(ax, ay, bx, by, cx, cy, dx, dy):
                return -1, -1
        _canonical(out, m)
        lens[s] = m
    return lens[0], lens[1]


# -- cost cache ---------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _hash(loop, n):
    h = np.int64(-3750763034362895579)  # FNV-1a offset basis (as int64)
    for i in range(n):
        h = (h ^ loop[i]) * np.int64(1099511628211)
    return h ^ (h >> 29)


@njit(cache=True, error_model="numpy")
def cache_clear(cache, meta):
    ckey, clen, coff, ccost, cexact, cpool = cache
    clen[:] = 0
    meta[_CCOUNT] = 0
    meta[_CPOOL] = 0


@njit(cache=True, error_model="numpy")
def cache_slot(cache, meta, loop, n):
    """Slot of ``loop[:n]``, inserted with cost -1 (pending) if new; (slot, new)."""
    ckey, clen, coff, ccost, cexact, cpool = cache
    h = _hash(loop, n)
    mask = ckey.shape[0] - 1
    i = h & mask
    while clen[i] != 0:
        if ckey[i] == h and clen[i] == n:
            o = coff[i]
            same = True
            for j in range(n):
                if cpool[o + j] != loop[j]:
                    same = False
                    break
            if same:
                return i, False
        i = (i + 1) & mask
    o = meta[_CPOOL]
    for j in range(n):
        cpool[o + j] = loop[j]
    meta[_CPOOL] = o + n
    meta[_CCOUNT] += 1
    ckey[i] = h
    clen[i] = n
    coff[i] = o
    ccost[i] = -1.0
    return i, True


# -- rescoring ----------------------------------------------------------

# ``rescore`` and ``refine_top`` are inlined into ``run``, their only caller:
# every compiled function re-optimizes and re-emits the machine code of all
# it calls, here the whole face scoring (about 6 CPU-s of compile each).
@njit(cache=True, error_model="numpy", inline="always")
def rescore(topo, hp, cache, const, scr, nodes, ops_mask, bound, threads):
    """Recompute the candidates of ``nodes`` (sorted) for the enabled operations
    (see ``score_candidates``)."""
    alive = topo[0]
    corner = const[2]
    cands = np.empty(2 * nodes.shape[0], np.int64)
    nc = 0
    for v in nodes:
        if alive[v] and not corner[v]:
            for op in range(2):
                if ops_mask[op]:
                    cands[nc] = 2 * v + op
                    nc += 1
    score_candidates(topo, hp, cache, const, scr, cands[:nc], bound, threads)


@njit(cache=True, error_model="numpy")
def score_candidates(topo, hp, cache, const, scr, cands, bound, threads):
    """Check and cost candidates ``cands`` (ids 2 v + op).

    Invalid candidates leave the heap; valid ones get their cost, the worst
    of their faces.  Faces not in the cache are scored together, in
    parallel; a face's error provably above ``bound`` may stop early (a lower
    bound).  With an infinite bound, cached lower bounds are scored again.
    """
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    pos = const[0]
    colors, gradients, image, kind, metric, cap = const[5:]
    ckey, clen, coff, ccost, cexact, cpool = cache
    D = nface.shape[1]
    L = const[4]
    buf = np.empty(D * L, np.int64)
    buf1 = np.empty_like(buf)
    full = bound == np.inf
    # A chunk's faces must fit in an emptied cache.
    chunk = max(1, min(2048, ckey.shape[0] // 8, cpool.shape[0] // (4 * L)))
    for c0 in range(0, cands.shape[0], chunk):
        c1 = min(cands.shape[0], c0 + chunk)
        need = 2 * (c1 - c0)
        if meta[_CCOUNT] + need > ckey.shape[0] // 2 or meta[_CPOOL] + need * L > cpool.shape[0]:
            cache_clear(cache, meta)
        valid = np.empty(c1 - c0, np.int64)
        slots = np.full((c1 - c0, 2), -1, np.int64)
        pend = np.empty(need, np.int64)
        npend = 0
        nc = 0
        for q in range(c0, c1):
            c = cands[q]
            v = c >> 1
            if (c & 1) == REMOVE:
                n0 = removal(topo, const, scr, v, buf)
                n1 = 0
            else:
                n0, n1 = straightening(topo, const, scr, v, buf, buf1)
            if n0 < 0:
                heap_remove(hp, meta, c)
                continue
            valid[nc] = c
            for s in range(2 if n1 > 0 else 1):
                slot, new = cache_slot(cache, meta, buf if s == 0 else buf1, n0 if s == 0 else n1)
                slots[nc, s] = slot
                if new or (full and ccost[slot] >= 0 and not cexact[slot]):
                    ccost[slot] = -1.0
                    cexact[slot] = True
                    pend[npend] = slot
                    npend += 1
            nc += 1
        if npend:
            offsets = np.empty(npend + 1, np.int64)
            offsets[0] = 0
            for j in range(npend):
                offsets[j + 1] = offsets[j] + clen[pend[j]]
            flat = np.empty(offsets[npend], np.int64)
            work = np.empty(npend)
            for j in range(npend):
                o = coff[pend[j]]
                n = clen[pend[j]]
                flat[offsets[j]:offsets[j] + n] = cpool[o:o + n]
                work[j] = n
            out = np.empty(npend)
            exact = np.empty(npend, np.bool_)
            face_costs_bounded(offsets, flat, deal(work, threads), pos, colors, gradients, image,
                               kind, metric, cap, bound, out, exact)
            for j in range(npend):
                ccost[pend[j]] = out[j]
                cexact[pend[j]] = exact[j]
        for j in range(nc):
            cost = ccost[slots[j, 0]]
            ex = cexact[slots[j, 0]]
            if slots[j, 1] >= 0:
                cost = max(cost, ccost[slots[j, 1]])
                ex = ex and cexact[slots[j, 1]]
            heap_set(hp, meta, valid[j], cost, ex)


# -- operations ---------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _store_face(topo, f, loop, n):
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    o = meta[_POOL]
    fpool[o:o + n] = loop[:n]
    meta[_POOL] = o + n
    fstart[f] = o
    flen[f] = n


@njit(cache=True, error_model="numpy")
def compact(topo):
    """Move the live face loops to the front of the pool, in pool order."""
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    nfaces = meta[_NEXT_FACE]
    live = np.flatnonzero(flen[:nfaces] > 0)
    order = live[np.argsort(fstart[live], kind="mergesort")]
    o = 0
    for f in order:
        lo, n = fstart[f], flen[f]
        for j in range(n):
            fpool[o + j] = fpool[lo + j]
        fstart[f] = o
        o += n
    meta[_POOL] = o


@njit(cache=True, error_model="numpy")
def apply_op(topo, hp, const, scr, v, op, touched):
    """Apply candidate (v, op); the nodes of the changed faces go to ``touched``
    (returns how many)."""
    alive, nface, nfc, fstart, flen, fpool, meta = topo
    mark = scr[0]
    D = nface.shape[1]
    buf = np.empty(D * const[4], np.int64)
    buf1 = np.empty_like(buf)
    if fpool.shape[0] - meta[_POOL] < 2 * const[4]:
        compact(topo)
    nt = 0
    if op == REMOVE:
        n = removal(topo, const, scr, v, buf)
        st = _stamp(scr)
        for j in range(n):
            mark[buf[j]] = st
        nf = nfc[v]
        fids = nface[v, :nf].copy()
        # Nodes of the merged faces inside the new one: the removed node and
        # chains on edges shared by two of the merged faces.
        for s in range(nf):
            f = fids[s]
            for j in range(fstart[f], fstart[f] + flen[f]):
                u = fpool[j]
                if mark[u] != st and alive[u]:
                    alive[u] = False
                    nfc[u] = 0
                    heap_remove(hp, meta, 2 * u)
                    heap_remove(hp, meta, 2 * u + 1)
        for s in range(nf):
            flen[fids[s]] = 0
        g = meta[_NEXT_FACE]
        meta[_NEXT_FACE] = g + 1
        _store_face(topo, g, buf, n)
        for j in range(n):
            u = buf[j]
            k = 0
            for s in range(nfc[u]):
                f = nface[u, s]
                drop = False
                for t in range(nf):
                    if fids[t] == f:
                        drop = True
                        break
                if not drop:
                    nface[u, k] = f
                    k += 1
            nface[u, k] = g
            nfc[u] = k + 1
            touched[nt] = u
            nt += 1
    else:
        n0, n1 = straightening(topo, const, scr, v, buf, buf1)
        fa = nface[v, 0]
        fb = nface[v, 1] if nfc[v] == 2 else -1
        if fb >= 0 and fb < fa:
            fa, fb = fb, fa
        _store_face(topo, fa, buf, n0)
        for j in range(n0):
            touched[nt] = buf[j]
            nt += 1
        if fb >= 0:
            _store_face(topo, fb, buf1, n1)
            st = _stamp(scr)
            for j in range(n0):
                mark[buf[j]] = st
            for j in range(n1):
                if mark[buf1[j]] != st:
                    touched[nt] = buf1[j]
                    nt += 1
    alive[v] = False
    nfc[v] = 0
    heap_remove(hp, meta, 2 * v)
    heap_remove(hp, meta, 2 * v + 1)
    meta[_OPS] += 1
    return nt


@njit(cache=True, error_model="numpy", inline="always")
def refine_top(topo, hp, cache, const, scr, threads):
    """Score lower bounds in full until the cheapest candidate is exact (up to
    REFINE at a time, in one parallel call)."""
    hcost, hpos, heap, hexact = hp
    meta = topo[6]
    batch = np.empty(REFINE, np.int64)
    while meta[_HEAP] > 0 and not hexact[heap[0]]:
        nb = 0
        while nb < REFINE and meta[_HEAP] > 0 and not hexact[heap[0]]:
            batch[nb] = heap[0]
            heap_remove(hp, meta, heap[0])
            nb += 1
        score_candidates(topo, hp, cache, const, scr, batch[:nb], np.inf, threads)


@njit(cache=True, error_model="numpy")
def run(topo, hp, cache, const, scr, ops_mask, limit, bound, max_ops, history, threads):
    """Apply the cheapest operation while it costs at most ``limit``.

    Faces are scored up to ``bound`` (see ``face_costs_bounded``).  Returns
    ``(status, cost)``: RUN_DONE with the cheapest cost left (inf if none),
    or RUN_MORE after ``max_ops`` operations.  Each operation is recorded
    in ``history[ops] = (node, op, cost)``.
    """
    hcost, hpos, heap, hexact = hp
    meta = topo[6]
    touched = np.empty(2 * const[4], np.int64)
    done = 0
    while True:
        if meta[_HEAP] == 0:
            return RUN_DONE, np.inf
        c = heap[0]
        if not hexact[c]:
            # A lower bound passed the bound it was scored against (at least
            # ``limit``), yet its rounded value may not exceed ``limit``:
            # never apply it unscored.  At a stop, the exact cost left.
            refine_top(topo, hp, cache, const, scr, threads)
            continue
        cost = hcost[c]
        if cost > limit:
            return RUN_DONE, cost
        v, op = c >> 1, c & 1
        k = meta[_OPS]
        history[k, 0] = v
        history[k, 1] = op
        history[k, 2] = cost
        nt = apply_op(topo, hp, const, scr, v, op, touched)
        changed = touched[:nt].copy()
        sort_ints(changed)
        rescore(topo, hp, cache, const, scr, changed, ops_mask, bound, threads)
        done += 1
        if done >= max_ops:
            return RUN_MORE, cost
