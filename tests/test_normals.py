"""Orientation conversions, spacing, voxel thinning and PCA normals."""

import numpy as np
import pytest
from _synth_planes import rectangle

from jointmap.params.orientation import (
    axial_angle_deg,
    dip_dipdir2normal,
    normal2dip_dipdir,
    orient_upward,
)
from jointmap.segment.normals import local_geometry, median_spacing_m, voxel_downsample


@pytest.mark.parametrize(
    "dip,dd",
    [
        (0.0, 0.0),
        (90.0, 0.0),
        (90.0, 90.0),
        (45.0, 359.9),
        (30.0, 0.1),
        (60.0, 180.0),
        (89.9, 270.0),
        (12.0, 123.0),
    ],
)
def test_dip_dipdir_round_trip(dip, dd):
    n = dip_dipdir2normal(dip, dd)
    dip2, dd2 = normal2dip_dipdir(n)
    assert dip2[0] == pytest.approx(dip, abs=1e-9)
    if dip > 0:
        diff = (dd2[0] - dd + 180) % 360 - 180  # wrap-around 0/360
        assert abs(diff) < 1e-7
    assert 0 <= dd2[0] < 360


def test_normal2dip_dipdir_flips_downward_and_vectorised():
    n = np.array([[0, 0, -1.0], [1, 0, 0], [0, -1, 0], [0.5, 0.5, -0.5]])
    dip, dd = normal2dip_dipdir(n)
    assert np.allclose(dip, [0, 90, 90, np.degrees(np.arccos(1 / np.sqrt(3)))])
    assert np.allclose(dd[1:], [90, 0, 225])  # (0,-1,0) is the same axis as (0,1,0)
    assert np.all(orient_upward(n)[:, 2] >= 0)


def test_axial_angle_folds():
    assert axial_angle_deg([0, 0, 1], [0, 0, -1])[0] == pytest.approx(0)
    assert axial_angle_deg([1, 0, 0], [0, 1, 0])[0] == pytest.approx(90)


def test_zero_normal_gives_nan():
    dip, dd = normal2dip_dipdir([0.0, 0.0, 0.0])
    assert np.isnan(dip[0]) and np.isnan(dd[0])


def test_median_spacing_grid():
    g = np.stack(np.meshgrid(np.arange(200), np.arange(200)), -1).reshape(-1, 2) * 0.01
    xyz = np.c_[g, np.zeros(len(g))]
    assert median_spacing_m(xyz) == pytest.approx(0.01, rel=1e-6)
    # the large-cloud path (whole cells) must not change the density
    assert median_spacing_m(xyz, max_points=5000) == pytest.approx(0.01, rel=1e-6)


def test_median_spacing_ignores_duplicates():
    g = np.stack(np.meshgrid(np.arange(50), np.arange(50)), -1).reshape(-1, 2) * 0.02
    xyz = np.c_[g, np.zeros(len(g))]
    xyz = np.concatenate([xyz, xyz])
    assert median_spacing_m(xyz) == pytest.approx(0.02, rel=1e-6)


def test_voxel_downsample_carries_back():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 1, (5000, 3))
    cen, inv, cnt = voxel_downsample(xyz, 0.1)
    assert cnt.sum() == 5000 and len(cen) == len(cnt) <= 1000
    assert np.all(np.abs(xyz - cen[inv]) < 0.1 + 1e-12)
    with pytest.raises(ValueError, match="voxel_m"):
        voxel_downsample(xyz, 0.0)


@pytest.mark.parametrize("dip,dd", [(0.0, 0.0), (90.0, 10.0), (35.0, 359.0), (70.0, 200.0)])
def test_pca_normals_on_plane(dip, dd):
    rng = np.random.default_rng(1)
    pts, n = rectangle(rng, dip, dd, [0, 0, 0], size=(1.0, 1.0), spacing=0.02, noise=0.001)
    geo = local_geometry(pts, k=20)
    ang = axial_angle_deg(geo.normals, n)
    assert np.median(ang) < 3.0
    assert np.all(geo.normals[:, 2] >= 0)
    assert np.median(geo.curvature) < 0.01
    assert geo.knn_idx.shape == (len(pts), 20) and np.all(geo.knn_idx[:, 0] >= 0)


