"""The shared int64 sort kernel against numpy."""

import numpy as np
import pytest

from gradmesh._sort import sort_ints


@pytest.mark.parametrize("n", [0, 1, 2, 15, 16, 17, 200, 5000])
def test_sort_ints_matches_numpy(n):
    rng = np.random.default_rng(n)
    a = rng.integers(-50, 50, n)          # many ties
    expect = np.sort(a)
    sort_ints(a)
    np.testing.assert_array_equal(a, expect)


def test_sort_ints_sorts_in_place_a_sorted_and_a_reversed_run():
    a = np.arange(1000, dtype=np.int64)
    sort_ints(a[::-1].copy())
    b = a[::-1].copy()
    sort_ints(b)
    np.testing.assert_array_equal(b, a)
    sort_ints(a)
    np.testing.assert_array_equal(a, np.arange(1000))
