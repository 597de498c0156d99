"""The sort that several kernels share, compiled once.

numba compiles its quicksort into every kernel that calls ``ndarray.sort``,
once per process: the fit's and the simplifier's sorts cost both warm-up
workers the same seconds.  Called through one cached kernel, the first
worker compiles it and the other loads it.
"""

from numba import njit


@njit(cache=True, error_model="numpy", nogil=True)
def sort_ints(a):
    """Sort the int64 array ``a`` in place."""
    a.sort()
