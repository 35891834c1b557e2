"""Set detection on the sphere and Fisher statistics."""

import numpy as np
import pytest

from jointmap.params.fisher import fisher_stats
from jointmap.params.orientation import axial_angle_deg, dip_dipdir2normal
from jointmap.segment.sets import assign_sets, find_sets


def _scatter(rng, n, dip, dd, sd_deg):
    m = dip_dipdir2normal(dip, dd)[0]
    v = m + rng.normal(0, np.radians(sd_deg), (n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(v[:, 2:3] < 0, -v, v)


def test_fisher_hand_example():
    # Hand computation (eqs. 1-3 of fisher_stats, Fisher 1953; Fisher et al. 1987):
    # n1 = (0,0,1), n2,3 = (+-sin10, 0, cos10), n4 = (0, sin10, cos10):
    # sum = (0, 0.173648, 3.954423), R = 3.958234, k = 3 / (4 - R) = 71.829,
    # cos a95 = 1 - (4 - R) / R * (20^(1/3) - 1) -> a95 = 10.915 deg,
    # mean tilted atan(0.173648 / 3.954423) = 2.514 deg towards +y.
    s, c = np.sin(np.radians(10)), np.cos(np.radians(10))
    n = np.array([[0, 0, 1], [s, 0, c], [-s, 0, c], [0, s, c]])
    fs = fisher_stats(n)
    assert fs.resultant == pytest.approx(3.958234, abs=1e-6)
    assert fs.k == pytest.approx(71.829, abs=1e-3)
    assert fs.alpha95_deg == pytest.approx(10.915, abs=1e-3)
    assert np.degrees(np.arctan2(fs.mean_normal[1], fs.mean_normal[2])) == pytest.approx(
        2.514, abs=1e-3
    )
    # axial: flipping any vector changes nothing
    fs2 = fisher_stats(n * np.array([[1], [-1], [1], [-1]]))
    assert fs2.k == pytest.approx(fs.k) and np.allclose(fs2.mean_normal, fs.mean_normal)


def test_fisher_degenerate():
    fs = fisher_stats(np.array([[0, 0, 1.0]]))
    assert np.isnan(fs.k) and np.allclose(fs.mean_normal, [0, 0, 1])
    fs = fisher_stats(np.full((3, 3), np.nan))
    assert fs.n == 0 and np.isnan(fs.alpha95_deg)
    with pytest.raises(ValueError, match="normals"):
        fisher_stats(np.zeros((3, 2)))


def test_fisher_vertical_set_across_horizon():
    rng = np.random.default_rng(3)
    v = _scatter(rng, 500, 89.0, 90.0, 3.0)  # upward normals split east / west
    fs = fisher_stats(v)
    assert axial_angle_deg(fs.mean_normal, dip_dipdir2normal(89.0, 90.0))[0] < 0.5
    assert 200 < fs.k < 600  # sd 3 deg per axis -> k ~ 1 / (2 sd^2) ~ 365


@pytest.mark.parametrize(
    "orients",
    [
        [(40, 120), (75, 250), (10, 355)],
        [(88, 0), (88, 90), (5, 200)],  # vertical sets across the horizon
        [(60, 359), (60, 30)],  # 0/360 wrap, 26 deg apart
    ],
)
def test_find_sets_recovers_means(orients):
    rng = np.random.default_rng(0)
    v = np.concatenate([_scatter(rng, 4000, d, a, 3.0) for d, a in orients])
    noise = rng.normal(size=(2000, 3))
    noise = noise / np.linalg.norm(noise, axis=1, keepdims=True)
    v = np.concatenate([v, noise])
    model = find_sets(v, rng=0)
    assert len(model.means) == len(orients)
    for d, a in orients:
        ang = axial_angle_deg(model.means, dip_dipdir2normal(d, a)).min()
        assert ang < 1.0
    lab = assign_sets(v, model.means, assign_max_deg=15)
    assert (lab[: 4000 * len(orients)] >= 0).mean() > 0.99


def test_find_sets_no_structure():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    assert len(find_sets(v).means) == 0
    assert len(find_sets(np.full((5, 3), np.nan)).means) == 0
    assert np.all(assign_sets(v, np.empty((0, 3)), assign_max_deg=10) == -1)


def test_find_sets_weighted_plane_poles():
    # few plane poles: two sets of 6 planes each (scatter 6 deg) plus 3 random planes;
    # a heavy single pole outweighs many light ones in the share
    rng = np.random.default_rng(1)
    a = _scatter(rng, 6, 20, 310, 6.0)
    b = _scatter(rng, 6, 80, 140, 6.0)
    r = rng.normal(size=(3, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    v = np.concatenate([a, b, r])
    w = np.ones(len(v))
    model = find_sets(
        v, kde_cone_deg=9, peak_separation_deg=20, min_set_share=0.1, assign_max_deg=30, weights=w
    )
    assert len(model.means) == 2
    for d, dd in ((20, 310), (80, 140)):
        assert axial_angle_deg(model.means, dip_dipdir2normal(d, dd)).min() < 5
    w2 = w.copy()
    w2[6:12] = 0.01  # the steep set's planes are specks (random poles: share 0.11 each)
    m2 = find_sets(
        v, kde_cone_deg=9, peak_separation_deg=20, min_set_share=0.15, assign_max_deg=30, weights=w2
    )
    assert len(m2.means) == 1
    with pytest.raises(ValueError, match="weights"):
        find_sets(v, weights=w[:3])
