"""Numba kernels for Warren's polytope coordinates and their smooth 2D analogue.

No validation here: the callers in ``_warren.py`` pass C-contiguous float64
arrays in a frame centred on the shape and scaled to unit size, with every
point already known to lie inside (or on the boundary of) the shape.  Work is
split into blocks of points so per-thread scratch is allocated once per block.
"""

import numpy as np
from numba import njit, prange

BLOCK = 64
# Smallest grading step towards a pole of the curve integrand (parameter
# units); interior points are at least the on-curve tolerance away from the
# curve, which keeps real poles much farther than this.
_MIN_STEP = 1e-15
# Breakpoints per segment: both ends plus, for each of at most two poles, the
# pole's foot and two per doubling of the step from _MIN_STEP up to 1.
_MAX_BREAKS = 2 + 2 * (1 + 2 * 52)


@njit(cache=True, parallel=True)
def polytope_weights(normals, offsets, term_vertex, term_facets, term_det, tol, nvert, points):
    """Warren coordinates (Eq. 3) of points inside a convex polytope.

    Parameters
    ----------
    normals : (F, d) float64
        Unit outward facet normals.
    offsets : (F,) float64
        Facet offsets in a frame whose origin is an interior point, so
        ``offsets`` are also the facet distances of that point (all > 0).
    term_vertex : (T,) int64
    term_facets : (T, d) int64
    term_det : (T,) float64
        Term ``t`` adds ``term_det[t] / prod_f dist_f(x)`` over the facets
        ``term_facets[t]`` to the weight of vertex ``term_vertex[t]``.  A
        simple vertex is one term; a non-simple one is one term per simplex
        of a triangulation of its dual facet (the paper's Figure 3).
    tol : float
        A facet at distance ``<= tol`` passes through the point.
    nvert : int
    points : (m, d) float64
        Points inside or on the polytope (distances ``>= -tol``).

    Returns
    -------
    (m, nvert) float64
        Rows sum to one.

    Notes
    -----
    On the boundary the coordinates are the limit along the ray from the
    interior origin to ``x``: at ``x + eps * (0 - x)`` a facet through ``x``
    has distance ``eps * offsets[f]``, so a term that uses ``r`` such facets
    grows like ``eps ** -r`` and only the terms of the highest order ``r``
    survive normalisation.  For a point on a facet these are exactly the
    vertices of that facet, with the facet polygon's own Wachspress weights
    (face restriction); at a vertex only that vertex survives.
    """
    m, d = points.shape
    nfac = normals.shape[0]
    nterm = term_det.shape[0]
    out = np.zeros((m, nvert))
    nblocks = (m + BLOCK - 1) // BLOCK
    for b in prange(nblocks):
        dist = np.empty(nfac)
        through = np.empty(nfac, dtype=np.bool_)
        order = np.empty(nterm, dtype=np.int64)
        for p in range(b * BLOCK, min(m, (b + 1) * BLOCK)):
            for f in range(nfac):
                s = offsets[f]
                for k in range(d):
                    s -= normals[f, k] * points[p, k]
                through[f] = s <= tol
                dist[f] = offsets[f] if through[f] else s
            top = 0
            for t in range(nterm):
                r = 0
                for j in range(d):
                    if through[term_facets[t, j]]:
                        r += 1
                order[t] = r
                if r > top:
                    top = r
            total = 0.0
            for t in range(nterm):
                if order[t] == top:
                    w = term_det[t]
                    for j in range(d):
                        w /= dist[term_facets[t, j]]
                    out[p, term_vertex[t]] += w
                    total += w
            for v in range(nvert):
                out[p, v] /= total
    return out


@njit(cache=True)
def _quadratic(kq, s, x, y):
    """Coefficients of ``Q(t) = c0 + c1 t + c2 t^2`` of segment ``s`` at ``(x, y)``.

    ``Q(t) = det[(x, y, 1); H(t); H'(t)]`` with ``H`` the homogeneous segment;
    it is ``W(t)^2`` times the distance from ``(x, y)`` to the tangent line
    at ``p(t)`` times the tangent length, positive on the inner side.
    """
    c0 = x * kq[s, 0, 0] + y * kq[s, 0, 1] + kq[s, 0, 2]
    c1 = x * kq[s, 1, 0] + y * kq[s, 1, 1] + kq[s, 1, 2]
    c2 = x * kq[s, 2, 0] + y * kq[s, 2, 1] + kq[s, 2, 2]
    return c0, c1, c2


