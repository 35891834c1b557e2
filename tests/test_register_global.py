"""Registration without positions (global geometric registration with a scale search),
data-derived ICP distances, and the degraded fallbacks (SfM / registration / ROIs unusable
-> unguided segmentation, flagged)."""

from __future__ import annotations

import json
import logging

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from test_sfm import CORRUPT, sfm_site

from jointmap.io import read_provenance, read_table, write_cloud, write_table
from jointmap.register import Similarity, register_stage, scaled_icp
from jointmap.register.global_reg import global_registration
from jointmap.register.icp import adaptive_schedule
from jointmap.roi.stage import roi_stage
from jointmap.segment.stage import segment_stage
from jointmap.sfm import sfm_stage


def _slope(n, rng, scale=1.0):
    """A blocky 'slope' (40 m x 20 m, dipping ~30 deg) with metre-scale steps and bumps."""
    u, v = rng.uniform(0, 40, n), rng.uniform(0, 20, n)
    h = 0.9 * np.floor(u / 5.0) + 0.6 * np.sin(v * 0.7) + 0.4 * np.cos(u * 0.9 + 0.5 * v)
    h += 0.5 * np.floor(v / 6.0)
    z = 0.55 * u + h
    return scale * np.column_stack([u, v, z])


def test_global_registration_recovers_unknown_scale_and_pose():
    rng = np.random.default_rng(3)
    target = _slope(60_000, rng)
    # the photographs cover a part of the scan: SfM points on a 24 m x 12 m window
    part = _slope(8_000, rng)
    part = part[(part[:, 0] > 6) & (part[:, 0] < 30) & (part[:, 1] > 4) & (part[:, 1] < 16)]
    part = part[:1500] + rng.normal(0, 0.01, (len(part[:1500]), 3))
    truth = Similarity(
        0.37, Rotation.from_euler("xyz", [40, -25, 110], degrees=True).as_matrix(),
        np.r_[3.0, -7.0, 12.0],
    )  # fmt: skip  # world -> SfM frame is its inverse
    src = truth.inverse().apply(part)
    cams_world = np.array([[18.0, 10.0, 40.0], [12.0, 6.0, 38.0], [24.0, 12.0, 41.0]])
    cams_world += np.array([-15.0, 0.0, 0.0])  # in front of (above/outside) the face
    g = global_registration(src, target, cameras=truth.inverse().apply(cams_world))
    assert g.ok and g.fitness > 0.8
    assert g.transform.s == pytest.approx(0.37, rel=0.05)
    err = np.linalg.norm(g.transform.apply(src) - part, axis=1)
    assert np.median(err) < 0.5  # the seed of the ICP: within its basin (m)
    res = scaled_icp(src, target, g.transform, voxels=(0.5, None), max_dist=1.5)
    assert res.transform.s == pytest.approx(0.37, rel=5e-3)
    assert np.median(np.linalg.norm(res.transform.apply(src) - part, axis=1)) < 0.05


def test_adaptive_schedule_is_scale_equivariant_and_works_at_mm_scale():
    rng = np.random.default_rng(5)
    k = 1e-3  # the same site at 1/1000 (a laboratory specimen, metres -> millimetres)
    target = _slope(40_000, rng, scale=k)
    pts = _slope(2_000, rng, scale=k)
    big = adaptive_schedule(0.05, pts / k, 1.5)
    small = adaptive_schedule(0.05 * k, pts, 1.5 * k)
    for a, b in zip(big.voxels[:-1], small.voxels[:-1], strict=True):
        assert b == pytest.approx(a * k, rel=1e-9)
    assert small.voxels[-1] is None and len(small.voxels) == len(big.voxels) >= 3
    v = np.array(small.voxels[:-1])
    assert (v[:-1] / v[1:] <= 4.0 + 1e-9).all()  # at most 4x between thinned levels
    assert small.max_dist == pytest.approx(big.max_dist * k, rel=1e-9)
    assert small.min_dist == pytest.approx(big.min_dist * k, rel=1e-9)
    assert small.tol_m < big.tol_m  # the paper's 0.5 mm would stop a mm-scale ICP at once
    # an initial error of ~1.5 'site metres' (1.5 mm here) is recovered with that schedule
    d, _ = cKDTree(target).query(target[:2000], k=2)
    s = float(np.median(d[:, 1]))
    truth = Similarity(1.0, np.eye(3), np.zeros(3))
    init = Similarity(
        1.03, Rotation.from_euler("z", 2, degrees=True).as_matrix(), np.r_[8e-4, -6e-4, 5e-4]
    )
    sched = adaptive_schedule(s, init.apply(pts), 1.5e-3)
    res = scaled_icp(pts, target, init, voxels=sched.voxels, max_dist=sched.max_dist,
                     min_dist=sched.min_dist, tol=sched.tol_m)  # fmt: skip
    assert res.transform.s == pytest.approx(truth.s, rel=2e-3)
    assert np.median(np.linalg.norm(res.transform.apply(pts) - pts, axis=1)) < 5e-5


