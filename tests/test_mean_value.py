"""Mean value coordinates (Hormann-Floater) against the tan(alpha/2) formula."""

import numpy as np
import pytest

import reference as ref
from conftest import AXIS_ALIGNED, POLYGONS, SAMPLE_KINDS, dense_grid, sample_points
from gradmesh.coords import mean_value_coordinates


def _mv(polygon, points):
    return np.asarray(mean_value_coordinates(polygon, np.asarray(points, dtype=float)))


def _off_boundary_points(p, seed=0):
    return np.vstack(list(sample_points(p, seed).values()))


def test_partition_of_unity(named_polygon):
    _, p = named_polygon
    lam = _mv(p, _off_boundary_points(p))
    np.testing.assert_allclose(lam.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_linear_precision_inside_and_outside(named_polygon):
    _, p = named_polygon
    pts = _off_boundary_points(p, seed=1)
    lam = _mv(p, pts)
    size = np.abs(lam) @ np.abs(p).max(axis=1)
    assert np.all(np.abs(lam @ p - pts).max(axis=1) <= 1e-11 * np.maximum(1.0, size))


def test_lagrange_property_at_vertices(named_polygon):
    _, p = named_polygon
    np.testing.assert_allclose(_mv(p, p), np.eye(len(p)), rtol=0, atol=1e-14)


def _segment_expected(p, fractions):
    n = len(p)
    pts, expected = [], []
    for i in range(n):
        for f in fractions:
            pts.append(p[i] + f * (p[(i + 1) % n] - p[i]))
            row = np.zeros(n)
            row[i], row[(i + 1) % n] = 1 - f, f
            expected.append(row)
    return np.array(pts), np.array(expected)


@pytest.mark.parametrize("name", AXIS_ALIGNED)
def test_segment_coordinates_on_exact_edge_points(name):
    # Dyadic fractions on axis-aligned edges: exactly on the edge.
    p = POLYGONS[name]
    pts, expected = _segment_expected(p, (0.25, 0.5, 0.875))
    np.testing.assert_allclose(_mv(p, pts), expected, rtol=0, atol=1e-14)


def test_segment_coordinates_on_rounded_edge_points(named_polygon):
    _, p = named_polygon
    pts, expected = _segment_expected(p, (0.3, 0.61))
    np.testing.assert_allclose(_mv(p, pts), expected, rtol=0, atol=1e-10)


def test_points_1e12_from_boundary_are_finite_and_close(named_polygon):
    _, p = named_polygon
    n = len(p)
    _, _, nrm = ref.edge_frames(p)
    on_edges, edge_expected = _segment_expected(p, (0.45,))
    bis = nrm + np.roll(nrm, 1, axis=0)
    bis /= np.hypot(bis[:, 0], bis[:, 1])[:, None]
    pts = np.vstack([on_edges + 1e-12 * nrm, on_edges - 1e-12 * nrm, p + 1e-12 * bis, p - 1e-12 * bis])
    expected = np.vstack([edge_expected, edge_expected, np.eye(n), np.eye(n)])
    lam = _mv(p, pts)
    assert np.all(np.isfinite(lam))
    np.testing.assert_allclose(lam, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_matches_tan_half_angle_reference(named_polygon, kind):
    _, p = named_polygon
    pts = sample_points(p, seed=2)[kind]
    lam = _mv(p, pts)
    for row, v in zip(lam, pts):
        expected = ref.mv_reference(p, v)
        np.testing.assert_allclose(row, expected, rtol=0, atol=1e-9 * max(1.0, np.abs(expected).max()))


def test_finite_on_dense_grid(named_polygon):
    _, p = named_polygon
    assert np.all(np.isfinite(_mv(p, dense_grid(p))))


def test_orientation_reversal(named_polygon):
    _, p = named_polygon
    pts = _off_boundary_points(p, seed=3)
    np.testing.assert_allclose(_mv(p[::-1], pts)[:, ::-1], _mv(p, pts), rtol=0, atol=1e-12)
