"""Work split for the threaded loops over faces."""

import numba
import numpy as np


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
    rank = np.argsort(-np.asarray(work, dtype=np.float64), kind="stable")
    threads = numba.get_num_threads()
    return np.ascontiguousarray(np.concatenate([rank[t::threads] for t in range(threads)]),
                                dtype=np.int64)
