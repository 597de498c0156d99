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


# Columns of the per-point scratch ``mom`` that cmv_point needs (callers
# allocate ``np.empty((n, MOM_COLS))``).
MOM_COLS = 10


def _gauss01(k):
    x, w = np.polynomial.legendre.leggauss(k)
    return 0.5 * (x + 1.0), 0.5 * w


GL10_X, GL10_W = _gauss01(10)
GL8_X, GL8_W = _gauss01(8)
GL6_X, GL6_W = _gauss01(6)


@njit(cache=True, error_model="numpy", inline="always")
def _edge_moments(s0, s1, w, r0, r1, i0, i1):
    """Return ``K0, K1, K2`` (sigma moments) and ``T1, T2, T3`` (t moments).

    ``T_k = omega * int t^k / r^5 dsigma`` with ``t = (sigma - s0) / L``;
    ``T0 = K0``.  ``r0, r1`` are the distances to the edge's ends and
    ``i0, i1`` their inverses.  Requires the point not to lie on the closed
    segment.
    """
    L = s1 - s0
    w2 = w * w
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


@njit(cache=True, error_model="numpy", inline="always")
def _boundary(n, i, t, L, a, bm, bp, p):
    """Coordinates of a point on edge i at parameter t: the edge's cubic Hermite."""
    j = i + 1 if i + 1 < n else 0
    t2 = t * t
    t3 = t2 * t
    a[p, i] = 1.0 - 3.0 * t2 + 2.0 * t3
    a[p, j] = 3.0 * t2 - 2.0 * t3
    bp[p, i] = L * (t - 2.0 * t2 + t3)
    # f-_{j} is the derivative towards vertex i, i.e. minus d/ds at s = L.
    bm[p, j] = L * (t2 - t3)


@njit(cache=True, error_model="numpy", inline="always")
def _first_row_inverse(A00, A01, A02, A11, A12, A22):
    """First row of the inverse of the symmetric 3x3 matrix A (= solution of A r = e0).

    A is scaled to unit diagonal first (near an edge its entries differ by
    many orders of magnitude while the scaled matrix stays well conditioned),
    then solved by Gaussian elimination with partial pivoting: far outside,
    where A is nearly singular, Cramer's rule lost 100x more accuracy.
    Rows are tuples so nothing is allocated per point.
    """
    d0 = 1.0 / np.sqrt(abs(A00))
    d1 = 1.0 / np.sqrt(abs(A11))
    d2 = 1.0 / np.sqrt(abs(A22))
    B01 = A01 * d0 * d1
    B02 = A02 * d0 * d2
    B12 = A12 * d1 * d2
    r0 = (A00 * d0 * d0, B01, B02, d0)
    r1 = (B01, A11 * d1 * d1, B12, 0.0)
    r2 = (B02, B12, A22 * d2 * d2, 0.0)
    if abs(r1[0]) > abs(r0[0]):
        r0, r1 = r1, r0
    if abs(r2[0]) > abs(r0[0]):
        r0, r2 = r2, r0
    f = r1[0] / r0[0]
    r1 = (0.0, r1[1] - f * r0[1], r1[2] - f * r0[2], r1[3] - f * r0[3])
    f = r2[0] / r0[0]
    r2 = (0.0, r2[1] - f * r0[1], r2[2] - f * r0[2], r2[3] - f * r0[3])
    if abs(r2[1]) > abs(r1[1]):
        r1, r2 = r2, r1
    f = r2[1] / r1[1]
    y2 = (r2[3] - f * r1[3]) / (r2[2] - f * r1[2])
    y1 = (r1[3] - r1[2] * y2) / r1[1]
    y0 = (r0[3] - r0[1] * y1 - r0[2] * y2) / r0[0]
    return y0 * d0, y1 * d1, y2 * d2