def test_schedule_uses_the_sfm_ground_sampling_distance_when_coarser():
    """A dense scan (s = 7 mm) and photographs of 22 mm GSD: the distances follow the GSD."""
    pts = np.random.default_rng(1).uniform(0, 20, (3000, 3)) * np.r_[1, 1, 0.05]
    dense = adaptive_schedule(0.007, pts, 2.6)
    gsd = adaptive_schedule(0.007, pts, 2.6, point_accuracy_m=0.022)
    assert dense.min_dist == pytest.approx(5 * 0.007)
    assert gsd.min_dist == pytest.approx(5 * 0.022)
    assert gsd.voxels[-2] == pytest.approx(3 * 0.022)  # finest thinned level
    assert adaptive_schedule(0.05, pts, 2.6, point_accuracy_m=0.02) == adaptive_schedule(
        0.05, pts, 2.6
    )  # a GSD finer than the TLS spacing changes nothing


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return sfm_site(tmp_path_factory)


def test_site_without_gps_registers_globally(site, tmp_path, caplog):
    """The rendered site with the GPS removed (images re-saved without EXIF, no poses
    file): the global path, checkpoint camera-centre error under 0.10 m (2 TLS spacings;
    the GNSS path gets ~0.015 m here, consumer GNSS alone ~2 m)."""
    bare = tmp_path / "images"
    bare.mkdir()
    for p in sorted((site["site"] / "images").glob("*.jpg")):
        with Image.open(p) as im:
            im.convert("RGB").save(bare / p.name, quality=95)  # PIL writes no EXIF
    with caplog.at_level(logging.INFO):
        m = register_stage(site["sfm"], site["cloud"], tmp_path / "reg", image_dir=bare,
                           truth_cameras=site["truth_cameras"], config={})  # fmt: skip
    assert m["method"] == "global" and m["position_source"] == "none"
    assert not m["degraded"], m["degraded_reason"]
    assert "no image has EXIF GPS" in caplog.text and str(bare) in caplog.text
    assert "global geometric registration instead" in caplog.text
    assert f"{CORRUPT}: not registered by SfM, camera skipped" in caplog.text
    assert m["checkpoints"] == 8 and m["centre_rmse_m"] < 0.10
    assert m["rotation_mean_deg"] < 0.5
    assert m["icp_converged"] and m["inlier_ratio"] > 0.8
    # ICP distances came from the data: finest thinned voxel 3 TLS spacings
    assert m["icp_voxels_m"][-2] == pytest.approx(3 * m["tls_median_spacing_m"], rel=1e-6)
    saved = json.loads((tmp_path / "reg" / "metrics.json").read_text())
    assert saved["method"] == "global"
    tr = json.loads((tmp_path / "reg" / "transform.json").read_text())
    assert tr["method"] == "global" and tr["degraded"] is False


def test_scan_missing_the_top_of_the_slope_registers_without_positions(site, tmp_path):
    """The photographs see the whole slope, the scan misses its top 30 % (a scanner at the
    toe): without positions the global registration must place a model of which the TLS
    covers only part. With the default ``global_min_overlap`` (0.75) the cameras come within
    0.10 m of the truth; asking 90 % of the model's cells to hold TLS points (the earlier
    default) finds no consensus and the site would fall back to unguided."""
    from jointmap.io import read_cloud

    xyz = read_cloud(site["cloud"]).xyz
    write_cloud(tmp_path / "toe.laz", xyz[xyz[:, 2] < np.quantile(xyz[:, 2], 0.7)])
    m = register_stage(site["sfm"], tmp_path / "toe.laz", tmp_path / "reg",
                       truth_cameras=site["truth_cameras"], config={})  # fmt: skip
    assert m["method"] == "global" and not m["degraded"], m["degraded_reason"]
    assert m["centre_rmse_m"] < 0.10
    strict = register_stage(site["sfm"], tmp_path / "toe.laz", tmp_path / "reg90",
                            truth_cameras=site["truth_cameras"],
                            config={"global_min_overlap": 0.9})  # fmt: skip
    assert strict["degraded"]


