"""Independent reference implementations for the ``gradmesh.coords`` tests.

Nothing here imports ``gradmesh``.  Every function is written from a defining
formula, not from a closed form:

* CMV (Li, Ju, Hu 2013, Eq. 5-6): the 3x3 matrix ``A`` and the vector ``b``
  are integrated numerically edge by edge, using
  ``dC_v = (u x p'(s)) / |u|^2 ds`` (the signed angle increment seen from
  ``v``; the paper's sign convention is the opposite, which cancels in
  ``A^{-1} b``).  The boundary model on edge ``(i, i+1)`` is the one of
  Section 4: the value is the cubic Hermite interpolant of the end data in arc
  length, the tangential gradient its derivative, and the outward normal
  derivative linear in arc length.  The integrals use
  ``scipy.integrate.quad_vec`` (adaptive Gauss-Kronrod, all entries of one
  edge at once, each controlled to ~1e-13 of its own magnitude) with
  breakpoints at the foot of the perpendicular and geometrically spaced
  around it.  Outside and far from the polygon, where Eq. 6 cancels to a tiny
  fraction of each edge's share, they are done in 30-digit mpmath arithmetic
  with composite Gauss-Legendre instead.
* Mean value coordinates from the ``tan(alpha / 2)`` formula (Floater 2003,
  Hormann-Floater 2006), with signed angles so they hold outside and for
  non-convex polygons.
* Wachspress coordinates from the triangle-area formula.
* Bilinear coordinates of a rectangle and barycentric coordinates of a
  triangle, for the cases where Wachspress coordinates must reduce to them.

Data conventions (per vertex ``i``, polygon in either orientation):
``f`` value; ``f_plus`` derivative along the unit direction towards vertex
``i+1``; ``f_minus`` along the unit direction towards ``i-1``; ``h_plus`` the
outward normal derivative on edge ``(i, i+1)``; ``h_minus`` on edge
``(i-1, i)``.  "Outward" is relative to the polygon's interior.
"""

from __future__ import annotations

import numpy as np
import mpmath as mp
from scipy.integrate import quad_vec

DATA_KEYS = ("f", "f_minus", "f_plus", "h_minus", "h_plus")
COORD_KEYS = ("a", "b_minus", "b_plus", "c_minus", "c_plus")

# Breakpoints grow geometrically away from the point closest to v; with ratio
# 4 each subinterval sees the 1/|u|^5 peak from far enough away that a
# Gauss-Kronrod rule resolves it, so near-edge points converge quickly.
_BREAK_RATIO = 4.0
# Gauss-Legendre nodes per subinterval for the magnitude pre-pass.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(10)
# Outside points farther than this many times the polygon's thinnest
# bounding-box extent use mpmath arithmetic (see _integrate).
_FAR_FACTOR = 5.0
_MP_DPS = 30


# --------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------

def signed_area(polygon) -> float:
    """Shoelace signed area; positive for counter-clockwise vertex order."""
    p = np.asarray(polygon, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def edge_frames(polygon):
    """Unit tangents ``T[i]`` of edge (i, i+1), lengths ``L[i]``, outward normals ``N[i]``."""
    p = np.asarray(polygon, dtype=float)
    e = np.roll(p, -1, axis=0) - p
    lengths = np.hypot(e[:, 0], e[:, 1])
    t = e / lengths[:, None]
    sigma = 1.0 if signed_area(p) > 0 else -1.0
    # Rotating the tangent clockwise points out of a counter-clockwise polygon.
    n = sigma * np.column_stack([t[:, 1], -t[:, 0]])
    return t, lengths, n


def winding_number(polygon, point) -> int:
    """Winding number of the polygon around ``point`` (sum of signed angles)."""
    u = np.asarray(polygon, dtype=float) - np.asarray(point, dtype=float)
    w = np.roll(u, -1, axis=0)
    ang = np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], np.sum(u * w, axis=1))
    return int(np.rint(ang.sum() / (2 * np.pi)))


