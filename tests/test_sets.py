"""Set detection on the sphere and Fisher statistics."""

from dataclasses import replace

import numpy as np
import pytest

from jointmap.params.fisher import fisher_stats
from jointmap.params.orientation import axial_angle_deg, dip_dipdir2normal
from jointmap.segment.pipeline import SegmentConfig, plane_level_sets
from jointmap.segment.sets import (
    _kappa_from_rbar,
    _log_axial_fisher,
    assign_sets,
    find_sets,
    fit_set_mixture,
    merge_set_mixture,
    mixture_labels,
    refine_sets,
    window_sets,
)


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


def _fisher(rng, n, dip, dd, kappa):
    """n upward unit vectors drawn from a Fisher distribution (exact inversion of the
    cosine's distribution: P(cos > w) = (e^k - e^(k w)) / (e^k - e^-k))."""
    mu = dip_dipdir2normal(dip, dd)[0]
    u = rng.random(n)
    w = 1.0 + np.log(u + (1.0 - u) * np.exp(-2.0 * kappa)) / kappa
    phi = rng.random(n) * 2.0 * np.pi
    s = np.sqrt(np.clip(1.0 - w**2, 0.0, None))
    e1 = np.cross(mu, [1.0, 0.0, 0.0] if abs(mu[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(mu, e1)
    x = (s * np.cos(phi))[:, None] * e1 + (s * np.sin(phi))[:, None] * e2 + w[:, None] * mu
    return np.where(x[:, 2:3] < 0, -x, x)


def _seeds(v, w=None):
    w = np.ones(len(v)) if w is None else w
    return find_sets(
        v,
        kde_cone_deg=9,
        peak_separation_deg=20,
        min_set_share=1e-9,
        assign_max_deg=30,
        weights=w,
        min_peak_share=0.02,
    ).means


def test_axial_fisher_density_and_kappa_estimate():
    # the axial density integrates to 1 over the hemisphere: int_0^1 f(c) 2 pi dc
    c = np.linspace(0.0, 1.0, 200_001)
    for k in (0.5, 5.0, 50.0, 500.0):
        f = np.exp(_log_axial_fisher(c, np.array(k)))
        assert np.trapezoid(f, c) * 2.0 * np.pi == pytest.approx(1.0, rel=1e-4)
    # K from the mean resultant length R = coth K - 1 / K (Fisher 1953), within 2 %
    for k in (3.0, 15.0, 60.0, 300.0):
        rbar = 1.0 / np.tanh(k) - 1.0 / k
        assert _kappa_from_rbar(rbar, 0.1, 1e4) == pytest.approx(k, rel=0.02)
    assert _kappa_from_rbar(1.0, 2.0, 400.0) == 400.0
    assert _kappa_from_rbar(0.0, 2.0, 400.0) == 2.0


@pytest.mark.parametrize("seed", range(5))
def test_mixture_keeps_a_broad_and_a_tight_set_50_deg_apart(seed):
    # 60 poles of K = 15 (mean angle ~ 18 deg from the mean) and 40 of K = 200, 50 deg
    # apart: two sets with their own kappa, means within a few degrees of the truth
    # (s.e. of the broad mean ~ 1 / sqrt(K n) rad = 1.9 deg)
    rng = np.random.default_rng(seed)
    v = np.concatenate([_fisher(rng, 60, 80, 140, 15.0), _fisher(rng, 40, 30, 140, 200.0)])
    mix = merge_set_mixture(v, _seeds(v))
    assert len(mix.means) == 2
    for d, k in ((80, 15.0), (30, 200.0)):
        ang = axial_angle_deg(mix.means, dip_dipdir2normal(d, 140))
        j = int(np.argmin(ang))
        assert ang[j] < 6.0
        assert k / 2.0 < mix.kappa[j] < k * 2.0
    lab = mixture_labels(v, mix)
    a = int(np.argmin(axial_angle_deg(mix.means, dip_dipdir2normal(80, 140))))
    assert (lab[:60] == a).mean() > 0.95 and (lab[60:] == 1 - a).mean() > 0.95


@pytest.mark.parametrize("seed", range(5))
def test_mixture_merges_the_modes_of_one_broad_set(seed):
    # one set of K = 12 (40 poles) forms several density modes in a 9 deg cone; one
    # Fisher distribution explains them better (BIC) than two or three
    rng = np.random.default_rng(seed)
    v = _fisher(rng, 40, 78, 140, 12.0)
    seeds = _seeds(v)
    mix = merge_set_mixture(v, seeds)
    assert len(mix.means) == 1
    assert axial_angle_deg(mix.means[0], dip_dipdir2normal(78, 140))[0] < 8.0
    assert (mixture_labels(v, mix) == 0).mean() > 0.95


def test_mixture_over_split_seeds_of_a_broad_set_merge():
    # seeds 24 deg apart on the two flanks of one K = 15 set (as the density modes of a
    # limestone set J1): merged; seeds on two sets 60 deg apart: kept
    rng = np.random.default_rng(11)
    v = _fisher(rng, 50, 75, 140, 15.0)
    flank = dip_dipdir2normal(np.array([75.0, 75.0]), np.array([128.0, 152.0]))
    assert axial_angle_deg(flank[0], flank[1])[0] > 20.0
    assert len(merge_set_mixture(v, flank).means) == 1
    w = np.concatenate([v, _fisher(rng, 50, 80, 200, 15.0)])
    two = dip_dipdir2normal(np.array([75.0, 80.0]), np.array([140.0, 200.0]))
    assert len(merge_set_mixture(w, two).means) == 2


def test_mixture_background_takes_random_poles():
    # a tight set and uniformly random poles: the random poles far from the set are
    # background (-1), the set's own poles are not
    rng = np.random.default_rng(4)
    a = _fisher(rng, 50, 40, 90, 100.0)
    r = rng.normal(size=(20, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    v = np.concatenate([a, r])
    mix = fit_set_mixture(v, dip_dipdir2normal(40.0, 90.0))
    lab = mixture_labels(np.concatenate([v, np.full((1, 3), np.nan)]), mix)
    assert np.all(lab[:50] == 0) and lab[-1] == -1
    far = axial_angle_deg(r, mix.means[0]) > 30.0
    assert far.sum() >= 10 and np.all(lab[50:-1][far] == -1)
    assert 0.1 < mix.background < 0.4  # ~ 18 / 70 random poles away from the set
    # weights: the sample size of the criterion is the joints' count
    assert fit_set_mixture(v, mix.means, weights=np.full(len(v), 0.5)).n_eff == 35.0


def test_plane_level_sets_mixture_keeps_sets_apart_and_assigns_the_broad_tail():
    # plane poles: a tight bedding set (K 200, 30 planes), a broad steep set (K 15, 25
    # planes, 2 of them beyond 30 deg of its mean) and 3 random planes 45-60 deg from
    # both (5 %, the default cap of the background share): two sets, the broad one
    # whole, the random planes unset. The density modes alone (plane_set_mixture off)
    # split the broad set into three.
    rng = np.random.default_rng(8)
    a = _fisher(rng, 30, 10, 200, 200.0)
    b = _fisher(rng, 25, 80, 140, 15.0)
    r = dip_dipdir2normal(np.array([55.0, 60.0, 45.0]), np.array([20.0, 40.0, 60.0]))
    v = np.concatenate([a, b, r])
    cfg = SegmentConfig()
    lab = plane_level_sets(v, np.full(len(v), 1000.0), cfg)
    assert lab.max() == 1
    assert np.all(lab[:30] == lab[0]) and np.all(lab[30:55] == lab[30]) and lab[0] != lab[30]
    assert np.all(lab[55:] == -1)
    assert (axial_angle_deg(b, dip_dipdir2normal(80, 140)) > 30.0).sum() == 2
    old = plane_level_sets(v, np.full(len(v), 1000.0), replace(cfg, plane_set_mixture=False))
    assert len(set(old[30:55].tolist()) - {-1}) == 3


@pytest.mark.parametrize("seed", range(5))
def test_plane_level_sets_too_small_a_set_is_unset_not_absorbed(seed):
    # a small outcrop: 7 planes of one set (60/152, K 100) and two pairs of planes of two
    # other sets (86/112 and 35/334, 40 and 80 deg away). A pair is too few joints for a
    # set (plane_min_set_planes 3): its planes are unset, and the 7-plane set does not
    # widen to take in the steep pair (it did, for each of these seeds, when the mixture
    # was refitted without the pair's component).
    rng = np.random.default_rng(seed)
    a = _fisher(rng, 7, 60, 152, 100.0)
    b = _fisher(rng, 2, 86, 112, 400.0)
    c = _fisher(rng, 2, 35, 334, 400.0)
    v = np.concatenate([a, b, c])
    assert axial_angle_deg(dip_dipdir2normal(60, 152), dip_dipdir2normal(86, 112)) > 35
    lab = plane_level_sets(v, np.full(len(v), 1000.0), SegmentConfig())
    assert np.all(lab[:7] == 0)
    assert np.all(lab[7:] == -1)


def test_window_sets_nearest_window_within_its_cone():
    """Hand-placed poles against two windows (80/225 cone 25, 20/310 cone 15): the axial
    angle decides, so a near-vertical plane given by its downward normal (85/045, 15 deg
    off axially) is in the 80/225 window; a plane in both cones joins the nearer centre;
    one outside both and a NaN normal are unset; no window gives no sets."""
    windows = [(80.0, 225.0, 25.0), (20.0, 310.0, 15.0)]
    dip = np.array([78.0, 85.0, 22.0, 45.0, 45.0, 62.0, 50.0])
    dd = np.array([222.0, 45.0, 300.0, 100.0, 260.0, 240.0, 280.0])
    n = dip_dipdir2normal(dip, dd)
    n[1] *= -1.0  # a normal pointing down: 85/045's axis, 15.0 deg from 80/225
    n = np.vstack([n, [np.nan] * 3])
    got = window_sets(n, windows)
    ang0 = axial_angle_deg(n[:7], dip_dipdir2normal(80.0, 225.0))
    ang1 = axial_angle_deg(n[:7], dip_dipdir2normal(20.0, 310.0))
    # the edge cases: 62/240 is 22.9 deg from window 0 (inside its 25), 50/280 is 57.0
    # from window 0 and 33.8 from window 1: in neither cone
    assert ang0[5] < 25 and ang1[5] > 15
    assert ang0[6] > 25 and ang1[6] > 15
    assert got.tolist() == [0, 0, 1, -1, -1, 0, -1, -1]
    # a plane inside both cones goes to the nearer centre
    wide = [(80.0, 225.0, 60.0), (20.0, 310.0, 60.0)]
    both = window_sets(dip_dipdir2normal(np.array([50.0, 40.0]), np.array([240.0, 300.0])), wide)
    assert both.tolist() == [0, 1]
    assert window_sets(n, []).tolist() == [-1] * 8


def test_set_windows_config_is_validated():
    cfg = SegmentConfig(set_windows=[{"dip": 80, "dip_direction": 225, "cone_deg": 25}])
    assert cfg.set_windows == ((80.0, 225.0, 25.0),)
    assert SegmentConfig(set_windows=[]).set_windows is None
    for bad, match in (
        ([{"dip": 80, "dip_direction": 225}], r"set_windows\[0\].*cone_deg"),
        ([(95.0, 10.0, 10.0)], r"set_windows\[0\].*out of range"),
        ([(10.0, 10.0, 0.0)], "out of range"),
        ([{"dip": 1, "dip_direction": 2, "cone_deg": 3, "kappa": 5}], "unknown key 'kappa'"),
    ):
        with pytest.raises(ValueError, match=match):
            SegmentConfig(set_windows=bad)
