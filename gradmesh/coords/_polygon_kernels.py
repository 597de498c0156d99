"""Numba kernels for mean value and Wachspress coordinates.

No validation here: callers pass a simple counter-clockwise ``(n, 2)``
float64 polygon and ``(m, 2)`` float64 points.  Work is split into blocks of
points so per-thread scratch is allocated once per block, not per point.
Each point is evaluated in a frame centred on it and scaled by its distance
to the farthest vertex, so nothing overflows or underflows far away and the
boundary tolerance is relative.

Mean value coordinates have a batched path as well (``mean_value_block``,
used by ``mean_value_kernel``): many points of one polygon, one SIMD lane per
point, bit-identical to ``mean_value_point`` and about 3x faster per point.
"""

import numpy as np
from numba import njit, prange

BLOCK = 256
# A point closer than SNAP (relative to its distance from the farthest vertex)
# to a vertex or an edge takes the boundary value there exactly.
SNAP = 1e-14


@njit(cache=True, error_model="numpy", inline="always")
def _local_frame(poly, vx, vy, ux, uy):
    """Fill ``ux, uy`` with ``(p_i - v) / R`` and return ``R`` (farthest vertex distance)."""
    n = poly.shape[0]
    r2max = 0.0
    for i in range(n):
        dx = poly[i, 0] - vx
        dy = poly[i, 1] - vy
        ux[i] = dx
        uy[i] = dy
        d2 = dx * dx + dy * dy
        if d2 > r2max:
            r2max = d2
    R = np.sqrt(r2max)
    inv = 1.0 / R
    for i in range(n):
        ux[i] *= inv
        uy[i] *= inv
    return R


@njit(cache=True, error_model="numpy")
def mean_value_point(poly, vx, vy, ux, uy, r, tn, out, p):
    """Mean value coordinates of one point into ``out[p, :n]``; scratch of size >= n."""
    n = poly.shape[0]
    _local_frame(poly, vx, vy, ux, uy)
    for i in range(n):
        out[p, i] = 0.0
        r[i] = np.sqrt(ux[i] * ux[i] + uy[i] * uy[i])
    for i in range(n):
        if r[i] <= SNAP:
            out[p, i] = 1.0
            return
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        cr = ux[i] * uy[j] - uy[i] * ux[j]
        dt = ux[i] * ux[j] + uy[i] * uy[j]
        ex = ux[j] - ux[i]
        ey = uy[j] - uy[i]
        if dt < 0.0 and abs(cr) <= SNAP * np.sqrt(ex * ex + ey * ey):
            # On the edge: mean value coordinates are linear there.
            t = r[i] / (r[i] + r[j])
            out[p, i] = 1.0 - t
            out[p, j] = t
            return
        # tan(alpha/2) in the form that does not cancel for small or
        # near-straight angles.
        rr = r[i] * r[j]
        if dt >= 0.0:
            tn[i] = cr / (rr + dt)
        else:
            tn[i] = (rr - dt) / cr
    s = 0.0
    for i in range(n):
        w = (tn[i - 1 if i > 0 else n - 1] + tn[i]) / r[i]
        out[p, i] = w
        s += w
    inv = 1.0 / s
    for i in range(n):
        out[p, i] *= inv


# Batched mean value coordinates: MV_BATCH points at a time, one lane per
# point, the branches of mean_value_point as selects so that the square
# roots and divisions vectorize across points; same operations, so the same
# bits.  A point within SNAP of a vertex or (conservatively) of an edge is
# flagged and evaluated by mean_value_point instead.  The work arrays are
# created in the function running the lane loops (constant shapes: LLVM's
# alias checks then pass; see _cmv_kernels for the details).
MV_BATCH = 32