def distance_to_boundary(polygon, point) -> float:
    """Euclidean distance from ``point`` to the closed polygonal curve."""
    p = np.asarray(polygon, dtype=float)
    v = np.asarray(point, dtype=float)
    e = np.roll(p, -1, axis=0) - p
    s = np.clip(np.sum((v - p) * e, axis=1) / np.sum(e * e, axis=1), 0.0, 1.0)
    return float(np.min(np.hypot(*(p + s[:, None] * e - v).T)))


def segments_cross(a, b, c, d) -> bool:
    """True if closed segments ab and cd share a point (general position assumed)."""
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    return (orient(a, b, c) * orient(a, b, d) <= 0) and (orient(c, d, a) * orient(c, d, b) <= 0)


def is_simple(polygon) -> bool:
    """No two non-adjacent edges touch (adequate for the hand-made test polygons)."""
    p = np.asarray(polygon, dtype=float)
    n = len(p)
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if segments_cross(p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]):
                return False
    return True


# --------------------------------------------------------------------------
# Boundary data model (Section 4)
# --------------------------------------------------------------------------

def data_from_gradients(polygon, values, gradients):
    """Five per-vertex data arrays from one value and one gradient per vertex.

    ``values`` is ``(n,)`` or ``(n, k)``, ``gradients`` ``(n, 2)`` or ``(n, k, 2)``;
    the arrays returned have the shape of ``values``.
    """
    t, _, n = edge_frames(polygon)
    values = np.asarray(values, dtype=float)
    g = np.asarray(gradients, dtype=float)
    extra = (None,) * (values.ndim - 1)

    def proj(d):  # g_i . d_i for per-vertex directions d (n, 2)
        return np.sum(g * d[(slice(None),) + extra + (slice(None),)], axis=-1)

    t_prev = np.roll(t, 1, axis=0)
    n_prev = np.roll(n, 1, axis=0)
    return {
        "f": values,
        "f_plus": proj(t),
        "f_minus": proj(-t_prev),
        "h_plus": proj(n),
        "h_minus": proj(n_prev),
    }


def data_from_function(polygon, func, grad):
    """Data of a smooth function: ``func(xy (m,2)) -> (m,)``, ``grad -> (m, 2)``."""
    p = np.asarray(polygon, dtype=float)
    return data_from_gradients(p, func(p), grad(p))


def _local_basis(length, t, w):
    """Edge basis at parameters ``t = s / L`` with ``w = 1 - t`` (arrays (q,)).

    Order of the six local unknowns: ``f_i, f+_i, f_{i+1}, f-_{i+1}, h+_i,
    h-_{i+1}``.  Returns ``val (q, 6)`` the boundary values, ``dval (q, 6)``
    their arc-length derivatives, ``nrm (q, 6)`` the outward normal
    derivatives.  ``f-_{i+1}`` is the derivative towards vertex ``i``, i.e.
    minus the arc-length derivative at the end of the edge.  Factored forms
    with the separately computed ``w`` stay accurate at both ends, where
    quadrature next to a vertex weights them by up to 1/distance^5.
    """
    z = 0 * t
    val = np.stack([w * w * (1 + 2 * t),
                    length * t * w * w,
                    t * t * (3 - 2 * t),
                    length * t * t * w,
                    z, z], axis=-1)
    dval = np.stack([-6 * t * w / length,
                     w * (1 - 3 * t),
                     6 * t * w / length,
                     t * (2 - 3 * t),
                     z, z], axis=-1)
    nrm = np.stack([z, z, z, z, w, t], axis=-1)
    return val, dval, nrm


def _local_data(data, i, n):
    """Column vector(s) of the six local unknowns of edge i, shape (6, k)."""
    j = (i + 1) % n
    rows = [data["f"][i], data["f_plus"][i], data["f"][j], data["f_minus"][j],
            data["h_plus"][i], data["h_minus"][j]]
    return np.array(rows, dtype=float).reshape(6, -1)


