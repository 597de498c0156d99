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

Two implementations of the same arithmetic:

* ``cmv_point`` evaluates one point (scalar code, for callers whose points
  come one at a time).
* The batched path (``cmv_coordinates_block``, ``cmv_node_weights_block``,
  and the threaded ``cmv_coordinates_kernel`` / ``cmv_node_weights_kernel``
  built on them) evaluates many points of one polygon ``BATCH`` at a time,
  one SIMD lane per point, and is 3-5x faster per point.  It performs the
  same floating-point operations in the same order as ``cmv_point``, so its
  results are bit-identical; points snapped to the boundary go through
  ``cmv_point`` itself.  See the notes above ``BATCH`` for how it is built.

Batch API for callers with many points of one polygon (e.g. the pixels of a
face), given ``tau, nrm, elen = edge_frames(poly)``:

``cmv_node_weights_block(poly, tau, nrm, elen, xs, ys, out)``
    ``out[p, i] = (w_f, w_x, w_y)`` for the point ``(xs[p], ys[p])``: the
    weights of vertex i's value and gradient (what ``cmv_point`` followed by
    ``node_weights_from_coords`` gives).  ``xs, ys`` 1-D float64 of length m
    (any strides), ``out`` ``(>= m, n, 3)``.
``cmv_coordinates_block(poly, tau, nrm, elen, xs, ys, a, bm, bp, cm, cp)``
    The five coordinates into row p of each ``(>= m, n)`` output.