def test_no_global_placement_is_a_degraded_registration(site, tmp_path, monkeypatch):
    """Without positions, where the global registration finds no placement of the SfM model
    at all (it raises, as on a model that sees much the scan does not), the register stage
    writes a degraded registration with that reason and every camera unregistered, and
    raises nothing."""
    import jointmap.register.global_reg as global_reg

    def no_placement(*args, **kwargs):
        raise ValueError("global registration: the SfM cloud does not fit inside the TLS cloud")

    monkeypatch.setattr(global_reg, "global_registration", no_placement)
    m = register_stage(site["sfm"], site["cloud"], tmp_path / "reg", config={})
    assert m["method"] == "global" and m["degraded"] and m["fallback"] == "unguided"
    assert "sparse.laz: global registration: the SfM cloud does not fit" in m["degraded_reason"]
    cams = read_table(tmp_path / "reg" / "cameras_world.parquet")
    assert len(cams) and not cams["registered"].any()
    assert json.loads((tmp_path / "reg" / "metrics.json").read_text())["degraded"] is True


def test_bad_registration_is_flagged_and_roi_falls_back(site, tmp_path, caplog):
    """A TLS cloud that is no surface (random points): the ICP residuals do not fall under
    half the TLS spacing -> degraded registration -> the roi stage writes no ROIs, flagged
    for unguided segmentation."""
    rng = np.random.default_rng(0)
    junk = rng.uniform(0, 30, (30_000, 3)) + np.array([500_000.0, 4_000_000.0, 100.0])
    cloud = tmp_path / "other.laz"
    write_cloud(cloud, junk)
    with caplog.at_level(logging.WARNING):
        m = register_stage(site["sfm"], cloud, tmp_path / "reg", config={})
    assert m["method"] == "global" and m["degraded"] and m["fallback"] == "unguided"
    assert "under half the TLS spacing" in m["degraded_reason"]  # junk fits nothing closely
    assert "DEGRADED" in caplog.text
    det = pd.DataFrame({"image": ["IMG_0001.jpg"], "x1": [10.0], "y1": [10.0], "x2": [200.0],
                        "y2": [200.0], "score": [1.0], "class": [0]})  # fmt: skip
    write_table(det, tmp_path / "det.parquet", stage="detect")
    res = roi_stage(cloud, tmp_path / "det.parquet", tmp_path / "reg" / "cameras_world.parquet",
                    None, tmp_path / "rois.parquet", tmp_path / "members.parquet")  # fmt: skip
    assert res.rois.empty and read_table(tmp_path / "members.parquet").empty
    prov = read_provenance(tmp_path / "members.parquet")
    assert prov["fallback"] == "unguided" and "cameras_world.parquet" in prov["degraded_reason"]


def _noise_images(d, n=4, seed=0):
    rng = np.random.default_rng(seed)
    d.mkdir()
    for i in range(n):  # unrelated random textures: no overlap between any two images
        Image.fromarray(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)).save(d / f"n{i}.jpg")


def _two_faces(rng):
    """Two planar faces (dip 30 and 70 deg) meeting in a ridge, 2 cm spacing, 1 mm noise."""
    u, v = np.meshgrid(np.arange(0, 2, 0.02), np.arange(0, 2, 0.02))
    u, v = u.ravel(), v.ravel()
    a = np.column_stack([u, v, np.tan(np.radians(30)) * u])
    b = np.column_stack([u + 2.0, v, np.tan(np.radians(30)) * 2 + np.tan(np.radians(70)) * u])
    xyz = np.vstack([a, b]) + rng.normal(0, 0.001, (2 * len(u), 3))
    return xyz + np.array([500_000.0, 4_000_000.0, 100.0])


