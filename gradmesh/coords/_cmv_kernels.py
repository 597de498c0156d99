"""Numba kernels for cubic mean value (CMV) coordinates.

Derivation (ours, checked against quadrature of the paper's Eq. 6 in the
tests; Appendix D of the paper is not used).  For a point v and a
counter-clockwise polygon, write each edge in its own frame:
``u = p - v = sigma * tau + omega * n`` with ``tau`` the unit edge direction,
``n`` the outward normal, ``omega`` the (constant) signed distance of v to the
edge's line (positive on the inner side) and ``sigma`` running from ``s0`` to
``s1 = s0 + L``.  The measure of Eq. 6 becomes

    dC / |u|^3 = omega / r^5 dsigma,     r^2 = sigma^2 + omega^2,

so every entry of A and b is an integral of a polynomial in sigma against
``omega / r^5``.  The cubic terms of the data cancel in ``3 f - g.u`` (Euler's
identity ``3 f - sigma f'`` kills ``sigma^3``), so only the moments

    K_j = omega * int sigma^j / r^5 dsigma,   j = 0..3

are needed.  In terms of ``s = sigma / r`` and ``c = |omega| / r`` they are
differences of rational functions whose cancelling parts we factor out
analytically (see ``_edge_moments``); every K_j is then computed without
subtracting nearly equal numbers and without dividing by omega, so points on
an edge's line, near edges and near vertices are all accurate.  When the point
is far from the edge relative to its length the moments in the edge parameter
t suffer from cancellation in any closed form, but the integrand is analytic
there, and Gauss-Legendre quadrature converges geometrically; we switch to it
beyond ``FAR`` edge lengths.

The 3x3 system ``A x = b`` is solved once per point for the first row of
``A^{-1}`` (A is symmetric) after symmetric diagonal scaling, which removes
the very different magnitudes of its entries near an edge.
"""

import numpy as np
from numba import njit, prange

from ._polygon_kernels import BLOCK, SNAP, _local_frame

# Beyond FAR edge lengths from the segment, moments come from Gauss-Legendre
# quadrature: 10 nodes up to FAR8, 8 up to FAR6, 6 beyond.  Measured against
# 30-digit quadrature (tests/test_cmv_kernels.py): the closed form's relative
# error grows from 1e-15 at d = L to 1.3e-13 at d = 3L, while 10-node
# quadrature is at 8e-15 by d = 3L, 8 nodes at 1.3e-15 by 6L, 6 nodes at
# 5e-15 by 16L.
FAR = 3.0
FAR8 = 6.0
FAR6 = 16.0


def _gauss01(k):
    x, w = np.polynomial.legendre.leggauss(k)
    return 0.5 * (x + 1.0), 0.5 * w


GL10_X, GL10_W = _gauss01(10)
GL8_X, GL8_W = _gauss01(8)
GL6_X, GL6_W = _gauss01(6)