Both are single-threaded (call them from a ``prange`` over independent
blocks, faces or rows) and allocate their work arrays once per call (about
a microsecond), so they pay off from a few dozen points per call; pass
whole faces or scanline spans, not single points.
"""

import numpy as np
from numba import njit, prange

from ._polygon_kernels import SNAP, _local_frame, prange_chunk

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


@njit(cache=True, error_model="numpy", inline="always")
def _edge_coefficients(rho0, rt, rn, w, s0, L, T0, T1, T2, T3):
    """One edge's share of the coordinates of its six data.

    ``rho0, rt, rn``: first row of A^{-1} in the edge frame (rt along the
    walk); ``s0, L, w``: the walk's start, length and omega; ``T_k`` its t
    moments.  The coefficient of a datum is
    ``int (l0 + l1 t) G(t) - 3 rho0 F(t) dmu`` with F its edge profile and
    G = 3F - (sigma / L) dF/dt - omega h.  Returns the value, derivative
    (along the walk) and normal-derivative coefficients at the start (s) and
    end (e) of the walk: ``vs, ve, ds, de, hs, he``.
    """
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
    vs = 3.0 * P0 + 6.0 * be * P1 - (3.0 + 6.0 * be) * P2 - F0 + 3.0 * F2 - 2.0 * F3
    ve = -6.0 * be * P1 + (3.0 + 6.0 * be) * P2 - 3.0 * F2 + 2.0 * F3
    ds = L * (-be * P0 + (2.0 + 4.0 * be) * P1 - (2.0 + 3.0 * be) * P2 - F1 + 2.0 * F2 - F3)
    de = L * (-2.0 * be * P1 + (1.0 + 3.0 * be) * P2 - F2 + F3)
    hs = -w * (P0 - P1)
    he = -w * P1
    return vs, ve, ds, de, hs, he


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
        vs, ve, ds, de, hs, he = _edge_coefficients(rho0, rt, rn, w, s0, L, T0, T1, T2, T3)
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
        j = i + 1 if i + 1 < n else 0
        ex = poly[j, 0] - poly[i, 0]
        ey = poly[j, 1] - poly[i, 1]
        L = np.sqrt(ex * ex + ey * ey)
        elen[i] = L
        tau[i, 0] = ex / L
        tau[i, 1] = ey / L
        nrm[i, 0] = ey / L
        nrm[i, 1] = -ex / L
    return tau, nrm, elen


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


# --------------------------------------------------------------------------
# Batched path: BATCH points of one polygon at a time.
#
# Every quantity of cmv_point gets one lane per point (structure of arrays,
# last axis = lane); each step is a loop over the lanes with the branches of
# cmv_point / _edge_moments / _first_row_inverse written as selects, so LLVM
# vectorizes the square roots and divisions across points.  The arithmetic is
# the same, operation for operation and in the same order, so the results
# are bit-identical to cmv_point.  Rare cases leave the vector path:
#   * an edge far from the point (Gauss-Legendre regime): only when some lane
#     of the batch needs it, that edge's moments are recomputed for all lanes
#     at once (_gl_lanes) if at least GL_LANES lanes need the same rule, else
#     lane by lane with _edge_moments;
#   * a point within SNAP of a vertex or an edge (boundary data): the lane is
#     flagged (G[_GBAD] != 0) and the point is evaluated by cmv_point itself.
#
# How to keep it fast (each point measured; getting one wrong silently runs
# the scalar fallback loops LLVM keeps next to the vector ones, or adds
# overhead, with the same results):
#   * The lane loops run over all BATCH lanes (a compile-time trip count; a
#     short final batch is padded with copies of its first point).
#   * The work arrays G, V, M, D are separate allocations (_batch_arrays),
#     and the functions with lane loops (_cmv_batch, _gl_lanes) start with
#     _check_work: after that test LLVM knows their inner shapes as
#     constants, so all rows of one array form one pointer group with
#     constant offsets and the few runtime alias checks pass.  Without the
#     test (shapes unknown), or with reshaped views of one buffer, the checks
#     fail at run time or are too many to vectorize: 2-2.5x slower.
#   * One call of _cmv_batch per batch, its steps inlined: every array passed
#     to a compiled function costs two atomic reference-count updates, which
#     with a call per step and edge took 20% of the time.  No small helpers
#     taking arrays in the per-point loops either (same cost per point).
#   * Branches are written as calls of _sel and the big pieces (the batch,
#     the Gauss-Legendre fallbacks) are separate functions compiled once:
#     numba's type inference is superlinear in function size and inlining
#     everything into one kernel took ~4x longer to compile.
#   * The divisions dominate the run time; do not trade them for
#     multiplications by reciprocals (1/3, 1/L, ...): the results would no
#     longer be bit-identical, and the 3x3 solve amplifies such last-bit
#     changes far beyond 1e-14 (up to 1e-9 near vertices and 1e-5 outside a
#     thin rectangle, measured on the formulation before the nearer-end walk).

BATCH = 32
# A Gauss-Legendre rule needed by at least this many lanes of a batch is
# evaluated for all lanes at once.
GL_LANES = 8
# Per-lane rows of G: point, R, 1/R, boundary flag, A (6), first row of A^-1.
_GX, _GY, _GR, _GIR, _GBAD, _GA, _GS = 0, 1, 2, 3, 4, 5, 11
_NG = 14
# Rows per vertex of V (ux, uy, |u|, 1/|u|); per edge of M (s0, L, w, K0,
# K1, K2, T1, T2, T3, s1 in the direction of the walk, the Gauss-Legendre
# rule (0 = closed form), 1 if the edge is walked backwards); per edge of D
# (the edge's contributions to a_i, a_j, bp_i, bm_j, cp_i, cm_j, j = i + 1,
# before the scaling by R; also Gauss-Legendre scratch).
_NV, _NM, _ND = 4, 12, 6


@njit(cache=True, error_model="numpy", inline="always")
def _batch_arrays(n):
    """Work arrays ``G, V, M, D`` of the batch steps for an n-gon."""
    return (np.empty((_NG, BATCH)), np.empty((n, _NV, BATCH)), np.empty((n, _NM, BATCH)),
            np.empty((n, _ND, BATCH)))


@njit(cache=True, error_model="numpy", inline="always")
def _check_work(n, G, V, M, D):
    """Raise unless the work arrays have the shapes of _batch_arrays(n).

    Besides catching misuse, this tells LLVM the shapes (see the notes above);
    inlined, it must sit in the function that runs the lane loops.
    """
    if (G.shape[0] != _NG or G.shape[1] != BATCH or V.shape[0] != n or V.shape[1] != _NV
            or V.shape[2] != BATCH or M.shape[0] != n or M.shape[1] != _NM or M.shape[2] != BATCH
            or D.shape[0] != n or D.shape[1] != _ND or D.shape[2] != BATCH):
        raise ValueError("CMV batch work arrays of the wrong shape")


@njit(cache=True, error_model="numpy")
def _sel(c, a, b):
    """``a if c else b`` as a call, to keep the numba IR of the batch small
    (compile time); LLVM inlines it back into a select."""
    return a if c else b


@njit(cache=True, error_model="numpy")
def _edge_moments_call(s0, s1, w, r0, r1, i0, i1):
    """``_edge_moments`` as a call rather than inlined (compile time)."""
    return _edge_moments(s0, s1, w, r0, r1, i0, i1)


@njit(cache=True, error_model="numpy", inline="always")
def _batch_frame(poly, xs, ys, off, cnt, G, V, M, D):
    """Load the lanes' points and set up _local_frame, |u| and 1/|u|; clear R, flags, A."""
    n = poly.shape[0]
    B = BATCH
    for q in range(cnt):
        G[_GX, q] = xs[off + q]
        G[_GY, q] = ys[off + q]
    for q in range(cnt, B):
        G[_GX, q] = xs[off]
        G[_GY, q] = ys[off]
    for r in range(_GR, _GS):
        for q in range(B):
            G[r, q] = 0.0
    # _local_frame: centred on the point, scaled by the farthest vertex.
    for i in range(n):
        px = poly[i, 0]
        py = poly[i, 1]
        for q in range(B):
            dx = px - G[_GX, q]
            dy = py - G[_GY, q]
            V[i, 0, q] = dx
            V[i, 1, q] = dy
            d2 = dx * dx + dy * dy
            G[_GR, q] = _sel(d2 > G[_GR, q], d2, G[_GR, q])
    for q in range(B):
        R = np.sqrt(G[_GR, q])
        G[_GR, q] = R
        G[_GIR, q] = 1.0 / R
    for i in range(n):
        for q in range(B):
            inv = G[_GIR, q]
            x = V[i, 0, q] * inv
            y = V[i, 1, q] * inv
            V[i, 0, q] = x
            V[i, 1, q] = y
            r = np.sqrt(x * x + y * y)
            V[i, 2, q] = r
            V[i, 3, q] = 1.0 / r