def boundary_value(polygon, data, i, s):
    """Boundary model on edge ``i`` at arc length ``s``: value and gradient ``(2,)``.

    Only scalar data (one value per vertex).
    """
    t, lengths, n = edge_frames(polygon)
    s = np.array([float(s)])
    val, dval, nrm = _local_basis(lengths[i], s / lengths[i], (lengths[i] - s) / lengths[i])
    d = _local_data(data, i, len(lengths))[:, 0]
    return float(val[0] @ d), float(dval[0] @ d) * t[i] + float(nrm[0] @ d) * n[i]


# --------------------------------------------------------------------------
# CMV by quadrature of Eq. 5-6
# --------------------------------------------------------------------------

def _edge_integrand(p0, p1, v, outward_sign, local, sqrt):
    """Integrand of Eq. 6 on edge ``p0 -> p1`` and its integration interval.

    Works on float arrays or on object arrays of mpmath numbers (``sqrt``
    is the matching elementwise square root).  The integrand maps an array of ``sigma``
    (arc length measured from the foot of the perpendicular from ``v``) to
    ``(q, 6 + 3k)``: the six distinct entries (00, 01, 02, 11, 12, 22) of A,
    then b (row-major, 3 x k) for each column of ``local (6, k)``.  Returns
    ``(integrand, sigma_lo, sigma_hi, signed_distance)``.
    """
    e = p1 - p0
    length = sqrt(e @ e)
    tan = e / length
    m = np.array([-tan[1], tan[0]])            # tangent turned counter-clockwise
    nor = outward_sign * np.array([tan[1], -tan[0]])
    w0 = p0 - v
    sigma0, c = w0 @ tan, w0 @ m               # u(s) = (sigma0 + s) tan + c m
    local = np.asarray(local)

    def integrand(sigma):
        # |u|^2 = sigma^2 + c^2 without cancellation next to the foot.
        ux = sigma * tan[0] + c * m[0]
        uy = sigma * tan[1] + c * m[1]
        r2 = sigma * sigma + c * c
        weight = -c / (r2 * r2 * sqrt(r2))  # (u x p') / |u|^5
        val, dval, nrm = _local_basis(length, (sigma - sigma0) / length, (sigma0 + length - sigma) / length)
        f = val @ local                                            # (q, k)
        # g . u = f'(s) (t . u) + h(s) (n . u), and t . u = sigma.
        gu = (dval @ local) * sigma[:, None] + (nrm @ local) * (ux * nor[0] + uy * nor[1])[:, None]
        a6 = np.stack([6 + 0 * ux, 3 * ux, 3 * uy, 2 * ux * ux, 2 * ux * uy, 2 * uy * uy], axis=1)
        b12 = 3 * f - gu
        b = np.concatenate([6 * f - 3 * gu, b12 * ux[:, None], b12 * uy[:, None]], axis=1)
        return np.concatenate([a6, b], axis=1) * weight[:, None]

    return integrand, sigma0, sigma0 + length, c


def _breakpoints(lo, hi, c, ratio, first=1.0):
    """Subdivision of ``[lo, hi]`` at the point closest to v and at geometric
    offsets ``first * dist * ratio**j`` from it, so that every piece sees the
    1/|u|^5 peak from a distance comparable to its own length."""
    lo_f, hi_f, c_f = float(lo), float(hi), float(c)
    foot = min(max(0.0, lo_f), hi_f)
    dist = float(np.hypot(foot, c_f))
    if dist == 0.0:
        raise ValueError("point lies on the polygon; the quadrature reference needs an off-boundary point")
    pts = {foot}
    step = first * dist
    while step < hi_f - lo_f:
        pts.update((foot - step, foot + step))
        step *= ratio
    return sorted(q for q in pts if lo_f < q < hi_f)


