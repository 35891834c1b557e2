"""Per-label kernels (jointmap.segment.groups) against hand values and their NumPy forms."""

import numpy as np
import pytest

from jointmap.segment import groups


def test_group_cov_hand_values_and_numpy_form():
    # label 0: (0,0,0), (2,0,0): centroid (1,0,0), var_x 1; label 1: one point; label 2 empty
    p = np.array([[0.0, 0, 0], [5, 5, 5], [2, 0, 0], [9, 9, 9]])
    lab = np.array([0, 1, 0, -1])
    cnt, cen, cov = groups.group_cov(p, lab, 3)
    np.testing.assert_array_equal(cnt, [2, 1, 0])
    np.testing.assert_array_equal(cen[0], [1, 0, 0])
    np.testing.assert_array_equal(cen[1], [5, 5, 5])
    assert cov[0, 0, 0] == 1.0 and cov[0, 1, 1] == 0.0 and (cov[1] == 0).all()
    rng = np.random.default_rng(3)
    p = rng.normal(size=(20000, 3)) * 40 + 1000
    lab = rng.integers(-1, 17, len(p))
    cnt, cen, cov = groups.group_cov(p, lab, 17)
    for g in (0, 16):
        q = p[lab == g]
        np.testing.assert_allclose(cen[g], q.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(cov[g], np.cov(q.T, bias=True), rtol=1e-9, atol=1e-9)


def test_plane_residuals_hand_values():
    p = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, -4.0], [7, 7, 7]])
    n = np.array([[0.0, 0.0, 1.0]])
    r = groups.plane_residuals(p, np.array([0, 0, -1]), n, np.array([-1.0]))
    np.testing.assert_array_equal(r, [2.0, 5.0, np.inf])


def test_group_median_and_kth_match_numpy():
    rng = np.random.default_rng(5)
    v = rng.exponential(size=5001)
    lab = rng.integers(-1, 9, len(v))
    lab[lab == 4] = 3  # label 4 empty
    med = groups.group_median(v, lab, 9)
    q = groups.group_kth(v, lab, 9, 0.99)
    lo = groups.group_kth(v, lab, 9, 0.0)
    for g in range(9):
        x = np.sort(v[lab == g])
        if len(x) == 0:
            assert np.isnan(med[g]) and np.isnan(q[g])
            continue
        assert med[g] == np.median(x)
        assert q[g] == x[int(np.floor(0.99 * (len(x) - 1)))]
        assert lo[g] == x[0]
    assert groups.group_median(np.array([1.0, 4.0, 2.0, 3.0]), np.zeros(4, int), 1)[0] == 2.5
    with pytest.raises(ValueError, match="finite"):
        groups.group_median(np.array([1.0, np.nan]), np.zeros(2, int), 1)


def test_label_order_first_and_max():
    lab = np.array([2, -1, 0, 2, 0, 1])
    order, starts = groups.label_order(lab, 4)
    np.testing.assert_array_equal(order, [2, 4, 5, 0, 3])  # stable within a label
    np.testing.assert_array_equal(starts, [0, 2, 3, 5, 5])
    np.testing.assert_array_equal(groups.group_first(lab, 4), [2, 5, 0, -1])
    v = np.array([1.0, 100.0, 3.0, 7.0, -2.0, np.nan])
    np.testing.assert_array_equal(groups.group_max(v, lab, np.zeros(4)), [3.0, 0.0, 7.0, 0.0])
    with pytest.raises(ValueError, match="n_labels"):
        groups.label_order(lab, 2)


def test_cell_grid_keys_match_numpy_form():
    rng = np.random.default_rng(7)
    xyz = rng.normal(size=(30000, 3)) * 15 + [5e5, 4e6, 300.0]  # UTM-sized
    rows = np.flatnonzero(rng.random(len(xyz)) < 0.7)
    lab = rng.integers(0, 11, len(rows))
    cell = rng.uniform(0.05, 0.3, len(rows))
    q = xyz[rows]
    ijk = np.floor((q - q.min(axis=0)) / cell[:, None]).astype(np.int64) + 1
    dims = ijk.max(axis=0) + 2
    key = ((lab * dims[0] + ijk[:, 0]) * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    grid = groups.CellGrid(xyz, cell, rows)
    np.testing.assert_array_equal(grid.dims + 2, dims)
    np.testing.assert_array_equal(grid.keys(lab, pad=1), key)
    # one edge, all points, no label: points 0.25 m apart in 0.5 m cells
    pts = np.array([[0.0, 0, 0], [0.25, 0, 0], [0.5, 0, 0], [1.0, 1.0, 0]])
    g1 = groups.CellGrid(pts, 0.5)
    np.testing.assert_array_equal(g1.dims, [3, 3, 1])
    np.testing.assert_array_equal(g1.keys(), [0, 0, 3, 8])  # (i x 3 + j) x 1 + k
    with pytest.raises(ValueError, match="> 0"):
        groups.CellGrid(pts, 0.0)


def test_sorted_unique_hand_values_and_types():
    from jointmap.arrays import sorted_unique

    np.testing.assert_array_equal(sorted_unique(np.array([5, -1, 5, 3, -1, 9])), [-1, 3, 5, 9])
    assert sorted_unique(np.zeros(0, np.int32)).dtype == np.int32
    big = np.random.default_rng(2).integers(0, 1000, 100_000)
    np.testing.assert_array_equal(sorted_unique(big), np.unique(big))
    with pytest.raises(TypeError, match="integer"):
        sorted_unique(np.array([0.5, np.nan]))