@njit(cache=True, error_model="numpy", inline="always")
def _batch_edge(i, tau, nrm, G, V, M, D):
    """Moments of edge i (closed forms of _edge_moments) on all lanes.

    Returns the numbers of lanes needing the 10-, 8- and 6-node rule.
    """
    n = V.shape[0]
    B = BATCH
    j = i + 1 if i + 1 < n else 0
    tx = tau[i, 0]
    ty = tau[i, 1]
    nx = nrm[i, 0]
    ny = nrm[i, 1]
    snap2 = SNAP * SNAP
    nfar = 0
    n6 = 0
    n8 = 0
    for q in range(B):
        uxi = V[i, 0, q]
        uyi = V[i, 1, q]
        uxj = V[j, 0, q]
        uyj = V[j, 1, q]
        ri = V[i, 2, q]
        rj = V[j, 2, q]
        s0 = uxi * tx + uyi * ty
        s1 = uxj * tx + uyj * ty
        d0 = ri * ri
        d1 = rj * rj
        # omega from the nearer end, as in cmv_point.
        w = _sel(d0 <= d1, uxi * nx + uyi * ny, uxj * nx + uyj * ny)
        aw = abs(w)
        snap = (d0 <= snap2) | (d1 <= snap2) | ((aw <= SNAP) & (s0 < 0.0) & (0.0 < s1))
        G[_GBAD, q] += _sel(snap, 1.0, 0.0)
        # Walk the edge from the end nearer the point (cmv_point).
        rev = d1 < d0
        t0 = s0
        s0 = _sel(rev, -s1, s0)
        s1 = _sel(rev, -t0, s1)
        r0 = _sel(rev, rj, ri)
        r1 = _sel(rev, ri, rj)
        i0 = _sel(rev, V[j, 3, q], V[i, 3, q])
        i1 = _sel(rev, V[i, 3, q], V[j, 3, q])
        M[i, 11, q] = _sel(rev, 1.0, 0.0)
        L = s1 - s0
        w2 = w * w
        same = s0 * s1 > 0.0
        dseg = _sel(same, _sel(r0 < r1, r0, r1), aw)
        far = dseg > FAR * L
        f6 = far & (dseg > FAR6 * L)
        f8 = far & (~f6) & (dseg > FAR8 * L)
        f10 = far & (~f6) & (~f8)
        M[i, 10, q] = _sel(f6, 6.0, _sel(f8, 8.0, _sel(f10, 10.0, 0.0)))
        nfar += far
        n6 += f6
        n8 += f8
        sa = s0 * i0
        sb = s1 * i1
        # Both branches of _edge_moments in one division: ds on the
        # same-sign branch, 1 / w^2 on the other.
        z = _sel(same, L * (s1 + s0), 1.0) / _sel(same, (s1 * r0 + s0 * r1) * r0 * r1, w2)
        ds = _sel(same, z, (sb - sa) * z)
        om = _sel(same, 0.5 * (i0 * i0 + i1 * i1 + w2 * ds * ds), (1.0 - sa * sb) * z)
        K0 = w * ds * (i0 * i0 + i1 * i1 + om) / 3.0
        K2 = w * ds * (sa * sa + sa * sb + sb * sb) / 3.0
        dr = L * (s1 + s0) / (r0 + r1)
        ii = i0 * i1
        K1 = w * dr * (r1 * r1 + r0 * r1 + r0 * r0) * ii * ii * ii / 3.0
        cd = aw * dr * ii
        sq = sa * sa + sb * sb
        K3 = w * dr * ii * (sq + 0.5 * (sq + cd * cd)) / 3.0
        iL = 1.0 / L
        b = s0
        M[i, 0, q] = s0
        M[i, 1, q] = L
        M[i, 2, q] = w
        M[i, 3, q] = K0
        M[i, 4, q] = K1
        M[i, 5, q] = K2
        M[i, 6, q] = (K1 - b * K0) * iL
        M[i, 7, q] = (K2 - 2.0 * b * K1 + b * b * K0) * iL * iL
        M[i, 8, q] = (K3 - 3.0 * b * K2 + 3.0 * b * b * K1 - b * b * b * K0) * iL * iL * iL
        M[i, 9, q] = s1
    return nfar - n6 - n8, n8, n6