def _edge_integrals(p0, p1, v, outward_sign, local):
    """Adaptive quadrature (double precision) of one edge's share of A and b."""
    integrand, lo, hi, c = _edge_integrand(p0, p1, v, outward_sign, local, np.sqrt)
    inner = _breakpoints(lo, hi, c, _BREAK_RATIO)
    edges = np.array([lo, *inner, hi])

    # Magnitude pre-pass: integral of |integrand| per component, so that the
    # adaptive rule controls each component relative to its own size (a
    # component that cancels to ~0 otherwise never meets a relative tolerance).
    mid = 0.5 * (edges[1:] + edges[:-1])
    half = 0.5 * (edges[1:] - edges[:-1])
    nodes = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()
    wts = (half[:, None] * _GL_W[None, :]).ravel()
    scale = wts @ np.abs(integrand(nodes))
    scale[scale == 0] = 1.0

    res, _ = quad_vec(lambda x: integrand(np.array([x]))[0] / scale, lo, hi,
                      epsabs=1e-15, epsrel=1e-13, norm="max", points=inner, limit=2000)
    return res * scale


def _mp_sqrt(x):
    if isinstance(x, np.ndarray):
        return np.array([mp.sqrt(y) for y in x], dtype=object)
    return mp.sqrt(x)


def _edge_integrals_mp(p0, p1, v, outward_sign, local):
    """Composite Gauss-Legendre in mpmath arithmetic of one edge's share of A and b.

    The pieces between geometric breakpoints (ratio 2, starting at 1/8 of the
    distance) are small compared with their distance to the complex
    singularities of the integrand, so 16- and 24-point rules agreeing to
    1e-24 certifies the result.  Inputs are mpmath object arrays.
    """
    integrand, lo, hi, c = _edge_integrand(p0, p1, v, outward_sign, local, _mp_sqrt)
    edges = [lo, *(mp.mpf(q) for q in _breakpoints(lo, hi, c, 2.0, first=0.125)), hi]
    results = []
    for n_nodes in (16, 24):
        x, w = mp.gauss_quadrature(n_nodes, "legendre")
        w = np.array(w, dtype=object)
        total = 0
        for a, b in zip(edges[:-1], edges[1:]):
            mid, half = (a + b) / 2, (b - a) / 2
            total = total + half * (w @ integrand(np.array([mid + half * xi for xi in x], dtype=object)))
        results.append(total)
    size = max(abs(r) for r in results[1])
    if max(abs(r - s) for r, s in zip(*results)) > mp.mpf(1e-24) * size:
        raise RuntimeError("composite Gauss-Legendre did not converge")
    return results[1]


def _integrate(polygon, point, local_of_edge, k, precise=None):
    """Solve Eq. 5 for a batch of right-hand sides: returns float ``A^{-1} B``.

    ``local_of_edge(i)`` gives edge ``i``'s local data ``(6, k)`` and a
    function ``scatter(acc, edge_b)`` adding that edge's b ``(3, k)`` into the
    accumulated ``B`` (``acc`` is None before the first edge).  ``precise``
    selects 30-digit mpmath arithmetic; by default it is used outside the
    polygon beyond ``_FAR_FACTOR`` times its thinnest bounding-box extent.
    There the signed angles nearly cancel, Eq. 6 is a tiny fraction of each
    edge's share and double precision loses up to ~6 digits at 50 diameters
    (all of them for the thin rectangle).
    """
    p = np.asarray(polygon, dtype=float)
    v = np.asarray(point, dtype=float)
    n = len(p)
    outward = 1.0 if signed_area(p) > 0 else -1.0
    if precise is None:
        precise = (winding_number(p, v) == 0
                   and distance_to_boundary(p, v) > _FAR_FACTOR * np.ptp(p, axis=0).min())
    if precise:
        with mp.workdps(_MP_DPS):
            pm = np.array([[mp.mpf(x) for x in row] for row in p], dtype=object)
            vm = np.array([mp.mpf(x) for x in v], dtype=object)
            a6, acc = np.zeros(6, dtype=object), None
            for i in range(n):
                local, scatter = local_of_edge(i)
                res = _edge_integrals_mp(pm[i], pm[(i + 1) % n], vm, outward, local.astype(object))
                a6 = a6 + res[:6]
                acc = scatter(acc, res[6:].reshape(3, k))
            sol = mp.inverse(mp.matrix(_assemble_A(a6).tolist())) * mp.matrix(acc.tolist())
            return np.array(sol.tolist(), dtype=float)
    a6, acc = np.zeros(6), None
    for i in range(n):
        local, scatter = local_of_edge(i)
        res = _edge_integrals(p[i], p[(i + 1) % n], v, outward, local)
        a6 += res[:6]
        acc = scatter(acc, res[6:].reshape(3, k))
    return np.linalg.solve(_assemble_A(a6), acc)


