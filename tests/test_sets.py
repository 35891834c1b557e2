"""Set detection on the sphere and Fisher statistics."""

import numpy as np
import pytest

from jointmap.params.fisher import fisher_stats
from jointmap.params.orientation import axial_angle_deg, dip_dipdir2normal
from jointmap.segment.sets import assign_sets, find_sets, refine_sets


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


def test_find_sets_sparse_wide_set_needs_low_peak_share():
    # plane poles of a rock face: 100 planes of a face-parallel set (scatter 4 deg), 12 of a
    # second set of low K (scatter 14 deg, wider than the 9 deg counting cone) and 8 random
    # planes. The second set holds 10 % of the poles but < 4 % in any one cone, so with the
    # peak threshold equal to the set share (0.04) it is missed; a lower peak threshold
    # (0.02) seeds it and its share within 30 deg (~0.09) makes it a set.
    rng = np.random.default_rng(7)
    a = _scatter(rng, 100, 80, 140, 4.0)
    b = _scatter(rng, 12, 82, 226, 14.0)
    r = rng.normal(size=(8, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    v = np.concatenate([a, b, r])
    kw = dict(kde_cone_deg=9, peak_separation_deg=20, min_set_share=0.04, assign_max_deg=30)
    dens_b = np.mean(axial_angle_deg(b, dip_dipdir2normal(82, 226)) <= 9) * len(b) / len(v)
    assert dens_b < 0.04  # the premise: the sparse set's cone holds < 4 % of the poles
    m1 = find_sets(v, weights=np.ones(len(v)), **kw)
    assert axial_angle_deg(m1.means, dip_dipdir2normal(82, 226)).min() > 20
    m2 = find_sets(v, weights=np.ones(len(v)), min_peak_share=0.02, min_set_count=3, **kw)
    # 12 poles of 14 deg scatter: the mean itself is uncertain by ~4 deg (1 s.e.)
    assert axial_angle_deg(m2.means, dip_dipdir2normal(82, 226)).min() < 10
    assert axial_angle_deg(m2.means, dip_dipdir2normal(80, 140)).min() < 2
    with pytest.raises(ValueError, match="min_peak_share"):
        find_sets(v, min_peak_share=0.0)


def test_find_sets_min_set_count_rejects_stray_pairs():
    # 20 planes of one set plus 2 near-parallel stray planes: the pair holds 9 % of the
    # poles (above a 4 % share) but is not a set when a set needs 3 planes
    rng = np.random.default_rng(3)
    a = _scatter(rng, 20, 30, 90, 4.0)
    s = _scatter(rng, 2, 70, 250, 1.0)
    v = np.concatenate([a, s])
    kw = dict(kde_cone_deg=9, peak_separation_deg=20, min_set_share=0.04, assign_max_deg=30)
    w = np.full(len(v), 5.0)  # the count is in the weights' own units, not normalised
    assert len(find_sets(v, weights=w, **kw).means) == 2
    m = find_sets(v, weights=w, min_set_count=15.0, **kw)  # 3 planes x weight 5
    assert len(m.means) == 1
    assert axial_angle_deg(m.means, dip_dipdir2normal(30, 90)).min() < 3


def test_find_sets_count_of_joint_weights_is_not_lost_to_rounding():
    # 3 joints of 6 coplanar planes each, every pole weighing 1/6 (one unit per joint):
    # the set holds exactly 3 joints; 6 x (1/6) sums to 2.999... in floating point
    rng = np.random.default_rng(5)
    v = _scatter(rng, 18, 45, 200, 2.0)
    w = np.full(len(v), 1.0 / 6.0)
    assert np.bincount(np.zeros(len(v), int), w)[0] < 3.0  # the rounding the test is about
    kw = dict(kde_cone_deg=9, peak_separation_deg=20, min_set_share=0.04, assign_max_deg=30)
    assert len(find_sets(v, weights=w, min_set_count=3.0, **kw).means) == 1
    assert len(find_sets(v, weights=w, min_set_count=3.5, **kw).means) == 0


def test_refine_sets_moves_mean_to_its_members_and_picks_up_the_far_side():
    # a set of 30 poles at 80/140 with a tail of 10 poles at 57/144 (23 deg away), started
    # from a mode 4 deg off on the near side: the tail lies beyond the 25 deg radius of the
    # start but within it of the members' mean
    rng = np.random.default_rng(2)
    core = _scatter(rng, 30, 80, 140, 1.5)
    tail = _scatter(rng, 10, 57, 144, 1.0)
    other = _scatter(rng, 15, 20, 300, 2.0)
    v = np.concatenate([core, tail, other, np.full((1, 3), np.nan)])
    start = dip_dipdir2normal(np.array([84.0, 20.0]), np.array([138.0, 300.0]))
    assert np.all(assign_sets(v, start, assign_max_deg=25)[30:40] == -1)
    lab, means = refine_sets(v, start, assign_max_deg=25)
    assert np.all(lab[:40] == 0) and np.all(lab[40:55] == 1) and lab[55] == -1
    for k, sel in ((0, slice(0, 40)), (1, slice(40, 55))):
        m = np.linalg.eigh(v[sel].T @ v[sel])[1][:, -1]  # axial mean of the members
        assert axial_angle_deg(means[k], m)[0] < 1e-6
    assert np.all(means[:, 2] >= 0)
    # weights pull the mean: the tail weighted 0 leaves the mean on the core
    wt = np.r_[np.ones(30), np.zeros(10), np.ones(15), 1.0]
    _, mw = refine_sets(v, start, assign_max_deg=25, weights=wt)
    mc = np.linalg.eigh(core.T @ core)[1][:, -1]
    assert axial_angle_deg(mw[0], mc)[0] < 1e-6
