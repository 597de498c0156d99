"""Barycentric coordinates for convex sets (Warren, Schaefer, Hirani, Desbrun).

``warren_coordinates``
    Eq. 3 for a convex polytope ``{x : normals @ x <= offsets}`` in any
    dimension, with the non-simple vertices of Section 2.2 / Figure 3.
``smooth_convex_coordinates``, ``smooth_convex_interpolate``
    Section 3 (Eq. 7-10) for a closed convex curve given as a periodic
    quadratic B-spline (Section 3.3), optionally rational with a periodic
    knot vector so that circles and ellipses are exact.
"""

from __future__ import annotations

from itertools import combinations
from typing import NamedTuple

import numpy as np
from scipy.sparse import coo_matrix

from . import _warren_kernels as K
from ._validate import as_points, as_polygon, unreverse

# Relative to the polytope's radius: candidate vertices this close to a facet
# lie on it, and candidates this close together are one vertex.
_VERTEX_TOL = 1e-9
# Relative to the polytope's radius: a point this close to a facet lies on
# it; a point farther outside any facet is rejected.
_BOUNDARY_TOL = 1e-12
# |det| of d unit normals below this: the normals are dependent.
_DEPENDENT = 1e-12
# Relative to the curve's radius: a point this close to the curve lies on it
# (the interpolant differs from the curve data by O(distance) there, while
# rounding in the distances to the tangent lines grows like 1/sqrt(distance)).
_CURVE_TOL = 1e-12
# Interpolation nodes per curve segment: 3 represent the quadratic B-spline
# data exactly; callable boundary data is sampled at more.
_SPLINE_NODES = 3
_DATA_NODES = 24
# Points per batch when the moments array (m, segments, nodes) is formed.
_CHUNK = 4096


# --------------------------------------------------------------------------
# Polytopes
# --------------------------------------------------------------------------


class _Polytope(NamedTuple):
    """A validated polytope in the kernel frame ``(x - center) / radius``."""

    vertices: np.ndarray      # (V, d) input frame, lexicographic order
    center: np.ndarray        # (d,) vertex centroid
    radius: float             # largest vertex distance from the centroid
    normals: np.ndarray       # (F, d) unit normals of the genuine facets
    offsets: np.ndarray       # (F,) kernel frame
    term_vertex: np.ndarray   # (T,) int64
    term_facets: np.ndarray   # (T, d) int64
    term_det: np.ndarray      # (T,) float64


def _halfspaces(normals, offsets):
    """Validate ``normals (F, d)``, ``offsets (F,)``; return them scaled to unit normals.

    Eq. 3 is unchanged by scaling one inequality (its determinant and its
    distance scale alike), so unit normals give the same coordinates.
    """
    n = np.asarray(normals, dtype=np.float64)
    c = np.asarray(offsets, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] < 2:
        raise ValueError(f"normals must have shape (F, d) with d >= 2, got {np.shape(normals)}")
    if c.shape != (n.shape[0],):
        raise ValueError(f"offsets must have shape ({n.shape[0]},) to match normals, "
                         f"got {np.shape(offsets)}")
    if not (np.all(np.isfinite(n)) and np.all(np.isfinite(c))):
        raise ValueError("normals and offsets must not contain NaN or Inf")
    length = np.linalg.norm(n, axis=1)
    if np.any(length == 0):
        raise ValueError(f"normal {int(np.argmin(length))} is zero")
    return n / length[:, None], c / length