def _assemble_A(a6):
    return np.array([[a6[0], a6[1], a6[2]],
                     [a6[1], a6[3], a6[4]],
                     [a6[2], a6[4], a6[5]]])


def cmv_quadrature(polygon, data, point, return_gradient=False, precise=None):
    """CMV interpolant ``f_hat`` at one point by quadrature of Eq. 5-6.

    ``data`` maps the names in ``DATA_KEYS`` to ``(n,)`` arrays.  With
    ``return_gradient`` also returns the auxiliary ``g_hat`` of Eq. 5 (which
    equals the gradient of ``f_hat`` only for reproduced functions).
    ``precise`` forces (True) or forbids (False) mpmath arithmetic.
    """
    n = len(polygon)

    def local_of_edge(i):
        def scatter(acc, edge_b):
            return edge_b if acc is None else acc + edge_b
        return _local_data(data, i, n), scatter

    sol = _integrate(polygon, point, local_of_edge, 1, precise)[:, 0]
    return (sol[0], sol[1:]) if return_gradient else sol[0]


def cmv_coordinates_quadrature(polygon, point, precise=None):
    """All five CMV coordinate arrays ``(n,)`` at one point, by quadrature.

    Each coordinate is ``f_hat`` for a unit data vector; the six unit vectors
    local to an edge are integrated together and scattered to their vertices
    in the column order ``a, b_minus, b_plus, c_minus, c_plus`` (each n wide).
    """
    n = len(polygon)
    # Column of the global (3, 5n) b matrix for each local unknown of edge i.
    slot = {key: idx * n for idx, key in enumerate(COORD_KEYS)}

    def local_of_edge(i):
        j = (i + 1) % n
        cols = [slot["a"] + i, slot["b_plus"] + i, slot["a"] + j,
                slot["b_minus"] + j, slot["c_plus"] + i, slot["c_minus"] + j]

        def scatter(acc, edge_b):
            if acc is None:
                acc = np.zeros((3, 5 * n), dtype=edge_b.dtype)
            for col, eb in zip(cols, edge_b.T):
                acc[:, col] = acc[:, col] + eb
            return acc
        return np.eye(6), scatter

    sol = _integrate(polygon, point, local_of_edge, 6, precise)
    return {key: sol[0, slot[key]:slot[key] + n] for key in COORD_KEYS}


def combine(coords, data):
    """``sum_i a_i f_i + b-_i f-_i + b+_i f+_i + c-_i h-_i + c+_i h+_i``.

    ``coords`` arrays are ``(..., n)``; ``data`` arrays ``(n,)`` or ``(n, k)``.
    """
    pairs = zip(COORD_KEYS, DATA_KEYS)
    return sum(np.asarray(coords[c]) @ np.asarray(data[d]) for c, d in pairs)


def condition_scale(coords, data):
    """``sum |coord| * |datum|``: the size of the terms that cancel in ``combine``.

    Rounding errors of the data or of the coordinates show up in the
    interpolant relative to this, not relative to the (possibly much smaller)
    result.
    """
    return combine({k: np.abs(v) for k, v in coords.items()},
                   {k: np.abs(np.asarray(v)) for k, v in data.items()})


# --------------------------------------------------------------------------
# Linear-precision coordinates
# --------------------------------------------------------------------------

