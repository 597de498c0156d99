"""Numba kernel of :mod:`gradmesh.quadtree`: how far each cell of a grid is
from a cubic polynomial.

A cell ``(i, j)`` of a ``rows x cols`` grid over a ``width x height`` image
spans ``[width j / cols, width (j + 1) / cols) x [height i / rows, ...)``;
its pixels are those whose centres ``(c + 0.5, r + 0.5)`` lie in it.  The
cubic is fitted to them by least squares in the cell's own coordinates
``u, v`` in ``[-1, 1]`` (so the normal matrix is well scaled whatever the
cell's size and place), one cubic per channel.
"""

import numpy as np
from numba import njit

from ._threads import in_threads

N_TERMS = 10  # 1, u, v, u^2, uv, v^2, u^3, u^2 v, u v^2, v^3


@njit(cache=True, error_model="numpy", inline="always")
def _terms(u, v, phi):
    phi[0] = 1.0
    phi[1] = u
    phi[2] = v
    phi[3] = u * u
    phi[4] = u * v
    phi[5] = v * v
    phi[6] = u * u * u
    phi[7] = u * u * v
    phi[8] = u * v * v
    phi[9] = v * v * v


@njit(cache=True, error_model="numpy", inline="always")
def _span(lo, hi):
    """Pixels ``[a, b)`` whose centres ``p + 0.5`` lie in ``[lo, hi)``."""
    return int(np.ceil(lo - 0.5)), int(np.ceil(hi - 0.5))


@njit(cache=True, error_model="numpy")
def _solve_spd(gram, rhs):
    """Solve ``gram x = rhs`` (upper triangle of ``gram`` given) by Cholesky,
    with ``1e-12`` of the largest diagonal added to the diagonal.

    The shift keeps a rank-deficient basis (a cell a pixel or two high has
    too few rows for a cubic in v) solvable, with a fit as good as the
    least-squares one to O(shift); the residual is stationary at the
    optimum, so it moves by far less.  (numpy's lstsq per cell was 4x
    slower over the whole pass.)"""
    n = gram.shape[0]
    shift = 0.0
    for a in range(n):
        shift = max(shift, gram[a, a])
    shift *= 1e-12
    low = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1):
            acc = gram[b, a] + (shift if a == b else 0.0)
            for c in range(b):
                acc -= low[a, c] * low[b, c]
            if a == b:
                low[a, a] = np.sqrt(acc) if acc > 0.0 else np.sqrt(shift) + 1e-300
            else:
                low[a, b] = acc / low[b, b]
    x = rhs.copy()
    for ch in range(x.shape[1]):
        for a in range(n):
            acc = x[a, ch]
            for c in range(a):
                acc -= low[a, c] * x[c, ch]
            x[a, ch] = acc / low[a, a]
        for a in range(n - 1, -1, -1):
            acc = x[a, ch]
            for c in range(a + 1, n):
                acc -= low[c, a] * x[c, ch]
            x[a, ch] = acc / low[a, a]
    return x


def cubic_residuals(img, rows, cols, out):
    """``out[i, j]``: root mean square residual of the least-squares cubic of
    cell ``(i, j)`` over its pixels and channels, with the fitted terms'
    degrees of freedom taken out (``sqrt(SSR / (k (N - rank)))``, the rank
    of the cubic basis on the cell's pixels: 10 from 4 x 4 pixels up); 0 for
    a cell of at most ``rank`` pixels.  ``img (H, W, k)``, ``out (rows, cols)``."""
    in_threads(_cubic_cells, np.arange(rows * cols), img, rows, cols, out)


@njit(cache=True, error_model="numpy", nogil=True)
def _cubic_cells(cells, img, rows, cols, out):
    height, width, k = img.shape
    for cell in cells:
        i = cell // cols
        j = cell % cols
        y0 = height * i / rows
        y1 = height * (i + 1) / rows
        x0 = width * j / cols
        x1 = width * (j + 1) / cols
        r0, r1 = _span(y0, y1)
        c0, c1 = _span(x0, x1)
        r0, r1 = max(r0, 0), min(r1, height)
        c0, c1 = max(c0, 0), min(c1, width)
        n = (r1 - r0) * (c1 - c0)
        # Rank of the cubic basis on an nr x nc block of pixels: the
        # monomials u^a v^b with a < nc and b < nr.
        rank = 0
        for a in range(4):
            for b in range(4 - a):
                if a < c1 - c0 and b < r1 - r0:
                    rank += 1
        if n <= rank:
            out[i, j] = 0.0
            continue
        xc, hx = 0.5 * (x0 + x1), 0.5 * (x1 - x0)
        yc, hy = 0.5 * (y0 + y1), 0.5 * (y1 - y0)
        gram = np.zeros((N_TERMS, N_TERMS))
        rhs = np.zeros((N_TERMS, k))
        phi = np.empty(N_TERMS)
        for r in range(r0, r1):
            v = (r + 0.5 - yc) / hy
            for c in range(c0, c1):
                _terms((c + 0.5 - xc) / hx, v, phi)
                for a in range(N_TERMS):
                    pa = phi[a]
                    for b in range(a, N_TERMS):
                        gram[a, b] += pa * phi[b]
                    for ch in range(k):
                        rhs[a, ch] += pa * img[r, c, ch]
        coef = _solve_spd(gram, rhs)
        ssr = 0.0
        for r in range(r0, r1):
            v = (r + 0.5 - yc) / hy
            for c in range(c0, c1):
                _terms((c + 0.5 - xc) / hx, v, phi)
                for ch in range(k):
                    e = img[r, c, ch]
                    for a in range(N_TERMS):
                        e -= phi[a] * coef[a, ch]
                    ssr += e * e
        out[i, j] = np.sqrt(ssr / (k * (n - rank)))
