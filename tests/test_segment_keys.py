"""``jointmap.arrays.unique_inverse_counts``: hashing gives what ``np.unique`` gives."""

from __future__ import annotations

import numpy as np
import pytest

from jointmap.arrays import unique_inverse_counts


@pytest.mark.parametrize("n_keys", [1, 7, 5000])
def test_same_as_numpy_unique(n_keys):
    rng = np.random.default_rng(n_keys)
    key = rng.integers(-(2**40), 2**40, n_keys)[rng.integers(0, n_keys, 20000)]
    want = np.unique(key, return_inverse=True, return_counts=True)
    got = unique_inverse_counts(key)
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(w.ravel(), g)
    assert got[1].dtype == np.int64 and got[2].dtype == np.int64


def test_hand_values_and_empty():
    u, inv, cnt = unique_inverse_counts(np.array([5, -2, 5, 9, -2, 5]))
    assert u.tolist() == [-2, 5, 9] and inv.tolist() == [1, 0, 1, 2, 0, 1]
    assert cnt.tolist() == [2, 3, 1]
    u, inv, cnt = unique_inverse_counts(np.zeros(0, np.int64))
    assert len(u) == len(inv) == len(cnt) == 0
