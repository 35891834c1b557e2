"""Per-label reductions over full-resolution points (numba kernels).

The segmentation's last passes run over every input point (12.8 M on a dense scan) and
reduce them per plane label: centroids and covariances, point-to-plane residuals, medians,
order statistics, the first point of each cell. NumPy does each with a sort or several
weighted ``bincount`` passes and temporary copies; these kernels do one or two linear
passes. Each returns exactly what its NumPy formulation returns (the same summation order,
the same order statistics), so results do not depend on which is used.

Labels are int64, -1 = no label; ``n_labels`` groups 0 .. n_labels - 1.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "group_cov",
    "group_first",
    "group_kth",
    "group_max",
    "group_median",
    "label_order",
    "plane_residuals",
]


@njit(cache=True)
def _label_order(label, n_labels):
    starts = np.zeros(n_labels + 1, np.int64)
    for i in range(len(label)):
        g = label[i]
        if g >= 0:
            starts[g + 1] += 1
    for g in range(n_labels):
        starts[g + 1] += starts[g]
    pos = starts[:-1].copy()
    order = np.empty(starts[n_labels], np.int64)
    for i in range(len(label)):
        g = label[i]
        if g >= 0:
            order[pos[g]] = i
            pos[g] += 1
    return order, starts


def label_order(label: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the labelled points grouped by label, in input order within a label
    (``np.argsort(label[label >= 0], kind="stable")`` mapped back to ``label``'s rows, by
    a counting sort), and ``starts`` (n_labels + 1,): label g's rows are
    ``order[starts[g]:starts[g + 1]]``. Labels >= ``n_labels`` are not allowed."""
    label = np.ascontiguousarray(label, np.int64)
    if len(label) and label.max(initial=-1) >= n_labels:
        raise ValueError(f"label {int(label.max())} >= n_labels={n_labels}")
    return _label_order(label, int(n_labels))


@njit(cache=True)
def _group_cov(p, label, n_labels):
    cnt = np.zeros(n_labels)
    s = np.zeros((n_labels, 3))
    for i in range(len(label)):
        g = label[i]
        if g >= 0:
            cnt[g] += 1.0
            for a in range(3):
                s[g, a] += p[i, a]
    cen = np.empty((n_labels, 3))
    for g in range(n_labels):
        c = max(cnt[g], 1.0)
        for a in range(3):
            cen[g, a] = s[g, a] / c
    m = np.zeros((n_labels, 6))
    for i in range(len(label)):
        g = label[i]
        if g >= 0:
            q0 = p[i, 0] - cen[g, 0]
            q1 = p[i, 1] - cen[g, 1]
            q2 = p[i, 2] - cen[g, 2]
            m[g, 0] += q0 * q0
            m[g, 1] += q0 * q1
            m[g, 2] += q0 * q2
            m[g, 3] += q1 * q1
            m[g, 4] += q1 * q2
            m[g, 5] += q2 * q2
    cov = np.empty((n_labels, 3, 3))
    for g in range(n_labels):
        c = max(cnt[g], 1.0)
        k = 0
        for a in range(3):
            for b in range(a, 3):
                v = m[g, k] / c
                cov[g, a, b] = v
                cov[g, b, a] = v
                k += 1
    return cnt, cen, cov


