"""SfM stage (pycolmap, CPU) on a small rendered synthetic site, and its bad inputs."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jointmap.errors import InputError
from jointmap.io import read_cloud, read_provenance, read_table
from jointmap.sfm import check_images, run_sfm, sfm_stage

N_IMG, W, H = 8, 640, 480
CORRUPT = "IMG_0000_corrupt.jpg"


def sfm_site(tmp_path_factory) -> dict:
    """One small site (cloud, 8 rendered images + 1 corrupt JPEG, SfM), built once per test
    session and shared with test_register.py."""
    base = tmp_path_factory.getbasetemp() / "sfm_site"
    paths = {
        "site": base / "site",
        "images": base / "images",
        "sfm": base / "sfm",
        "cloud": base / "site" / "cloud.las",
        "poses": base / "site" / "poses.csv",
        "truth_cameras": base / "site" / "truth" / "cameras.csv",
    }
    if (base / "done").exists():
        return paths
    from jointmap.synth import generate_site
    from jointmap.synth.imagery import render_site_images

    generate_site("limestone_blocky", n_points=120_000, seed=2, out_dir=paths["site"])
    render_site_images(paths["site"], paths["site"], n_images=N_IMG, width=W, height=H, seed=2)
    shutil.copytree(paths["site"] / "images", paths["images"])
    good = (paths["images"] / "IMG_0001.jpg").read_bytes()
    (paths["images"] / CORRUPT).write_bytes(good[: len(good) // 3])  # truncated JPEG
    c = pd.read_csv(paths["truth_cameras"]).iloc[0]
    res = run_sfm(
        paths["images"], paths["sfm"], intrinsics={"fx": c.fx, "cx": c.cx, "cy": c.cy, "k1": c.k1}
    )
    paths["metrics"] = res.metrics
    (base / "done").write_text("ok")
    return paths


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return sfm_site(tmp_path_factory)


def test_sfm_registers_all_good_images(site):
    out = site["sfm"]
    images = read_table(out / "images.parquet")
    assert len(images) == N_IMG + 1
    good = images[images["image"] != CORRUPT]
    assert good["registered"].all(), good
    assert not images.loc[images["image"] == CORRUPT, "registered"].any()
    for c in ("qw", "qx", "qy", "qz", "tx", "ty", "tz", "x", "y", "z", "n_points2d",
              "mean_reproj_error_px"):  # fmt: skip
        assert c in images
    q = good[["qw", "qx", "qy", "qz"]].to_numpy()
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert (good["mean_reproj_error_px"] < 1.0).all()
    cams = read_table(out / "cameras.parquet")
    assert len(cams) == 1 and cams["model"].iloc[0] == "SIMPLE_RADIAL"
    sparse = read_cloud(out / "sparse.laz")
    assert sparse.n_points > 500
    assert {"track_length", "error"} <= set(sparse.dims)
    assert (sparse.dims["track_length"] >= 2).all()
    assert "tri_angle_deg" in sparse.dims
    assert (out / "model" / "images.bin").exists() and (out / "model" / "points3D.bin").exists()
    assert not list(out.glob(".sfm_work_*"))  # scratch removed
    steps = read_provenance(out / "images.parquet")["metrics"]
    assert {"time_extract_s", "time_match_s", "time_map_s"} <= set(steps)
    assert 0 < steps["time_extract_s"] + steps["time_match_s"] + steps["time_map_s"]
    assert steps["time_map_s"] < steps["wall_time_s"]


def test_triangulation_angles_match_the_camera_centres(site):
    """tri_angle_deg: the largest angle between two rays of a track, recomputed here from the
    model's tracks and the camera centres of images.parquet."""
    import pycolmap
    from scipy.spatial import cKDTree

    out = site["sfm"]
    rec = pycolmap.Reconstruction(str(out / "model"))
    images = read_table(out / "images.parquet").set_index("image")
    sparse = read_cloud(out / "sparse.laz")
    tri = np.asarray(sparse.dims["tri_angle_deg"])
    pts = list(rec.points3D.values())
    assert len(pts) == len(tri)
    d, j = cKDTree(np.array([p.xyz for p in pts])).query(sparse.xyz)  # match by position
    assert d.max() < 1e-4
    rng = np.random.default_rng(0)
    for k in rng.choice(len(pts), 50, replace=False):
        p = pts[j[k]]
        C = np.array([images.loc[rec.images[e.image_id].name, ["x", "y", "z"]].to_numpy(float)
                      for e in p.track.elements])  # fmt: skip
        rays = C - np.asarray(sparse.xyz[k])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        best = max(np.degrees(np.arccos(np.clip(a @ b, -1, 1))) for a in rays for b in rays)
        assert tri[k] == pytest.approx(best, abs=0.05)
    assert 1.0 < np.median(tri) < 90.0  # a facade survey: tens of degrees


def test_check_images_skips_corrupt(tmp_path, caplog):
    from PIL import Image

    for i in range(3):
        Image.new("RGB", (64, 48), (i * 40, 90, 120)).save(tmp_path / f"a{i}.jpg")
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    (tmp_path / "notes.txt").write_text("ignored")
    with caplog.at_level(logging.WARNING):
        good, corrupt, no_exif = check_images(tmp_path)
    assert good == ["a0.jpg", "a1.jpg", "a2.jpg"] and corrupt == ["bad.jpg"]
    assert no_exif == good
    assert "corrupt" in caplog.text and "no EXIF" in caplog.text


def test_empty_image_folder(tmp_path):
    with pytest.raises(InputError, match="no images"):
        sfm_stage(tmp_path, tmp_path / "sfm", config={})
    with pytest.raises(InputError, match="does not exist"):
        run_sfm(tmp_path / "missing", tmp_path / "sfm")


def test_too_few_or_all_corrupt_images(tmp_path):
    from PIL import Image

    for i in range(2):
        Image.new("RGB", (64, 48)).save(tmp_path / f"a{i}.jpg")
    with pytest.raises(InputError, match="at least 3"):
        run_sfm(tmp_path, tmp_path / "sfm")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.jpg").write_bytes(b"garbage")
    with pytest.raises(InputError, match="none of the 1 images"):
        run_sfm(bad, tmp_path / "sfm2")
    with pytest.raises(InputError, match="matcher"):
        run_sfm(tmp_path, tmp_path / "sfm3", matcher="vocab")
    assert not Path(tmp_path / "sfm").exists()
