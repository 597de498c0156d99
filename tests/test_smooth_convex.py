"""Barycentric coordinates of smooth convex curves (Warren et al., Section 3).

The unit disk is represented exactly by a rational quadratic B-spline with
double knots (a uniform, non-rational quadratic B-spline cannot be a
circle), and the paper's closed form of Eq. 7 for the data ``x1 x2`` is
evaluated in 30-digit arithmetic as the reference.  Linear precision
(Appendix B) is checked against the identity, on uniform quadratic B-splines
and on an exact ellipse.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

from gradmesh.coords import smooth_convex_coordinates, smooth_convex_interpolate

S2 = np.sqrt(0.5)
# Unit circle: four conic arcs, on-curve points (1, 0), (0, 1), ... on double knots.
CIRCLE = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], float)
CIRCLE_W = np.array([1, S2, 1, S2, 1, S2, 1, S2])
CIRCLE_U = np.array([0, 1, 1, 2, 2, 3, 3, 4, 4], float)
CIRCLE_KW = {"weights": CIRCLE_W, "knots": CIRCLE_U}

# Ellipse (x - c)^T A^-T A^-1 (x - c) <= 1 as the affine image of the circle.
ELLIPSE_A = np.array([[2.0, 0.6], [-0.3, 0.8]])
ELLIPSE_C = np.array([0.4, -1.2])


def product(p):
    return p[:, 0] * p[:, 1]


def disk_closed_form(x):
    """Paper, Section 3.2: f_hat for f = x1 x2 on the unit circle, 30 digits."""
    mp.mp.dps = 30
    out = []
    for x1, x2 in x:
        x1, x2 = mp.mpf(x1), mp.mpf(x2)
        r2 = x1 ** 2 + x2 ** 2
        out.append(float(x1 * x2 * (-2 + 3 * r2 + 2 * (1 - r2) ** mp.mpf(1.5)) / r2 ** 2))
    return np.array(out)


def disk_points(m, seed, rmin=0.0, rmax=1.0):
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(rmin ** 2, rmax ** 2, m))
    t = rng.uniform(0, 2 * np.pi, m)
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


# Uniform quadratic B-splines around the ellipse ((x-cx)/a)^2 + ((y-cy)/b)^2 <= 1.
AXES, CENTER = np.array([1.7, 0.6]), np.array([0.3, -0.2])


def uniform_ellipse(n):
    """Control polygon: affine image of a regular n-gon circumscribing the unit circle.

    Each segment of the regular n-gon's uniform quadratic B-spline is a
    parabola tangent to the circle at both ends (the edge midpoints); two
    conics meet at most four times, so the parabola stays outside the circle
    and the spline here encloses the ellipse.
    """
    t = 2 * np.pi * np.arange(n) / n
    return CENTER + AXES * np.column_stack([np.cos(t), np.sin(t)]) / np.cos(np.pi / n)


def in_ellipse(m, seed, rmax=0.99):
    return CENTER + AXES * disk_points(m, seed, rmax=rmax)


# --------------------------------------------------------------------------
# The paper's unit disk
# --------------------------------------------------------------------------


def test_unit_disk_closed_form():
    x = disk_points(200, 0, rmin=0.01, rmax=0.999)
    f = smooth_convex_interpolate(CIRCLE, product, x, **CIRCLE_KW)
    np.testing.assert_allclose(f, disk_closed_form(x), rtol=0, atol=1e-10)


@pytest.mark.parametrize("gap", [1e-4, 1e-7, 1e-10])
def test_unit_disk_closed_form_near_circle(gap):
    x = disk_points(50, 1, rmin=1 - gap, rmax=1 - gap)
    f = smooth_convex_interpolate(CIRCLE, product, x, **CIRCLE_KW)
    np.testing.assert_allclose(f, disk_closed_form(x), rtol=0, atol=1e-10)


def test_unit_disk_interpolates_on_circle():
    x = disk_points(50, 2, rmin=1, rmax=1)
    f = smooth_convex_interpolate(CIRCLE, product, x, **CIRCLE_KW)
    np.testing.assert_allclose(f, product(x), rtol=0, atol=1e-12)


def test_clockwise_circle_gives_same_interpolant():
    x = disk_points(50, 3, rmax=0.99)
    ccw = smooth_convex_interpolate(CIRCLE, product, x, **CIRCLE_KW)
    cw = smooth_convex_interpolate(CIRCLE[::-1], product, x, weights=CIRCLE_W[::-1],
                                   knots=np.cumsum(np.r_[0, np.diff(CIRCLE_U)[::-1]]))
    np.testing.assert_allclose(cw, ccw, atol=1e-14)


# --------------------------------------------------------------------------
# Coordinates: the defining properties
# --------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 9, 24])
def test_linear_precision_uniform_spline(n):
    cp = uniform_ellipse(n)
    x = in_ellipse(200, n)
    coords = smooth_convex_coordinates(cp, x)
    np.testing.assert_allclose(coords @ cp, x, rtol=0, atol=1e-10)


def test_linear_precision_uniform_spline_near_curve():
    # Points just inside the spline: its segment end points (edge midpoints)
    # pulled towards the centre by 1e-6 and 1e-9.
    cp = uniform_ellipse(7)
    mid = 0.5 * (cp + np.roll(cp, -1, axis=0))
    x = np.vstack([mid + eps * (CENTER - mid) for eps in (1e-6, 1e-9)])
    coords = smooth_convex_coordinates(cp, x)
    np.testing.assert_allclose(coords @ cp, x, rtol=0, atol=1e-10)


def test_linear_precision_exact_ellipse():
    cp = CIRCLE @ ELLIPSE_A.T + ELLIPSE_C
    x = disk_points(200, 4, rmax=0.999) @ ELLIPSE_A.T + ELLIPSE_C
    coords = smooth_convex_coordinates(cp, x, **CIRCLE_KW)
    np.testing.assert_allclose(coords @ cp, x, rtol=0, atol=1e-10)


def test_linear_precision_random_rational_spline():
    # Random positive weights, non-uniform knots, and a double knot at the
    # last control point, which sits on the edge between its neighbours.
    rng = np.random.default_rng(5)
    ang = 2 * np.pi * (np.arange(8) + rng.uniform(-0.25, 0.25, 8)) / 8
    octagon = np.column_stack([2.0 * np.cos(ang), 1.2 * np.sin(ang)])
    cp = np.vstack([octagon, 0.4 * octagon[-1] + 0.6 * octagon[0]])
    knots = np.r_[0.0, np.cumsum(rng.uniform(0.5, 1.5, 9))]
    knots[1] = knots[0]                      # u_0 = u_1: control point 8 is on the curve
    weights = rng.uniform(0.5, 2.0, 9)
    # Near the centre, and just inside the curve next to its on-curve point.
    x = np.vstack([disk_points(100, 6, rmax=0.3), cp[-1] + np.outer([1e-3, 1e-7], -cp[-1])])
    coords = smooth_convex_coordinates(cp, x, weights=weights, knots=knots)
    np.testing.assert_allclose(coords @ cp, x, rtol=0, atol=1e-10)


def curve_and_points(kind, seed):
    """``(control_points, spline keywords, points inside)`` for a uniform or a circle spline."""
    if kind == "circle":
        return CIRCLE, CIRCLE_KW, disk_points(100, seed, rmax=0.99)
    return uniform_ellipse(8), {}, in_ellipse(100, seed)


@pytest.mark.parametrize("kind", ["uniform", "circle"])
def test_partition_of_unity(kind):
    cp, kw, x = curve_and_points(kind, 7)
    coords = smooth_convex_coordinates(cp, x, **kw)
    np.testing.assert_allclose(coords.sum(axis=1), 1.0, atol=1e-14)


@pytest.mark.parametrize("kind", ["uniform", "circle"])
def test_positive_inside(kind):
    cp, kw, x = curve_and_points(kind, 8)
    assert np.all(smooth_convex_coordinates(cp, x, **kw) > 0)


def test_on_curve_coordinates_are_the_spline_basis():
    # At a segment end point (edge midpoint) of a uniform quadratic B-spline
    # the basis is (1/2, 1/2) on that edge's two control points.
    cp = uniform_ellipse(6)
    mid = 0.5 * (cp + np.roll(cp, -1, axis=0))
    coords = smooth_convex_coordinates(cp, mid)
    expected = 0.5 * (np.eye(6) + np.roll(np.eye(6), 1, axis=1))
    np.testing.assert_allclose(coords, expected, atol=1e-15)


def test_clockwise_input_reverses_columns():
    cp = uniform_ellipse(7)
    x = in_ellipse(30, 9)
    np.testing.assert_allclose(smooth_convex_coordinates(cp[::-1], x)[:, ::-1],
                               smooth_convex_coordinates(cp, x), atol=1e-15)


# --------------------------------------------------------------------------
# Interpolation
# --------------------------------------------------------------------------


def test_identity_deformation():
    # Paper, Section 3.3: control points as data give the identity map.
    cp = uniform_ellipse(9)
    x = in_ellipse(100, 10)
    np.testing.assert_allclose(smooth_convex_interpolate(cp, cp, x), x, atol=1e-10)


def test_affine_deformation():
    # An affine map of the control points is reproduced exactly.
    cp = uniform_ellipse(9)
    x = in_ellipse(100, 11)
    M, t = np.array([[1.3, -0.4], [0.2, 0.7]]), np.array([5.0, -3.0])
    np.testing.assert_allclose(smooth_convex_interpolate(cp, cp @ M.T + t, x), x @ M.T + t,
                               atol=1e-10)


def test_callable_linear_data_on_uniform_spline():
    cp = uniform_ellipse(9)
    x = in_ellipse(100, 12)
    f = smooth_convex_interpolate(cp, lambda p: 2 * p[:, 0] - 3 * p[:, 1] + 1, x)
    np.testing.assert_allclose(f, 2 * x[:, 0] - 3 * x[:, 1] + 1, atol=1e-10)


def test_value_shapes():
    cp = uniform_ellipse(6)
    x = in_ellipse(5, 13)
    assert smooth_convex_interpolate(cp, np.arange(6.0), x).shape == (5,)
    assert smooth_convex_interpolate(cp, np.ones((6, 3)), x).shape == (5, 3)
    assert smooth_convex_interpolate(cp, lambda p: p, x).shape == (5, 2)


# --------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------

CP6 = uniform_ellipse(6)
INSIDE = CENTER[None, :]


@pytest.mark.parametrize("cp, kw, match", [
    (np.zeros((6, 3)), {}, "control_points must have shape"),
    (CP6[:2], {}, "at least 3 vertices"),
    (np.where(CP6 == CP6[2, 0], np.nan, CP6), {}, "NaN or Inf"),
    (np.vstack([CP6[:3], CENTER, CP6[3:]]), {}, "not strictly convex at control point 3"),
    (np.vstack([CP6[:3], 0.5 * (CP6[2] + CP6[3]), CP6[3:]]), {}, "not strictly convex"),
    (CP6, {"weights": np.ones(5)}, "weights must have shape"),
    (CP6, {"weights": np.r_[np.ones(5), 0.0]}, "weights must be positive"),
    (CP6, {"weights": np.r_[np.ones(5), np.nan]}, "NaN or Inf"),
    (CP6, {"knots": np.arange(6.0)}, "knots must have shape"),
    (CP6, {"knots": [0, 1, 3, 2, 4, 5, 6]}, "non-decreasing"),
    (CP6, {"knots": np.zeros(7)}, "non-decreasing"),
    (CP6, {"knots": [0, 1, 2, 2, 2, 3, 4]}, "at most double"),
    (CP6, {"knots": [0, 1, 2, 2, 3, 4, 5]}, "double knot"),
])
def test_bad_curve(cp, kw, match):
    with pytest.raises(ValueError, match=match):
        smooth_convex_coordinates(cp, INSIDE, **kw)


def test_pentagram_control_polygon():
    t = 2 * np.pi * np.arange(5) / 5
    star = np.column_stack([np.cos(2 * t), np.sin(2 * t)])   # every turn is a left turn
    with pytest.raises(ValueError, match="winds around more than once"):
        smooth_convex_coordinates(star, [[0.0, 0.0]])


@pytest.mark.parametrize("point", [[1.0 + 1e-8, 0.0], [0.8, 0.8], [5.0, 5.0]])
def test_point_outside(point):
    with pytest.raises(ValueError, match="outside the curve"):
        smooth_convex_coordinates(CIRCLE, [[0.0, 0.0], point], **CIRCLE_KW)


@pytest.mark.parametrize("points, match", [
    ([[0.0, 0.0, 0.0]], "points must have shape"),
    ([[np.nan, 0.0]], "NaN or Inf"),
])
def test_bad_points(points, match):
    with pytest.raises(ValueError, match=match):
        smooth_convex_coordinates(CIRCLE, points, **CIRCLE_KW)


@pytest.mark.parametrize("values, match", [
    (np.ones(7), r"values must have shape \(8,\)"),
    (np.ones((8, 2, 2)), "values must have shape"),
    (np.r_[np.ones(7), np.inf], "NaN or Inf"),
    (lambda p: p[:-1, 0], r"values\(points\) must have shape"),
    (lambda p: np.full(len(p), np.nan), "NaN or Inf"),
])
def test_bad_values(values, match):
    with pytest.raises(ValueError, match=match):
        smooth_convex_interpolate(CIRCLE, values, [[0.0, 0.0]], **CIRCLE_KW)
