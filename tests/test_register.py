"""Registration: Umeyama / RANSAC, scaled point-to-plane ICP, and the register stage."""

from __future__ import annotations

import json
import logging

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation
from test_sfm import sfm_site

from jointmap.errors import InputError
from jointmap.io import read_table
from jointmap.register import (
    Similarity,
    exif_centres,
    ransac_similarity,
    read_poses_csv,
    register_stage,
    scaled_icp,
    umeyama,
)
from jointmap.register.icp import final_inliers
from jointmap.register.stage import select_icp_points


def _known(seed=0, s=2.5):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    return Similarity(s, R, np.array([500_000.0, 4_000_000.0, 300.0]) + rng.normal(size=3))


def test_umeyama_recovers_known_similarity():
    T = _known()
    src = np.random.default_rng(1).normal(size=(20, 3)) * 10
    est = umeyama(src, T.apply(src))
    assert est.s == pytest.approx(T.s, rel=1e-9)
    assert np.allclose(est.R, T.R, atol=1e-9) and np.allclose(est.t, T.t, atol=1e-6)
    assert np.allclose(est.inverse().apply(T.apply(src)), src, atol=1e-6)
    rigid = umeyama(src, Similarity(1.0, T.R, T.t).apply(src), with_scale=False)
    assert rigid.s == 1.0 and np.allclose(rigid.R, T.R, atol=1e-9)
    M = Similarity.from_matrix(T.matrix())
    assert M.s == pytest.approx(T.s) and np.allclose(M.R, T.R)


def test_ransac_similarity_rejects_outliers():
    T = _known(2, s=0.7)
    rng = np.random.default_rng(3)
    src = rng.uniform(-20, 20, (15, 3))
    dst = T.apply(src) + rng.normal(0, 0.05, (15, 3))
    dst[[2, 7, 11]] += np.array([[30.0, 0, 0], [0, -25.0, 5], [0, 0, 40.0]])
    est, inl = ransac_similarity(src, dst, threshold=0.5)
    assert inl.sum() == 12 and not inl[[2, 7, 11]].any()
    assert est.s == pytest.approx(0.7, rel=5e-3)
    assert np.linalg.norm(est.apply(src[inl]) - T.apply(src[inl]), axis=1).max() < 0.1
    plain = umeyama(src, dst)
    assert abs(plain.s - 0.7) > 10 * abs(est.s - 0.7)


def _surface(n, rng):
    """A rough 'slope': a plane with metre-scale steps and bumps (30 m x 15 m)."""
    u, v = rng.uniform(0, 30, n), rng.uniform(0, 15, n)
    z = 0.8 * np.floor(u / 4.0) + 0.5 * np.sin(v * 0.9) + 0.3 * np.cos(u * 1.3 + v)
    return np.column_stack([u, v, z])


def test_scaled_icp_recovers_known_similarity():
    rng = np.random.default_rng(5)
    target = _surface(60_000, rng)
    truth = Similarity(
        3.0, Rotation.from_euler("xyz", [5, -8, 30], degrees=True).as_matrix(), np.r_[2, -1, 4]
    )
    pts = _surface(3_000, rng) + rng.normal(0, 0.005, (3_000, 3))
    pts[:150] += rng.normal(0, 1.0, (150, 3))  # SfM outliers
    src = truth.inverse().apply(pts)  # 'SfM frame'
    err = Similarity(
        1.02, Rotation.from_euler("z", 3, degrees=True).as_matrix(), np.r_[0.4, -0.3, 0.2]
    )
    init = err.compose(truth)
    res = scaled_icp(src, target, init, voxels=(0.5, None), max_dist=2.0)
    assert res.converged
    T = res.transform
    assert T.s == pytest.approx(3.0, rel=2e-3)
    assert np.linalg.norm(T.apply(src[150:]) - pts[150:], axis=1).max() < 0.05
    assert res.rmse < 0.02
    assert (~res.inlier[:150]).mean() > 0.5  # outliers trimmed


def _gentle_face(n, rng):
    """A near-planar face (30 m x 15 m) whose only relief is 0.1-0.15 m steps every 2.5-3 m."""
    u, v = rng.uniform(0, 30, n), rng.uniform(0, 15, n)
    return np.column_stack([u, v, 0.15 * np.floor(u / 3.0) + 0.1 * np.floor(v / 2.5)])


