"""Cubic mean value coordinates against independent references.

The quadrature of Eq. 5-6 (``reference.cmv_quadrature``) is the ground truth
for arbitrary data; exact polynomial reproduction and the boundary model of
Section 4 check the rest.  Tolerances on interpolated values are relative to
the function's size plus the size of the terms that cancel in
``sum coord * datum`` (``reference.condition_scale``), because far from the
polygon the coordinates are huge and rounding of the data alone costs
``1e-16`` of that.
"""

import numpy as np
import pytest

import reference as ref
from conftest import AXIS_ALIGNED, POLYGONS, SAMPLE_KINDS, dense_grid, sample_points

from gradmesh.coords import cmv_coordinates, cmv_interpolate, cmv_node_weights

# Relative accuracy against quadrature, 1e-9 except where double precision
# cannot reach it: the far points of the 1 x 1e-3 rectangle are 1e4
# thicknesses away, where cancellation between edges costs about
# (distance / thickness)^4 (see FAR_DIAMETERS).  Measured there: 1.8e-5 for
# the coordinates, 1.2e-5 of the condition scale for random data.
QUADRATURE_RTOL = {("thin_rectangle", "far"): 5e-5}


def _rtol(name, kind):
    return QUADRATURE_RTOL.get((name, kind), 1e-9)


def _coords(polygon, points):
    c = cmv_coordinates(polygon, np.asarray(points, dtype=float))
    return {key: np.asarray(getattr(c, key)) for key in ref.COORD_KEYS}


def _random_gradient_data(n, k, rng):
    return rng.standard_normal((n, k)), rng.standard_normal((n, k, 2))


# ----------------------------------------------------- against quadrature

@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_coordinates_match_quadrature(named_polygon, kind, reference_coordinates):
    name, p = named_polygon
    pts, expected = reference_coordinates(name, kind)
    got = _coords(p, pts)
    rel = []
    for j, exp in enumerate(expected):
        size = max(np.abs(exp[key]).max() for key in ref.COORD_KEYS)
        rel.append(max(np.abs(got[key][j] - exp[key]).max() for key in ref.COORD_KEYS) / size)
    worst = int(np.argmax(rel))
    assert rel[worst] < _rtol(name, kind), (rel[worst], pts[worst])


@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_value_matches_quadrature_for_random_data(named_polygon, kind, reference_coordinates):
    # Direct quadrature of Eq. 6 with assembled data (not via coordinates),
    # gradients deliberately discontinuous at the vertices; the first point
    # of each kind keeps the quadrature cost down.
    name, p = named_polygon
    pts, ref_coords = reference_coordinates(name, kind)
    data = ref.random_data(len(p), np.random.default_rng(20))
    got = ref.combine(_coords(p, pts[:1]), data)[0]
    expected = ref.cmv_quadrature(p, data, pts[0])
    tol = _rtol(name, kind) * ref.condition_scale(ref_coords[0], data)
    assert abs(got - expected) <= tol, (got, expected)


# Relative error of the coordinates 50 diameters away: the measured figure
# (in the comment) times about 3.  The error grows as (distance /
# thickness)^4, 70-80 thicknesses for the ordinary polygons, 5e4 for the
# 1 x 1e-3 rectangle, so each polygon gets its own bound near its own error.
FAR_FIELD_RTOL = {
    "l_shape": 3e-9,                # 1.0e-9
    "nonconvex_7": 3e-8,            # 9.8e-9
    "star_10": 3e-7,                # 1.1e-7
    "thin_rectangle": 0.2,          # 7.7e-2
    "triangle": 1e-7,               # 2.7e-8
    "unit_square": 1.5e-9,          # 4.2e-10
    "weakly_convex_square": 1e-9,   # 3.0e-10
}


@pytest.mark.parametrize("name", sorted(POLYGONS))
def test_far_field_error_bound(name):
    p = POLYGONS[name]
    lo, hi = p.min(axis=0), p.max(axis=0)
    diam = float(np.hypot(*(hi - lo)))
    v = 0.5 * (lo + hi) + 50 * diam * np.array([0.6, -0.8])
    exp = ref.cmv_coordinates_quadrature(p, v)
    got = _coords(p, v[None])
    size = max(np.abs(exp[key]).max() for key in ref.COORD_KEYS)
    rel = max(np.abs(got[key][0] - exp[key]).max() for key in ref.COORD_KEYS) / size
    assert rel <= FAR_FIELD_RTOL[name], rel


# ------------------------------------------------------------ reproduction

@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_reproduces_quadratics(named_polygon, kind, reference_coordinates):
    name, p = named_polygon
    rng = np.random.default_rng(21)
    pts, ref_coords = reference_coordinates(name, kind)
    for _ in range(3):
        q, grad = ref.random_quadratic(rng)
        got = cmv_interpolate(p, q(p)[:, None], grad(p)[:, None, :], pts)[:, 0]
        data = ref.data_from_function(p, q, grad)
        scale = max(np.abs(q(p)).max(), np.abs(q(pts)).max())
        for j, v in enumerate(pts):
            tol = 1e-10 * scale + 1e-13 * ref.condition_scale(ref_coords[j], data)
            assert abs(got[j] - q(v)) <= tol, (j, v)


