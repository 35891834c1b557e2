"""Array helpers shared by the stages."""

from __future__ import annotations

import numpy as np

__all__ = ["sorted_unique"]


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
