"""Bad input to every public coordinates function raises a ValueError naming the problem."""

import numpy as np
import pytest

from gradmesh.coords import (cmv_coordinates, cmv_interpolate, cmv_node_weights,
                             mean_value_coordinates, wachspress_coordinates)

GOOD_POLYGON = np.array([(0.0, 0.0), (1.0, 0.0), (0.3, 0.8)])
GOOD_POINTS = np.array([[0.3, 0.3], [0.4, 0.2]])  # inside, valid for Wachspress too


def _interpolate(polygon, points):
    # Per-vertex data shaped to whatever polygon is passed, so that only the
    # polygon or the points are wrong.
    n = np.asarray(polygon).shape[0]
    return cmv_interpolate(polygon, np.ones((n, 1)), np.zeros((n, 1, 2)), points)


FUNCTIONS = {
    "mean_value": mean_value_coordinates,
    "wachspress": wachspress_coordinates,
    "cmv_coordinates": cmv_coordinates,
    "cmv_node_weights": cmv_node_weights,
    "cmv_interpolate": _interpolate,
}

BAD_POLYGONS = {
    "two_vertices": ([(0.0, 0.0), (1.0, 0.0)], "at least 3"),
    "repeated_vertex": ([(0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (0.0, 1.0)], "repeat"),
    "closing_duplicate": ([(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.0, 0.0)], "repeat"),
    "zero_area": ([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)], "zero area"),
    # Asymmetric so its signed area is not zero: only the crossing is wrong.
    "bow_tie": ([(0.0, 0.0), (2.0, 2.0), (2.0, 0.0), (0.0, 1.0)], "not simple|intersect"),
    "nan_vertex": ([(0.0, 0.0), (1.0, np.nan), (0.0, 1.0)], "NaN"),
    # The message must blame the polygon, not data shaped after it.
    "three_columns": ([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], "polygon.*shape"),
    "flat_array": ([0.0, 0.0, 1.0, 0.0, 0.0, 1.0], "polygon.*shape"),
}

BAD_POINTS = {
    "nan_point": ([[0.2, 0.2], [0.3, np.nan]], "NaN"),
    "inf_point": ([[np.inf, 0.2]], "Inf|finite"),
    "three_columns": ([[0.2, 0.2, 0.0]], "points.*shape"),
    "three_dims": (np.zeros((2, 1, 2)), "points.*shape"),
}


@pytest.mark.parametrize("func", sorted(FUNCTIONS))
@pytest.mark.parametrize("case", sorted(BAD_POLYGONS))
def test_bad_polygon(func, case):
    polygon, pattern = BAD_POLYGONS[case]
    if func == "wachspress" and case == "bow_tie":
        pattern += "|convex"  # also true, and what a convexity check reports first
    with pytest.raises(ValueError, match=pattern):
        FUNCTIONS[func](np.array(polygon), GOOD_POINTS)


@pytest.mark.parametrize("func", sorted(FUNCTIONS))
@pytest.mark.parametrize("case", sorted(BAD_POINTS))
def test_bad_points(func, case):
    points, pattern = BAD_POINTS[case]
    with pytest.raises(ValueError, match=pattern):
        FUNCTIONS[func](GOOD_POLYGON, np.array(points))


@pytest.mark.parametrize("values,gradients", [
    (np.ones((4, 1)), np.zeros((4, 1, 2))),    # one vertex too many
    (np.ones((3, 2)), np.zeros((3, 1, 2))),    # k differs between values and gradients
    (np.ones((3, 1)), np.zeros((3, 1, 3))),    # gradients not 2-D vectors
])
def test_cmv_interpolate_bad_data_shape(values, gradients):
    with pytest.raises(ValueError, match="shape"):
        cmv_interpolate(GOOD_POLYGON, values, gradients, GOOD_POINTS)


def test_valid_input_passes():
    # Control: the same calls with good input succeed, so the failures above
    # come from validation, not from the wrappers.
    for func in FUNCTIONS.values():
        assert np.all(np.isfinite(np.asarray(func(GOOD_POLYGON, GOOD_POINTS))))
