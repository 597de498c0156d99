"""Numba kernel of the simplifier: the error of candidate faces against the image."""

import numpy as np
from numba import njit, prange

from ._raster_kernels import CHUNK, WACHSPRESS, face_values, make_scratch
from ._scan import polygon_pixels
from .coords._cmv_kernels import edge_frames
from .coords._polygon_kernels import wachspress_corners

RMS, MAX, P95 = 0, 1, 2


@njit(cache=True, error_model="numpy", parallel=True)
def face_costs(offsets, loops, order, positions, colors, gradients, image, kind, metric, cap, out):
    """Error of interpolating each candidate face against the image, in 8-bit units.

    ``loops[offsets[j]:offsets[j + 1]]`` is candidate face j (positive area).
    Its pixels are found by the scanline rule, so a merged face scores exactly
    the union of its parts' pixels.  More than ``cap`` pixels (``cap > 0``)
    are thinned to ``cap`` evenly spaced ones in raster order: a deterministic
    sample stratified over the face's rows.  ``out[j]`` gets the RMS over
    pixels and channels, the maximum, or the 95th percentile of the absolute
    channel errors; 0 for a face that covers no pixel centre.  Faces are
    visited in ``order`` (a permutation: see
    :func:`gradmesh._threads.balanced_order`).
    """
    H, W, k = image.shape
    for t in prange(order.shape[0]):
        j = order[t]
        nodes = loops[offsets[j]:offsets[j + 1]]
        n = nodes.shape[0]
        poly = np.empty((n, 2))
        for i in range(n):
            poly[i, 0] = positions[nodes[i], 0]
            poly[i, 1] = positions[nodes[i], 1]
        tau, nrm, elen = edge_frames(poly)
        wcor = wachspress_corners(poly) if kind == WACHSPRESS else elen
        pix = polygon_pixels(poly[:, 0].copy(), poly[:, 1].copy(), 1.0, 1.0, H, W)
        cnt = pix.shape[0]
        take = cnt if cap <= 0 or cnt <= cap else cap
        if take == 0:
            out[j] = 0.0
            continue
        scratch = make_scratch(n)
        px = np.empty(CHUNK)
        py = np.empty(CHUNK)
        qs = np.empty(CHUNK, np.int64)
        wbuf = np.empty((CHUNK, n, 3))
        vals = np.empty((CHUNK, k))
        errs = np.empty(take * k if metric == P95 else 0)
        acc = 0.0
        worst = 0.0
        for s0 in range(0, take, CHUNK):
            m = min(CHUNK, take - s0)
            for s in range(m):
                q = pix[s0 + s if take == cnt else int((s0 + s + 0.5) * cnt / take)]
                r = q // W
                qs[s] = q
                px[s] = q - r * W + 0.5
                py[s] = r + 0.5
            face_values(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, px[:m], py[:m],
                        scratch, wbuf, vals)
            for s in range(m):
                r = qs[s] // W
                c = qs[s] - r * W
                for ch in range(k):
                    d = abs(vals[s, ch] - image[r, c, ch]) * 255.0
                    acc += d * d
                    worst = max(worst, d)
                    if metric == P95:
                        errs[(s0 + s) * k + ch] = d
        if metric == RMS:
            out[j] = np.sqrt(acc / (take * k))
        elif metric == MAX:
            out[j] = worst
        else:
            errs.sort()
            out[j] = errs[min(errs.shape[0] - 1, int(np.ceil(0.95 * errs.shape[0])) - 1)]