@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_reproduces_l_shape_cubic(kind, reference_coordinates):
    p = POLYGONS["l_shape"]
    pts, ref_coords = reference_coordinates("l_shape", kind)
    f, grad = ref.l_shape_cubic, ref.l_shape_cubic_grad
    got = cmv_interpolate(p, f(p)[:, None], grad(p)[:, None, :], pts)[:, 0]
    data = ref.data_from_function(p, f, grad)
    scale = max(np.abs(f(p)).max(), np.abs(f(pts)).max())
    for j, v in enumerate(pts):
        tol = 1e-10 * scale + 1e-13 * ref.condition_scale(ref_coords[j], data)
        assert abs(got[j] - f(v)) <= tol, (j, v)


def test_a_coordinates_sum_to_one(named_polygon):
    _, p = named_polygon
    pts = np.vstack([*sample_points(p, seed=2).values(), dense_grid(p, num=21)])
    a = _coords(p, pts)["a"]
    assert np.all(np.abs(a.sum(axis=1) - 1.0) <= 1e-10 * np.maximum(1.0, np.abs(a).sum(axis=1)))


def test_b_and_c_coordinates_have_linear_precision(named_polygon):
    # f = beta . x has f+_i = beta . t_i, f-_i = -beta . t_{i-1},
    # h+_i = beta . n_i, h-_i = beta . n_{i-1}; so the coordinates must
    # reproduce the point itself with these direction vectors.
    _, p = named_polygon
    t, _, nrm = ref.edge_frames(p)
    pts = np.vstack(list(sample_points(p, seed=3).values()))
    c = _coords(p, pts)
    terms = [(c["a"], p), (c["b_plus"], t), (c["b_minus"], -np.roll(t, 1, axis=0)),
             (c["c_plus"], nrm), (c["c_minus"], np.roll(nrm, 1, axis=0))]
    lin = sum(w @ d for w, d in terms)
    size = sum(np.abs(w) @ np.abs(d) for w, d in terms)
    assert np.all(np.abs(lin - pts) <= 1e-10 * np.maximum(1.0, size))


# ----------------------------------------------------- boundary behaviour

