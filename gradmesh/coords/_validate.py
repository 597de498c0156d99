"""Input validation shared by the public coordinate functions.

Every public function funnels its polygon and points through here, so the
kernels can assume a simple, counter-clockwise polygon with distinct
consecutive vertices and finite float64 data.
"""

from __future__ import annotations

import numpy as np


def as_points(points, name: str = "points", dim: int = 2) -> np.ndarray:
    """Return ``points`` as a C-contiguous ``(m, dim) float64`` array.

    A single point of shape ``(dim,)`` is accepted and promoted to ``(1, dim)``.
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (m, {dim}), got {np.shape(points)}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise ValueError(f"{name} contains NaN or Inf (row {bad})")
    return np.ascontiguousarray(arr)


def signed_area(poly: np.ndarray) -> float:
    """Shoelace signed area of a closed polygon ``(n, 2)``; positive if counter-clockwise."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _orient(a, b, c) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(a, b, c) -> bool:
    """c collinear with a-b is within its bounding box."""
    return (min(a[0], b[0]) <= c[0] <= max(a[0], b[0])
            and min(a[1], b[1]) <= c[1] <= max(a[1], b[1]))


def _segments_intersect(a, b, c, d) -> bool:
    d1, d2 = _orient(c, d, a), _orient(c, d, b)
    d3, d4 = _orient(a, b, c), _orient(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and d1 != 0 and d2 != 0 and \
            ((d3 > 0) != (d4 > 0)) and d3 != 0 and d4 != 0:
        return True
    return ((d1 == 0 and _on_segment(c, d, a)) or (d2 == 0 and _on_segment(c, d, b))
            or (d3 == 0 and _on_segment(a, b, c)) or (d4 == 0 and _on_segment(a, b, d)))


def find_self_intersection(poly: np.ndarray):
    """Return ``(i, j)`` for two non-adjacent edges that touch or cross, else ``None``.

    Edge ``i`` runs from vertex ``i`` to ``i + 1``.  Adjacent edges share a
    vertex by construction and are only checked for folding back onto each
    other (a zero-angle spike).
    """
    n = len(poly)
    if n < 4:
        return None
    pts = [tuple(p) for p in poly]
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        # Adjacent edge folding back over this one: collinear and overlapping.
        c = pts[(i + 2) % n]
        if _orient(a, b, c) == 0 and ((b[0] - a[0]) * (c[0] - b[0]) + (b[1] - a[1]) * (c[1] - b[1])) < 0:
            return (i, (i + 1) % n)
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if _segments_intersect(a, b, pts[j], pts[(j + 1) % n]):
                return (i, j)
    return None


def as_polygon(polygon, name: str = "polygon", check_simple: bool = True):
    """Validate a polygon and return it counter-clockwise.

    Parameters
    ----------
    polygon : (n, 2) array_like
        Vertices in either orientation, not repeated at the end.

    Returns
    -------
    poly : (n, 2) float64
        Counter-clockwise copy of the polygon.
    reversed_ : bool
        True if the input was clockwise and ``poly`` lists it backwards, i.e.
        ``poly[j] == polygon[n - 1 - j]``.

    Raises
    ------
    ValueError
        Wrong shape, fewer than 3 vertices, NaN/Inf, repeated consecutive
        vertices, zero area, or self-intersection.
    """
    arr = np.asarray(polygon, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {np.shape(polygon)}")
    n = arr.shape[0]
    if n < 3:
        raise ValueError(f"{name} needs at least 3 vertices, got {n}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or Inf")
    nxt = np.roll(arr, -1, axis=0)
    rep = np.all(arr == nxt, axis=1)
    if np.any(rep):
        i = int(np.argmax(rep))
        raise ValueError(f"{name} repeats vertex {i} as vertex {(i + 1) % n} (consecutive duplicates)")
    area = signed_area(arr)
    scale = float(np.ptp(arr, axis=0).max())
    if not abs(area) > 1e-14 * scale * scale:
        raise ValueError(f"{name} has zero area")
    if check_simple:
        hit = find_self_intersection(arr)
        if hit is not None:
            raise ValueError(f"{name} is not simple: edges {hit[0]} and {hit[1]} intersect")
    if area < 0:
        return np.ascontiguousarray(arr[::-1]), True
    return np.ascontiguousarray(arr), False


def is_strictly_convex(poly_ccw: np.ndarray) -> bool:
    """True if every corner of the counter-clockwise polygon turns strictly left."""
    prv = np.roll(poly_ccw, 1, axis=0)
    nxt = np.roll(poly_ccw, -1, axis=0)
    cross = ((poly_ccw[:, 0] - prv[:, 0]) * (nxt[:, 1] - poly_ccw[:, 1])
             - (poly_ccw[:, 1] - prv[:, 1]) * (nxt[:, 0] - poly_ccw[:, 0]))
    scale = np.hypot(*(poly_ccw - prv).T) * np.hypot(*(nxt - poly_ccw).T)
    return bool(np.all(cross > 1e-12 * scale))


def unreverse(w: np.ndarray, reversed_: bool) -> np.ndarray:
    """Map per-vertex columns computed on the CCW copy back to the input order."""
    return np.ascontiguousarray(w[:, ::-1]) if reversed_ else w