@njit(cache=True, error_model="numpy")
def _gl_lanes(gx, gw, rule, i, G, V, M, D):
    """The Gauss-Legendre branch of _edge_moments for edge i on the lanes with
    ``M[i, 10, q] == rule``: computed for all lanes (summed in ``D[i]``),
    selected into ``M[i, 3:9]``."""
    n = V.shape[0]
    B = BATCH
    _check_work(n, G, V, M, D)
    for r in range(6):
        for q in range(B):
            D[i, r, q] = 0.0
    for k in range(gx.shape[0]):
        t = gx[k]
        g = gw[k]
        for q in range(B):
            s0 = M[i, 0, q]
            L = M[i, 1, q]
            w = M[i, 2, q]
            s = s0 + L * t
            rr = s * s + w * w
            wq = g * L * w / (rr * rr * np.sqrt(rr))
            D[i, 0, q] += wq
            D[i, 1, q] += wq * s
            D[i, 2, q] += wq * s * s
            D[i, 3, q] += wq * t
            D[i, 4, q] += wq * t * t
            D[i, 5, q] += wq * t * t * t
    for r in range(6):
        for q in range(B):
            M[i, 3 + r, q] = _sel(M[i, 10, q] == rule, D[i, r, q], M[i, 3 + r, q])


@njit(cache=True, error_model="numpy")
def _gl_lane_by_lane(i, rule, G, V, M):
    """The Gauss-Legendre branch of _edge_moments for edge i, lanes with ``M[i, 10, q] == rule``, one by one."""
    n = V.shape[0]
    j = i + 1 if i + 1 < n else 0
    for q in range(BATCH):
        if M[i, 10, q] == rule:
            e0, e1 = (j, i) if M[i, 11, q] != 0.0 else (i, j)
            K0, K1, K2, T1, T2, T3 = _edge_moments_call(M[i, 0, q], M[i, 9, q], M[i, 2, q], V[e0, 2, q],
                                                        V[e1, 2, q], V[e0, 3, q], V[e1, 3, q])
            M[i, 3, q] = K0
            M[i, 4, q] = K1
            M[i, 5, q] = K2
            M[i, 6, q] = T1
            M[i, 7, q] = T2
            M[i, 8, q] = T3


