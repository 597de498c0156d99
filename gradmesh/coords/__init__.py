"""Generalized barycentric coordinates.

Polygons are ``(n, 2)`` float arrays in either orientation (normalized to
counter-clockwise internally; results come back in the input vertex order),
points are ``(m, 2)``.  All per-point work runs in parallel numba kernels
compiled with ``cache=True``.

Functions
---------
mean_value_coordinates
    Hormann-Floater mean value coordinates, any simple polygon, anywhere.
wachspress_coordinates
    Wachspress coordinates of a strictly convex polygon.
cmv_coordinates, cmv_interpolate
    Cubic mean value coordinates (Li, Ju, Hu 2013) interpolating values and
    gradients.
warren_coordinates
    Wachspress-type coordinates for convex polytopes in any dimension
    (Warren, Schaefer, Hirani, Desbrun).
smooth_convex_coordinates, smooth_convex_interpolate
    Their continuous analogue on a smooth closed convex curve.
SmoothConvexCurve
    Such a curve, validated, with signed distances and foot points.
"""

from ._polygon import mean_value_coordinates, wachspress_coordinates
from ._cmv import CMVCoordinates, cmv_coordinates, cmv_interpolate, cmv_node_weights
from ._warren import (CurveLocation, SmoothConvexCurve, smooth_convex_coordinates,
                      smooth_convex_interpolate, warren_coordinates)

__all__ = [
    "mean_value_coordinates",
    "wachspress_coordinates",
    "CMVCoordinates",
    "cmv_coordinates",
    "cmv_interpolate",
    "cmv_node_weights",
    "warren_coordinates",
    "smooth_convex_coordinates",
    "smooth_convex_interpolate",
    "SmoothConvexCurve",
    "CurveLocation",
]
