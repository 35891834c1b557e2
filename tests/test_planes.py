"""End-to-end segmentation on clouds of known planes (segment_cloud)."""

import numpy as np
import pytest
from _synth_planes import UTM, make_sets_cloud, match_planes, rectangle
from scipy.spatial import cKDTree

from jointmap.params.orientation import axial_angle_deg, dip_dipdir2normal, normal2dip_dipdir
from jointmap.params.trace import plane_frame
from jointmap.segment import PLANE_COLUMNS, SET_COLUMNS, SegmentConfig, segment_cloud
from jointmap.segment.planes import (
    contact_edges,
    fit_plane_lsq,
    fit_plane_msac,
    relief_ratio,
    split_at_barriers,
    touching_pairs,
)


@pytest.fixture(scope="module")
def three_sets():
    t = make_sets_cloud(noise=0.002, seed=0)
    return t, segment_cloud(t.xyz)


def _dd_err(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + 180) % 360 - 180)


def test_three_sets_recovered(three_sets):
    t, r = three_sets
    assert r.flags["status"] == "ok" and not r.warnings
    assert list(r.planes.columns) == list(PLANE_COLUMNS)
    assert list(r.sets.columns) == list(SET_COLUMNS)
    assert len(r.sets) == 3
    iou, ids = match_planes(t.label, r.plane_id)
    assert np.all(iou >= 0.95), iou
    assert len(set(ids.tolist())) == len(ids)  # one plane per truth plane
    assert len(r.planes) == len(ids)  # no false planes from the clutter
    pl = r.planes.set_index("plane_id").loc[ids]
    dip_t, dd_t = normal2dip_dipdir(t.normals)
    assert np.abs(pl["dip"].to_numpy() - dip_t).max() < 0.3
    assert _dd_err(pl["dip_direction"].to_numpy(), dd_t).max() < 0.6
    # clutter stays unlabelled
    assert (r.plane_id[t.label < 0] >= 0).mean() < 0.05
    # centroids are in world (UTM) coordinates, d refers to world coordinates
    c = pl[["centroid_x", "centroid_y", "centroid_z"]].to_numpy()
    n = pl[["nx", "ny", "nz"]].to_numpy()
    assert np.allclose(np.einsum("ij,ij->i", n, c) + pl["d"].to_numpy(), 0, atol=1e-6)
    assert np.all(np.abs(c - UTM).max(axis=1) < 20)


def test_set_spacing_and_rqd(three_sets):
    t, r = three_sets
    s = r.sets
    assert np.all(s["n_planes"] == 3)
    assert np.allclose(s["spacing_mean_m"], 0.4, rtol=0.03)
    assert np.allclose(s["frequency_per_m"], 2.5, rtol=0.03)
    lam = s["frequency_per_m"].sum()
    assert np.allclose(s["rqd_pct"], 100 * np.exp(-0.1 * lam) * (0.1 * lam + 1))
    assert np.all(s["fisher_k"] > 1000) and np.all(s["alpha95_deg"] < 1)


def test_trace_length_of_rectangle(three_sets):
    t, r = three_sets
    diag = np.hypot(*t.size_m[0])
    assert np.allclose(r.planes["trace_length_m"], diag, rtol=0.03)
    assert np.allclose(r.planes["area_m2"], np.prod(t.size_m[0]), rtol=0.1)
    assert np.all(r.planes["persistence"] > 0.85)


def test_per_point_outputs(three_sets):
    t, r = three_sets
    n = len(t.xyz)
    assert r.plane_id.shape == (n,) and r.plane_id.dtype == np.int32
    assert r.set_id.dtype == np.int16 and r.roi_id.dtype == np.int32
    assert r.normals.shape == (n, 3) and r.normals.dtype == np.float32
    assert np.all(r.roi_id == -1)
    lab = r.plane_id >= 0
    assert np.all(r.set_id[lab] >= 0) and np.all(r.set_id[~lab] == -1)


@pytest.mark.parametrize(
    "dip,dd", [(0.0, 0.0), (90.0, 0.0), (90.0, 45.0), (45.0, 359.5), (30.0, 0.5), (65.0, 181.0)]
)
def test_single_orientation(dip, dd):
    t = make_sets_cloud(
        orientations=[(dip, dd)],
        n_per_set=2,
        clutter=300,
        seed=2,
        size=(1.0, 0.8),
        point_spacing=0.025,
    )
    r = segment_cloud(t.xyz)
    assert len(r.planes) == 2
    nt = t.normals[0]
    ang = axial_angle_deg(r.planes[["nx", "ny", "nz"]].to_numpy(), nt)
    assert ang.max() < 0.3
    if 0 < dip < 90:
        assert _dd_err(r.planes["dip_direction"], dd).max() < 0.6
    assert np.all(r.planes["nz"] >= 0) and np.all(r.planes["dip_direction"] < 360)