@njit(cache=True, error_model="numpy", inline="always")
def _mv_batch(poly, xs, ys, off, cnt, G, U, T):
    """Unnormalised weights ``T[i, 1, q]`` and the inverse of their sum ``G[5, q]``.

    G rows: x, y, R^2, 1/R, flag (mean_value_point needed), 1/sum; U[i] rows:
    ux, uy, r; T[i] rows: tan(alpha_i / 2), w_i.
    """
    n = poly.shape[0]
    B = MV_BATCH
    for q in range(cnt):
        G[0, q] = xs[off + q]
        G[1, q] = ys[off + q]
    for q in range(cnt, B):
        G[0, q] = xs[off]
        G[1, q] = ys[off]
    for q in range(B):
        G[2, q] = 0.0
        G[4, q] = 0.0
    for i in range(n):
        px = poly[i, 0]
        py = poly[i, 1]
        for q in range(B):
            dx = px - G[0, q]
            dy = py - G[1, q]
            U[i, 0, q] = dx
            U[i, 1, q] = dy
            d2 = dx * dx + dy * dy
            r2 = G[2, q]
            G[2, q] = d2 if d2 > r2 else r2
    for q in range(B):
        G[3, q] = 1.0 / np.sqrt(G[2, q])
    for i in range(n):
        for q in range(B):
            inv = G[3, q]
            x = U[i, 0, q] * inv
            y = U[i, 1, q] * inv
            U[i, 0, q] = x
            U[i, 1, q] = y
            r = np.sqrt(x * x + y * y)
            U[i, 2, q] = r
            G[4, q] += 1.0 if r <= SNAP else 0.0
    # SNAP^2 doubled: a superset of mean_value_point's on-edge test
    # (|cr| <= SNAP |e| with dt < 0), without its square root.
    snap2 = 2.0 * SNAP * SNAP
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        for q in range(B):
            uxi = U[i, 0, q]
            uyi = U[i, 1, q]
            uxj = U[j, 0, q]
            uyj = U[j, 1, q]
            cr = uxi * uyj - uyi * uxj
            dt = uxi * uxj + uyi * uyj
            ex = uxj - uxi
            ey = uyj - uyi
            G[4, q] += 1.0 if (dt < 0.0) & (cr * cr <= snap2 * (ex * ex + ey * ey)) else 0.0
            rr = U[i, 2, q] * U[j, 2, q]
            pos = dt >= 0.0
            T[i, 0, q] = (cr if pos else rr - dt) / (rr + dt if pos else cr)
    for q in range(B):
        G[5, q] = 0.0
    for i in range(n):
        h = i - 1 if i > 0 else n - 1
        for q in range(B):
            w = (T[h, 0, q] + T[i, 0, q]) / U[i, 2, q]
            T[i, 1, q] = w
            G[5, q] += w
    for q in range(B):
        G[5, q] = 1.0 / G[5, q]


@njit(cache=True, error_model="numpy")
def mean_value_block(poly, xs, ys, out):
    """Mean value coordinates of the points ``(xs[p], ys[p])`` into ``out[p, :n]``.

    Same results as ``mean_value_point`` for every p (bit-identical), several
    times faster for many points of one polygon.  ``xs, ys`` any 1-D float64
    arrays of length m, ``out`` ``(>= m, >= n)``.  Allocates its work arrays
    once per call, so pass many points per call.  Single-threaded.
    """
    n = poly.shape[0]
    m = xs.shape[0]
    G = np.empty((6, MV_BATCH))
    U = np.empty((n, 3, MV_BATCH))
    T = np.empty((n, 2, MV_BATCH))
    ux = np.empty(n)
    uy = np.empty(n)
    r = np.empty(n)
    tn = np.empty(n)
    for off in range(0, m, MV_BATCH):
        cnt = min(MV_BATCH, m - off)
        _mv_batch(poly, xs, ys, off, cnt, G, U, T)
        for q in range(cnt):
            p = off + q
            if G[4, q] != 0.0:
                mean_value_point(poly, xs[p], ys[p], ux, uy, r, tn, out, p)
            else:
                inv = G[5, q]
                for i in range(n):
                    out[p, i] = T[i, 1, q] * inv


