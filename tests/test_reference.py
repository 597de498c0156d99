"""Self-checks of the independent references in ``reference.py``.

These run without ``gradmesh.coords``: the references must be right on their
own (against known exact answers and against each other) before they can
judge the implementation.
"""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

import reference as ref
from conftest import NONCONVEX, POLYGONS, SAMPLE_KINDS, all_sample_points, sample_points


def _random_convex(rng, n_pts=12):
    hull = ConvexHull(rng.uniform(-1, 1, (n_pts, 2)))
    return hull.points[hull.vertices]  # counter-clockwise, strictly convex


# ---------------------------------------------------------------- polygon set

def test_named_polygons_are_simple(named_polygon):
    assert ref.is_simple(named_polygon[1])


def test_nonconvex_polygons_have_a_reflex_vertex():
    for name in NONCONVEX:
        p = POLYGONS[name]
        e = np.roll(p, -1, axis=0) - p
        prev = np.roll(e, 1, axis=0)
        turn = np.sign(ref.signed_area(p)) * (prev[:, 0] * e[:, 1] - prev[:, 1] * e[:, 0])
        assert np.any(turn < 0), name


def test_polygon_set_contains_both_orientations():
    signs = {np.sign(ref.signed_area(p)) for p in POLYGONS.values()}
    assert signs == {-1.0, 1.0}


def test_sample_points_are_where_documented(named_polygon):
    _, p = named_polygon
    pts = sample_points(p)
    assert all(ref.winding_number(p, q) != 0 for q in pts["inside"])
    assert all(ref.winding_number(p, q) == 0 for q in np.vstack([pts["outside"], pts["far"]]))
    dists = sorted(ref.distance_to_boundary(p, q) for q in pts["near_edge"])
    assert np.isclose(dists[0], 1e-6, rtol=1e-6) and np.isclose(dists[-1], 1e-3, rtol=1e-6)


# ----------------------------------------------------- linear-precision refs