@njit(cache=True)
def _tangent_distance(hpow, s, t, q):
    """Signed distance to the tangent line at ``p(t)`` from ``Q(t) = q``.

    ``Q = W^2 (p' x (x - p))`` and ``W^2 p' = P' W - P W'`` for ``H = (P, W)``.
    """
    hx = hpow[s, 0, 0] + t * (hpow[s, 1, 0] + t * hpow[s, 2, 0])
    hy = hpow[s, 0, 1] + t * (hpow[s, 1, 1] + t * hpow[s, 2, 1])
    hw = hpow[s, 0, 2] + t * (hpow[s, 1, 2] + t * hpow[s, 2, 2])
    dx = hpow[s, 1, 0] + 2.0 * t * hpow[s, 2, 0]
    dy = hpow[s, 1, 1] + 2.0 * t * hpow[s, 2, 1]
    dw = hpow[s, 1, 2] + 2.0 * t * hpow[s, 2, 2]
    return q / np.hypot(dx * hw - hx * dw, dy * hw - hy * dw)


@njit(cache=True, parallel=True)
def curve_distance(points, hpow, kq):
    """Minimum over a closed convex curve of the signed tangent-line distance.

    Parameters
    ----------
    points : (m, 2) float64
    hpow : (S, 3, 3) float64
        Power coefficients ``A, B, C`` of each homogeneous segment
        ``H(t) = A + B t + C t^2 = (w x, w y, w)``, ``t in [0, 1]``.
    kq : (S, 3, 3) float64
        ``A x B, 2 A x C, B x C``: ``Q(t) = X . (k0 + k1 t + k2 t^2)``.

    Returns
    -------
    dist : (m,) float64
        Inside a convex curve the smallest tangent-line distance is the
        distance to the curve; a negative value means the point is outside.
    seg : (m,) int64
    tpar : (m,) float64
        Segment and parameter of the minimum (the foot point).

    Notes
    -----
    The minimum of the signed distance sits where ``Q`` is smallest up to a
    relative ``O(dist)`` shift, and ``Q`` is quadratic, so its minimiser over
    ``[0, 1]`` (vertex or an end) is taken in closed form.  ``Q`` and the
    distance have the same sign, so the outside test is exact.
    """
    m = points.shape[0]
    nseg = kq.shape[0]
    dist = np.empty(m)
    seg = np.empty(m, dtype=np.int64)
    tpar = np.empty(m)
    for p in prange(m):
        best = np.inf
        for s in range(nseg):
            c0, c1, c2 = _quadratic(kq, s, points[p, 0], points[p, 1])
            for c in range(3):
                if c == 0:
                    t = 0.0
                elif c == 1:
                    t = 1.0
                elif c2 > 0.0 and 0.0 < -0.5 * c1 / c2 < 1.0:
                    t = -0.5 * c1 / c2
                else:
                    continue
                sd = _tangent_distance(hpow, s, t, c0 + t * (c1 + t * c2))
                if sd < best:
                    best = sd
                    seg[p] = s
                    tpar[p] = t
        dist[p] = best
    return dist, seg, tpar


@njit(cache=True)
def _lagrange(t, nodes, bary, out):
    """Lagrange basis on ``nodes`` at ``t`` (barycentric form with weights ``bary``)."""
    num = nodes.shape[0]
    for k in range(num):
        if t == nodes[k]:
            for j in range(num):
                out[j] = 0.0
            out[k] = 1.0
            return
    total = 0.0
    for k in range(num):
        out[k] = bary[k] / (t - nodes[k])
        total += out[k]
    for k in range(num):
        out[k] /= total