@pytest.mark.parametrize("search", [0.0, 0.08])
def test_scale_search_recovers_a_gnss_scale_error_on_a_near_planar_face(search):
    # a scaling about a point of a plane maps the plane onto itself: the 5 % scale error of
    # the start is seen only by the steps, at full resolution (scaled_icp's scale search)
    rng = np.random.default_rng(3)
    target = _gentle_face(80_000, rng)
    pts = _gentle_face(4_000, rng) + rng.normal(0, 0.003, (4_000, 3))
    truth = Similarity(2.0, np.eye(3), np.zeros(3))
    src = truth.inverse().apply(pts)
    c = pts.mean(axis=0)
    init = Similarity(1.05, np.eye(3), (1 - 1.05) * c).compose(truth)
    res = scaled_icp(src, target, init, voxels=(0.6, None), max_dist=1.0, scale_search=search)
    err = np.linalg.norm(res.transform.apply(src) - pts, axis=1)
    if search:
        assert res.transform.s == pytest.approx(2.0, rel=5e-3)  # 10x better than the start
        assert np.median(err) < 0.05
    else:  # without the search the ICP keeps most of the start's scale error
        assert abs(res.transform.s / 2.0 - 1) > 0.01


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return sfm_site(tmp_path_factory)


@pytest.fixture(scope="module")
def registered(site, tmp_path_factory):
    out = tmp_path_factory.mktemp("register")
    m = register_stage(
        site["sfm"], site["cloud"], out, poses_csv=site["poses"],
        truth_cameras=site["truth_cameras"], config={"register": {"seed": 0}},
    )  # fmt: skip
    return out, m


def test_register_stage_fixes_gnss_noise(registered):
    out, m = registered
    assert m["position_source"].endswith("poses.csv") and m["gnss_inliers"] >= 6
    # consumer GNSS: the similarity alone is metres off; the ICP to the TLS fixes it
    assert m["similarity_centre_rmse_m"] > 0.3
    assert m["centre_rmse_m"] < 0.10
    assert m["centre_rmse_m"] < 0.2 * m["similarity_centre_rmse_m"]
    assert 0.001 < m["point_to_plane_rmse_m"] < 0.05
    assert m["share_below_half_spacing"] > 0.5 and m["icp_converged"]
    assert m["n_icp_points"] > 0.8 * m["n_sparse_points"]
    assert m["inlier_correspondences"] > 0.8 * m["n_icp_points"]
    tr = json.loads((out / "transform.json").read_text())
    M = np.array(tr["matrix"])
    assert M.shape == (4, 4) and tr["scale"] == pytest.approx(np.cbrt(np.linalg.det(M[:3, :3])))
    assert json.loads((out / "metrics.json").read_text())["centre_rmse_m"] == m["centre_rmse_m"]
    cams = read_table(out / "cameras_world.parquet")
    for c in ("image", "x", "y", "z", "qw", "qx", "qy", "qz", "registered", "fx", "width"):
        assert c in cams
    assert cams["registered"].sum() == 8 and cams["x"].min() > 400_000  # world UTM frame
    res = read_table(out / "residuals.parquet")
    assert len(res) == m["n_sparse_points"] and {"residual_m", "inlier"} <= set(res.columns)
    # the metrics are the stated statistics of the written residuals
    r = res["residual_m"].to_numpy()
    inl = res["inlier"].to_numpy()
    assert inl.sum() == m["inlier_correspondences"] and (res["icp_point"] | ~inl).all()
    assert m["point_to_plane_rmse_m"] == pytest.approx(np.sqrt(np.mean(r[inl] ** 2)), rel=1e-6)
    assert m["point_to_plane_rmse_all_m"] == pytest.approx(np.sqrt(np.nanmean(r**2)), rel=1e-6)
    assert m["share_below_half_spacing"] == pytest.approx(
        np.mean(np.abs(np.nan_to_num(r, nan=np.inf)) < m["half_spacing_m"])
    )
    assert np.abs(r[inl]).max() <= 3.0 * m["point_to_plane_sigma_m"] + 1e-12
    d = res["distance_m"].to_numpy()
    assert m["inlier_rmse_p2p_m"] == pytest.approx(np.sqrt(np.mean(d[inl] ** 2)), rel=1e-6)


def test_target_surface_normals_on_demand_match_pca():
    from scipy.spatial import cKDTree

    from jointmap.register import TargetSurface

    rng = np.random.default_rng(2)
    xyz = _surface(20_000, rng)
    surf = TargetSurface.build(xyz)
    idx = rng.choice(len(xyz), 500, replace=False)
    _, nb = cKDTree(xyz).query(xyz[idx], k=16)
    P = xyz[nb] - xyz[nb].mean(axis=1, keepdims=True)
    expect = np.linalg.eigh(np.einsum("nki,nkj->nij", P, P))[1][:, :, 0]
    got = surf.normals_at(idx)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", got, expect)), 1.0, atol=1e-9)
    assert np.isnan(surf._normals).any()  # only the queried points were computed
    vox = TargetSurface.build(xyz, voxel=0.5)
    key = np.unique(np.floor(xyz / 0.5).astype(np.int64), axis=0)
    assert len(vox.xyz) == len(key)