@njit(cache=True, error_model="numpy")
def cmv_point(poly, tau, nrm, elen, vx, vy, ux, uy, mom, a, bm, bp, cm, cp, p):
    """CMV coordinates of one point into row ``p`` of ``a, bm, bp, cm, cp`` (each ``(m, n)``).

    ``tau``/``nrm`` are unit edge directions and outward normals, ``elen`` the
    edge lengths; ``ux, uy, mom`` are scratch of shapes (n,), (n,), (n, MOM_COLS).
    """
    n = poly.shape[0]
    for i in range(n):
        a[p, i] = 0.0
        bm[p, i] = 0.0
        bp[p, i] = 0.0
        cm[p, i] = 0.0
        cp[p, i] = 0.0
    R = _local_frame(poly, vx, vy, ux, uy)
    rad = mom[:, 7]
    irad = mom[:, 8]
    for i in range(n):
        rad[i] = np.sqrt(ux[i] * ux[i] + uy[i] * uy[i])
        irad[i] = 1.0 / rad[i]
    A00 = 0.0
    A01 = 0.0
    A02 = 0.0
    A11 = 0.0
    A12 = 0.0
    A22 = 0.0
    snap2 = SNAP * SNAP
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        tx = tau[i, 0]
        ty = tau[i, 1]
        nx = nrm[i, 0]
        ny = nrm[i, 1]
        s0 = ux[i] * tx + uy[i] * ty
        s1 = ux[j] * tx + uy[j] * ty
        d0 = rad[i] * rad[i]
        d1 = rad[j] * rad[j]
        # omega from the nearer end: it is then exact to that end's rounding.
        if d0 <= d1:
            w = ux[i] * nx + uy[i] * ny
        else:
            w = ux[j] * nx + uy[j] * ny
        if d0 <= snap2:
            a[p, i] = 1.0
            return
        if d1 <= snap2:
            a[p, j] = 1.0
            return
        if abs(w) <= SNAP and s0 < 0.0 < s1:
            _boundary(n, i, -s0 / (s1 - s0), elen[i], a, bm, bp, p)
            return
        # Moments are taken from the end nearer the point: near a vertex the
        # edge basis functions vanishing there are then polynomials without
        # constant terms in t, instead of differences of huge nearly equal
        # moments.  Walking the edge backwards flips tau and sigma; omega and
        # the measure stay.
        if d1 < d0:
            tx = -tx
            ty = -ty
            s0, s1 = -s1, -s0
            K0, K1, K2, T1, T2, T3 = _edge_moments(s0, s1, w, rad[j], rad[i], irad[j], irad[i])
            mom[i, 9] = 1.0
        else:
            K0, K1, K2, T1, T2, T3 = _edge_moments(s0, s1, w, rad[i], rad[j], irad[i], irad[j])
            mom[i, 9] = 0.0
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
        j = i + 1 if i + 1 < n else 0
        s0 = mom[i, 0]
        L = mom[i, 1]
        w = mom[i, 2]
        T0 = mom[i, 3]
        T1 = mom[i, 4]
        T2 = mom[i, 5]
        T3 = mom[i, 6]
        rev = mom[i, 9] != 0.0
        rt = rx * tau[i, 0] + ry * tau[i, 1]
        if rev:
            rt = -rt
        rn = rx * nrm[i, 0] + ry * nrm[i, 1]
        # Coefficient of a datum = int (l0 + l1 t) G(t) - 3 rho0 F(t) dmu,
        # F its edge profile, G = 3F - (sigma / L) dF/dt - omega h.
        l0 = 3.0 * rho0 + rn * w + rt * s0
        l1 = rt * L
        r3 = 3.0 * rho0
        be = s0 / L
        # int t^k (l0 + l1 t) dmu for the G part, int t^k dmu for the F part.
        P0 = l0 * T0 + l1 * T1
        P1 = l0 * T1 + l1 * T2
        P2 = l0 * T2 + l1 * T3
        F0 = r3 * T0
        F1 = r3 * T1
        F2 = r3 * T2
        F3 = r3 * T3
        # Value, derivative (along the walk) and normal derivative at the
        # start (s) and end (e) of the walk.
        vs = 3.0 * P0 + 6.0 * be * P1 - (3.0 + 6.0 * be) * P2 - F0 + 3.0 * F2 - 2.0 * F3
        ve = -6.0 * be * P1 + (3.0 + 6.0 * be) * P2 - 3.0 * F2 + 2.0 * F3
        ds = L * (-be * P0 + (2.0 + 4.0 * be) * P1 - (2.0 + 3.0 * be) * P2 - F1 + 2.0 * F2 - F3)
        de = L * (-2.0 * be * P1 + (1.0 + 3.0 * be) * P2 - F2 + F3)
        hs = -w * (P0 - P1)
        he = -w * P1
        if rev:
            # Walking j -> i: the derivative at j towards i is f-_j, the one at
            # i towards j is f+_i; the normal data swap the same way.
            a[p, j] += vs
            a[p, i] += ve
            bm[p, j] += ds
            bp[p, i] += de
            cm[p, j] += hs
            cp[p, i] += he
        else:
            a[p, i] += vs
            a[p, j] += ve
            bp[p, i] += ds
            bm[p, j] += de
            cp[p, i] += hs
            cm[p, j] += he
    # Derivative data carry a length unit: undo the per-point scaling by R.
    for i in range(n):
        bm[p, i] *= R
        bp[p, i] *= R
        cm[p, i] *= R
        cp[p, i] *= R


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy", parallel=True)
def cmv_coordinates_kernel(poly, pts, a, bm, bp, cm, cp):
    n = poly.shape[0]
    m = pts.shape[0]
    tau, nrm, elen = edge_frames(poly)
    nblocks = (m + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        ux = np.empty(n)
        uy = np.empty(n)
        mom = np.empty((n, MOM_COLS))
        for p in range(blk * BLOCK, min(m, (blk + 1) * BLOCK)):
            cmv_point(poly, tau, nrm, elen, pts[p, 0], pts[p, 1], ux, uy, mom, a, bm, bp, cm, cp, p)


@njit(cache=True, error_model="numpy", inline="always")
def node_weights_from_coords(n, tau, nrm, c, out, p):
    """Fold coordinates ``c = (a, bm, bp, cm, cp)`` (each ``(1, n)``) into ``out[p]``.

    ``out[p, i]`` are the weights of (value, d/dx, d/dy) of vertex i.  With one
    gradient g_i per vertex: f+_i = g.tau_i, f-_i = -g.tau_{i-1}, h+_i = g.n_i,
    h-_i = g.n_{i-1}.
    """
    for i in range(n):
        h = i - 1 if i > 0 else n - 1
        out[p, i, 0] = c[0, 0, i]
        for d in range(2):
            out[p, i, 1 + d] = (c[2, 0, i] * tau[i, d] - c[1, 0, i] * tau[h, d]
                                + c[4, 0, i] * nrm[i, d] + c[3, 0, i] * nrm[h, d])


@njit(cache=True, error_model="numpy", parallel=True)
def cmv_node_weights_kernel(poly, pts, out):
    """``out[p, i, :]`` = weights of (f_i, df/dx_i, df/dy_i) at point p."""
    n = poly.shape[0]
    m = pts.shape[0]
    tau, nrm, elen = edge_frames(poly)
    nblocks = (m + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        ux = np.empty(n)
        uy = np.empty(n)
        mom = np.empty((n, MOM_COLS))
        c = np.empty((5, 1, n))
        for p in range(blk * BLOCK, min(m, (blk + 1) * BLOCK)):
            cmv_point(poly, tau, nrm, elen, pts[p, 0], pts[p, 1], ux, uy, mom, c[0], c[1], c[2], c[3], c[4], 0)
            node_weights_from_coords(n, tau, nrm, c, out, p)
