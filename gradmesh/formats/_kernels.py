"""Numba kernel of the ``.gmz`` version 2 colour predictor.

Nodes are visited in index order; the parents of node i are its edge
neighbours j < i (``parents[start[i]:start[i + 1]]``, increasing).  Every
prediction is a float64 expression of already decoded values evaluated in
one fixed order and rounded by ``floor(x + 0.5)``, so any decoder that does
the same IEEE operations in the same order (the browser viewer's) gets the
same integers.  The formula is specified in ``docs/mesh-format.md``.
"""

import numpy as np
from numba import njit


@njit(cache=True)
def predict_colors(start, parents, pos, step, grad, cin, decode):
    """Colour residuals from codes (``decode`` False), or codes from residuals.

    Parameters
    ----------
    start : (N + 1,) int64
    parents : (P,) int64
    pos : (N, 2) float64
        Decoded node positions.
    step : float
        Colour step.
    grad : (N, k, 2) float64
        Decoded gradients.
    cin : (N, k) int64
        Colour codes, or their residuals when decoding.
    decode : bool

    Returns
    -------
    (N, k) int64
        The residuals, or the codes when decoding.

    The prediction of node i, channel c, is the mean over its parents j of
    ``step * code_j + (grad_j + grad_i) . (p_i - p_j) / 8`` (a quarter of the
    trapezoid rule along the edge: fitted gradients are noisy), in units of
    ``step``; 0 for a node without parents.
    """
    n, k = cin.shape
    cout = np.empty_like(cin)
    code = cout if decode else cin
    for i in range(n):
        lo, hi = start[i], start[i + 1]
        m = hi - lo
        for c in range(k):
            pred = 0
            if m > 0:
                acc = 0.0
                for t in range(lo, hi):
                    j = parents[t]
                    acc += (code[j, c] * step
                            + 0.125 * ((grad[j, c, 0] + grad[i, c, 0]) * (pos[i, 0] - pos[j, 0])
                                       + (grad[j, c, 1] + grad[i, c, 1]) * (pos[i, 1] - pos[j, 1])))
                pred = np.int64(np.floor(acc / m / step + 0.5))
            if decode:
                cout[i, c] = cin[i, c] + pred
            else:
                cout[i, c] = cin[i, c] - pred
    return cout