@njit(cache=True)
def _grade(re, im, bp, nb):
    """Append breakpoints to ``bp[:nb]`` grading ``[0, 1]`` towards the pole ``re + i im``.

    Around the pole's foot ``c`` on ``[0, 1]`` the pieces are
    ``[c + h, c + 2 h]`` with ``h`` doubling from the pole's distance, so each
    piece is at least one length away from the pole and Gauss-Legendre
    converges geometrically on it.  A pole two half-lengths from ``[0, 1]``
    needs no grading.
    """
    c = min(max(re, 0.0), 1.0)
    gap = np.hypot(re - c, im)
    if gap >= 1.0:
        return nb
    if 0.0 < c < 1.0:
        bp[nb] = c
        nb += 1
    h = max(gap, _MIN_STEP)
    while h < 1.0:
        if c + h < 1.0:
            bp[nb] = c + h
            nb += 1
        if c - h > 0.0:
            bp[nb] = c - h
            nb += 1
        h *= 2.0
    return nb


@njit(cache=True)
def _breakpoints(c0, c1, c2, bp):
    """Sorted breakpoints of ``[0, 1]`` for ``1 / Q(t)^2``; returns their count.

    The integrand's only poles are the roots of ``Q``; the larger root of a
    real pair comes from the cancellation-free form ``q / c2``, the other
    from ``c0 / q``.
    """
    bp[0] = 0.0
    bp[1] = 1.0
    nb = 2
    disc = c1 * c1 - 4.0 * c2 * c0
    if c2 == 0.0:
        if c1 != 0.0:
            nb = _grade(-c0 / c1, 0.0, bp, nb)
    elif disc < 0.0:
        nb = _grade(-0.5 * c1 / c2, 0.5 * np.sqrt(-disc) / abs(c2), bp, nb)
    else:
        q = -0.5 * (c1 + np.copysign(np.sqrt(disc), c1))
        nb = _grade(q / c2, 0.0, bp, nb)
        if q != 0.0:
            nb = _grade(c0 / q, 0.0, bp, nb)
    bp[:nb].sort()
    return nb


@njit(cache=True, parallel=True)
def curve_moments(points, kq, dseg, nodes, bary, glx, glw, on_curve, seg, tpar):
    """Moments of the smooth weight (Eq. 10) against a Lagrange basis per segment.

    Parameters
    ----------
    points : (m, 2) float64
    kq : (S, 3, 3) float64
        As in ``curve_distance``.
    dseg : (S,) float64
        ``det[H, H', H'']`` per segment (constant for quadratics, > 0).
    nodes, bary : (M,) float64
        Interpolation nodes on ``[0, 1]`` and their barycentric weights.
    glx, glw : (n,) float64
        Gauss-Legendre rule on ``[-1, 1]``.
    on_curve : (m,) bool
    seg : (m,) int64
    tpar : (m,) float64
        For points on the curve, the segment and parameter of the foot point.

    Returns
    -------
    (m, S, M) float64
        ``mu[p, s, k] = int_0^1 L_k(t) dseg[s] / Q(t)^2 dt``.  The weight of
        Eq. 10 is ``w = W dseg / Q^2``, so for boundary data ``f`` the
        numerator of Eq. 7 is ``sum mu g`` with ``g = f W`` at the nodes and the
        normaliser of Eq. 9 is ``sum mu W``.  A point on the curve gets the
        limit ``b = delta(t - t*)`` (Eq. 6): ``mu[p, s*, :] = L(t*)``.
    """
    m = points.shape[0]
    nseg = kq.shape[0]
    num = nodes.shape[0]
    ngl = glx.shape[0]
    mu = np.zeros((m, nseg, num))
    nblocks = (m + BLOCK - 1) // BLOCK
    for b in prange(nblocks):
        bp = np.empty(_MAX_BREAKS)
        lk = np.empty(num)
        for p in range(b * BLOCK, min(m, (b + 1) * BLOCK)):
            if on_curve[p]:
                _lagrange(tpar[p], nodes, bary, mu[p, seg[p]])
                continue
            for s in range(nseg):
                c0, c1, c2 = _quadratic(kq, s, points[p, 0], points[p, 1])
                nb = _breakpoints(c0, c1, c2, bp)
                for j in range(nb - 1):
                    half = 0.5 * (bp[j + 1] - bp[j])
                    mid = 0.5 * (bp[j + 1] + bp[j])
                    for g in range(ngl):
                        t = mid + half * glx[g]
                        q = c0 + t * (c1 + t * c2)
                        wt = glw[g] * half * dseg[s] / (q * q)
                        _lagrange(t, nodes, bary, lk)
                        for k in range(num):
                            mu[p, s, k] += wt * lk[k]
    return mu