@njit(cache=True, error_model="numpy", inline="always")
def _batch_accumulate(i, tau, nrm, G, V, M, D):
    """Add edge i's share of A (int u dmu and int u u^T dmu in the global frame)."""
    B = BATCH
    tx = tau[i, 0]
    ty = tau[i, 1]
    nx = nrm[i, 0]
    ny = nrm[i, 1]
    for q in range(B):
        w = M[i, 2, q]
        K0 = M[i, 3, q]
        K1 = M[i, 4, q]
        K2 = M[i, 5, q]
        rev = M[i, 11, q] != 0.0
        ex = _sel(rev, -tx, tx)
        ey = _sel(rev, -ty, ty)
        ux_ = ex * K1 + w * nx * K0
        uy_ = ey * K1 + w * ny * K0
        wK1 = w * K1
        w2K0 = w * w * K0
        G[_GA + 0, q] += 6.0 * K0
        G[_GA + 1, q] += 3.0 * ux_
        G[_GA + 2, q] += 3.0 * uy_
        G[_GA + 3, q] += 2.0 * (ex * ex * K2 + 2.0 * ex * nx * wK1 + nx * nx * w2K0)
        G[_GA + 4, q] += 2.0 * (ex * ey * K2 + (ex * ny + ey * nx) * wK1 + nx * ny * w2K0)
        G[_GA + 5, q] += 2.0 * (ey * ey * K2 + 2.0 * ey * ny * wK1 + ny * ny * w2K0)


@njit(cache=True, error_model="numpy", inline="always")
def _batch_edges(tau, nrm, G, V, M, D):
    """All edges: moments (Gauss-Legendre where needed) and their shares of A."""
    n = V.shape[0]
    for i in range(n):
        n10, n8, n6 = _batch_edge(i, tau, nrm, G, V, M, D)
        if n10 + n8 + n6 > 0:
            if n10 >= GL_LANES:
                _gl_lanes(GL10_X, GL10_W, 10.0, i, G, V, M, D)
            elif n10 > 0:
                _gl_lane_by_lane(i, 10.0, G, V, M)
            if n8 >= GL_LANES:
                _gl_lanes(GL8_X, GL8_W, 8.0, i, G, V, M, D)
            elif n8 > 0:
                _gl_lane_by_lane(i, 8.0, G, V, M)
            if n6 >= GL_LANES:
                _gl_lanes(GL6_X, GL6_W, 6.0, i, G, V, M, D)
            elif n6 > 0:
                _gl_lane_by_lane(i, 6.0, G, V, M)
        _batch_accumulate(i, tau, nrm, G, V, M, D)


