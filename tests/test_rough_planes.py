"""Broken rock that is planar on the whole but rough between neighbours is no plane
(``SegmentConfig.plane_max_scatter_ratio``, ``jointmap.segment.planes.same_label_scatter_m``)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jointmap.segment.pipeline import SegmentConfig, segment_cloud
from jointmap.segment.planes import same_label_scatter_m

UTM = np.array([500_000.0, 4_000_000.0, 250.0])


def _patch(rng, origin, v, *, sigma, n=100, sp=0.03):
    """n x n points at spacing ``sp`` (jittered) on the plane through ``origin`` spanned
    by x and ``v``, with Gaussian off-plane scatter ``sigma``."""
    u = np.array([1.0, 0.0, 0.0])
    v = np.asarray(v, float) / np.linalg.norm(v)
    g = np.stack(np.meshgrid(np.arange(n) * sp, np.arange(n) * sp), -1).reshape(-1, 2)
    g = g + rng.uniform(-0.3 * sp, 0.3 * sp, g.shape)
    nrm = np.cross(u, v)
    h = rng.normal(0.0, sigma, len(g))
    return np.asarray(origin, float) + g[:, :1] * u + g[:, 1:] * v + h[:, None] * nrm


def test_scatter_ignores_neighbours_of_other_planes():
    # two noise-free parallel sheets 5 cm apart, interleaved in every neighbourhood: the
    # scatter within each sheet is 0, across them it would be ~2.5 cm
    i, j = np.meshgrid(np.arange(60), np.arange(60))
    lab = ((i + j) % 2).ravel().astype(np.int64)  # checkerboard of the two sheets
    xyz = np.column_stack([0.02 * i.ravel(), 0.02 * j.ravel(), 0.05 * lab])
    _, idx = cKDTree(xyz[:, :2]).query(xyz[:, :2], 24)
    s = same_label_scatter_m(xyz, idx, lab)
    assert np.isfinite(s).all()
    assert np.max(s) < 1e-9
    # unlabelled points and too few same-label neighbours give NaN
    lab2 = lab.copy()
    lab2[:10] = -1
    s2 = same_label_scatter_m(xyz, idx, lab2, min_neighbours=25)
    assert np.isnan(s2).all()
    assert np.isnan(same_label_scatter_m(xyz, idx, lab2)[:10]).all()


def test_scatter_of_a_noisy_plane_is_its_noise():
    # k = 12 neighbours on a plane with N(0, sigma) range noise: lambda3 ~ sigma^2 chi2_9 / 12,
    # so the median scatter is sigma sqrt(8.343 / 12) = 0.834 sigma (chi2_9 median 8.343)
    rng = np.random.default_rng(2)
    sigma = 0.003
    xyz = _patch(rng, [0, 0, 0], [0, 1, 0], sigma=sigma, n=120)
    _, idx = cKDTree(xyz).query(xyz, 12)
    s = same_label_scatter_m(xyz, idx, np.zeros(len(xyz), np.int64))
    assert np.median(s) == pytest.approx(0.834 * sigma, rel=0.1)


def _site(rng):
    """Four 3 x 3 m planes at 3 cm spacing: two with 2 mm noise, one with 6 mm (a far,
    grazing-incidence exposure: 3 x the others) and one broken-rock patch whose points
    scatter 15 mm about its plane (relief / extent 0.5 %, so it passes the relief test)."""
    specs = [
        ([0, 0, 0], [0, 0.94, 0.34], 0.002),
        ([4, 0, 0], [0, 0.5, 0.866], 0.002),
        ([8, 0, 0], [0, 0.8, 0.6], 0.006),
        ([12, 0, 0], [0, 0.7, 0.71], 0.015),
    ]
    pts = [_patch(rng, o, v, sigma=s) for o, v, s in specs]
    lab = np.repeat(np.arange(len(pts)), [len(p) for p in pts])
    return np.concatenate(pts) + UTM, lab


def _largest_share(plane_id, truth, i):
    pid = plane_id[truth == i]
    return 0.0 if not (pid >= 0).any() else np.bincount(pid[pid >= 0]).max() / len(pid)


def test_rough_patch_is_dropped_and_noisy_plane_kept():
    xyz, truth = _site(np.random.default_rng(3))
    r = segment_cloud(xyz)
    for i in (0, 1, 2):  # the smooth planes and the 3 x noisier one stay whole
        assert _largest_share(r.plane_id, truth, i) > 0.95
    assert (r.plane_id[truth == 3] == -1).all()
    assert r.flags["n_rough_planes"] == 1
    assert r.flags["n_rough_points"] > 0.95 * (truth == 3).sum()
    # the reference is the planes' point-weighted median scatter: that of the 2 mm planes
    # (on the working set, whose voxel centroids average some of the noise)
    assert 0.001 < r.flags["plane_scatter_m"] < 0.002
    assert len(r.planes) == 3


def test_rough_patch_kept_when_disabled():
    xyz, truth = _site(np.random.default_rng(3))
    # without the scatter test, the local-relief test (a 15 mm scatter is 15 mm of relief
    # about any local plane too: > 3 x the planes' median) still drops it
    r = segment_cloud(xyz, config=SegmentConfig(plane_max_scatter_ratio=0))
    assert "n_rough_planes" not in r.flags
    assert (r.plane_id[truth == 3] == -1).all() and r.flags["n_bumpy_planes"] == 1
    # with both off it is a plane
    cfg = SegmentConfig(plane_max_scatter_ratio=0, plane_max_local_relief_ratio=0)
    r = segment_cloud(xyz, config=cfg)
    assert _largest_share(r.plane_id, truth, 3) > 0.95
    assert "n_rough_planes" not in r.flags and "n_bumpy_planes" not in r.flags
    assert len(r.planes) == 4


def test_bad_scatter_ratio():
    with pytest.raises(ValueError, match="plane_max_scatter_ratio"):
        SegmentConfig(plane_max_scatter_ratio=-1.0)
    with pytest.raises(ValueError, match="plane_max_scatter_ratio"):
        SegmentConfig(plane_max_scatter_ratio=float("nan"))