def test_wavy_planes_stay_whole():
    # 1 cm undulation over 1.2 m wavelength (normal swings +-3 deg), 3 mm noise
    t = make_sets_cloud(
        orientations=[(50, 80), (80, 300)],
        n_per_set=2,
        noise=0.003,
        wavy=(0.01, 1.2),
        size=(2.4, 1.0),
        seed=4,
        clutter=500,
    )
    r = segment_cloud(t.xyz)
    iou, ids = match_planes(t.label, r.plane_id)
    assert np.all(iou >= 0.93), iou
    assert len(r.planes) == 4


def test_roi_guided_same_path(three_sets):
    t, _ = three_sets
    rois = [np.flatnonzero(t.label == 0), np.flatnonzero((t.label == 4) | (t.label == 5))]
    r = segment_cloud(t.xyz, rois=rois, config=SegmentConfig(min_set_share=0.05))
    out = np.ones(len(t.xyz), bool)
    out[np.concatenate(rois)] = False
    assert np.all(r.plane_id[out] == -1) and np.all(r.roi_id[out] == -1)
    assert len(r.planes) == 3
    assert sorted(r.planes["roi_id"].tolist()) == [0, 1, 1]
    assert np.all(r.roi_id[rois[0]] == 0)


def test_roi_empty_and_bad_index(three_sets):
    t, _ = three_sets
    r = segment_cloud(t.xyz, rois=[np.array([], int), np.flatnonzero(t.label == 1)])
    assert "empty_rois" in r.flags["reasons"] and r.flags["empty_rois"] == [0]
    assert len(r.planes) == 1
    r = segment_cloud(t.xyz, rois=[np.array([], int)])
    assert r.empty and r.flags["status"] == "empty" and r.warnings
    with pytest.raises(ValueError, match=r"rois\[0\]"):
        segment_cloud(t.xyz, rois=[np.array([len(t.xyz)])])


def _assert_empty_valid(r, code):
    assert r.empty and r.flags["status"] == "empty", r.flags
    assert code in r.flags["reasons"], r.flags["reasons"]
    assert r.warnings
    assert list(r.planes.columns) == list(PLANE_COLUMNS) and len(r.sets) == 0
    assert np.all(r.plane_id == -1)


def test_bad_inputs_do_not_crash():
    rng = np.random.default_rng(0)
    line = np.c_[np.linspace(0, 5, 3000), np.linspace(0, 2, 3000), np.zeros(3000)] + UTM
    _assert_empty_valid(segment_cloud(line), "collinear")
    dup = np.tile(UTM, (2000, 1))
    _assert_empty_valid(segment_cloud(dup), "duplicated")
    _assert_empty_valid(segment_cloud(rng.uniform(0, 1, (300, 3)) + UTM), "too_few_points")
    _assert_empty_valid(segment_cloud(np.empty((0, 3))), "too_few_points")
    nan = np.full((2000, 3), np.nan)
    _assert_empty_valid(segment_cloud(nan), "too_few_points")
    # a volume of random points: no planar surfaces
    blob = rng.uniform(0, 1, (20000, 3)) + UTM
    r = segment_cloud(blob)
    assert r.empty and r.flags["status"] == "empty" and r.warnings
    with pytest.raises(ValueError, match="xyz"):
        segment_cloud(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="min_set_share"):
        SegmentConfig(min_set_share=0)


def test_nan_rows_are_flagged_not_fatal():
    rng = np.random.default_rng(1)
    pts, _ = rectangle(rng, 30, 40, [0, 0, 0], size=(1.0, 1.0), spacing=0.02)
    xyz = pts + UTM
    xyz[::50] = np.nan
    r = segment_cloud(xyz)
    assert "nonfinite_points" in r.flags["reasons"] and r.flags["status"] == "ok"
    assert len(r.planes) == 1 and np.all(r.plane_id[::50] == -1)
    assert np.all(np.isnan(r.normals[::50]))