@njit(cache=True, error_model="numpy", inline="always")
def _batch_solve(G, V, M, D):
    """_first_row_inverse on all lanes, the row swaps as selects.  Rows
    ``(x0, x1, x2 | x3)`` of the augmented system are a, b, c."""
    for q in range(BATCH):
        A00 = G[_GA + 0, q]
        A01 = G[_GA + 1, q]
        A02 = G[_GA + 2, q]
        A11 = G[_GA + 3, q]
        A12 = G[_GA + 4, q]
        A22 = G[_GA + 5, q]
        e0 = 1.0 / np.sqrt(abs(A00))
        e1 = 1.0 / np.sqrt(abs(A11))
        e2 = 1.0 / np.sqrt(abs(A22))
        B01 = A01 * e0 * e1
        B02 = A02 * e0 * e2
        B12 = A12 * e1 * e2
        a0 = A00 * e0 * e0
        a1 = B01
        a2 = B02
        a3 = e0
        b0 = B01
        b1 = A11 * e1 * e1
        b2 = B12
        b3 = 0.0
        c0 = B02
        c1 = B12
        c2 = A22 * e2 * e2
        c3 = 0.0
        sw = abs(b0) > abs(a0)
        a0, b0 = _sel(sw, b0, a0), _sel(sw, a0, b0)
        a1, b1 = _sel(sw, b1, a1), _sel(sw, a1, b1)
        a2, b2 = _sel(sw, b2, a2), _sel(sw, a2, b2)
        a3, b3 = _sel(sw, b3, a3), _sel(sw, a3, b3)
        sw = abs(c0) > abs(a0)
        a0, c0 = _sel(sw, c0, a0), _sel(sw, a0, c0)
        a1, c1 = _sel(sw, c1, a1), _sel(sw, a1, c1)
        a2, c2 = _sel(sw, c2, a2), _sel(sw, a2, c2)
        a3, c3 = _sel(sw, c3, a3), _sel(sw, a3, c3)
        f = b0 / a0
        b1 = b1 - f * a1
        b2 = b2 - f * a2
        b3 = b3 - f * a3
        f = c0 / a0
        c1 = c1 - f * a1
        c2 = c2 - f * a2
        c3 = c3 - f * a3
        sw = abs(c1) > abs(b1)
        b1, c1 = _sel(sw, c1, b1), _sel(sw, b1, c1)
        b2, c2 = _sel(sw, c2, b2), _sel(sw, b2, c2)
        b3, c3 = _sel(sw, c3, b3), _sel(sw, b3, c3)
        f = c1 / b1
        y2 = (c3 - f * b3) / (c2 - f * b2)
        y1 = (b3 - b2 * y2) / b1
        y0 = (a3 - a1 * y1 - a2 * y2) / a0
        G[_GS + 0, q] = y0 * e0
        G[_GS + 1, q] = y1 * e1
        G[_GS + 2, q] = y2 * e2


@njit(cache=True, error_model="numpy", inline="always")
def _batch_coefficients(i, tau, nrm, G, V, M, D):
    """Second pass, edge i: its contributions to the coefficients of its two
    vertices, into D[i] (per edge, not accumulated: the caller adds them)."""
    B = BATCH
    tx = tau[i, 0]
    ty = tau[i, 1]
    nx = nrm[i, 0]
    ny = nrm[i, 1]
    for q in range(B):
        rho0 = G[_GS + 0, q]
        rx = G[_GS + 1, q]
        ry = G[_GS + 2, q]
        s0 = M[i, 0, q]
        L = M[i, 1, q]
        w = M[i, 2, q]
        T0 = M[i, 3, q]
        T1 = M[i, 6, q]
        T2 = M[i, 7, q]
        T3 = M[i, 8, q]
        rev = M[i, 11, q] != 0.0
        rt = rx * tx + ry * ty
        rt = _sel(rev, -rt, rt)
        rn = rx * nx + ry * ny
        # Walking backwards the start of the walk is vertex j.
        vs, ve, ds, de, hs, he = _edge_coefficients(rho0, rt, rn, w, s0, L, T0, T1, T2, T3)
        D[i, 0, q] = _sel(rev, ve, vs)
        D[i, 1, q] = _sel(rev, vs, ve)
        D[i, 2, q] = _sel(rev, de, ds)
        D[i, 3, q] = _sel(rev, ds, de)
        D[i, 4, q] = _sel(rev, he, hs)
        D[i, 5, q] = _sel(rev, hs, he)