@njit(cache=True, inline="always")
def _edge_moments(s0, s1, w):
    """Return ``K0, K1, K2`` (sigma moments) and ``T1, T2, T3`` (t moments).

    ``T_k = omega * int t^k / r^5 dsigma`` with ``t = (sigma - s0) / L``;
    ``T0 = K0``.  Requires the point not to lie on the closed segment.
    """
    L = s1 - s0
    w2 = w * w
    r0 = np.sqrt(s0 * s0 + w2)
    r1 = np.sqrt(s1 * s1 + w2)
    same = s0 * s1 > 0.0
    dseg = min(r0, r1) if same else abs(w)
    if dseg > FAR * L:
        if dseg > FAR6 * L:
            gx, gw = GL6_X, GL6_W
        elif dseg > FAR8 * L:
            gx, gw = GL8_X, GL8_W
        else:
            gx, gw = GL10_X, GL10_W
        K0 = 0.0
        K1 = 0.0
        K2 = 0.0
        T1 = 0.0
        T2 = 0.0
        T3 = 0.0
        for q in range(gx.shape[0]):
            t = gx[q]
            s = s0 + L * t
            rr = s * s + w2
            wq = gw[q] * L * w / (rr * rr * np.sqrt(rr))
            K0 += wq
            K1 += wq * s
            K2 += wq * s * s
            T1 += wq * t
            T2 += wq * t * t
            T3 += wq * t * t * t
        return K0, K1, K2, T1, T2, T3
    i0 = 1.0 / r0
    i1 = 1.0 / r1
    sa = s0 * i0
    sb = s1 * i1
    if same:
        # (sb - sa) / w^2 and (1 - sa sb) / w^2 without cancellation.
        ds = L * (s1 + s0) / ((s1 * r0 + s0 * r1) * r0 * r1)
        om = 0.5 * (i0 * i0 + i1 * i1 + w2 * ds * ds)
    else:
        # The foot of the perpendicular is inside the edge: w != 0 here and
        # sa <= 0 <= sb, so the plain forms do not cancel.
        iw2 = 1.0 / w2
        ds = (sb - sa) * iw2
        om = (1.0 - sa * sb) * iw2
    K0 = w * ds * (i0 * i0 + i1 * i1 + om) / 3.0
    K2 = w * ds * (sa * sa + sa * sb + sb * sb) / 3.0
    dr = L * (s1 + s0) / (r0 + r1)
    ii = i0 * i1
    K1 = w * dr * (r1 * r1 + r0 * r1 + r0 * r0) * ii * ii * ii / 3.0
    cd = abs(w) * dr * ii
    sq = sa * sa + sb * sb
    K3 = w * dr * ii * (sq + 0.5 * (sq + cd * cd)) / 3.0
    iL = 1.0 / L
    b = s0
    T1 = (K1 - b * K0) * iL
    T2 = (K2 - 2.0 * b * K1 + b * b * K0) * iL * iL
    T3 = (K3 - 3.0 * b * K2 + 3.0 * b * b * K1 - b * b * b * K0) * iL * iL * iL
    return K0, K1, K2, T1, T2, T3


@njit(cache=True, inline="always")
def _coef(T0, T1, T2, T3, l0, l1, r3, g0, g1, g2, f0, f1, f2, f3):
    """``int (l0 + l1 t) G(t) - r3 F(t)`` against the moments, G quadratic, F cubic."""
    return (T0 * (l0 * g0 - r3 * f0) + T1 * (l0 * g1 + l1 * g0 - r3 * f1)
            + T2 * (l0 * g2 + l1 * g1 - r3 * f2) + T3 * (l1 * g2 - r3 * f3))


@njit(cache=True, inline="always")
def _boundary(n, i, t, L, a, bm, bp, cm, cp):
    """Coordinates of a point on edge i at parameter t: the edge's cubic Hermite."""
    j = (i + 1) % n
    t2 = t * t
    t3 = t2 * t
    a[i] = 1.0 - 3.0 * t2 + 2.0 * t3
    a[j] = 3.0 * t2 - 2.0 * t3
    bp[i] = L * (t - 2.0 * t2 + t3)
    # f-_{j} is the derivative towards vertex i, i.e. minus d/ds at s = L.
    bm[j] = L * (t2 - t3)


@njit(cache=True, inline="always")
def _first_row_inverse(A00, A01, A02, A11, A12, A22):
    """First row of the inverse of the symmetric 3x3 matrix A (= solution of A r = e0).

    A is scaled to unit diagonal first (near an edge its entries differ by
    many orders of magnitude while the scaled matrix stays well conditioned),
    then solved by Gaussian elimination with partial pivoting, which far
    outside, where A is nearly singular, loses far less than Cramer's rule.
    """
    d0 = 1.0 / np.sqrt(abs(A00))
    d1 = 1.0 / np.sqrt(abs(A11))
    d2 = 1.0 / np.sqrt(abs(A22))
    M = np.empty((3, 4))
    M[0, 0] = A00 * d0 * d0
    M[0, 1] = A01 * d0 * d1
    M[0, 2] = A02 * d0 * d2
    M[1, 1] = A11 * d1 * d1
    M[1, 2] = A12 * d1 * d2
    M[2, 2] = A22 * d2 * d2
    M[1, 0] = M[0, 1]
    M[2, 0] = M[0, 2]
    M[2, 1] = M[1, 2]
    M[0, 3] = d0
    M[1, 3] = 0.0
    M[2, 3] = 0.0
    for k in range(3):
        piv = k
        for r in range(k + 1, 3):
            if abs(M[r, k]) > abs(M[piv, k]):
                piv = r
        if piv != k:
            for c in range(k, 4):
                tmp = M[k, c]
                M[k, c] = M[piv, c]
                M[piv, c] = tmp
        for r in range(k + 1, 3):
            f = M[r, k] / M[k, k]
            for c in range(k + 1, 4):
                M[r, c] -= f * M[k, c]
    y2 = M[2, 3] / M[2, 2]
    y1 = (M[1, 3] - M[1, 2] * y2) / M[1, 1]
    y0 = (M[0, 3] - M[0, 1] * y1 - M[0, 2] * y2) / M[0, 0]
    return y0 * d0, y1 * d1, y2 * d2