def test_mv_reference_partition_of_unity_and_linear_precision(named_polygon):
    _, p = named_polygon
    for v in all_sample_points(p):
        lam = ref.mv_reference(p, v)
        np.testing.assert_allclose(lam.sum(), 1.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(lam @ p, v, rtol=1e-9, atol=1e-9)


def test_mv_reference_is_barycentric_on_triangles():
    rng = np.random.default_rng(3)
    for _ in range(5):
        tri = rng.uniform(-1, 1, (3, 2))
        for v in rng.uniform(-2, 2, (4, 2)):
            np.testing.assert_allclose(ref.mv_reference(tri, v), ref.triangle_barycentric(tri, v),
                                       rtol=1e-10, atol=1e-10)


def test_triangle_barycentric_reproduces_point():
    tri = POLYGONS["triangle"]
    for v in all_sample_points(tri):
        lam = ref.triangle_barycentric(tri, v)
        np.testing.assert_allclose([lam.sum(), *(lam @ tri)], [1.0, *v], rtol=1e-12, atol=1e-12)


def test_bilinear_reference_lagrange_and_linear_precision():
    rot = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    rect = np.array([(0.0, 0.0), (2.0, 0.0), (2.0, 0.5), (0.0, 0.5)]) @ rot.T + (0.3, -1.0)
    np.testing.assert_allclose([ref.bilinear_reference(rect, q) for q in rect], np.eye(4), atol=1e-12)
    for v in np.random.default_rng(4).uniform(-1, 2, (5, 2)):
        lam = ref.bilinear_reference(rect, v)
        np.testing.assert_allclose([lam.sum(), *(lam @ rect)], [1.0, *v], rtol=1e-12, atol=1e-12)


def test_wachspress_reference_is_bilinear_on_rectangles():
    rect = np.array([(0.0, 0.0), (0.0, 0.5), (2.0, 0.5), (2.0, 0.0)])  # clockwise
    for v in np.random.default_rng(5).uniform((0, 0), (2, 0.5), (6, 2)):
        np.testing.assert_allclose(ref.wachspress_reference(rect, v), ref.bilinear_reference(rect, v),
                                   rtol=1e-12, atol=1e-12)


def test_wachspress_reference_is_barycentric_on_triangles():
    tri = POLYGONS["triangle"]
    for v in sample_points(tri)["inside"]:
        np.testing.assert_allclose(ref.wachspress_reference(tri, v), ref.triangle_barycentric(tri, v),
                                   rtol=1e-12, atol=1e-12)


def test_wachspress_reference_linear_precision_on_random_convex():
    rng = np.random.default_rng(6)
    for _ in range(5):
        p = _random_convex(rng)
        for v in p.mean(axis=0) + 0.2 * rng.uniform(-1, 1, (4, 2)):
            lam = ref.wachspress_reference(p, v)
            assert np.all(lam > 0)
            np.testing.assert_allclose([lam.sum(), *(lam @ p)], [1.0, *v], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------- CMV quadrature

@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_cmv_quadrature_reproduces_quadratics(named_polygon, kind, reference_coordinates):
    # On the quadrature coordinates that test_cmv compares against.
    name, p = named_polygon
    q, grad = ref.random_quadratic(np.random.default_rng(7))
    data = ref.data_from_function(p, q, grad)
    pts, coords = reference_coordinates(name, kind)
    scale = max(np.abs(q(p)).max(), np.abs(q(pts)).max())
    for v, c in zip(pts, coords):
        # Far away the coordinates are large and cancel; rounding of the data
        # alone then costs ~1e-16 * cond (1e12 for the thin rectangle).
        assert abs(ref.combine(c, data) - q(v)) <= 1e-10 * scale + 1e-13 * ref.condition_scale(c, data)


def test_cmv_quadrature_reproduces_l_shape_cubic():
    # Directly on Eq. 5: both the value and the auxiliary gradient g_hat.
    p = POLYGONS["l_shape"]
    f, grad = ref.l_shape_cubic, ref.l_shape_cubic_grad
    data = ref.data_from_function(p, f, grad)
    pts = all_sample_points(p, seed=1)
    scale = max(np.abs(f(p)).max(), np.abs(f(pts)).max())
    for v in pts:
        f_hat, g_hat = ref.cmv_quadrature(p, data, v, return_gradient=True)
        assert abs(f_hat - f(v)) <= 1e-10 * scale
        np.testing.assert_allclose(g_hat, grad(v), rtol=1e-7, atol=1e-7 * scale)


def test_cmv_quadrature_does_not_reproduce_generic_cubic():
    # Control for the test above: a cubic whose normal derivative is quadratic
    # along a slanted edge is outside the linear-h boundary model.
    p = POLYGONS["triangle"]

    def cubic(xy):
        return xy[..., 0] ** 3

    def cubic_grad(xy):
        return np.stack([3 * xy[..., 0] ** 2, 0 * xy[..., 0]], axis=-1)

    v = sample_points(p)["inside"][0]
    data = ref.data_from_function(p, cubic, cubic_grad)
    assert abs(ref.cmv_quadrature(p, data, v) - cubic(v)) > 1e-6


@pytest.mark.parametrize("name", ["star_10", "weakly_convex_square"])
def test_cmv_coordinates_quadrature_matches_direct_quadrature(name):
    # Two bookkeepings of the same integrals: per-basis coordinates scattered
    # to vertices, and the interpolant of assembled data.
    p = POLYGONS[name]
    rng = np.random.default_rng(8)
    data = ref.random_data(len(p), rng)
    for v in sample_points(p)["inside"][:2].tolist() + sample_points(p)["outside"][:1].tolist():
        coords = ref.cmv_coordinates_quadrature(p, v)
        assert abs(ref.combine(coords, data) - ref.cmv_quadrature(p, data, v)) < 1e-11


def test_cmv_coordinates_quadrature_constant_and_linear_precision():
    p = POLYGONS["nonconvex_7"]
    t, _, nrm = ref.edge_frames(p)
    t_prev, n_prev = np.roll(t, 1, axis=0), np.roll(nrm, 1, axis=0)
    for v in sample_points(p)["inside"][:2]:
        c = ref.cmv_coordinates_quadrature(p, v)
        assert abs(c["a"].sum() - 1.0) < 1e-12
        lin = (c["a"] @ p + c["b_plus"] @ t - c["b_minus"] @ t_prev
               + c["c_plus"] @ nrm + c["c_minus"] @ n_prev)
        np.testing.assert_allclose(lin, v, atol=1e-12)


def test_cmv_quadrature_interpolates_boundary_values():
    # Random data, gradients inconsistent at vertices: the value still tends
    # to the cubic Hermite model, at rate O(distance).
    p = POLYGONS["star_10"]
    data = ref.random_data(len(p), np.random.default_rng(9))
    t, lengths, nrm = ref.edge_frames(p)
    for i in (0, 5):
        s = 0.3 * lengths[i]
        value, _ = ref.boundary_value(p, data, i, s)
        for side in (-1.0, 1.0):
            v = p[i] + s * t[i] + side * 1e-7 * nrm[i]
            assert abs(ref.cmv_quadrature(p, data, v) - value) < 1e-5


def test_cmv_quadrature_interpolates_boundary_gradient():
    # Appendix C: the gradient of f_hat tends to the prescribed gradient.
    p = POLYGONS["nonconvex_7"]
    data = ref.random_data(len(p), np.random.default_rng(10))
    t, lengths, nrm = ref.edge_frames(p)
    i, s = 2, 0.4 * lengths[2]
    _, g_bnd = ref.boundary_value(p, data, i, s)
    errors = []
    for d in (1e-1, 1e-2, 1e-3, 1e-4):
        v, h = p[i] + s * t[i] - d * nrm[i], d / 20
        fd = [(ref.cmv_quadrature(p, data, v + h * e) - ref.cmv_quadrature(p, data, v - h * e)) / (2 * h)
              for e in np.eye(2)]
        errors.append(np.hypot(*(np.array(fd) - g_bnd)))
    assert all(b < a / 3 for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 5e-3 * np.hypot(*g_bnd)


def test_cmv_quadrature_orientation_invariant():
    p = POLYGONS["l_shape"]
    data = ref.random_data(len(p), np.random.default_rng(11))
    for v in (sample_points(p)["inside"][0], sample_points(p)["outside"][0]):
        assert abs(ref.cmv_quadrature(p, data, v)
                   - ref.cmv_quadrature(p[::-1], ref.reverse_data(data), v)) < 1e-12


def test_boundary_value_is_cubic_hermite(named_polygon):
    # Direct check of the edge model against the Hermite end conditions.
    _, p = named_polygon
    data = ref.random_data(len(p), np.random.default_rng(12))
    t, lengths, nrm = ref.edge_frames(p)
    n = len(p)
    for i in range(n):
        j = (i + 1) % n
        f0, g0 = ref.boundary_value(p, data, i, 0.0)
        f1, g1 = ref.boundary_value(p, data, i, lengths[i])
        np.testing.assert_allclose([f0, f1], [data["f"][i], data["f"][j]], atol=1e-14)
        np.testing.assert_allclose([g0 @ t[i], g0 @ nrm[i]], [data["f_plus"][i], data["h_plus"][i]],
                                   atol=1e-12)
        np.testing.assert_allclose([-g1 @ t[i], g1 @ nrm[i]], [data["f_minus"][j], data["h_minus"][j]],
                                   atol=1e-12)
        # The tangential gradient component is the derivative of the value.
        s, eps = 0.3 * lengths[i], 1e-6 * lengths[i]
        fd = (ref.boundary_value(p, data, i, s + eps)[0] - ref.boundary_value(p, data, i, s - eps)[0]) / (2 * eps)
        assert abs(fd - ref.boundary_value(p, data, i, s)[1] @ t[i]) < 1e-6 * (1 + 1 / lengths[i])


@pytest.mark.parametrize("name,kind", [("l_shape", "outside"), ("triangle", "inside")])
def test_cmv_quadrature_double_and_mpmath_paths_agree(name, kind):
    # Independent rules (adaptive Gauss-Kronrod in double vs composite
    # Gauss-Legendre in 30 digits) on the same integrals.
    p = POLYGONS[name]
    v = sample_points(p)[kind][-1]
    fast = ref.cmv_coordinates_quadrature(p, v, precise=False)
    slow = ref.cmv_coordinates_quadrature(p, v, precise=True)
    size = max(np.abs(slow[key]).max() for key in ref.COORD_KEYS)
    for key in ref.COORD_KEYS:
        np.testing.assert_allclose(fast[key], slow[key], rtol=0, atol=1e-12 * size)


def test_cmv_quadrature_mpmath_digits_suffice(monkeypatch):
    # The worst-conditioned sample point (thin rectangle, 50 diameters away,
    # coordinates ~1e13) does not change when 15 more digits are carried.
    p = POLYGONS["thin_rectangle"]
    v = sample_points(p)["far"][0]
    base = ref.cmv_coordinates_quadrature(p, v)
    monkeypatch.setattr(ref, "_MP_DPS", 45)
    more = ref.cmv_coordinates_quadrature(p, v)
    size = max(np.abs(more[key]).max() for key in ref.COORD_KEYS)
    assert size > 1e9
    for key in ref.COORD_KEYS:
        np.testing.assert_allclose(base[key], more[key], rtol=0, atol=1e-14 * size)
