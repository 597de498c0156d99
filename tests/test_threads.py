"""The work split of the threaded kernels (``gradmesh._threads``)."""

import numpy as np
import pytest
from numba import njit

from conftest import at_one_and_two_threads, numba_threads
from gradmesh._threads import in_threads
from gradmesh.quadtree import cubic_residuals


@njit(nogil=True)
def _count(items, seen, scale):
    for i in items:
        seen[i] += scale


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("n", [0, 1, 2, 3, 17, 1000])
def test_every_item_runs_exactly_once(n, threads):
    seen = np.zeros(n, np.int64)
    items = np.random.default_rng(n).permutation(n)
    with numba_threads(threads):
        in_threads(_count, items, seen, 3)
    assert np.array_equal(seen, np.full(n, 3))


def test_a_failing_part_raises_in_the_caller():
    def kernel(items):
        if 3 in items:
            raise ValueError("part with item 3")

    with numba_threads(2), pytest.raises(ValueError, match="item 3"):
        in_threads(kernel, np.arange(4))


def test_cubic_residuals_same_at_one_and_two_threads():
    img = np.random.default_rng(3).random((37, 29, 3))
    one, two = at_one_and_two_threads(lambda: cubic_residuals(img, 5, 4))
    assert np.array_equal(one, two)
