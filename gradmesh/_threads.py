"""Work split for the threaded loops over faces."""

import threading
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba import njit

_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def in_threads(kernel, items: np.ndarray, *args) -> None:
    """``kernel(part, *args)`` for ``numba.get_num_threads()`` contiguous parts of
    ``items``, at once in Python threads (``kernel`` must be ``nogil``).

    This is ``prange``'s split of a loop over ``items`` (one contiguous run
    per thread: see :func:`balanced_order`), for kernels called from Python
    only: a ``parallel=True`` kernel is compiled twice over (its threaded
    loop is a function of its own that the kernel links in again, with all
    they call), which costs the first run seconds of compilation.  Parts
    must write disjoint outputs; the result does not depend on the split.
    """
    threads = min(numba.get_num_threads(), items.shape[0])
    if threads <= 1:
        kernel(items, *args)
        return
    with _POOLS_LOCK:
        pool = _POOLS.get(threads)
        if pool is None:
            pool = _POOLS[threads] = ThreadPoolExecutor(threads, "gradmesh")
    bounds = np.linspace(0, items.shape[0], threads + 1).round().astype(np.int64)
    futures = [pool.submit(kernel, items[bounds[t]:bounds[t + 1]], *args)
               for t in range(threads)]
    for f in futures:
        f.result()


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