def test_fit_primitives():
    rng = np.random.default_rng(0)
    pts, n = rectangle(rng, 20, 300, [1, 2, 3], size=(1, 1), spacing=0.02, noise=0.001)
    out = rng.uniform(-1, 1, (1000, 3)) + [1, 2, 3]
    f = fit_plane_msac(np.concatenate([pts, out]), threshold_m=0.004, rng=0)
    assert axial_angle_deg(f.normal, n)[0] < 0.2 and f.inliers[: len(pts)].mean() > 0.99
    assert fit_plane_lsq(np.zeros((5, 3))) is None
    assert fit_plane_msac(np.zeros((2, 3)), threshold_m=0.1) is None
    with pytest.raises(ValueError, match="threshold_m"):
        fit_plane_msac(pts, threshold_m=0)


def test_sparse_set_of_small_planes_beside_a_dominant_set():
    # 20 large planes (4 x 3 m, 4800 points each) of one set 0.5 m apart and 3 small planes
    # (0.8 x 0.8 m, 256 points) of a second set 86 deg away, scattered by a few degrees.
    # Weighted by sqrt(points) the small set holds ~3 % of the pole weight (below the 4 %
    # set share) and is lost; one pole per plane gives it 3 / 23 = 13 %.
    rng = np.random.default_rng(11)
    n0 = dip_dipdir2normal(80, 140)[0]
    pts = [
        rectangle(rng, 80, 140, n0 * 0.5 * j, size=(4.0, 3.0), spacing=0.05)[0] for j in range(20)
    ]
    small = ((82, 226), (78, 232), (85, 221))
    for j, (dip, dd) in enumerate(small):
        c = np.array([8.0 + 2.0 * j, 0.0, 0.0])
        pts.append(rectangle(rng, dip, dd, c, size=(0.8, 0.8), spacing=0.05)[0])
    xyz = np.concatenate(pts) + UTM
    r = segment_cloud(xyz)
    assert len(r.planes) == 23 and len(r.sets) == 2
    big, sm = r.sets.iloc[0], r.sets.iloc[1]
    assert big["n_planes"] == 20 and sm["n_planes"] == 3
    assert axial_angle_deg(dip_dipdir2normal(big["dip"], big["dip_direction"]), n0)[0] < 0.5
    ns = dip_dipdir2normal(np.array(small)[:, 0], np.array(small)[:, 1])
    m = np.linalg.eigh(ns.T @ ns)[1][:, -1]
    assert axial_angle_deg(dip_dipdir2normal(sm["dip"], sm["dip_direction"]), m)[0] < 1.0
    assert big["spacing_mean_m"] == pytest.approx(0.5, rel=0.02)
    r_sqrt = segment_cloud(xyz, config=SegmentConfig(plane_pole_weight="sqrt"))
    assert len(r_sqrt.sets) == 1
    with pytest.raises(ValueError, match="plane_pole_weight"):
        SegmentConfig(plane_pole_weight="area")


# ---- planarity: non-planar patches, wavy continuations ------------------------------------
def _rock(rng, dip, dd, centre, size, rms, lams, spacing=0.02, noise=0.003):
    """Broken-rock patch: crossed plane waves of wavelengths ``lams`` (amplitude ~ lambda^0.8,
    scaled to a total relief RMS ``rms``) on a rectangle, plus Gaussian noise."""
    n = dip_dipdir2normal(dip, dd)[0]
    e1, e2 = plane_frame(n)
    u, v = np.meshgrid(np.arange(0, size[0], spacing), np.arange(0, size[1], spacing))
    u = u.ravel() - size[0] / 2 + rng.uniform(-0.3, 0.3, u.size) * spacing
    v = v.ravel() - size[1] / 2 + rng.uniform(-0.3, 0.3, v.size) * spacing
    h = np.zeros(u.size)
    for lam in lams:
        th, ph = rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi)
        h += lam**0.8 * np.sin(2 * np.pi * (u * np.cos(th) + v * np.sin(th)) / lam + ph)
    h = h * rms / h.std() + rng.normal(0, noise, u.size)
    return np.asarray(centre) + u[:, None] * e1 + v[:, None] * e2 + h[:, None] * n


