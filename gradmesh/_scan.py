"""Scanline coverage of polygons by pixel centres (numba kernels).

Pixel (row r, col c) of an image rendered at scales ``(sx, sy)`` (output
pixels per mesh unit along x and y) is sampled at
``((c + 0.5) / sx, (r + 0.5) / sy)`` in mesh coordinates.  A centre
belongs to a polygon when it lies in the half-open spans between the
polygon's crossings with the centre's row, with edges taken half-open in y.
The crossing of an edge is computed from its end points in a canonical
order, so two faces sharing an edge see the same crossing bit for bit and
every pixel centre of a tiling belongs to exactly one face.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, error_model="numpy")
def _crossing(ax, ay, bx, by, y):
    """x where edge (a, b) meets the line y, from canonically ordered ends."""
    if (ay, ax) > (by, bx):
        ax, ay, bx, by = bx, by, ax, ay
    return ax + (y - ay) * (bx - ax) / (by - ay)


@njit(cache=True, error_model="numpy")
def polygon_spans(xs, ys, sx, sy, height, width, out):
    """Pixel spans covered by one polygon.

    Parameters
    ----------
    xs, ys : (n,) float64
        Polygon vertices in mesh coordinates.
    sx, sy : float
        Output pixels per mesh unit along x and y.
    height, width : int
        Output image size (pixels outside it are clipped).
    out : (k, 3) int64
        Receives rows ``(row, col_start, col_stop)``; must be large enough
        (``span_capacity`` gives a bound).

    Returns
    -------
    int
        Number of spans written.
    """
    # np.int64(0): a literal 0 would compile a second copy of the scan (the
    # renderer and the optimiser pass int64 rows).
    return polygon_spans_rows(xs, ys, sx, sy, np.int64(0), height, width, out)


@njit(cache=True, error_model="numpy")
def face_rows(ys, sy, row0, row1):
    """Output rows ``[r0, r1)`` of a polygon's pixel centres, clipped to ``[row0, row1)``."""
    r0 = max(row0, int(np.ceil(ys.min() * sy - 0.5)))
    r1 = min(row1, int(np.ceil(ys.max() * sy - 0.5)))
    return r0, r1


@njit(cache=True, error_model="numpy")
def polygon_spans_rows(xs, ys, sx, sy, row0, row1, width, out):
    """:func:`polygon_spans` for the output rows ``[row0, row1)`` only (a strip).

    Capacity of ``out``: ``(r1 - r0) * (n // 2 + 1)`` with ``face_rows``.
    """
    n = xs.shape[0]
    r0, r1 = face_rows(ys, sy, row0, row1)
    xc = np.empty(n)
    k = 0
    for r in range(r0, r1):
        y = (r + 0.5) / sy
        m = 0
        for i in range(n):
            j = i + 1 if i + 1 < n else 0
            ay = ys[i]
            by = ys[j]
            if (ay <= y < by) or (by <= y < ay):
                xc[m] = _crossing(xs[i], ay, xs[j], by, y)
                m += 1
        if m < 2:
            continue
        # Insertion sort: rows cross few edges, and numba's sort costs
        # ~0.2 us a call (most of a small face's scan).
        for q in range(1, m):
            x = xc[q]
            i = q - 1
            while i >= 0 and xc[i] > x:
                xc[i + 1] = xc[i]
                i -= 1
            xc[i + 1] = x
        for q in range(0, m - 1, 2):
            c0 = max(0, int(np.ceil(xc[q] * sx - 0.5)))
            c1 = min(width, int(np.ceil(xc[q + 1] * sx - 0.5)))
            if c1 > c0:
                out[k, 0] = r
                out[k, 1] = c0
                out[k, 2] = c1
                k += 1
    return k


@njit(cache=True, error_model="numpy")
def span_capacity(ys, n, sy):
    """Upper bound on the spans of an n-gon with vertex ordinates ``ys``."""
    return (int((ys.max() - ys.min()) * sy) + 2) * (n // 2 + 1)


@njit(cache=True, error_model="numpy")
def polygon_pixels(xs, ys, sx, sy, height, width):
    """Flat indices ``row * width + col`` of the pixel centres inside a polygon."""
    spans = np.empty((span_capacity(ys, xs.shape[0], sy), 3), np.int64)
    k = polygon_spans(xs, ys, sx, sy, height, width, spans)
    total = 0
    for s in range(k):
        total += spans[s, 2] - spans[s, 1]
    out = np.empty(total, np.int64)
    q = 0
    for s in range(k):
        base = spans[s, 0] * width
        for c in range(spans[s, 1], spans[s, 2]):
            out[q] = base + c
            q += 1
    return out


@njit(cache=True, error_model="numpy", parallel=True)
def face_map(positions, face_nodes, face_offsets, sx, sy, height, width, out):
    """Label every pixel with the face containing its centre (-1 if none).

    ``face_nodes[face_offsets[f]:face_offsets[f + 1]]`` are the nodes of face f.
    Faces of a tiling cover disjoint pixels, so they are filled in parallel.
    """
    nf = face_offsets.shape[0] - 1
    out[:] = -1
    for f in prange(nf):
        lo = face_offsets[f]
        hi = face_offsets[f + 1]
        xs = np.empty(hi - lo)
        ys = np.empty(hi - lo)
        for i in range(hi - lo):
            xs[i] = positions[face_nodes[lo + i], 0]
            ys[i] = positions[face_nodes[lo + i], 1]
        pix = polygon_pixels(xs, ys, sx, sy, height, width)
        for q in range(pix.shape[0]):
            out[pix[q]] = f