def mv_reference(polygon, point):
    """Mean value coordinates ``(n,)`` from ``w_i = (tan(a_{i-1}/2) + tan(a_i/2)) / r_i``.

    ``a_i`` is the signed angle at ``point`` from ``p_i`` to ``p_{i+1}``.
    """
    u = np.asarray(polygon, dtype=float) - np.asarray(point, dtype=float)
    w = np.roll(u, -1, axis=0)
    alpha = np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], np.sum(u * w, axis=1))
    tan_half = np.tan(alpha / 2)
    weights = (np.roll(tan_half, 1) + tan_half) / np.hypot(u[:, 0], u[:, 1])
    return weights / weights.sum()


def _tri_area(a, b, c):
    return 0.5 * ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                  - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))


def wachspress_reference(polygon, point):
    """Wachspress coordinates ``(n,)``: ``w_i = C_i / (A_{i-1} A_i)``, normalized.

    ``C_i`` is the area of ``(p_{i-1}, p_i, p_{i+1})`` and ``A_i`` that of
    ``(v, p_i, p_{i+1})``.
    """
    p = np.asarray(polygon, dtype=float)
    v = np.asarray(point, dtype=float)
    prv, nxt = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
    c = _tri_area(prv, p, nxt)
    a = _tri_area(v[None, :], p, nxt)
    weights = c / (np.roll(a, 1) * a)
    return weights / weights.sum()


def bilinear_reference(rectangle, point):
    """Bilinear coordinates ``(4,)`` of a (possibly rotated) rectangle ``p0..p3``."""
    r = np.asarray(rectangle, dtype=float)
    e1, e2 = r[1] - r[0], r[3] - r[0]
    d = np.asarray(point, dtype=float) - r[0]
    s, t = d @ e1 / (e1 @ e1), d @ e2 / (e2 @ e2)
    return np.array([(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t])


def triangle_barycentric(triangle, point):
    """Barycentric coordinates ``(3,)`` by solving the 3x3 affine system."""
    tri = np.asarray(triangle, dtype=float)
    m = np.vstack([tri.T, np.ones(3)])
    return np.linalg.solve(m, np.append(np.asarray(point, dtype=float), 1.0))


# --------------------------------------------------------------------------
# Test data helpers
# --------------------------------------------------------------------------

def random_data(n, rng):
    """Independent standard-normal values for all five data kinds (gradients
    deliberately inconsistent at the vertices)."""
    return {key: rng.standard_normal(n) for key in DATA_KEYS}


def reverse_data(data):
    """Data of the same boundary function for the polygon listed backwards.

    Vertex ``j`` of the reversed polygon is vertex ``n-1-j`` of the original;
    "towards the next vertex" becomes "towards the previous one", and the edge
    after a vertex becomes the edge before it.
    """
    return {"f": data["f"][::-1],
            "f_plus": data["f_minus"][::-1], "f_minus": data["f_plus"][::-1],
            "h_plus": data["h_minus"][::-1], "h_minus": data["h_plus"][::-1]}


def random_quadratic(rng, scale=1.0):
    """Random quadratic ``q`` and its gradient, as ``(q, grad)`` of ``(m, 2)`` arrays."""
    c = rng.standard_normal(6) * scale

    def q(xy):
        x, y = xy[..., 0], xy[..., 1]
        return c[0] + c[1] * x + c[2] * y + c[3] * x * x + c[4] * x * y + c[5] * y * y

    def grad(xy):
        x, y = xy[..., 0], xy[..., 1]
        return np.stack([c[1] + 2 * c[3] * x + c[4] * y, c[2] + c[4] * x + 2 * c[5] * y], axis=-1)

    return q, grad


def l_shape_cubic(xy):
    """``x^3 - 0.5 y^3 + 0.3 x y``: its normal derivative is linear on axis-aligned edges."""
    x, y = xy[..., 0], xy[..., 1]
    return x**3 - 0.5 * y**3 + 0.3 * x * y


def l_shape_cubic_grad(xy):
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([3 * x * x + 0.3 * y, -1.5 * y * y + 0.3 * x], axis=-1)