def _bend(rng, theta_deg, width_m, size=(4.0, 2.0), spacing=0.025, noise=0.003):
    """A plane whose slope turns by ``theta_deg`` about the line u = 0: smoothly over about
    ``width_m`` (integral of a logistic), or as a sharp kink (width 0). Returns (xyz, u)."""
    n = dip_dipdir2normal(60, 120)[0]
    e1, e2 = plane_frame(n)
    u, v = np.meshgrid(np.arange(0, size[0], spacing), np.arange(0, size[1], spacing))
    u = u.ravel() - size[0] / 2 + rng.uniform(-0.3, 0.3, u.size) * spacing
    v = v.ravel() + rng.uniform(-0.3, 0.3, v.size) * spacing
    t = np.tan(np.radians(theta_deg))
    h = t * width_m * np.logaddexp(0, 4 * u / width_m) / 4 if width_m > 0 else t * np.maximum(u, 0)
    h = h + rng.normal(0, noise, u.size)
    return u[:, None] * e1 + v[:, None] * e2 + h[:, None] * n, u


def test_relief_ratio_of_wavy_rock_and_of_a_noisy_plane():
    rng = np.random.default_rng(0)
    # 4 cm waves of 0.3 m over 1.5 m (5 wavelengths: the plane fit absorbs none of them):
    # relief RMS = 0.04 / sqrt(2), extent = 2 x 1.5 / sqrt(12) (uniform strip)
    wav, _ = rectangle(rng, 70, 250, (0, 0, 0), size=(1.5, 1.0), noise=0.002, wavy=(0.04, 0.3))
    # a flat plane with 12 mm noise, 1.0 x 0.8 m: all of its RMS is noise
    noisy, _ = rectangle(rng, 30, 40, (5, 0, 0), size=(1.0, 0.8), noise=0.012)
    xyz = np.concatenate([wav, noisy])
    lab = np.r_[np.zeros(len(wav), int), np.ones(len(noisy), int)]
    ratio, relief, noise, ext = relief_ratio(xyz, lab, 2, cell_m=0.04)
    expect = (0.04 / np.sqrt(2)) / (2 * 1.5 / np.sqrt(12))
    assert ratio[0] == pytest.approx(expect, rel=0.1)
    assert ext[0] == pytest.approx(2 * 1.5 / np.sqrt(12), rel=0.03)
    # the noise is measured, not taken for relief: raw RMS / extent exceeds the default
    # threshold, the noise-corrected ratio does not
    q = noisy - noisy.mean(axis=0)
    raw = np.linalg.svd(q, compute_uv=False)[-1] / np.sqrt(len(q)) / ext[1]
    assert raw > SegmentConfig().plane_max_relief_ratio
    assert noise[1] == pytest.approx(0.012, rel=0.15)
    assert ratio[1] < 0.3 * SegmentConfig().plane_max_relief_ratio
    # dimensionless: the same scene 10x larger (noise too) has the same ratios
    # capped at the cloud's noise, the plane's scatter beyond the cap counts as relief
    rc, _, nc, _ = relief_ratio(xyz, lab, 2, cell_m=0.04, max_noise_m=0.004)
    assert nc[1] == 0.004
    assert rc[1] == pytest.approx(np.sqrt((raw * ext[1]) ** 2 - 0.004**2) / ext[1], rel=1e-6)
    r10 = relief_ratio(10 * xyz, lab, 2, cell_m=0.4)
    np.testing.assert_allclose(r10[0], ratio, rtol=1e-6)
    with pytest.raises(ValueError, match="cell_m"):
        relief_ratio(xyz, lab, 2, cell_m=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nonplanar_rock_patch_left_unassigned_plane_kept(seed):
    rng = np.random.default_rng(seed)
    plane, _ = rectangle(rng, 50, 80, (0, 0, 0), size=(2.0, 1.5), spacing=0.02, noise=0.003)
    rock = _rock(rng, 70, 250, (4, 0, 0), (2.0, 1.5), 0.03, (0.8, 1.3, 2.0))
    xyz = np.concatenate([plane, rock]) + UTM
    lab = np.r_[np.zeros(len(plane), int), -np.ones(len(rock), int)]
    # a loose normal agreement (12 deg), so that the rock patch forms one plane
    off = segment_cloud(
        xyz, config=SegmentConfig(plane_max_relief_ratio=0, plane_normal_max_deg=12)
    )
    on = segment_cloud(xyz, config=SegmentConfig(plane_normal_max_deg=12))
    # without the test the rock is segmented as a (very wavy) plane
    ids = off.plane_id[lab < 0]
    assert np.bincount(ids[ids >= 0]).max() > 0.8 * len(rock)
    assert "n_nonplanar_planes" not in off.flags
    # with it the rock's points stay unassigned (-1), the real plane is untouched
    assert np.mean(on.plane_id[lab < 0] == -1) > 0.85
    assert on.flags["n_nonplanar_planes"] >= 1
    assert on.flags["n_nonplanar_points"] >= 0.8 * len(rock)
    iou, _ = match_planes(lab, on.plane_id)
    assert iou[0] > 0.99
    assert len(on.planes) == len(off.planes) - on.flags["n_nonplanar_planes"]


def test_wavy_continuation_merged_kink_and_step_kept_apart():
    # a 5 deg turn of one surface over ~1 m is one (wavy) joint: extracted as two planes,
    # merged by the continuation test; without it (ratio test off) two planes remain
    p, u = _bend(np.random.default_rng(0), 5.0, 1.0)
    off = segment_cloud(p + UTM, config=SegmentConfig(plane_max_relief_ratio=0))
    on = segment_cloud(p + UTM)
    assert len(off.planes) == 2
    assert len(on.planes) == 1 and on.flags["n_merged_wavy"] == 1
    assert np.mean(on.plane_id == 0) > 0.99
    # the same turn as a sharp kink (two joints meeting) stays two planes
    p, u = _bend(np.random.default_rng(0), 5.0, 0.0)
    r = segment_cloud(p + UTM)
    assert len(r.planes) == 2 and r.flags["n_merged_wavy"] == 0
    iou, _ = match_planes((u >= 0).astype(int), r.plane_id)
    assert np.all(iou > 0.9)
    # two parallel planes edge to edge, 5 cm apart (a step): two planes
    rng = np.random.default_rng(1)
    n = dip_dipdir2normal(60, 120)[0]
    e1, _ = plane_frame(n)
    a, _ = rectangle(rng, 60, 120, (0, 0, 0), size=(2.0, 2.0), spacing=0.025, noise=0.003)
    b, _ = rectangle(rng, 60, 120, 2.0 * e1 + 0.05 * n, size=(2.0, 2.0), spacing=0.025, noise=0.003)
    r = segment_cloud(np.concatenate([a, b]) + UTM)
    iou, _ = match_planes(np.r_[np.zeros(len(a), int), np.ones(len(b), int)], r.plane_id)
    assert len(r.planes) == 2 and np.all(iou > 0.95)


def test_plane_max_relief_ratio_validated():
    with pytest.raises(ValueError, match="plane_max_relief_ratio"):
        SegmentConfig(plane_max_relief_ratio=-0.1)


@pytest.mark.parametrize("noise", [0.003, 0.01])
def test_noise_is_measured_so_a_noisier_small_plane_is_kept(noise):
    # 0.9 x 0.7 m plane beside a large one: at 10 mm noise its raw RMS / extent (0.019)
    # exceeds the threshold; the measured cloud noise is taken off
    rng = np.random.default_rng(7)
    a, _ = rectangle(rng, 40, 100, (0, 0, 0), size=(3.0, 2.0), spacing=0.02, noise=noise)
    b, _ = rectangle(rng, 75, 280, (5, 0, 0), size=(0.9, 0.7), spacing=0.02, noise=noise)
    if noise > 0.005:
        raw = noise / (2 * 0.9 / np.sqrt(12))
        assert raw > SegmentConfig().plane_max_relief_ratio
    r = segment_cloud(np.concatenate([a, b]) + UTM)
    iou, _ = match_planes(np.r_[np.zeros(len(a), int), np.ones(len(b), int)], r.plane_id)
    assert np.all(iou > 0.9) and len(r.planes) == 2
    assert r.flags["n_nonplanar_planes"] == 0
    assert r.flags["noise_m"] == pytest.approx(noise, rel=0.3)


def _two_pieces(rng, gap, *, groove, off=0.0):
    """Two 1.5 m squares of one plane (60/120) side by side along dip, ``gap`` apart
    (the second ``off`` along the normal); ``groove``: the gap holds a 45-degree V groove
    (the trace strip of a crossing joint), else it is a scan hole."""
    n = dip_dipdir2normal(60, 120)[0]
    e1, e2 = plane_frame(n)
    a, _ = rectangle(rng, 60, 120, (0, 0, 0), size=(1.5, 1.5), spacing=0.025, noise=0.002)
    b, _ = rectangle(
        rng, 60, 120, (1.5 + gap) * e1 + off * n, size=(1.5, 1.5), spacing=0.025, noise=0.002
    )
    pts, lab = [a, b], [np.zeros(len(a), int), np.ones(len(b), int)]
    if groove:
        u, v = rng.uniform(0, gap, 400), rng.uniform(-0.75, 0.75, 400)
        h = -(gap / 2 - np.abs(u - gap / 2)) + rng.normal(0, 0.002, u.size)
        pts.append((0.75 + u)[:, None] * e1 + v[:, None] * e2 + h[:, None] * n)
        lab.append(np.full(u.size, -1))
    return np.concatenate(pts) + UTM, np.concatenate(lab)


def test_exposures_separated_by_a_crossing_groove_are_split_a_scan_hole_is_not():
    # a groove 8 cm wide between two coplanar pieces: the plane graph bridges it (one
    # plane without the split), but the groove's points separate two exposures
    p, lab = _two_pieces(np.random.default_rng(0), 0.08, groove=True)
    off = segment_cloud(p, config=SegmentConfig(split_at_crossings=False))
    assert len(off.planes) == 1
    on = segment_cloud(p)
    assert len(on.planes) == 2 and on.flags["n_split_at_crossings"] == 1
    iou, ids = match_planes(lab, on.plane_id)
    assert np.all(iou > 0.95) and ids[0] != ids[1]
    # the same pieces across a 5 cm scan hole (no points between): one exposure
    p, lab = _two_pieces(np.random.default_rng(0), 0.05, groove=False)
    r = segment_cloud(p)
    assert len(r.planes) == 1 and r.flags["n_split_at_crossings"] == 0
    assert np.mean(r.plane_id[lab >= 0] == 0) > 0.99
    # two parallel planes 5 cm apart across the groove stay two planes
    p, lab = _two_pieces(np.random.default_rng(0), 0.08, groove=True, off=0.05)
    r = segment_cloud(p)
    iou, _ = match_planes(lab, r.plane_id)
    assert len(r.planes) == 2 and np.all(iou > 0.95)


def test_split_at_barriers_direct():
    # a 2 x 1 m strip of one plane, one label; a row of barrier points across its middle
    # splits it; the same row stopping short of one edge does not
    g = np.stack(np.meshgrid(np.arange(0, 2.0, 0.02), np.arange(0, 1.0, 0.02)), -1).reshape(-1, 2)
    for full, parts in ((True, 2), (False, 1)):
        on_row = np.abs(g[:, 0] - 1.0) < 0.011
        if not full:
            on_row &= g[:, 1] < 0.8
        xyz = np.c_[g, np.where(on_row, 0.005, 0.0)]
        lab = np.where(on_row, -1, 0)
        tree = cKDTree(xyz)
        dist, idx = tree.query(xyz, k=12)
        out, parent = split_at_barriers(xyz, lab, 1, idx, dist, on_row, radius_m=0.06, min_size=50)
        assert len(np.unique(out[out >= 0])) == parts
        assert len(parent) == parts - 1 and np.all(parent == 0)
        assert np.all(out[on_row] == -1)


def test_contact_edges_hand_example():
    """Five points on a line 1 m apart, labels 0 0 1 -1 2, 2-NN (self first): edges join
    different labels within the radius, unlabelled points and far neighbours drop out;
    edges follow the k-NN lists (4 -> 2 exists, 2 -> 4 does not: 4 is not among 2's two
    nearest); chunking does not change the result."""
    x = np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)]
    from scipy.spatial import cKDTree

    d, i = cKDTree(x).query(x, k=3)
    lab = np.array([0, 0, 1, -1, 2])
    ei, ej = contact_edges(lab, i, d, radius_m=1.0)
    got = sorted(zip(ei.tolist(), ej.tolist(), strict=True))
    assert got == [(1, 2), (2, 1)]  # 0-2 and 4-2 are 2 m apart, 3 is unlabelled
    ei2, ej2 = contact_edges(lab, i, d, radius_m=2.0, chunk=2)
    assert sorted(zip(ei2.tolist(), ej2.tolist(), strict=True)) == [(0, 2), (1, 2), (2, 1), (4, 2)]
    assert touching_pairs(lab, ei2, ej2).tolist() == [[0, 1], [1, 2]]
    assert touching_pairs(lab, ei[:0], ej[:0]).shape == (0, 2)


