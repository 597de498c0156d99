"""Mean value and Wachspress coordinates (public, validated)."""

from __future__ import annotations

import numpy as np

from . import _polygon_kernels as K
from ._validate import as_points, as_polygon, is_strictly_convex, unreverse


def mean_value_coordinates(polygon, points) -> np.ndarray:
    """Mean value coordinates of points with respect to a simple polygon.

    Hormann-Floater form, valid inside and outside any simple polygon; on the
    boundary they reduce to the linear interpolant of the edge.

    Parameters
    ----------
    polygon : (n, 2) array_like
        Simple polygon, either orientation.
    points : (m, 2) array_like
        Evaluation points.

    Returns
    -------
    (m, n) float64
        Coordinates; each row sums to 1 and reproduces linear functions.
    """
    poly, rev = as_polygon(polygon)
    pts = as_points(points)
    out = np.empty((pts.shape[0], poly.shape[0]))
    K.mean_value_kernel(poly, pts, out)
    return unreverse(out, rev)


def wachspress_coordinates(polygon, points) -> np.ndarray:
    """Wachspress coordinates of points with respect to a strictly convex polygon.

    Parameters
    ----------
    polygon : (n, 2) array_like
        Strictly convex polygon (no three consecutive collinear vertices),
        either orientation.
    points : (m, 2) array_like
        Evaluation points.  Outside the polygon the rational functions are
        continued; a point on one of their poles raises ``ValueError``.

    Returns
    -------
    (m, n) float64
    """
    poly, rev = as_polygon(polygon)
    if not is_strictly_convex(poly):
        raise ValueError("Wachspress coordinates need a strictly convex polygon")
    pts = as_points(points)
    out = np.empty((pts.shape[0], poly.shape[0]))
    ok = np.empty(pts.shape[0], dtype=np.bool_)
    K.wachspress_kernel(poly, pts, out, ok)
    if not ok.all():
        p = int(np.argmin(ok))
        raise ValueError(f"point {p} {tuple(pts[p])} lies on a pole of the Wachspress coordinates")
    return unreverse(out, rev)
