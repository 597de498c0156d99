"""Numba kernels of the rasterizer: per-pixel interpolation inside faces.

Faces are passed flat: ``corners[offsets[f]:offsets[f + 1]]`` are the corner
positions of face f (counter-clockwise in the shoelace sense), ``nodes`` the
matching node indices; ``tau, nrm, elen`` the per-corner edge frames of
``edge_frames``.  Pixel ``(r, c)`` is evaluated at
``((c + 0.5) / sx, (r + 0.5) / sy)``.
"""

import numpy as np
from numba import njit, prange

from .coords._cmv_kernels import cmv_point, edge_frames, node_weights_from_coords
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
        ux = np.empty(maxn)
        uy = np.empty(maxn)
        mom = np.empty((maxn, 9))
        c = np.empty((5, 1, maxn))
        wts = np.empty((1, maxn, 3))
        s1 = np.empty(maxn)
        s2 = np.empty(maxn + 1)
        s3 = np.empty(maxn + 1)
        y = (r + 0.5) / sy
        for col in range(W):
            f = fmap[r, col]
            for ch in range(k):
                out[r, col, ch] = 0.0
            if f < 0:
                continue
            lo, hi = offsets[f], offsets[f + 1]
            n = hi - lo
            x = (col + 0.5) / sx
            poly = corners[lo:hi]
            if kind == CMV:
                cmv_point(poly, tau[lo:hi], nrm[lo:hi], elen[lo:hi], x, y, ux, uy, mom,
                          c[0], c[1], c[2], c[3], c[4], 0)
                node_weights_from_coords(n, tau[lo:hi], nrm[lo:hi], c, wts, 0)
                for i in range(n):
                    v = nodes[lo + i]
                    for ch in range(k):
                        out[r, col, ch] += (wts[0, i, 0] * colors[v, ch]
                                            + wts[0, i, 1] * gradients[v, ch, 0]
                                            + wts[0, i, 2] * gradients[v, ch, 1])
            else:
                if kind == MV:
                    mean_value_point(poly, x, y, ux, uy, s1, s2, c[0], 0)
                else:
                    wachspress_point(poly, wcor[lo:hi], x, y, ux, uy, s1, s2, s3, c[0], 0)
                for i in range(n):
                    v = nodes[lo + i]
                    for ch in range(k):
                        out[r, col, ch] += c[0, 0, i] * colors[v, ch]