def test_final_inliers_are_the_three_sigma_set():
    rng = np.random.default_rng(3)
    r = rng.normal(0, 0.004, 5000)
    r[:250] = rng.uniform(0.05, 0.5, 250) * rng.choice([-1, 1], 250)  # edge outliers
    r[250:300] = np.nan  # no partner within the correspondence distance
    inl, sig = final_inliers(r)
    assert sig == pytest.approx(0.004, rel=0.1)
    assert not inl[:300].any() and inl[300:].mean() > 0.99
    rmse = np.sqrt(np.mean(r[inl] ** 2))
    assert rmse == pytest.approx(0.004, rel=0.08)  # the noise, not the outliers


def test_select_icp_points_bounds_and_relaxation(caplog):
    n = 1000
    dims = {
        "track_length": np.where(np.arange(n) < 600, 2, 5),
        "error": np.where(np.arange(n) % 10 == 0, 3.0, 0.2),
        "tri_angle_deg": np.where(np.arange(n) % 7 == 0, 0.5, 30.0),
    }
    cfg = {"icp_min_track_length": 3, "icp_max_error_px": 1.0, "icp_min_tri_angle_deg": 2.0,
           "icp_min_points": 100}  # fmt: skip
    sel, info = select_icp_points(dims, n, cfg)
    i = np.arange(n)
    expect = (i >= 600) & (i % 10 != 0) & (i % 7 != 0)
    assert (sel == expect).all() and info["n_icp_points"] == expect.sum()
    # too few long tracks: the track bound drops to 2 (and is reported)
    with caplog.at_level(logging.INFO):
        sel2, info2 = select_icp_points(dims, n, {**cfg, "icp_min_points": 500})
    assert info2["icp_min_track_length_used"] == 2
    assert (sel2 == ((i % 10 != 0) & (i % 7 != 0))).all()
    # nothing usable: every point (logged)
    bad = {**dims, "tri_angle_deg": np.zeros(n)}
    with caplog.at_level(logging.WARNING):
        sel3, _ = select_icp_points(bad, n, cfg)
    assert sel3.all() and "ICP uses all" in caplog.text