def _interior_point(n, c):
    """Chebyshev centre and inradius of ``{n x <= c}``; raises if empty or unbounded."""
    # Imported here: scipy.optimize costs 0.3 s at import, and every user of
    # gradmesh.coords would pay it.
    from scipy.optimize import linprog

    f, d = n.shape
    scale = float(np.abs(c).max()) or 1.0     # keep the LP tolerances relative
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.c_[n, np.ones(f)], b_ub=c / scale,
                  bounds=[(None, None)] * d + [(0, None)], method="highs")
    if res.status == 2:
        raise ValueError("the polytope {x : normals @ x <= offsets} is empty")
    if res.status == 3 or np.linalg.matrix_rank(n) < d:
        raise ValueError("the polytope {x : normals @ x <= offsets} is unbounded")
    if res.status != 0:
        raise RuntimeError(f"linear program for the interior point failed: {res.message}")
    # Bounded iff some strictly positive combination of the normals vanishes
    # (Stiemke's lemma; rank d is checked above).
    if linprog(np.zeros(f), A_eq=n.T, b_eq=np.zeros(d), bounds=[(1, None)] * f,
               method="highs").status != 0:
        raise ValueError("the polytope {x : normals @ x <= offsets} is unbounded: "
                         "its normals do not positively span the space")
    return res.x[:d] * scale, float(res.x[d]) * scale


def _affine_rank(pts, tol):
    if len(pts) < 2:
        return 0
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    return int(np.sum(sv > tol))


def _vertices(n, c):
    """Vertices of ``{n x <= c}`` in a frame whose origin is inside, and their largest norm.

    Every ``d``-subset of independent facets is solved; feasible solutions
    within ``_VERTEX_TOL`` of each other are merged.  With the origin inside,
    a solution's norm is the scale of its rounding error.
    """
    f, d = n.shape
    sub = np.array(list(combinations(range(f), d)))
    a = n[sub]
    ok = np.abs(np.linalg.det(a)) > _DEPENDENT
    cand = np.linalg.solve(a[ok], c[sub[ok]][..., None])[..., 0]
    size = np.linalg.norm(cand, axis=1)
    feasible = np.all(cand @ n.T - c <= _VERTEX_TOL * size[:, None], axis=1)
    cand = cand[feasible]
    if len(cand) == 0:
        return cand, 0.0
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    radius = float(size[feasible].max())
    pairs = cKDTree(cand).query_pairs(_VERTEX_TOL * radius, p=np.inf, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(cand), len(cand)))
    _, label = connected_components(graph, directed=False)
    _, first = np.unique(label, return_index=True)
    return cand[np.sort(first)], radius


def _genuine_facets(on, verts, tol):
    """Indices of the inequalities that define facets, given ``on (V, F)`` incidence.

    An inequality whose vertices do not span a ``(d-1)``-face is redundant,
    and one with the same vertices as an earlier one repeats it; Eq. 3
    assumes neither (``N`` of minimal size).
    """
    d = verts.shape[1]
    keep, seen = [], set()
    for f in range(on.shape[1]):
        members = tuple(np.flatnonzero(on[:, f]))
        if members not in seen and _affine_rank(verts[on[:, f]], tol) == d - 1:
            seen.add(members)
            keep.append(f)
    return keep


def _dual_facet_simplices(normals, offsets, vertex):
    """Triangulate the facet of the polar dual that belongs to a non-simple vertex.

    ``normals (k, d)`` / ``offsets (k,)`` are the vertex's facets in a frame
    with an interior origin.  Their polar points ``n_f / c_f`` span a
    ``(d - 1)``-polytope in the plane ``{y : y . vertex = 1}``; the paper
    splits the vertex into the simple vertices of the simplices of any
    triangulation of it (Figure 3 fans the facet cycle in 3D; Warren 1996
    shows every triangulation gives the same weight).  Returns ``(s, d)``
    indices into the ``k`` facets.
    """
    from scipy.spatial import Delaunay

    polar = normals / offsets[:, None]
    basis = np.linalg.svd(vertex[None, :])[2][1:]      # orthonormal, perpendicular to vertex
    return Delaunay(polar @ basis.T).simplices


def _terms(normals, offsets, on, verts):
    """Eq. 3 terms ``(vertex, facets, |det|)``: one per simple vertex or dual simplex."""
    d = verts.shape[1]
    tv, tf, td = [], [], []
    for v in range(len(verts)):
        sigma = np.flatnonzero(on[v])
        simplices = (sigma[None, :] if len(sigma) == d
                     else sigma[_dual_facet_simplices(normals[sigma], offsets[sigma], verts[v])])
        det = np.abs(np.linalg.det(normals[simplices]))
        good = det > _DEPENDENT * det.max()           # drop slivers of the triangulation
        tv.extend([v] * int(good.sum()))
        tf.extend(simplices[good])
        td.extend(det[good])
    return (np.array(tv, dtype=np.int64), np.array(tf, dtype=np.int64).reshape(-1, d),
            np.array(td))