@pytest.mark.parametrize("name", ["nonconvex_7", "star_10", "unit_square"])
def test_gradient_tends_to_boundary_gradient(name):
    # Appendix C: approaching an edge interior along the inward normal, the
    # gradient of the interpolant tends to the prescribed one (here O(d)).
    p = POLYGONS[name]
    data = ref.random_data(len(p), np.random.default_rng(22))
    t, lengths, nrm = ref.edge_frames(p)
    i = 1
    s = 0.4 * lengths[i]
    _, g_bnd = ref.boundary_value(p, data, i, s)
    errors = []
    for d in (1e-1, 1e-2, 1e-3, 1e-4):
        v, h = p[i] + s * t[i] - d * nrm[i], d / 20
        stencil = np.array([v + h * np.array(e) for e in ((1, 0), (-1, 0), (0, 1), (0, -1))])
        f = ref.combine(_coords(p, stencil), data)
        fd = np.array([f[0] - f[1], f[2] - f[3]]) / (2 * h)
        errors.append(np.hypot(*(fd - g_bnd)))
    assert all(b < a / 3 for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 5e-3 * np.hypot(*g_bnd), errors


def test_vertices_return_vertex_data(named_polygon):
    _, p = named_polygon
    n = len(p)
    c = _coords(p, p)
    np.testing.assert_allclose(c["a"], np.eye(n), rtol=0, atol=1e-14)
    for key in ref.COORD_KEYS[1:]:
        np.testing.assert_allclose(c[key], 0.0, rtol=0, atol=1e-14)
    values, grads = _random_gradient_data(n, 2, np.random.default_rng(23))
    np.testing.assert_allclose(cmv_interpolate(p, values, grads, p), values, rtol=0, atol=1e-13)


def _edge_points(p, fractions):
    _, lengths, _ = ref.edge_frames(p)
    return [(i, f * lengths[i], p[i] + f * (np.roll(p, -1, axis=0)[i] - p[i]))
            for i in range(len(p)) for f in fractions]


@pytest.mark.parametrize("name", AXIS_ALIGNED)
def test_exact_edge_points_return_hermite_value(name):
    # Axis-aligned edges with dyadic fractions: the points are exactly on the
    # edge in floating point, so the boundary model must come back exactly.
    p = POLYGONS[name]
    data = ref.random_data(len(p), np.random.default_rng(24))
    pts = _edge_points(p, (0.25, 0.5, 0.875))
    got = ref.combine(_coords(p, [q for _, _, q in pts]), data)
    expected = [ref.boundary_value(p, data, i, s)[0] for i, s, _ in pts]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_rounded_edge_points_return_hermite_value(named_polygon):
    # Points computed on slanted edges are off the edge by rounding only.
    _, p = named_polygon
    data = ref.random_data(len(p), np.random.default_rng(25))
    pts = _edge_points(p, (0.3, 0.61))
    got = ref.combine(_coords(p, [q for _, _, q in pts]), data)
    expected = [ref.boundary_value(p, data, i, s)[0] for i, s, _ in pts]
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_points_1e12_from_edges_are_finite_and_close(named_polygon):
    _, p = named_polygon
    data = ref.random_data(len(p), np.random.default_rng(26))
    t, lengths, nrm = ref.edge_frames(p)
    pts, expected = [], []
    for i in range(len(p)):
        s = 0.45 * lengths[i]
        for side in (-1.0, 1.0):
            pts.append(p[i] + s * t[i] + side * 1e-12 * nrm[i])
            expected.append(ref.boundary_value(p, data, i, s)[0])
    c = _coords(p, pts)
    assert all(np.all(np.isfinite(val)) for val in c.values())
    np.testing.assert_allclose(ref.combine(c, data), expected, rtol=0, atol=1e-6)


def test_points_1e12_from_vertices_are_finite_and_close(named_polygon):
    # Along the angle bisector, inside and outside.
    _, p = named_polygon
    data = ref.random_data(len(p), np.random.default_rng(26))
    _, _, nrm = ref.edge_frames(p)
    bis = nrm + np.roll(nrm, 1, axis=0)
    bis /= np.hypot(bis[:, 0], bis[:, 1])[:, None]
    pts = np.vstack([p - 1e-12 * bis, p + 1e-12 * bis])
    c = _coords(p, pts)
    assert all(np.all(np.isfinite(val)) for val in c.values())
    np.testing.assert_allclose(ref.combine(c, data), np.tile(data["f"], 2), rtol=0, atol=1e-6)


def test_finite_on_dense_grid(named_polygon):
    _, p = named_polygon
    c = _coords(p, dense_grid(p))
    assert all(np.all(np.isfinite(val)) for val in c.values())


# ---------------------------------------------------- API consistency

def test_reversed_polygon_gives_same_coordinates(named_polygon):
    # Reversal swaps the meaning of + and -: the edge after vertex i becomes
    # the edge before it.
    _, p = named_polygon
    pts = np.vstack([sample_points(p, seed=4)[k] for k in ("inside", "outside", "near_edge")])
    fwd, bwd = _coords(p, pts), _coords(p[::-1], pts)
    pairs = [("a", "a"), ("b_plus", "b_minus"), ("b_minus", "b_plus"),
             ("c_plus", "c_minus"), ("c_minus", "c_plus")]
    size = max(np.abs(v).max() for v in fwd.values())
    for k_fwd, k_bwd in pairs:
        np.testing.assert_allclose(bwd[k_bwd][:, ::-1], fwd[k_fwd], rtol=0, atol=1e-10 * size)


def test_reversed_polygon_gives_same_interpolant(named_polygon):
    _, p = named_polygon
    pts = np.vstack([sample_points(p, seed=5)[k] for k in ("inside", "outside", "near_vertex")])
    values, grads = _random_gradient_data(len(p), 3, np.random.default_rng(27))
    fwd = cmv_interpolate(p, values, grads, pts)
    bwd = cmv_interpolate(p[::-1], values[::-1], grads[::-1], pts)
    np.testing.assert_allclose(bwd, fwd, rtol=1e-10, atol=1e-10)


def test_interpolate_equals_coordinate_combination(named_polygon):
    _, p = named_polygon
    pts = np.vstack(list(sample_points(p, seed=6).values()))
    values, grads = _random_gradient_data(len(p), 3, np.random.default_rng(28))
    c = _coords(p, pts)
    data = ref.data_from_gradients(p, values, grads)
    got = cmv_interpolate(p, values, grads, pts)
    assert got.shape == (len(pts), 3)
    size = ref.condition_scale(c, data)
    assert np.all(np.abs(got - ref.combine(c, data)) <= 1e-12 * np.maximum(1.0, size))


def test_node_weights_match_coordinates(named_polygon):
    # f+_i = g_i . t_i, f-_i = -g_i . t_{i-1}, h+_i = g_i . n_i,
    # h-_i = g_i . n_{i-1}: the gradient weight is the matching combination.
    _, p = named_polygon
    n = len(p)
    t, _, nrm = ref.edge_frames(p)
    pts = np.vstack(list(sample_points(p, seed=7).values()))
    c = _coords(p, pts)
    w = np.asarray(cmv_node_weights(p, pts))
    assert w.shape == (len(pts), n, 3)
    grad_w = (c["b_plus"][..., None] * t - c["b_minus"][..., None] * np.roll(t, 1, axis=0)
              + c["c_plus"][..., None] * nrm + c["c_minus"][..., None] * np.roll(nrm, 1, axis=0))
    size = max(np.abs(v).max() for v in c.values())
    np.testing.assert_allclose(w[..., 0], c["a"], rtol=0, atol=1e-12 * size)
    np.testing.assert_allclose(w[..., 1:], grad_w, rtol=0, atol=1e-12 * size)

