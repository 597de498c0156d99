"""Numba kernels of the rasterizer: per-pixel interpolation inside faces.

Faces are passed flat: ``corners[offsets[f]:offsets[f + 1]]`` are the corner
positions of face f (counter-clockwise in the shoelace sense), ``nodes`` the
matching node indices; ``tau, nrm, elen`` the per-corner edge frames of
``edge_frames``.  Pixel ``(r, c)`` is evaluated at
``((c + 0.5) / sx, (r + 0.5) / sy)``.
"""

import numpy as np
from numba import njit, prange

from .coords._cmv_kernels import MOM_COLS, cmv_point, edge_frames, node_weights_from_coords
from ._scan import polygon_spans, span_capacity
from .coords._polygon_kernels import (mean_value_point, wachspress_corners,
                                      wachspress_point)

CMV, MV, WACHSPRESS = 0, 1, 2


@njit(cache=True, error_model="numpy")
def face_frames(corners, offsets):
    """Edge frames of every face, flat like ``corners``."""
    total = corners.shape[0]
    tau = np.empty((total, 2))
    nrm = np.empty((total, 2))
    elen = np.empty(total)
    wcor = np.empty(total)
    for f in range(offsets.shape[0] - 1):
        lo, hi = offsets[f], offsets[f + 1]
        t, nn, e = edge_frames(corners[lo:hi])
        tau[lo:hi] = t
        nrm[lo:hi] = nn
        elen[lo:hi] = e
        wcor[lo:hi] = wachspress_corners(corners[lo:hi])
    return tau, nrm, elen, wcor


@njit(cache=True, error_model="numpy")
def make_scratch(maxn):
    """Per-thread scratch for ``interpolate_point`` on faces of up to ``maxn`` corners."""
    return (np.empty(maxn), np.empty(maxn), np.empty((maxn, MOM_COLS)), np.empty((5, 1, maxn)),
            np.empty((1, maxn, 3)), np.empty(maxn), np.empty(maxn + 1), np.empty(maxn + 1))


@njit(cache=True, error_model="numpy")
def interpolate_point(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, x, y,
                      scratch, out):
    """Interpolated colour ``out (k,)`` at (x, y) inside one face.

    ``poly, tau, nrm, elen, wcor, nodes`` are the face's slices of the flat
    arrays; CMV uses colours and gradients, MV and Wachspress colours only.
    """
    ux, uy, mom, c, wts, s1, s2, s3 = scratch
    n = poly.shape[0]
    k = out.shape[0]
    for ch in range(k):
        out[ch] = 0.0
    if kind == CMV:
        cmv_point(poly, tau, nrm, elen, x, y, ux, uy, mom, c[0], c[1], c[2], c[3], c[4], 0)
        node_weights_from_coords(n, tau, nrm, c, wts, 0)
        for i in range(n):
            v = nodes[i]
            for ch in range(k):
                out[ch] += (wts[0, i, 0] * colors[v, ch] + wts[0, i, 1] * gradients[v, ch, 0]
                            + wts[0, i, 2] * gradients[v, ch, 1])
        return
    if kind == MV:
        mean_value_point(poly, x, y, ux, uy, s1, s2, c[0], 0)
    else:
        wachspress_point(poly, wcor, x, y, ux, uy, s1, s2, s3, c[0], 0)
    for i in range(n):
        v = nodes[i]
        for ch in range(k):
            out[ch] += c[0, 0, i] * colors[v, ch]


@njit(cache=True, error_model="numpy", parallel=True)
def render_kernel(corners, offsets, nodes, tau, nrm, elen, wcor, colors, gradients, sx, sy, kind,
                  out):
    """Interpolate the pixels of ``out (H, W, k)`` face by face.

    ``colors (N, k)``, ``gradients (N, k, 2)``.  Each face's pixels come from
    the same scanline rule as the face map, so faces write disjoint pixels
    and run in parallel; the face's arrays are sliced once per face, not per
    pixel (slicing shared arrays per pixel costs reference-count traffic
    that also stops the threads from scaling).  Pixels of no face are left
    as they are.
    """
    H, W, k = out.shape
    for f in prange(offsets.shape[0] - 1):
        lo, hi = offsets[f], offsets[f + 1]
        n = hi - lo
        poly = corners[lo:hi]
        ftau, fnrm, felen, fwcor, fnodes = tau[lo:hi], nrm[lo:hi], elen[lo:hi], wcor[lo:hi], nodes[lo:hi]
        ys = poly[:, 1].copy()
        spans = np.empty((span_capacity(ys, n, sy), 3), np.int64)
        ns = polygon_spans(poly[:, 0].copy(), ys, sx, sy, H, W, spans)
        scratch = make_scratch(n)
        vals = np.empty(k)
        for q in range(ns):
            r = spans[q, 0]
            y = (r + 0.5) / sy
            for col in range(spans[q, 1], spans[q, 2]):
                interpolate_point(kind, poly, ftau, fnrm, felen, fwcor, fnodes, colors, gradients,
                                  (col + 0.5) / sx, y, scratch, vals)
                for ch in range(k):
                    out[r, col, ch] = vals[ch]