def _polytope(normals, offsets) -> _Polytope:
    n, c = _halfspaces(normals, offsets)
    d = n.shape[1]
    origin, inradius = _interior_point(n, c)
    c_in = c - n @ origin
    local, size = _vertices(n, c_in)
    tol = _VERTEX_TOL * size
    if len(local) <= d or _affine_rank(local, tol) < d or inradius <= tol:
        raise ValueError("the polytope {x : normals @ x <= offsets} has no interior")
    on = np.abs(local @ n.T - c_in) <= tol
    keep = _genuine_facets(on, local, tol)
    verts = local + origin
    # Lexicographic order, comparing coordinates at the vertex tolerance.
    perm = np.lexsort(np.round(verts / tol).T[::-1])
    verts, on, n, c = verts[perm], on[perm][:, keep], n[keep], c[keep]
    center = verts.mean(axis=0)
    radius = float(np.linalg.norm(verts - center, axis=1).max())
    offs = (c - n @ center) / radius
    return _Polytope(verts, center, radius, np.ascontiguousarray(n), offs,
                     *_terms(n, offs, on, (verts - center) / radius))


def warren_coordinates(normals, offsets, points):
    """Warren's barycentric coordinates of points in a convex polytope.

    The polytope is ``P = {x : normals @ x <= offsets}`` in ``d >= 2``
    dimensions.  For a simple vertex ``v`` on facets ``f_1 .. f_d`` the
    weight is (Eq. 3)

        ``w_v(x) = |det(n_f1, .., n_fd)| / prod_j (h_fj - n_fj . x)``

    and ``b_v = w_v / sum_u w_u``.  A vertex on more than ``d`` facets (the
    apex of a square pyramid, every vertex of an octahedron) is split into
    simple vertices, one per simplex of a triangulation of its facet of the
    polar dual, and their weights are summed (Section 2.2, Figure 3).  The
    coordinates are rational of degree ``F - d``, positive inside, a
    partition of unity with linear precision, and restrict on each face to
    that face's own coordinates.

    Parameters
    ----------
    normals : (F, d) array_like
        Outward facet normals, any nonzero length (Eq. 3 does not change if
        an inequality is scaled).  Redundant or repeated inequalities are
        allowed and ignored.
    offsets : (F,) array_like
    points : (m, d) array_like
        Points in ``P``; a single point may be given as ``(d,)``.

    Returns
    -------
    vertices : (V, d) float64
        Vertices of ``P`` in lexicographic order (coordinates compared at a
        tolerance of ``1e-9`` times the polytope's radius).
    coords : (m, V) float64
        Rows are non-negative, sum to one and satisfy
        ``coords @ vertices == points``.  On the boundary (within ``1e-12``
        of the radius) they are the limit from inside: zero for vertices off
        the point's face and the face's own coordinates on it.

    Raises
    ------
    ValueError
        Bad shapes, NaN/Inf, a zero normal, an empty, unbounded or flat
        polytope, or a point outside ``P``.

    Notes
    -----
    Vertices come from all ``C(F, d)`` subsets of ``d`` facets, so the setup
    suits polytopes of modest size.
    """
    poly = _polytope(normals, offsets)
    d = poly.vertices.shape[1]
    x = (as_points(points, dim=d) - poly.center) / poly.radius
    slack = poly.offsets - x @ poly.normals.T
    worst = slack.min(axis=1)
    if np.any(worst < -_BOUNDARY_TOL):
        p = int(np.argmin(worst))
        raise ValueError(f"point {p} lies outside the polytope (by {-worst[p] * poly.radius:.3g})")
    coords = K.polytope_weights(poly.normals, poly.offsets, poly.term_vertex, poly.term_facets,
                                poly.term_det, _BOUNDARY_TOL, len(poly.vertices),
                                np.ascontiguousarray(x))
    return poly.vertices.copy(), coords