def test_sfm_without_overlap_degrades_to_unguided(tmp_path, caplog):
    imgs = tmp_path / "imgs"
    _noise_images(imgs)
    with caplog.at_level(logging.WARNING):
        res = sfm_stage(imgs, tmp_path / "sfm", config={"sfm": {"max_image_size": 160}})
    assert res.degraded and "DEGRADED" in caplog.text and str(imgs) in caplog.text
    images = read_table(tmp_path / "sfm" / "images.parquet")
    assert len(images) == 4 and not images["registered"].any()
    assert (tmp_path / "sfm" / "sparse.laz").is_file() and res.metrics["n_points"] == 0
    # register: flagged, no camera registered; roi: fallback; segment: the whole cloud
    rng = np.random.default_rng(1)
    cloud = tmp_path / "cloud.laz"
    n = 2 * 100 * 100
    write_cloud(cloud, _two_faces(rng), {"point_id": np.arange(n, dtype=np.uint64)})
    m = register_stage(tmp_path / "sfm", cloud, tmp_path / "reg", image_dir=imgs, config={})
    assert m["degraded"] and m["method"] == "none" and "SfM degraded" in m["degraded_reason"]
    cams = read_table(tmp_path / "reg" / "cameras_world.parquet")
    assert len(cams) == 4 and not cams["registered"].any()
    det = pd.DataFrame({"image": ["n0.jpg"], "x1": [1.0], "y1": [1.0], "x2": [50.0],
                        "y2": [50.0], "score": [1.0], "class": [0]})  # fmt: skip
    write_table(det, tmp_path / "det.parquet", stage="detect")
    roi_stage(cloud, tmp_path / "det.parquet", tmp_path / "reg" / "cameras_world.parquet", None,
              tmp_path / "rois.parquet", tmp_path / "members.parquet")  # fmt: skip
    with caplog.at_level(logging.WARNING):
        seg = segment_stage(cloud, tmp_path / "labels.laz", tmp_path / "planes.parquet",
                            members_path=tmp_path / "members.parquet")  # fmt: skip
    assert "fallback unguided" in caplog.text and "members.parquet" in caplog.text
    assert seg.flags["fallback"].startswith("unguided")
    prov = read_provenance(tmp_path / "planes.parquet")
    assert prov["fallback"].startswith("unguided")
    # unguided: both faces found, with their dips (independent truth: 30 and 70 deg)
    planes = read_table(tmp_path / "planes.parquet")
    big = planes.sort_values("n_points", ascending=False).head(2)
    assert sorted(np.round(big["dip"].to_numpy())) == pytest.approx([30, 70], abs=2)


def test_no_detection_boxes_fall_back_to_unguided(tmp_path, caplog):
    """A detector that finds nothing in the photographs (or empty label files): the roi
    stage writes no ROIs, flagged, and the segment stage maps the whole cloud instead of
    returning no plane."""
    rng = np.random.default_rng(2)
    cloud = tmp_path / "cloud.laz"
    write_cloud(cloud, _two_faces(rng), {"point_id": np.arange(20_000, dtype=np.uint64)})
    cols = ["image", "x1", "y1", "x2", "y2", "score", "class"]
    write_table(pd.DataFrame({c: [] for c in cols}), tmp_path / "det.parquet", stage="detect")
    cams = pd.DataFrame({"image": ["a.jpg"], "registered": [True]})
    write_table(cams, tmp_path / "cameras_world.parquet", stage="register")
    with caplog.at_level(logging.WARNING):
        res = roi_stage(cloud, tmp_path / "det.parquet", tmp_path / "cameras_world.parquet",
                        None, tmp_path / "rois.parquet", tmp_path / "members.parquet")  # fmt: skip
    assert res.rois.empty and read_table(tmp_path / "members.parquet").empty
    prov = read_provenance(tmp_path / "members.parquet")
    assert prov["fallback"] == "unguided"
    assert prov["degraded_reason"] == f"{tmp_path / 'det.parquet'}: no detection boxes"
    assert "DEGRADED" in caplog.text and "det.parquet" in caplog.text
    seg = segment_stage(cloud, tmp_path / "labels.laz", tmp_path / "planes.parquet",
                        members_path=tmp_path / "members.parquet")  # fmt: skip
    assert seg.flags["fallback"] == f"unguided ({prov['degraded_reason']})"
    planes = read_table(tmp_path / "planes.parquet")
    big = planes.sort_values("n_points", ascending=False).head(2)
    assert sorted(np.round(big["dip"].to_numpy())) == pytest.approx([30, 70], abs=2)


def test_positions_in_another_frame_fall_back_to_the_global_registration(site, tmp_path):
    """A poses file whose positions are 100 km off (another frame or zone): the GNSS
    similarity puts the model far from the scan, so that alignment is degraded; with
    ``method: auto`` the register stage then registers from the geometry alone, camera
    centres within 0.10 m of the truth, and keeps the GNSS attempt's reason."""
    poses = pd.read_csv(site["poses"])
    poses["x"] += 100_000.0
    poses.to_csv(tmp_path / "poses.csv", index=False)
    kw = {"poses_csv": tmp_path / "poses.csv", "truth_cameras": site["truth_cameras"]}
    m = register_stage(site["sfm"], site["cloud"], tmp_path / "reg", config={}, **kw)
    assert m["method"] == "global" and not m["degraded"], m["degraded_reason"]
    assert "does not overlap" in m["gnss_attempt_reason"]
    assert m["centre_rmse_m"] < 0.10
    saved = json.loads((tmp_path / "reg" / "metrics.json").read_text())
    assert saved["method"] == "global"
    assert saved["gnss_attempt_reason"] == m["gnss_attempt_reason"]
    # method gnss: no second chance, the result stays degraded
    strict = register_stage(site["sfm"], site["cloud"], tmp_path / "r2",
                            config={"method": "gnss"}, **kw)  # fmt: skip
    assert strict["method"] == "gnss" and strict["degraded"]