def _split_brute_force(xyz, lab, knn_idx, knn_dist, barrier, radius_m):
    """Reference for split_at_barriers: every same-label k-NN edge within the radius, cut
    when any barrier point of another label lies strictly inside its Gabriel ball;
    connected components of the rest, per label."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    b = np.flatnonzero(barrier)
    rows, cols = [], []
    for i in range(len(xyz)):
        for j, d in zip(knn_idx[i, 1:], knn_dist[i, 1:], strict=True):
            if lab[i] < 0 or lab[i] != lab[j] or d > radius_m:
                continue
            mid = 0.5 * (xyz[i] + xyz[j])
            inside = np.linalg.norm(xyz[b] - mid, axis=1) < 0.5 * d * (1 - 1e-6)
            if not np.any(inside & (lab[b] != lab[i])):
                rows.append(i)
                cols.append(j)
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(xyz),) * 2)
    return connected_components(g, directed=False)[1]


@pytest.mark.parametrize("seed", [0, 1])
def test_split_at_barriers_matches_brute_force(seed):
    # two labelled sheets with scattered barrier points (other labels, unlabelled
    # non-planar points) and a partial barrier row: the border pre-filter of
    # split_at_barriers must not change which parts are connected
    rng = np.random.default_rng(seed)
    g = rng.uniform([0, 0], [1.2, 0.6], (1500, 2))
    xyz = np.c_[g, rng.normal(0, 0.002, len(g))]
    lab = np.where(g[:, 1] < 0.3, 0, 1)
    row = (np.abs(g[:, 0] - 0.6) < 0.012) & (g[:, 1] < 0.5)
    other = rng.random(len(g)) < 0.03
    lab = np.where(row | other, np.where(rng.random(len(g)) < 0.5, -1, 2), lab)
    barrier = (lab >= 0) | row | other
    d, i = cKDTree(xyz).query(xyz, k=10)
    out, parent = split_at_barriers(xyz, lab, 3, i, d, barrier, radius_m=0.05, min_size=20)
    comp = _split_brute_force(xyz, lab, i, d, barrier, 0.05)
    # the same partition of every label's points into parts of >= min_size
    for pl in range(3):
        sel = np.flatnonzero(lab == pl)
        ids, cnt = np.unique(comp[sel], return_counts=True)
        big = set(ids[cnt >= 20].tolist())
        for c in big:
            members = sel[comp[sel] == c]
            assert len(np.unique(out[members])) == 1
        labels_big = [np.unique(out[sel[comp[sel] == c]])[0] for c in big]
        assert len(set(labels_big)) == len(big)


def test_grow_beyond_follows_the_plane_and_stops_at_gaps_and_other_surfaces():
    from jointmap.segment.planes import grow_beyond

    rng = np.random.default_rng(3)
    s = 0.02
    g = np.arange(0, 2.0, s)
    u, v = np.meshgrid(g, g[:50])
    sheet = np.c_[u.ravel(), v.ravel(), rng.normal(0, 0.001, u.size)]  # z = 0, 2 x 1 m
    seeds = sheet[sheet[:, 0] < 0.5]
    rest = sheet[sheet[:, 0] >= 0.5]
    far = rest[rest[:, 0] >= 1.5] + [0.5, 0, 0]  # coplanar, beyond a 0.5 m gap
    near = rest[rest[:, 0] < 1.5]
    # a vertical wall standing on the sheet's far edge of the near part (x = 1.5)
    wz = np.arange(s, 0.6, s)
    wy, wzz = np.meshgrid(g[:50], wz)
    wall = np.c_[np.full(wy.size, 1.5), wy.ravel(), wzz.ravel()]
    cand = np.r_[near, far, wall]
    lab, nrm, _, _ = grow_beyond(
        seeds,
        np.zeros(len(seeds), np.int64),
        cand,
        np.array([[0.0, 0.0, 1.0]]),
        np.array([0.0]),
        np.array([0.005]),
        voxel_m=s,
        radius_m=2.5 * s,
        max_angle_deg=10.0,
    )
    n_near, n_far = len(near), len(far)
    # the plane's continuation; only the corner next to the wall (mixed neighbourhoods,
    # tilted PCA normals) may stay out
    assert (lab[:n_near] == 0).mean() > 0.95
    assert (near[lab[:n_near] != 0, 0] >= 1.5 - 3 * s).all()
    assert (lab[n_near : n_near + n_far] == -1).all()  # not across the gap
    assert (lab[n_near + n_far :] == 0).sum() <= 50  # at most the wall's foot row
    ok = lab == 0
    assert np.allclose(np.abs(nrm[ok, 2]), 1.0, atol=0.02)
    assert np.isnan(nrm[~ok]).all()
    # no labelled seed: nothing grows
    lab0, _, _, _ = grow_beyond(
        seeds, np.full(len(seeds), -1), cand, np.array([[0.0, 0.0, 1.0]]), np.array([0.0]),
        np.array([0.005]), voxel_m=s, radius_m=2.5 * s, max_angle_deg=10.0,
    )  # fmt: skip
    assert (lab0 == -1).all()


def test_drop_stray_parts_unassigns_small_detached_pieces_only():
    from jointmap.segment.planes import drop_stray_parts

    g = np.arange(0, 2.0, 0.02)
    u, v = np.meshgrid(g, g[:50])
    sheet = np.c_[u.ravel(), v.ravel(), np.zeros(u.size)]  # 5000 points, 2 x 1 m
    big_piece = sheet[:1500] + [5.0, 0.0, 0.0]  # detached but 30 % of the plane: kept
    lone = np.array([[12.0, 0.0, 0.0]])  # one point 10 m away (doubles the diameter)
    clump = sheet[:5] + [0.0, 3.0, 0.0]  # 5 points 2 m away
    other = sheet + [0.0, 0.0, 5.0]  # another plane
    xyz = np.r_[sheet, big_piece, lone, clump, other]
    lab = np.r_[np.zeros(5000 + 1500 + 1 + 5, np.int64), np.ones(5000, np.int64)]
    lab[10] = -1  # unassigned points stay unassigned
    out = drop_stray_parts(xyz, lab, 2, cell_m=0.05)
    assert (out[:6500][lab[:6500] >= 0] == 0).all()
    assert out[10] == -1
    assert (out[6500:6506] == -1).all()
    assert (out[6506:] == 1).all()
    # a cell as large as the clump's 2 m gap joins it; the lone point 5 m beyond the big
    # piece stays detached
    coarse = drop_stray_parts(xyz, lab, 2, cell_m=3.0)
    assert (coarse[6501:6506] == 0).all()
    assert coarse[6500] == -1


def test_group_median_matches_numpy_per_group():
    from jointmap.segment.planes import group_median

    rng = np.random.default_rng(5)
    lab = rng.integers(-1, 40, 20_000)
    lab[lab == 7] = -1  # an empty group
    v = rng.normal(0.0, 3.0, len(lab)).round(2)  # many ties
    got = group_median(v, lab, 41)
    want = np.array([np.median(v[lab == g]) if (lab == g).any() else np.nan for g in range(41)])
    assert np.allclose(got, want, equal_nan=True)
    assert np.isnan(got[7]) and np.isnan(got[40])


def test_set_windows_replace_the_automatic_sets(three_sets):
    """The three-set cloud with two windows drawn by hand, in the reverse of the automatic
    order, and a third window where no plane is: set i is window i, the planes of the set
    left out are unset, the set table's means are those of the window's planes, and the
    empty window is a warning; the planes themselves are those of the automatic run."""
    t, auto = three_sets
    windows = (
        {"dip": 12.0, "dip_direction": 350.0, "cone_deg": 15.0},  # truth set 2: 10/355
        {"dip": 38.0, "dip_direction": 125.0, "cone_deg": 15.0},  # truth set 0: 40/120
        {"dip": 60.0, "dip_direction": 30.0, "cone_deg": 10.0},  # no plane there
    )
    r = segment_cloud(t.xyz, config=SegmentConfig(set_windows=windows))
    assert r.flags["set_source"] == "windows" and r.flags["n_sets"] == 2
    assert any("set window 2 (60/30, cone 10 deg) holds no plane" in w for w in r.warnings)
    _, ids = match_planes(t.label, r.plane_id)
    got = r.planes.set_index("plane_id").loc[ids, "set_id"].to_numpy()
    want = np.select([t.set_of_plane == 2, t.set_of_plane == 0], [0, 1], -1)
    assert got.tolist() == want.tolist()
    assert sorted(r.sets["set_id"].tolist()) == [0, 1]
    s = r.sets.set_index("set_id")
    for sid, (dip, dd) in ((0, (10.0, 355.0)), (1, (40.0, 120.0))):
        ang = axial_angle_deg(
            dip_dipdir2normal(s.loc[sid, "dip"], s.loc[sid, "dip_direction"]),
            dip_dipdir2normal(dip, dd),
        )
        assert float(np.squeeze(ang)) < 0.5
        assert s.loc[sid, "n_planes"] == 3
    # the same planes as without windows (only the grouping differs)
    assert len(r.planes) == len(auto.planes)
    assert np.array_equal(np.sort(r.planes["n_points"]), np.sort(auto.planes["n_points"]))