# --------------------------------------------------------------------------
# Smooth convex curves
# --------------------------------------------------------------------------


class _Curve(NamedTuple):
    """Rational quadratic Bezier segments of a validated counter-clockwise spline."""

    n: int                 # control points
    center: np.ndarray     # (2,)
    radius: float          # frame: (x - center) / radius
    reversed: bool         # control points were given clockwise
    ctrl: np.ndarray       # (S, 3) control point indices (counter-clockwise order)
    basis: np.ndarray      # (S, 3, 3) Bernstein coefficients of w_a N_a: [s, b, a]
    hpow: np.ndarray       # (S, 3, 3) power coefficients A, B, C of H(t) = (w x, w y, w)
    kq: np.ndarray         # (S, 3, 3) A x B, 2 A x C, B x C
    dseg: np.ndarray       # (S,) det[H, H', H''] = 2 det[A, B, C]


def _vector(a, n, name):
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or Inf")
    return arr


def _extended_knots(u, n, rev):
    """``ext[i + 1] = u_i`` for ``i = -1 .. n + 2``, mirrored if the polygon was reversed."""
    period = u[n] - u[0]
    j = np.arange(-1, n + 3)
    ext = u[j % n] + (j // n) * period
    if rev:
        # Reversed, control point j is the old n-1-j, whose support
        # [u_{n-1-j}, u_{n+2-j}] mirrors to [-u_{n+2-j}, -u_{n-1-j}].
        ext = -ext[n + 3:2:-1][j % n] + (j // n) * period
    return ext


def _check_turns(poly, on_curve, rev):
    """Raise unless the curve of this counter-clockwise control polygon is smooth and convex.

    Every control point must turn strictly left, except that a point on a
    double knot lies on the curve and must be collinear with its neighbours
    (else the curve has a corner).  Turning once around (2 pi in total) with
    no right turns makes the polygon simple.
    """
    n = len(poly)
    e0 = poly - np.roll(poly, 1, axis=0)
    e1 = np.roll(poly, -1, axis=0) - poly
    turn = np.arctan2(e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0], np.sum(e0 * e1, axis=1))
    bad = np.flatnonzero(np.where(on_curve, np.abs(turn) > 1e-12, turn <= 1e-12))
    if len(bad):
        i = int(bad[0])
        i_in = n - 1 - i if rev else i
        if on_curve[i]:
            raise ValueError(f"control point {i_in} sits on a double knot, so the curve passes "
                             "through it; its neighbours must be collinear with it")
        raise ValueError(f"the control polygon is not strictly convex at control point {i_in}")
    if abs(turn.sum() - 2 * np.pi) > 1e-9:
        raise ValueError("the control polygon winds around more than once")


def _curve(control_points, weights, knots) -> _Curve:
    """Validate a periodic quadratic (rational) B-spline and split it into segments."""
    poly, rev = as_polygon(control_points, name="control_points", check_simple=False)
    n = len(poly)
    w = np.ones(n) if weights is None else _vector(weights, n, "weights")
    if np.any(w <= 0):
        raise ValueError("weights must be positive")
    u = np.arange(n + 1.0) if knots is None else _vector(knots, n + 1, "knots")
    if np.any(np.diff(u) < 0) or not u[n] > u[0]:
        raise ValueError("knots must be non-decreasing with knots[-1] > knots[0]")
    if rev:
        w = w[::-1]
    ext = _extended_knots(u, n, rev)
    if np.any(ext[3:n + 3] <= ext[1:n + 1]):
        raise ValueError("knots may be at most double")
    _check_turns(poly, ext[2:n + 2] == ext[3:n + 3], rev)

    center = poly.mean(axis=0)
    radius = float(np.linalg.norm(poly - center, axis=1).max())
    hc = np.column_stack([(poly - center) / radius, np.ones(n)]) * w[:, None]
    spans = np.flatnonzero(ext[2:n + 2] > ext[1:n + 1])
    ctrl = (spans[:, None] + np.arange(-2, 1)) % n
    # Bezier form of span [u_i, u_i+1] by blossoming (P_j = f(u_j+1, u_j+2)):
    # b0 = f(u_i, u_i) and b2 = f(u_i+1, u_i+1) on the control polygon's
    # edges, b1 = P_i-1.
    before, lo, hi, after = (ext[spans + k] for k in range(4))
    a0 = (hi - lo) / (hi - before)
    a2 = (after - hi) / (after - lo)
    blend = np.zeros((len(spans), 3, 3))
    blend[:, 0, 0], blend[:, 0, 1] = a0, 1 - a0
    blend[:, 1, 1] = 1
    blend[:, 2, 1], blend[:, 2, 2] = a2, 1 - a2
    hb = np.einsum("sba,sak->sbk", blend, hc[ctrl])
    hpow = np.stack([hb[:, 0], 2 * (hb[:, 1] - hb[:, 0]), hb[:, 0] - 2 * hb[:, 1] + hb[:, 2]],
                    axis=1)
    A, B, C = hpow[:, 0], hpow[:, 1], hpow[:, 2]
    kq = np.stack([np.cross(A, B), 2 * np.cross(A, C), np.cross(B, C)], axis=1)
    dseg = 2 * np.einsum("sk,sk->s", A, np.cross(B, C))
    return _Curve(n, center, radius, rev, ctrl, blend * w[ctrl][:, None, :],
                  np.ascontiguousarray(hpow), np.ascontiguousarray(kq), dseg)


class CurveLocation(NamedTuple):
    """Where points lie relative to a :class:`SmoothConvexCurve`."""

    distance: np.ndarray   # (m,) signed distance to the curve: > 0 inside, < 0 outside
    foot: np.ndarray       # (m, 2) the nearest point of the curve (up to O(distance^2))
    inside: np.ndarray     # (m,) bool: inside or on the curve, within a relative 1e-12


class SmoothConvexCurve:
    """A closed, convex, periodic quadratic (rational) B-spline curve, validated.

    Parameters
    ----------
    control_points : (n, 2) array_like
        Control polygon, either orientation, ``n >= 3``.
    weights : (n,) array_like, optional
        Positive rational weights (default all 1).
    knots : (n + 1,) array_like, optional
        Non-decreasing knots, at most double (default uniform).

    Raises
    ------
    ValueError
        If the curve is not convex, not smooth or winds more than once.
    """

    def __init__(self, control_points, *, weights=None, knots=None):
        self._curve = _curve(control_points, weights, knots)

    def locate(self, points) -> CurveLocation:
        """Signed distance, foot point and inside test of ``points`` ((m, 2) array_like)."""
        c = self._curve
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        frame = np.ascontiguousarray((pts - c.center) / c.radius)
        dist, seg, tpar = K.curve_distance(frame, c.hpow, c.kq)
        h = c.hpow[seg]
        t = tpar[:, None]
        hom = h[:, 0] + t * (h[:, 1] + t * h[:, 2])
        foot = c.center + c.radius * hom[:, :2] / hom[:, 2:]
        return CurveLocation(dist * c.radius, foot, dist >= -_CURVE_TOL)


def _chebyshev(num):
    """Chebyshev points of the second kind on ``[0, 1]`` and their barycentric weights."""
    k = np.arange(num)
    bary = (-1.0) ** k
    bary[[0, -1]] *= 0.5
    return 0.5 * (1 - np.cos(np.pi * k / (num - 1))), bary


def _moments(curve: _Curve, points, num):
    """Yield ``(rows, mu (r, S * num))`` batches of ``curve_moments`` for ``(m, 2)`` points."""
    nodes, bary = _chebyshev(num)
    # Enough nodes for the degree num-1 Lagrange factor on top of the
    # pole-graded rational part.
    glx, glw = np.polynomial.legendre.leggauss(num // 2 + 22)
    pts = (points - curve.center) / curve.radius
    dist, seg, tpar = K.curve_distance(pts, curve.hpow, curve.kq)
    if np.any(dist < -_CURVE_TOL):
        p = int(np.argmin(dist))
        raise ValueError(f"point {p} lies outside the curve (by {-dist[p] * curve.radius:.3g})")
    on = np.abs(dist) <= _CURVE_TOL
    for start in range(0, len(pts), _CHUNK):
        r = slice(start, start + _CHUNK)
        mu = K.curve_moments(pts[r], curve.kq, curve.dseg, nodes, bary, glx, glw,
                             on[r], seg[r], tpar[r])
        yield r, mu.reshape(len(mu), -1)


def _bernstein(num):
    """``(num, 3)`` quadratic Bernstein polynomials at the ``num`` Chebyshev nodes."""
    t, _ = _chebyshev(num)
    return np.column_stack([(1 - t) ** 2, 2 * t * (1 - t), t ** 2])


def _node_basis(curve: _Curve, num):
    """``(S * num, n)`` sparse values of ``w_j N_j`` at the nodes of each segment.

    Row sums are the spline's denominator ``W`` at the nodes.
    """
    vals = np.einsum("kb,sba->ska", _bernstein(num), curve.basis)
    nseg = len(curve.ctrl)
    rows = np.broadcast_to(np.arange(nseg * num).reshape(nseg, num, 1), vals.shape)
    cols = np.broadcast_to(curve.ctrl[:, None, :], vals.shape)
    return coo_matrix((vals.ravel(), (rows.ravel(), cols.ravel())),
                      shape=(nseg * num, curve.n)).tocsr()


def _node_points(curve: _Curve, num):
    """Curve points ``(S * num, 2)`` (input frame) and ``W`` ``(S * num,)`` at the nodes."""
    t, _ = _chebyshev(num)
    h = curve.hpow[:, None, 0] + t[:, None] * curve.hpow[:, None, 1] \
        + (t * t)[:, None] * curve.hpow[:, None, 2]
    h = h.reshape(-1, 3)
    return curve.center + curve.radius * h[:, :2] / h[:, 2:], h[:, 2]


def _data(values, rows, name):
    """Validate ``(rows,)`` or ``(rows, k)`` finite data."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[0] != rows:
        raise ValueError(f"{name} must have shape ({rows},) or ({rows}, k), got {np.shape(values)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or Inf")
    return arr


_SPLINE_DOC = """
    The curve is ``p(u) = sum_j w_j N_j(u) P_j / sum_j w_j N_j(u)`` with
    ``N_j`` the periodic quadratic B-splines on the knots, ``P_j`` the
    control points and ``w_j`` the weights (all 1: the uniform quadratic
    B-spline of the paper's Section 3.3).  The control polygon must be
    simple and strictly convex, so the curve is a smooth strictly convex
    closed curve.  A double knot makes its control point lie on the curve;
    it must then be collinear with its neighbours (no corner).  Exact conics
    need weights and double knots: the unit circle is
    ``control_points = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1),
    (0, -1), (1, -1)]``, ``weights = [1, s, 1, s, 1, s, 1, s]`` with
    ``s = sqrt(2) / 2`` and ``knots = [0, 1, 1, 2, 2, 3, 3, 4, 4]``.

    The weight function is Eq. 10, ``w(x, u) = (p' x p'') / (p' x (x - p))^2``
    (parameterisation-independent), and ``b(x, u) = w / int w`` (Eq. 9).
    The integrals are taken per segment by Gauss-Legendre quadrature on
    pieces graded geometrically towards the complex poles of the integrand
    (the roots of a quadratic), so points near the curve converge like
    interior ones: the error is near ``1e-15`` inside and grows to about
    ``1e-11`` within ``1e-11`` of the curve (rounding in the tangent-line
    distances).  A point within ``1e-12`` (relative to the control polygon's
    radius) of the curve is on it and gets the curve data at its foot point
    (Eq. 6).
"""

_SPLINE_PARAMS = """
    weights : (n,) array_like, optional
        Positive weights of a rational spline; default all 1.
    knots : (n + 1,) array_like, optional
        Periodic knots ``u_0 <= .. <= u_n`` (period ``u_n - u_0``, extended
        by ``u_{j+n} = u_j + period``), at most double; control point ``j``
        has support ``[u_j, u_{j+3}]``.  Default ``0, 1, .., n`` (uniform)."""


def smooth_convex_coordinates(control_points, points, *, weights=None, knots=None):
    """Continuous Wachspress coordinates of a closed convex B-spline curve.

    The coordinate of control point ``j`` is ``b_j(x) = int R_j(u) b(x, u) du``
    with ``R_j = w_j N_j / sum_k w_k N_k`` the spline's rational basis, so for
    data ``f_j`` at the control points, interpolated along the curve by the
    same spline (the data curve of the paper's Section 3.3),
    ``sum_j b_j(x) f_j`` is the interpolant of Eq. 7.
    {spline_doc}
    Parameters
    ----------
    control_points : (n, 2) array_like
        Control polygon, either orientation, not repeated at the end.
    points : (m, 2) array_like
        Points inside or on the curve.{spline_params}

    Returns
    -------
    (m, n) float64
        Non-negative rows summing to one with ``coords @ control_points ==
        points`` (linear precision, Appendix B); on the curve they are the
        spline basis ``R_j`` at the foot point.

    Raises
    ------
    ValueError
        Bad shapes, NaN/Inf, a control polygon that is not simple and
        strictly convex, invalid weights or knots, or a point outside.
    """
    curve = _curve(control_points, weights, knots)
    basis = _node_basis(curve, _SPLINE_NODES)
    total = np.asarray(basis.sum(axis=1)).ravel()
    pts = as_points(points)
    out = np.empty((len(pts), curve.n))
    for r, mu in _moments(curve, pts, _SPLINE_NODES):
        out[r] = (basis.T @ mu.T).T / (mu @ total)[:, None]
    return unreverse(out, curve.reversed)


def smooth_convex_interpolate(control_points, values, points, *, weights=None, knots=None):
    """Interpolate boundary data into a closed convex B-spline curve (Eq. 7).

    ``f_hat(x) = int f(u) b(x, u) du``, where the boundary data ``f`` is
    either a spline with the curve's basis and coefficients ``values`` (the
    paper's free-form deformation setting: ``values = control_points`` gives
    the identity map) or any smooth function of the boundary point.
    {spline_doc}
    Parameters
    ----------
    control_points : (n, 2) array_like
        Control polygon, either orientation, not repeated at the end.
    values : (n,) or (n, k) array_like, or callable
        Data per control point, in the input order; or a function mapping
        boundary points ``(q, 2)`` to ``(q,)`` or ``(q, k)`` values, which is
        sampled at 24 Chebyshev points per curve segment and must be smooth
        along each segment.
    points : (m, 2) array_like
        Points inside or on the curve.{spline_params}

    Returns
    -------
    (m,) or (m, k) float64
        ``f_hat`` at ``points``; it equals the boundary data on the curve.

    Raises
    ------
    ValueError
        As ``smooth_convex_coordinates``; also bad ``values`` shapes, NaN/Inf
        in the values or returned by the function.
    """
    curve = _curve(control_points, weights, knots)
    if callable(values):
        num = _DATA_NODES
        xy, total = _node_points(curve, num)
        data = _data(values(xy), len(xy), "values(points)")
        data = data * total.reshape((-1,) + (1,) * (data.ndim - 1))
    else:
        num = _SPLINE_NODES
        basis = _node_basis(curve, num)
        total = np.asarray(basis.sum(axis=1)).ravel()
        data = _data(values, curve.n, "values")
        data = basis @ (data[::-1] if curve.reversed else data)
    pts = as_points(points)
    out = np.empty((len(pts),) + data.shape[1:])
    for r, mu in _moments(curve, pts, num):
        out[r] = (mu @ data) / (mu @ total).reshape((-1,) + (1,) * (data.ndim - 1))
    return out


smooth_convex_coordinates.__doc__ = smooth_convex_coordinates.__doc__.format(
    spline_doc=_SPLINE_DOC, spline_params=_SPLINE_PARAMS)
smooth_convex_interpolate.__doc__ = smooth_convex_interpolate.__doc__.format(
    spline_doc=_SPLINE_DOC, spline_params=_SPLINE_PARAMS)
