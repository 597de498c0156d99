"""Pure-numpy references for the export tiles: shading a lattice and reading its files back."""

from __future__ import annotations

import numpy as np


def tile_points(tile):
    """Kept grid rows and columns of a tile ``(r0, r1, c0, c1, step)``, written out by hand."""
    r0, r1, c0, c1, step = (int(v) for v in tile)
    rows = list(range(r0, r1, step)) + [r1]
    cols = list(range(c0, c1, step)) + [c1]
    return np.array(rows), np.array(cols)


def shade(fine, colors, tiles, scale, bilinear=False):
    """Each pixel centre of a ``scale`` x render shaded by the tile holding it.

    Linear triangles split along the top-right to bottom-left diagonal (PDF
    type 5) or bilinear patches; ``colors (R, C, k)`` uint8 at grid points
    ``(c / fine, r / fine)``.  Returns ``(H, W, k)`` in [0, 1].
    """
    nr, nc, k = colors.shape
    h, w = int(round((nr - 1) / fine * scale)), int(round((nc - 1) / fine * scale))
    out = np.full((h, w, k), np.nan)
    q = colors / 255.0
    for tile in tiles:
        rows, cols = tile_points(tile)
        y0, y1 = rows[0] / fine, rows[-1] / fine
        x0, x1 = cols[0] / fine, cols[-1] / fine
        # Pixel centres in [y0, y1) x [x0, x1) (the half-open rule of abutting tiles).
        py = np.arange(int(np.ceil(y0 * scale - 0.5)), int(np.ceil(y1 * scale - 0.5)))
        px = np.arange(int(np.ceil(x0 * scale - 0.5)), int(np.ceil(x1 * scale - 0.5)))
        py, px = py[(py >= 0) & (py < h)], px[(px >= 0) & (px < w)]
        gy, gx = (py + 0.5) / scale * fine, (px + 0.5) / scale * fine   # grid units
        a = np.clip(np.searchsorted(rows, gy, side="right") - 1, 0, len(rows) - 2)
        c = np.clip(np.searchsorted(cols, gx, side="right") - 1, 0, len(cols) - 2)
        v = ((gy - rows[a]) / (rows[a + 1] - rows[a]))[:, None, None]
        u = ((gx - cols[c]) / (cols[c + 1] - cols[c]))[None, :, None]
        A, B = np.meshgrid(a, c, indexing="ij")
        q00, q01 = q[rows[A], cols[B]], q[rows[A], cols[B + 1]]
        q10, q11 = q[rows[A + 1], cols[B]], q[rows[A + 1], cols[B + 1]]
        if bilinear:
            val = (1 - v) * ((1 - u) * q00 + u * q01) + v * ((1 - u) * q10 + u * q11)
        else:
            upper = (u + v) <= 1
            val = np.where(upper, q00 + u * (q01 - q00) + v * (q10 - q00),
                           q11 + (1 - u) * (q10 - q11) + (1 - v) * (q01 - q11))
        out[np.ix_(py, px)] = val
    return out