def test_poses_with_missing_images(site, tmp_path, caplog):
    poses = pd.read_csv(site["poses"])
    names = [f"{n}.jpg" if not str(n).endswith(".jpg") else n for n in poses["image"]]
    part = poses.drop(index=[1, 4])
    p = tmp_path / "poses.csv"
    part.to_csv(p, index=False)
    with caplog.at_level(logging.WARNING):
        got = read_poses_csv(p, names)
    assert len(got) == len(poses) - 2 and "no position for 2 of" in caplog.text
    poses.iloc[:2].to_csv(p, index=False)
    with pytest.raises(InputError, match="3 needed"):  # forced GNSS; auto would go global
        register_stage(site["sfm"], site["cloud"], tmp_path / "reg", poses_csv=p,
                       config={"register": {"method": "gnss"}})  # fmt: skip
    pd.DataFrame({"image": ["a"], "east": [1.0]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="lacks column"):
        read_poses_csv(p, names)


def test_exif_centres_match_poses_csv(site):
    from jointmap.io import read_cloud

    crs = read_cloud(site["cloud"]).crs_wkt
    imgs = sorted((site["site"] / "images").glob("*.jpg"))
    ex = exif_centres(imgs, crs)
    poses = pd.read_csv(site["poses"])
    poses["image"] = [n if str(n).endswith(".jpg") else f"{n}.jpg" for n in poses["image"]]
    m = ex.merge(poses, on="image", suffixes=("", "_csv"))
    assert len(m) == len(imgs)
    d = m[["x", "y", "z"]].to_numpy() - m[["x_csv", "y_csv", "z_csv"]].to_numpy()
    assert np.abs(d).max() < 0.05


def test_points_off_the_scan_do_not_degrade_a_good_registration(site, registered, tmp_path):
    """Half the SfM points far off every scanned surface (2 m along the slope normal, poorly
    triangulated, as on surfaces the scanner did not see or in a narrow-baseline flight):
    over every point the residual share falls below the trust level, but the check counts
    the inlier correspondences, so the registration stays trusted and as accurate."""
    import shutil

    from jointmap.io import read_cloud, write_cloud

    _, m0 = registered
    sfm = tmp_path / "sfm"
    shutil.copytree(site["sfm"], sfm)
    sp = read_cloud(sfm / "sparse.laz")
    xyz = sp.xyz
    normal = np.linalg.eigh(np.cov((xyz - xyz.mean(axis=0)).T))[1][:, 0]  # the slope's
    off = xyz + (2.0 / m0["scale"]) * normal  # 2 m in the world frame
    dims = {k: np.concatenate([np.asarray(v), np.asarray(v)]) for k, v in sp.dims.items()}
    dims["tri_angle_deg"][len(xyz) :] = 1.0  # below icp_min_tri_angle_deg: not ICP points
    write_cloud(sfm / "sparse.laz", np.vstack([xyz, off]), dims)
    m = register_stage(
        sfm, site["cloud"], tmp_path / "reg", poses_csv=site["poses"],
        truth_cameras=site["truth_cameras"], config={"register": {"seed": 0}},
    )  # fmt: skip
    assert m["n_sparse_points"] == 2 * m0["n_sparse_points"]
    assert m["share_below_trust_threshold_all"] < 0.6 <= m["share_below_trust_threshold"]
    assert not m["degraded"], m["degraded_reason"]
    assert m["centre_rmse_m"] < 0.10 and m["centre_rmse_m"] < 1.5 * m0["centre_rmse_m"] + 0.01


def test_roll_starts_resolve_the_turn_about_a_flight_strip():
    """Twelve cameras along one strip (x 0-33 m, 10 m in front of and 20 m above the slope,
    +-0.5 m off the line): GNSS of 3 m RMS fixes the strip but not the turn about it,
    sigma = 3 / (0.5 sqrt 12) rad = 99.2 deg by hand, so the ICP gets starts all round the
    strip. From a guess turned 50 deg about the strip, the ICP alone stays off; with the
    starts it recovers the slope to 5 cm. A camera grid spread 10 m both ways gets two turns
    each way at 3 m GNSS and none at 1 m."""
    from jointmap.register.stage import roll_starts

    rng = np.random.default_rng(7)
    target = _surface(60_000, rng)
    truth = Similarity(2.0, Rotation.from_euler("z", 20, degrees=True).as_matrix(), np.r_[1, 2, 0])
    pts = _surface(3_000, rng) + rng.normal(0, 0.005, (3_000, 3))
    src = truth.inverse().apply(pts)
    off = 0.5 * np.tile([1.0, -1.0, -1.0, 1.0], 3)  # uncorrelated with x: the axis stays x
    cams = np.column_stack([np.arange(12) * 3.0, -10 + off, np.full(12, 20.0)])
    axis_c = cams.mean(axis=0)
    turn = Rotation.from_rotvec(np.radians(50.0) * np.r_[1.0, 0, 0]).as_matrix()
    init = Similarity(1.0, turn, axis_c - turn @ axis_c).compose(truth)
    starts, sigma = roll_starts(init, truth.inverse().apply(cams), 3.0, 12, 15.0)
    assert sigma == pytest.approx(np.degrees(3.0 / (0.5 * np.sqrt(12))), rel=1e-6)
    assert len(starts) == 23  # every 15 deg round the circle, the guess itself excluded
    kw = {"voxels": (1.0, None), "max_dist": 3.0, "with_scale": False}
    alone = scaled_icp(src, target, init, **kw)
    err = np.linalg.norm(alone.transform.apply(src) - pts, axis=1)
    assert np.median(err) > 1.0
    res = scaled_icp(src, target, init, extra_starts=starts, **kw)
    assert np.median(np.linalg.norm(res.transform.apply(src) - pts, axis=1)) < 0.05
    grid = np.column_stack([np.repeat(np.arange(4) * 10.0, 3), np.tile([-10.0, 0, 10], 4),
                            np.full(12, 20.0)])  # fmt: skip
    # rho = std(y) = 8.165 m: sigma = 3 / (8.165 sqrt 12) rad = 6.08 deg; 3 sigma = 18.2 deg
    # reaches past one 15-deg step: turns of +-15 and +-30 deg; with 1 m GNSS, none
    few, sigma_grid = roll_starts(truth, truth.inverse().apply(grid), 3.0, 12, 15.0)
    assert sigma_grid == pytest.approx(np.degrees(3.0 / (np.sqrt(200 / 3) * np.sqrt(12))))
    assert len(few) == 4
    assert roll_starts(truth, truth.inverse().apply(grid), 1.0, 12, 15.0)[0] == []
