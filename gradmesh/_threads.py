"""Work split for the threaded loops over faces."""

import numba
import numpy as np
from numba import njit


def balanced_order(work: np.ndarray) -> np.ndarray:
    """An iteration order that gives each thread about the same work.

    numba's ``prange`` hands each thread one contiguous run of iterations,
    and the costly items (large faces) tend to come together, so items are
    dealt out round-robin by decreasing ``work``: run t gets ranks t, t + T,
    t + 2T, ...  Only the split depends on the order, not the results.

    Parameters
    ----------
    work : (m,) array_like
        Estimated cost of each item.

    Returns
    -------
    (m,) int64
        A permutation of ``range(m)``.
    """
    return deal(np.ascontiguousarray(work, dtype=np.float64), numba.get_num_threads())


@njit(cache=True, error_model="numpy")
def deal(work, threads):
    """``balanced_order`` for ``threads`` threads, callable from compiled code."""
    rank = np.argsort(-work, kind="mergesort")
    out = np.empty(rank.shape[0], np.int64)
    q = 0
    for t in range(threads):
        for i in range(t, rank.shape[0], threads):
            out[q] = rank[i]
            q += 1
    return out