@njit(cache=True, error_model="numpy", inline="always")
def _batch_finish(tau, nrm, G, V, M, D):
    """The 3x3 solve and the second pass over the edges."""
    n = V.shape[0]
    _batch_solve(G, V, M, D)
    for i in range(n):
        _batch_coefficients(i, tau, nrm, G, V, M, D)


@njit(cache=True, error_model="numpy")
def _cmv_batch(poly, tau, nrm, xs, ys, off, cnt, G, V, M, D):
    """CMV of the points ``(xs[k], ys[k])``, ``off <= k < off + cnt <= off + BATCH``, lane ``q = k - off``.

    Leaves the per-lane results in ``G`` (R, boundary flags) and ``D``
    (per-edge contributions), which ``_cmv_block`` turns into coordinates.
    Lanes with ``G[_GBAD, q] != 0`` must be recomputed with ``cmv_point``.
    """
    _check_work(poly.shape[0], G, V, M, D)
    _batch_frame(poly, xs, ys, off, cnt, G, V, M, D)
    _batch_edges(tau, nrm, G, V, M, D)
    _batch_finish(tau, nrm, G, V, M, D)


@njit(cache=True, error_model="numpy")
def _cmv_block(poly, tau, nrm, elen, xs, ys, a, bm, bp, cm, cp, out, weights):
    """Coordinates of the points ``(xs[k], ys[k])`` into row k of ``a .. cp``
    or, if ``weights``, node weights into ``out[k]``.  One function for both
    (called with 'A' layouts) so that it is compiled once."""
    n = poly.shape[0]
    m = xs.shape[0]
    G, V, M, D = _batch_arrays(n)
    ux = np.empty(n)
    uy = np.empty(n)
    mom = np.empty((n, MOM_COLS))
    c = np.empty((5, 1, n))
    for off in range(0, m, BATCH):
        cnt = min(BATCH, m - off)
        _cmv_batch(poly, tau, nrm, xs, ys, off, cnt, G, V, M, D)
        for q in range(cnt):
            p = off + q
            if G[_GBAD, q] != 0.0:
                cmv_point(poly, tau, nrm, elen, xs[p], ys[p], ux, uy, mom,
                          c[0], c[1], c[2], c[3], c[4], 0)
                if weights:
                    node_weights_from_coords(n, tau, nrm, c, out, p)
                else:
                    for i in range(n):
                        a[p, i] = c[0, 0, i]
                        bm[p, i] = c[1, 0, i]
                        bp[p, i] = c[2, 0, i]
                        cm[p, i] = c[3, 0, i]
                        cp[p, i] = c[4, 0, i]
                continue
            # cmv_point starts every entry at 0, adds the edge contributions
            # (two for a, one for the others) and scales the derivative ones
            # by R; the same operations give the same bits (the two additions
            # into a commute exactly).
            R = G[_GR, q]
            for i in range(n):
                h = i - 1 if i > 0 else n - 1
                ai = (0.0 + D[h, 1, q]) + D[i, 0, q]
                bmi = (0.0 + D[h, 3, q]) * R
                bpi = (0.0 + D[i, 2, q]) * R
                cmi = (0.0 + D[h, 5, q]) * R
                cpi = (0.0 + D[i, 4, q]) * R
                if weights:
                    # node_weights_from_coords
                    out[p, i, 0] = ai
                    for d in range(2):
                        out[p, i, 1 + d] = bpi * tau[i, d] - bmi * tau[h, d] + cpi * nrm[i, d] + cmi * nrm[h, d]
                else:
                    a[p, i] = ai
                    bm[p, i] = bmi
                    bp[p, i] = bpi
                    cm[p, i] = cmi
                    cp[p, i] = cpi