@njit(cache=True, error_model="numpy")
def prange_chunk(m):
    """Points per prange iteration of the batched kernels: enough to amortise
    their work arrays (up to 8 * BLOCK), at least 64 chunks when there are
    enough points (load balance); a multiple of the batch size 32."""
    return max(BLOCK, min(8 * BLOCK, (m // 64) // 32 * 32))


@njit(cache=True, error_model="numpy", parallel=True)
def mean_value_kernel(poly, pts, out):
    m = pts.shape[0]
    chunk = prange_chunk(m)
    nblocks = (m + chunk - 1) // chunk
    for b in prange(nblocks):
        lo = b * chunk
        hi = min(m, lo + chunk)
        mean_value_block(poly, pts[lo:hi, 0], pts[lo:hi, 1], out[lo:hi])


@njit(cache=True, error_model="numpy")
def wachspress_point(poly, c, vx, vy, ux, uy, area, pre, suf, out, p):
    """Wachspress coordinates of one point into ``out[p, :n]``.

    Product form ``w_i = C_i prod_{j != i-1, i} A_j``: no division by the
    triangle areas ``A_j``, so a point on edge ``j`` gets the linear edge
    coordinates without a special case.  ``c`` holds the corner areas ``C_i``
    (``wachspress_corners``); scratch sizes n, n, n, n + 1, n + 1.  Returns
    False where the weights sum to zero (a pole outside the polygon).
    """
    n = poly.shape[0]
    _local_frame(poly, vx, vy, ux, uy)
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        area[j] = ux[j] * uy[k] - uy[j] * ux[k]
    pre[0] = 1.0
    for j in range(n):
        pre[j + 1] = pre[j] * area[j]
    suf[n] = 1.0
    for j in range(n - 1, -1, -1):
        suf[j] = suf[j + 1] * area[j]
    s = 0.0
    sabs = 0.0
    for i in range(n):
        # Vertex i excludes A_{i-1} and A_i; for i = 0 those are A_{n-1}, A_0.
        w = _prod_range(area, 1, n - 1) if i == 0 else pre[i - 1] * suf[i + 1]
        w *= c[i]
        out[p, i] = w
        s += w
        sabs += abs(w)
    if s == 0.0 or abs(s) <= 1e-14 * sabs:
        for i in range(n):
            out[p, i] = 0.0
        return False
    inv = 1.0 / s
    for i in range(n):
        out[p, i] *= inv
    return True


@njit(cache=True, error_model="numpy")
def wachspress_corners(poly):
    """Twice the area of each corner triangle (p_{i-1}, p_i, p_{i+1})."""
    n = poly.shape[0]
    c = np.empty(n)
    for i in range(n):
        h = i - 1 if i > 0 else n - 1
        j = i + 1 if i + 1 < n else 0
        c[i] = ((poly[i, 0] - poly[h, 0]) * (poly[j, 1] - poly[i, 1])
                - (poly[i, 1] - poly[h, 1]) * (poly[j, 0] - poly[i, 0]))
    return c


@njit(cache=True, error_model="numpy", parallel=True)
def wachspress_kernel(poly, pts, out, ok):
    """Wachspress coordinates of many points; ``ok[p]`` False on a pole."""
    n = poly.shape[0]
    m = pts.shape[0]
    c = wachspress_corners(poly)
    nblocks = (m + BLOCK - 1) // BLOCK
    for b in prange(nblocks):
        ux = np.empty(n)
        uy = np.empty(n)
        area = np.empty(n)
        pre = np.empty(n + 1)
        suf = np.empty(n + 1)
        for p in range(b * BLOCK, min(m, (b + 1) * BLOCK)):
            ok[p] = wachspress_point(poly, c, pts[p, 0], pts[p, 1], ux, uy, area, pre, suf, out, p)


@njit(cache=True, error_model="numpy", inline="always")
def _prod_range(a, lo, hi):
    r = 1.0
    for j in range(lo, hi):
        r *= a[j]
    return r