def group_cov(
    xyz_m: np.ndarray, label: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point count, centroid and population covariance of each label (two passes: the
    centroid first, then the centred products, as a weighted ``bincount`` sums them)."""
    p = np.ascontiguousarray(xyz_m, np.float64)
    return _group_cov(p, np.ascontiguousarray(label, np.int64), int(n_labels))


@njit(cache=True)
def _plane_residuals(p, label, n, d):
    out = np.empty(len(label))
    for i in range(len(label)):
        g = label[i]
        if g >= 0:
            # the order of NumPy's einsum("ij,ij->i") for 3 terms: (x z) + y
            dot = (p[i, 0] * n[g, 0] + p[i, 2] * n[g, 2]) + p[i, 1] * n[g, 1]
            out[i] = abs(dot + d[g])
        else:
            out[i] = np.inf
    return out


def plane_residuals(
    xyz_m: np.ndarray, label: np.ndarray, normals: np.ndarray, d: np.ndarray
) -> np.ndarray:
    """|n . x + d| of each point to its label's plane; inf for unlabelled points."""
    return _plane_residuals(
        np.ascontiguousarray(xyz_m, np.float64),
        np.ascontiguousarray(label, np.int64),
        np.ascontiguousarray(normals, np.float64),
        np.ascontiguousarray(d, np.float64),
    )


@njit(cache=True)
def _group_median(values, order, starts):
    n_labels = len(starts) - 1
    out = np.full(n_labels, np.nan)
    for g in range(n_labels):
        a, b = starts[g], starts[g + 1]
        if b > a:
            m = b - a
            part = np.partition(values[order[a:b]], m // 2)
            hi = part[m // 2]
            lo = hi if m % 2 else part[: m // 2].max()
            out[g] = 0.5 * (lo + hi)
    return out


def group_median(values: np.ndarray, label: np.ndarray, n_labels: int) -> np.ndarray:
    """Median of finite ``values`` per label (NaN for empty labels): the mean of the two
    middle order statistics, as ``np.median``."""
    values = np.ascontiguousarray(values, np.float64)
    if not np.isfinite(values).all():
        raise ValueError("group_median: values must be finite")
    order, starts = label_order(label, n_labels)
    return _group_median(values, order, starts)


@njit(cache=True)
def _group_kth(values, order, starts, frac):
    n_labels = len(starts) - 1
    out = np.full(n_labels, np.nan)
    for g in range(n_labels):
        a, b = starts[g], starts[g + 1]
        if b > a:
            k = int(np.floor(frac * (b - a - 1)))
            out[g] = np.partition(values[order[a:b]], k)[k]
    return out


def group_kth(values: np.ndarray, label: np.ndarray, n_labels: int, frac: float) -> np.ndarray:
    """Per label, the order statistic of index floor(frac x (n - 1)) of its n finite
    ``values`` (0: the minimum, 1: the maximum); NaN for empty labels."""
    values = np.ascontiguousarray(values, np.float64)
    if not np.isfinite(values).all():
        raise ValueError("group_kth: values must be finite")
    if not 0.0 <= frac <= 1.0:
        raise ValueError(f"frac must lie in [0, 1], got {frac}")
    order, starts = label_order(label, n_labels)
    return _group_kth(values, order, starts, float(frac))


@njit(cache=True)
def _group_first(label, n_labels):
    out = np.full(n_labels, -1, np.int64)
    for i in range(len(label)):
        g = label[i]
        if g >= 0 and out[g] < 0:
            out[g] = i
    return out


def group_first(label: np.ndarray, n_labels: int) -> np.ndarray:
    """Index of the first row of each label (-1 for empty labels): ``np.unique``'s
    ``return_index`` where ``label`` is its ``return_inverse``."""
    return _group_first(np.ascontiguousarray(label, np.int64), int(n_labels))


@njit(cache=True)
def _group_max(values, label, out):
    for i in range(len(label)):
        g = label[i]
        if g >= 0 and values[i] > out[g]:
            out[g] = values[i]
    return out


def group_max(values: np.ndarray, label: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """``np.maximum.at(initial.copy(), label, values)`` for labels >= 0 (NaN values are
    skipped, as ``np.fmax`` would)."""
    out = np.array(initial, np.float64, copy=True)
    return _group_max(
        np.ascontiguousarray(values, np.float64), np.ascontiguousarray(label, np.int64), out
    )


@njit(cache=True)
def _cell_grid(p, rows, cell):
    lo = np.full(3, np.inf)
    for r in range(len(rows)):
        i = rows[r]
        for a in range(3):
            if p[i, a] < lo[a]:
                lo[a] = p[i, a]
    hi = np.zeros(3, np.int64)
    for r in range(len(rows)):
        i = rows[r]
        c = cell[r] if len(cell) > 1 else cell[0]
        for a in range(3):
            v = np.int64(np.floor((p[i, a] - lo[a]) / c))
            if v > hi[a]:
                hi[a] = v
    return lo, hi + 1


@njit(cache=True)
def _cell_keys(p, rows, cell, lo, dims, label, pad):
    out = np.empty(len(rows), np.int64)
    for r in range(len(rows)):
        i = rows[r]
        c = cell[r] if len(cell) > 1 else cell[0]
        ci = np.int64(np.floor((p[i, 0] - lo[0]) / c)) + pad
        cj = np.int64(np.floor((p[i, 1] - lo[1]) / c)) + pad
        ck = np.int64(np.floor((p[i, 2] - lo[2]) / c)) + pad
        g = label[r] if len(label) else 0
        out[r] = ((g * dims[0] + ci) * dims[1] + cj) * dims[2] + ck
    return out


class CellGrid:
    """Cubic cells of the points ``rows`` of ``xyz_m``: the cell of a point is
    floor((x - min) / cell) per axis, the minimum over those points, ``cell_m`` one edge
    or one edge per point.

    ``dims`` are the cells per axis (largest index + 1); :meth:`keys` numbers the cells
    (optionally per label, so that the cells of different labels differ), with ``pad``
    empty cells added on each side. One pass per call, without the (N, 3) temporaries of
    the NumPy formulation (the same floor of the same quotients).
    """

    def __init__(self, xyz_m: np.ndarray, cell_m, rows: np.ndarray | None = None):
        self._p = np.ascontiguousarray(xyz_m, np.float64)
        n = len(self._p)
        self._rows = np.arange(n) if rows is None else np.ascontiguousarray(rows, np.int64)
        cell = np.atleast_1d(np.asarray(cell_m, np.float64))
        if len(cell) not in (1, len(self._rows)):
            raise ValueError("cell_m: one edge or one per point")
        if not (cell > 0).all():
            raise ValueError("cell_m must be > 0")
        self._cell = np.ascontiguousarray(cell)
        if len(self._rows) == 0:
            self.lo, self.dims = np.zeros(3), np.ones(3, np.int64)
        else:
            self.lo, self.dims = _cell_grid(self._p, self._rows, self._cell)

    def keys(self, label: np.ndarray | None = None, *, pad: int = 0) -> np.ndarray:
        """int64 key per point: ((label x D0 + i) x D1 + j) x D2 + k with D = dims + 2 pad
        and (i, j, k) the cell shifted by ``pad``; the caller checks that
        max(label + 1) x prod(D) fits in int64."""
        dims = self.dims + 2 * int(pad)
        lab = np.zeros(0, np.int64) if label is None else np.ascontiguousarray(label, np.int64)
        return _cell_keys(self._p, self._rows, self._cell, self.lo, dims, lab, int(pad))
