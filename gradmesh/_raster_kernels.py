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
def render_kernel(fmap, corners, offsets, nodes, tau, nrm, elen, wcor, colors, gradients,
                  sx, sy, kind, out):
    """Interpolate every pixel of ``out (H, W, k)`` inside the face ``fmap`` names.

    ``colors (N, k)``, ``gradients (N, k, 2)``; pixels with ``fmap < 0`` get 0.
    """
    H, W, k = out.shape
    maxn = 0
    for f in range(offsets.shape[0] - 1):
        maxn = max(maxn, offsets[f + 1] - offsets[f])
    for r in prange(H):
        scratch = make_scratch(maxn)
        y = (r + 0.5) / sy
        for col in range(W):
            f = fmap[r, col]
            if f < 0:
                out[r, col, :] = 0.0
                continue
            lo, hi = offsets[f], offsets[f + 1]
            interpolate_point(kind, corners[lo:hi], tau[lo:hi], nrm[lo:hi], elen[lo:hi],
                              wcor[lo:hi], nodes[lo:hi], colors, gradients, (col + 0.5) / sx, y,
                              scratch, out[r, col])
