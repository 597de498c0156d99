"""Cubic mean value coordinates (Li, Ju, Hu 2013), public and validated."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _cmv_kernels as K
from ._validate import as_points, as_polygon


class CMVCoordinates(NamedTuple):
    """Cubic mean value coordinates at m points of an n-gon, each field ``(m, n)``.

    The interpolant at a point is
    ``sum_i a_i f_i + b_minus_i f-_i + b_plus_i f+_i + c_minus_i h-_i + c_plus_i h+_i``
    where ``f_i`` is the value at vertex i, ``f+_i`` (``f-_i``) the derivative
    at vertex i along the unit direction towards vertex i+1 (i-1), and
    ``h+_i`` (``h-_i``) the outward normal derivative at vertex i on edge
    (i, i+1) (edge (i-1, i)).
    """

    a: np.ndarray
    b_minus: np.ndarray
    b_plus: np.ndarray
    c_minus: np.ndarray
    c_plus: np.ndarray


def cmv_coordinates(polygon, points) -> CMVCoordinates:
    """Cubic mean value coordinates of points with respect to a simple polygon.

    On every edge the interpolated value is the cubic Hermite of its end data
    in arc length, the tangential derivative its derivative and the normal
    derivative linear.  The interpolant reproduces cubic functions whose edge
    restrictions fit that model (all quadratics on any polygon), matches values
    and gradients on the boundary, and is defined inside and outside.

    Parameters
    ----------
    polygon : (n, 2) array_like
        Simple polygon, either orientation ("outward" means away from its
        interior either way).
    points : (m, 2) array_like

    Returns
    -------
    CMVCoordinates
        Five ``(m, n) float64`` arrays in the input vertex order.
    """
    poly, rev = as_polygon(polygon)
    pts = as_points(points)
    m, n = pts.shape[0], poly.shape[0]
    a, bm, bp, cm, cp = (np.empty((m, n)) for _ in range(5))
    K.cmv_coordinates_kernel(poly, pts, a, bm, bp, cm, cp)
    if rev:
        # Reversing the vertex order swaps the roles of the i+1 and i-1 sides.
        return CMVCoordinates(a[:, ::-1].copy(), bp[:, ::-1].copy(), bm[:, ::-1].copy(),
                              cp[:, ::-1].copy(), cm[:, ::-1].copy())
    return CMVCoordinates(a, bm, bp, cm, cp)


def cmv_node_weights(polygon, points) -> np.ndarray:
    """CMV weights of each vertex's value and gradient.

    Parameters
    ----------
    polygon : (n, 2) array_like
    points : (m, 2) array_like

    Returns
    -------
    (m, n, 3) float64
        ``W[p, i] = (w_f, w_x, w_y)`` so that the interpolant at point p is
        ``sum_i w_f f_i + w_x df/dx_i + w_y df/dy_i`` for one value and one
        gradient per vertex.
    """
    poly, rev = as_polygon(polygon)
    pts = as_points(points)
    out = np.empty((pts.shape[0], poly.shape[0], 3))
    K.cmv_node_weights_kernel(poly, pts, out)
    return np.ascontiguousarray(out[:, ::-1]) if rev else out


def cmv_interpolate(polygon, values, gradients, points) -> np.ndarray:
    """Interpolate per-vertex values and gradients with CMV coordinates.

    Parameters
    ----------
    polygon : (n, 2) array_like
    values : (n, k) or (n,) array_like
        Values at the vertices (k channels).
    gradients : (n, k, 2) or (n, 2) array_like
        Gradient ``(d/dx, d/dy)`` of each channel at each vertex; the edge data
        f+-, h+- are its components along the edges and their outward normals.
    points : (m, 2) array_like

    Returns
    -------
    (m, k) float64, or (m,) if ``values`` was 1-D.
    """
    n = as_polygon(polygon)[0].shape[0]  # the polygon first: its errors name it
    vals = np.asarray(values, dtype=np.float64)
    grads = np.asarray(gradients, dtype=np.float64)
    flat = vals.ndim == 1
    if flat:
        vals = vals[:, None]
        if grads.ndim == 2:
            grads = grads[:, None, :]
    if vals.ndim != 2 or vals.shape[0] != n:
        raise ValueError(f"values must have shape (n, k) with n = {n} vertices, got {np.shape(values)}")
    if grads.shape != vals.shape + (2,):
        raise ValueError(f"gradients must have shape {vals.shape + (2,)}, got {np.shape(gradients)}")
    if not (np.all(np.isfinite(vals)) and np.all(np.isfinite(grads))):
        raise ValueError("values or gradients contain NaN or Inf")
    W = cmv_node_weights(polygon, points)
    data = np.concatenate([vals[:, None, :], np.moveaxis(grads, 2, 1)], axis=1)  # (n, 3, k)
    out = np.einsum("pij,ijk->pk", W, data)
    return out[:, 0] if flat else out