def test_pca_degenerate_neighbourhood_is_nan():
    xyz = np.c_[np.linspace(0, 1, 100), np.zeros(100), np.zeros(100)]
    geo = local_geometry(xyz, k=10)
    assert np.all(np.isnan(geo.normals))
    with pytest.raises(ValueError, match="k must be"):
        local_geometry(xyz, k=2)
    with pytest.raises(ValueError, match="xyz"):
        local_geometry(np.zeros((5, 2)), k=3)


def test_shift_neighbourhoods_gives_edge_points_the_normal_of_their_own_face():
    from jointmap.segment.normals import local_geometry, shift_neighbourhoods

    rng = np.random.default_rng(2)
    s = 0.02
    g = np.arange(s / 2, 1.0, s)
    a, b = np.meshgrid(g, g)
    floor = np.c_[a.ravel(), b.ravel(), np.zeros(a.size)]  # z = 0, x > 0
    wall = np.c_[np.zeros(a.size), b.ravel(), a.ravel()]  # x = 0, z > 0
    xyz = np.r_[floor, wall] + rng.normal(0, 0.0005, (2 * a.size, 3))
    truth = np.r_[np.tile([0.0, 0.0, 1.0], (a.size, 1)), np.tile([1.0, 0.0, 0.0], (a.size, 1))]
    geo = local_geometry(xyz, k=28)
    flat = geo.curvature <= 0.02
    sh = shift_neighbourhoods(xyz, geo, n_shift=14, only=~flat)

    def err_deg(n):
        return np.degrees(np.arccos(np.clip(np.abs(np.sum(n * truth, axis=1)), 0, 1)))

    near = np.maximum(xyz[:, 0], xyz[:, 2]) < 0.04  # two rows each side of the edge
    before, after = err_deg(geo.normals), err_deg(sh.normals)
    assert np.median(before[near]) > 10.0  # straddling neighbourhoods: tilted
    assert np.median(after[near]) < 3.0  # edge points now see their own face
    assert np.mean(after[near] < 3.0) > 0.7
    assert np.mean(sh.curvature[near] <= 0.02) > 0.8
    # planar points keep their own neighbourhood; lists are unchanged
    assert np.array_equal(sh.normals[flat], geo.normals[flat])
    assert sh.knn_idx is geo.knn_idx
    # n_shift 1: unchanged
    assert shift_neighbourhoods(xyz, geo, n_shift=1) is geo


def test_voxel_downsample_hashed_equals_sorted_and_capped_working_set():
    from jointmap.segment.normals import working_set

    rng = np.random.default_rng(4)
    xyz = rng.uniform(0.0, 3.0, (60_000, 3)) + np.array([5e5, 4e6, 200.0])
    a = voxel_downsample(xyz, 0.2)
    b = voxel_downsample(xyz, 0.2, hashed=True)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    # the cap: the loop enlarges the voxel by 1.05 sqrt(M / cap) until M <= cap, and the
    # thinning of the unenlarged voxel is reported whether or not it was kept
    ws = working_set(xyz, 0.05, voxel_spacings=1.0, max_points=5_000)
    voxel, n0 = 0.05, len(voxel_downsample(xyz, 0.05)[0])
    m = n0
    while m > 5_000:
        voxel *= 1.05 * np.sqrt(m / 5_000)
        m = len(voxel_downsample(xyz, voxel)[0])
    assert ws.voxel_m == voxel and len(ws.xyz) == m <= 5_000
    assert ws.points_per_voxel == len(xyz) / n0