@njit(cache=True, error_model="numpy")
def cmv_coordinates_block(poly, tau, nrm, elen, xs, ys, a, bm, bp, cm, cp):
    """CMV coordinates of the points ``(xs[p], ys[p])`` into row p of ``a, bm, bp, cm, cp``.

    Batched equivalent of calling ``cmv_point`` for every p (bit-identical
    results), 3-5x faster per point.  ``poly`` is the (CCW) polygon, ``tau,
    nrm, elen`` its ``edge_frames``; ``xs, ys`` 1-D float64 arrays of equal
    length m (any strides); outputs ``(>= m, n)``.  Work arrays are
    allocated once per call (about a microsecond), so pass many points per
    call (a face's pixels, a scanline span), not one.  Single-threaded; call
    it from a prange over independent blocks for threads.
    """
    none = np.empty((0, 0, 3))
    _cmv_block(poly, tau, nrm, elen, xs[::1], ys[::1], a[::1], bm[::1], bp[::1], cm[::1], cp[::1],
               none[::1], xs.shape[0] < 0)


@njit(cache=True, error_model="numpy")
def cmv_node_weights_block(poly, tau, nrm, elen, xs, ys, out):
    """CMV node weights of the points ``(xs[p], ys[p])`` into ``out[p] (n, 3)``.

    ``out[p, i] = (w_f, w_x, w_y)``: the interpolant at point p is
    ``sum_i w_f f_i + w_x df/dx_i + w_y df/dy_i`` (one value and gradient per
    vertex), exactly (bit-identically) what ``cmv_point`` followed by
    ``node_weights_from_coords`` gives, 3-5x faster per point.  ``poly`` is the
    (CCW) polygon, ``tau, nrm, elen`` its ``edge_frames``; ``xs, ys`` 1-D
    float64 arrays of length m (any strides); ``out`` ``(>= m, n, 3)``.

    For a rasterizer: collect the pixel centres of one face (or one scanline
    span of it) into ``xs, ys``, call this once, then combine ``out[p]`` with
    the face's node data.  Work arrays are allocated once per call (about a
    microsecond), so pass many points per call, not one; points of different
    faces need separate calls.  Single-threaded; call it from a prange over
    faces or rows for threads.
    """
    none = np.empty((0, 0))
    _cmv_block(poly, tau, nrm, elen, xs[::1], ys[::1], none[::1], none[::1], none[::1], none[::1],
               none[::1], out[::1], xs.shape[0] >= 0)


@njit(cache=True, error_model="numpy", parallel=True)
def cmv_coordinates_kernel(poly, pts, a, bm, bp, cm, cp):
    """CMV coordinates of ``pts (m, 2)`` into ``a, bm, bp, cm, cp`` (each ``(m, n)``), threaded."""
    m = pts.shape[0]
    tau, nrm, elen = edge_frames(poly)
    chunk = prange_chunk(m)
    nblocks = (m + chunk - 1) // chunk
    for blk in prange(nblocks):
        lo = blk * chunk
        hi = min(m, lo + chunk)
        cmv_coordinates_block(poly, tau, nrm, elen, pts[lo:hi, 0], pts[lo:hi, 1],
                              a[lo:hi], bm[lo:hi], bp[lo:hi], cm[lo:hi], cp[lo:hi])


@njit(cache=True, error_model="numpy", parallel=True)
def cmv_node_weights_kernel(poly, pts, out):
    """``out[p, i, :]`` = weights of (f_i, df/dx_i, df/dy_i) at point p, threaded."""
    m = pts.shape[0]
    tau, nrm, elen = edge_frames(poly)
    chunk = prange_chunk(m)
    nblocks = (m + chunk - 1) // chunk
    for blk in prange(nblocks):
        lo = blk * chunk
        hi = min(m, lo + chunk)
        cmv_node_weights_block(poly, tau, nrm, elen, pts[lo:hi, 0], pts[lo:hi, 1], out[lo:hi])
