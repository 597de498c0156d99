"""Wachspress coordinates of strictly convex polygons."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

import reference as ref
from conftest import NONCONVEX, POLYGONS
from gradmesh.coords import wachspress_coordinates


def _wp(polygon, points):
    return np.asarray(wachspress_coordinates(polygon, np.asarray(points, dtype=float)))


def _random_convex(rng, n_pts=12):
    hull = ConvexHull(rng.uniform(-1, 1, (n_pts, 2)))
    return hull.points[hull.vertices]  # counter-clockwise, strictly convex


def _interior_points(p, rng, m=8):
    # Random convex combinations stay strictly inside a convex polygon.
    w = rng.dirichlet(np.ones(len(p)), m)
    return w @ p


RECTANGLES = {
    "axis_aligned": np.array([(0.0, 0.0), (2.0, 0.0), (2.0, 0.5), (0.0, 0.5)]),
    "rotated_clockwise": (np.array([(0.0, 0.0), (0.0, 0.7), (1.5, 0.7), (1.5, 0.0)])
                          @ np.array([[np.cos(0.4), np.sin(0.4)], [-np.sin(0.4), np.cos(0.4)]])
                          + (1.0, -2.0)),
}


@pytest.mark.parametrize("name", sorted(RECTANGLES))
def test_bilinear_on_rectangles(name):
    rect = RECTANGLES[name]
    pts = _interior_points(rect, np.random.default_rng(30))
    expected = np.array([ref.bilinear_reference(rect, v) for v in pts])
    np.testing.assert_allclose(_wp(rect, pts), expected, rtol=0, atol=1e-12)


def test_barycentric_on_triangles():
    rng = np.random.default_rng(31)
    for tri in [POLYGONS["triangle"], POLYGONS["triangle"][::-1], rng.uniform(-1, 1, (3, 2))]:
        pts = _interior_points(tri, rng)
        expected = np.array([ref.triangle_barycentric(tri, v) for v in pts])
        np.testing.assert_allclose(_wp(tri, pts), expected, rtol=0, atol=1e-12)


def test_partition_of_unity():
    rng = np.random.default_rng(32)
    for _ in range(5):
        p = _random_convex(rng)
        np.testing.assert_allclose(_wp(p, _interior_points(p, rng)).sum(axis=1), 1.0, rtol=0, atol=1e-13)


def test_linear_precision():
    rng = np.random.default_rng(33)
    for _ in range(5):
        p = _random_convex(rng)
        pts = _interior_points(p, rng)
        np.testing.assert_allclose(_wp(p, pts) @ p, pts, rtol=0, atol=1e-12)


def test_lagrange_property_at_vertices():
    rng = np.random.default_rng(34)
    for p in [_random_convex(rng), RECTANGLES["rotated_clockwise"], POLYGONS["unit_square"]]:
        np.testing.assert_allclose(_wp(p, p), np.eye(len(p)), rtol=0, atol=1e-13)


def test_matches_reference_on_random_convex_polygons():
    rng = np.random.default_rng(35)
    for _ in range(8):
        p = _random_convex(rng, n_pts=int(rng.integers(5, 20)))
        if rng.random() < 0.5:
            p = p[::-1]
        pts = _interior_points(p, rng)
        expected = np.array([ref.wachspress_reference(p, v) for v in pts])
        np.testing.assert_allclose(_wp(p, pts), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", NONCONVEX)
def test_rejects_nonconvex(name):
    p = POLYGONS[name]
    with pytest.raises(ValueError, match="convex"):
        wachspress_coordinates(p, p.mean(axis=0, keepdims=True))


def test_rejects_weakly_convex():
    # A vertex in the middle of a side makes its Wachspress weight 0/0.
    p = POLYGONS["weakly_convex_square"]
    with pytest.raises(ValueError, match="convex"):
        wachspress_coordinates(p, np.array([[0.5, 0.5]]))