@njit(cache=True)
def cmv_point(poly, tau, nrm, elen, vx, vy, ux, uy, mom, a, bm, bp, cm, cp):
    """CMV coordinates of one point into ``a, bm, bp, cm, cp`` (each ``(n,)``).

    ``tau``/``nrm`` are unit edge directions and outward normals, ``elen`` the
    edge lengths; ``ux, uy, mom`` are scratch of sizes n, n, (n, 7).
    """
    n = poly.shape[0]
    for i in range(n):
        a[i] = 0.0
        bm[i] = 0.0
        bp[i] = 0.0
        cm[i] = 0.0
        cp[i] = 0.0
    R = _local_frame(poly, vx, vy, ux, uy)
    A00 = 0.0
    A01 = 0.0
    A02 = 0.0
    A11 = 0.0
    A12 = 0.0
    A22 = 0.0
    snap2 = SNAP * SNAP
    for i in range(n):
        j = (i + 1) % n
        tx = tau[i, 0]
        ty = tau[i, 1]
        nx = nrm[i, 0]
        ny = nrm[i, 1]
        s0 = ux[i] * tx + uy[i] * ty
        s1 = ux[j] * tx + uy[j] * ty
        d0 = ux[i] * ux[i] + uy[i] * uy[i]
        d1 = ux[j] * ux[j] + uy[j] * uy[j]
        # omega from the nearer end: it is then exact to that end's rounding.
        if d0 <= d1:
            w = ux[i] * nx + uy[i] * ny
        else:
            w = ux[j] * nx + uy[j] * ny
        if d0 <= snap2:
            a[i] = 1.0
            return
        if d1 <= snap2:
            a[j] = 1.0
            return
        if abs(w) <= SNAP and s0 < 0.0 < s1:
            _boundary(n, i, -s0 / (s1 - s0), elen[i], a, bm, bp, cm, cp)
            return
        K0, K1, K2, T1, T2, T3 = _edge_moments(s0, s1, w)
        mom[i, 0] = s0
        mom[i, 1] = s1 - s0
        mom[i, 2] = w
        mom[i, 3] = K0
        mom[i, 4] = T1
        mom[i, 5] = T2
        mom[i, 6] = T3
        # int u dmu and int u u^T dmu in the global frame.
        ux_ = tx * K1 + w * nx * K0
        uy_ = ty * K1 + w * ny * K0
        wK1 = w * K1
        w2K0 = w * w * K0
        A00 += 6.0 * K0
        A01 += 3.0 * ux_
        A02 += 3.0 * uy_
        A11 += 2.0 * (tx * tx * K2 + 2.0 * tx * nx * wK1 + nx * nx * w2K0)
        A12 += 2.0 * (tx * ty * K2 + (tx * ny + ty * nx) * wK1 + nx * ny * w2K0)
        A22 += 2.0 * (ty * ty * K2 + 2.0 * ty * ny * wK1 + ny * ny * w2K0)
    rho0, rx, ry = _first_row_inverse(A00, A01, A02, A11, A12, A22)
    for i in range(n):
        j = (i + 1) % n
        s0 = mom[i, 0]
        L = mom[i, 1]
        w = mom[i, 2]
        T0 = mom[i, 3]
        T1 = mom[i, 4]
        T2 = mom[i, 5]
        T3 = mom[i, 6]
        rt = rx * tau[i, 0] + ry * tau[i, 1]
        rn = rx * nrm[i, 0] + ry * nrm[i, 1]
        # Coefficient of a datum = int (l0 + l1 t) G(t) - 3 rho0 F(t) dmu,
        # F its edge profile, G = 3F - (sigma / L) dF/dt - omega h.
        l0 = 3.0 * rho0 + rn * w + rt * s0
        l1 = rt * L
        r3 = 3.0 * rho0
        be = s0 / L
        a[i] += _coef(T0, T1, T2, T3, l0, l1, r3,
                      3.0, 6.0 * be, -(3.0 + 6.0 * be), 1.0, 0.0, -3.0, 2.0)
        a[j] += _coef(T0, T1, T2, T3, l0, l1, r3,
                      0.0, -6.0 * be, 3.0 + 6.0 * be, 0.0, 0.0, 3.0, -2.0)
        bp[i] += L * _coef(T0, T1, T2, T3, l0, l1, r3,
                           -be, 2.0 + 4.0 * be, -(2.0 + 3.0 * be), 0.0, 1.0, -2.0, 1.0)
        bm[j] += L * _coef(T0, T1, T2, T3, l0, l1, r3,
                           0.0, -2.0 * be, 1.0 + 3.0 * be, 0.0, 0.0, 1.0, -1.0)
        cp[i] += -w * _coef(T0, T1, T2, T3, l0, l1, r3,
                            1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        cm[j] += -w * _coef(T0, T1, T2, T3, l0, l1, r3,
                            0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # Derivative data carry a length unit: undo the per-point scaling by R.
    for i in range(n):
        bm[i] *= R
        bp[i] *= R
        cm[i] *= R
        cp[i] *= R


@njit(cache=True)
def edge_frames(poly):
    """Unit directions, outward normals (CCW polygon) and lengths of the edges."""
    n = poly.shape[0]
    tau = np.empty((n, 2))
    nrm = np.empty((n, 2))
    elen = np.empty(n)
    for i in range(n):
        j = (i + 1) % n
        ex = poly[j, 0] - poly[i, 0]
        ey = poly[j, 1] - poly[i, 1]
        L = np.sqrt(ex * ex + ey * ey)
        elen[i] = L
        tau[i, 0] = ex / L
        tau[i, 1] = ey / L
        nrm[i, 0] = ey / L
        nrm[i, 1] = -ex / L
    return tau, nrm, elen


@njit(cache=True, parallel=True)
def cmv_coordinates_kernel(poly, pts, a, bm, bp, cm, cp):
    n = poly.shape[0]
    m = pts.shape[0]
    tau, nrm, elen = edge_frames(poly)
    nblocks = (m + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        ux = np.empty(n)
        uy = np.empty(n)
        mom = np.empty((n, 7))
        for p in range(blk * BLOCK, min(m, (blk + 1) * BLOCK)):
            cmv_point(poly, tau, nrm, elen, pts[p, 0], pts[p, 1], ux, uy, mom,
                      a[p], bm[p], bp[p], cm[p], cp[p])


@njit(cache=True, inline="always")
def node_weights_from_coords(n, tau, nrm, a, bm, bp, cm, cp, out):
    """Fold the five coordinate rows into weights of (value, d/dx, d/dy) per vertex.

    With one gradient g_i per vertex: f+_i = g.tau_i, f-_i = -g.tau_{i-1},
    h+_i = g.n_i, h-_i = g.n_{i-1}.
    """
    for i in range(n):
        h = (i - 1) % n
        out[i, 0] = a[i]
        out[i, 1] = bp[i] * tau[i, 0] - bm[i] * tau[h, 0] + cp[i] * nrm[i, 0] + cm[i] * nrm[h, 0]
        out[i, 2] = bp[i] * tau[i, 1] - bm[i] * tau[h, 1] + cp[i] * nrm[i, 1] + cm[i] * nrm[h, 1]


@njit(cache=True, parallel=True)
def cmv_node_weights_kernel(poly, pts, out):
    """``out[p, i, :]`` = weights of (f_i, df/dx_i, df/dy_i) at point p."""
    n = poly.shape[0]
    m = pts.shape[0]
    tau, nrm, elen = edge_frames(poly)
    nblocks = (m + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        ux = np.empty(n)
        uy = np.empty(n)
        mom = np.empty((n, 7))
        a = np.empty(n)
        bm = np.empty(n)
        bp = np.empty(n)
        cm = np.empty(n)
        cp = np.empty(n)
        for p in range(blk * BLOCK, min(m, (blk + 1) * BLOCK)):
            cmv_point(poly, tau, nrm, elen, pts[p, 0], pts[p, 1], ux, uy, mom, a, bm, bp, cm, cp)
            node_weights_from_coords(n, tau, nrm, a, bm, bp, cm, cp, out[p])
