"""Array helpers shared by the stages."""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["sorted_unique", "unique_inverse_counts"]


def sorted_unique(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` of an integer array, by a sort.

    NumPy >= 2.3 finds the unique values of a plain ``np.unique`` call (no index, inverse
    or counts) with a hash table, which on millions of integers is 30-100x slower than
    sorting (12 M distinct voxel keys: 19 s against 0.14 s, NumPy 2.4.6).
    """
    v = np.asarray(values).ravel()
    if v.dtype.kind not in "iub":
        raise TypeError(f"sorted_unique: integer values expected, got {v.dtype}")
    if len(v) == 0:
        return v.copy()
    s = np.sort(v)
    return s[np.r_[True, s[1:] != s[:-1]]]


def unique_inverse_counts(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(key, return_inverse=True, return_counts=True)`` of a 1-D integer key.

    The same sorted unique keys, inverse and counts, by hashing (``pandas.factorize`` with
    ``sort=True``: O(N) over the points plus a sort of the M unique keys) instead of a
    full O(N log N) sort: 4-5x faster where keys repeat (coarse cells of millions of points:
    12.8 M points in 0.77 M cells, 0.3-0.4 s against 1.4-2.1 s), but 1.5-3.5x slower where
    most keys are distinct (7.5 M voxels of 12.8 M points), so callers use it only for
    coarse cells and part labels.

    Returns
    -------
    unique : (M,) ndarray
    inverse : (N,) int64 ndarray
    counts : (M,) int64 ndarray
    """
    key = np.asarray(key).ravel()
    if len(key) == 0:
        return key.copy(), np.zeros(0, np.int64), np.zeros(0, np.int64)
    codes, uniq = pd.factorize(key, sort=True)
    codes = codes.astype(np.int64, copy=False)
    return np.asarray(uniq), codes, np.bincount(codes, minlength=len(uniq)).astype(np.int64)
