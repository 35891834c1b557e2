"""Tests for jointmap.ingest: outlier flags, spacing/density, the ingest stage end to end."""

from __future__ import annotations

import hashlib

import laspy
import numpy as np
import pytest

from jointmap.errors import InputError
from jointmap.ingest import cloud_stats, flag_outliers, ingest_cloud, median_spacing
from jointmap.io import config_hash, read_cloud, read_provenance, read_table, write_cloud

E0, N0 = 634_512.25, 4_412_803.5  # UTM-like offsets (metres)


def _tilted_plane(n=20_000, seed=0, size_m=20.0, noise_m=0.002):
    """Random points on a plane dipping ~35 deg, with UTM offsets."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, size_m, (2, n))
    z = 0.7 * u + noise_m * rng.normal(size=n)
    return np.column_stack([E0 + u, N0 + v, 420.0 + z])


def _inject_far(xyz, n_far, seed=1):
    """Replace `n_far` random points with points 2-6 m off the plane (~25-75 spacings)."""
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(xyz), n_far, replace=False))
    out = xyz.copy()
    off = rng.uniform(2.0, 6.0, n_far) * rng.choice([-1.0, 1.0], n_far)
    normal = np.array([-0.7, 0.0, 1.0]) / np.hypot(0.7, 1.0)
    out[idx] += off[:, None] * normal
    truth = np.zeros(len(xyz), bool)
    truth[idx] = True
    return out, truth


def _grid(spacing_m, nx=120, ny=90):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    return np.column_stack(
        [E0 + spacing_m * g[:, 0], N0 + spacing_m * g[:, 1], np.full(len(g), 300.0)]
    )


# ------------------------------------------------------------------------- flag_outliers


@pytest.mark.parametrize("scale", [0.01, 1.0, 50.0])
def test_flag_outliers_finds_far_points(scale):
    """Recall >= 0.95 with few false flags, at any scale (the test is relative)."""
    xyz, truth = _inject_far(_tilted_plane(), 200)
    xyz = (xyz - xyz.mean(axis=0)) * scale + np.array([E0, N0, 0.0])
    flags = flag_outliers(xyz, k=16, std_ratio=3.0)
    assert flags.dtype == bool and flags.shape == (len(xyz),)
    recall = (flags & truth).sum() / truth.sum()
    false_flags = (flags & ~truth).sum()
    assert recall >= 0.95
    assert false_flags <= 0.005 * (~truth).sum()


def test_flag_outliers_clean_plane_few_flags():
    xyz = _tilted_plane(10_000)
    assert flag_outliers(xyz).mean() < 0.01


def test_flag_outliers_tiny_and_invalid():
    assert not flag_outliers(np.zeros((1, 3))).any()
    assert flag_outliers(_tilted_plane(5), k=16).shape == (5,)
    with pytest.raises(ValueError, match="xyz must have shape"):
        flag_outliers(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="k must be"):
        flag_outliers(_tilted_plane(50), k=0)
    with pytest.raises(ValueError, match="std_ratio"):
        flag_outliers(_tilted_plane(50), std_ratio=-1)


def test_flag_outliers_chunked_matches_unchunked(monkeypatch):
    from jointmap.ingest import outliers

    xyz, _ = _inject_far(_tilted_plane(6000), 50)
    full = outliers.sor_outliers(xyz)
    monkeypatch.setattr(outliers, "CHUNK_POINTS", 257)
    chunked = outliers.sor_outliers(xyz)
    np.testing.assert_array_equal(full.outlier, chunked.outlier)
    np.testing.assert_allclose(full.mean_knn_m, chunked.mean_knn_m, rtol=0, atol=1e-12)


# ------------------------------------------------------------------------- spacing / stats


@pytest.mark.parametrize("spacing", [0.005, 0.02, 0.5])
def test_median_spacing_regular_grid(spacing):
    xyz = _grid(spacing)
    assert median_spacing(xyz) == pytest.approx(spacing, rel=1e-6)
    # subsampled query points still search all points: same answer
    assert median_spacing(xyz, sample=500, seed=3) == pytest.approx(spacing, rel=1e-6)


def test_median_spacing_deterministic():
    xyz = _tilted_plane(5000)
    assert median_spacing(xyz, sample=1000, seed=1) == median_spacing(xyz, sample=1000, seed=1)


def test_cloud_stats_values():
    s = 0.02
    xyz = _grid(s)
    far = np.array([[E0 - 5.0, N0 - 5.0, 310.0], [E0 + 10, N0 + 10, 290.0]])
    xyz = np.vstack([xyz, far])
    outlier = np.zeros(len(xyz), bool)
    outlier[-2:] = True
    st = cloud_stats(xyz, outlier, crs_wkt="WKT")
    assert st["n_points"] == len(xyz) and st["n_outliers"] == 2
    assert st["x_min"] == E0 - 5.0 and st["x_max"] == E0 + 10
    assert st["y_min"] == N0 - 5.0 and st["y_max"] == N0 + 10
    assert st["z_min"] == 290.0 and st["z_max"] == 310.0
    assert st["median_spacing_m"] == pytest.approx(s, rel=1e-6)
    assert st["density_pts_m2"] == pytest.approx(1 / s**2, rel=0.1)  # 2500 pts/m2
    assert st["crs"] == "WKT"
    with pytest.raises(ValueError, match="outlier must have shape"):
        cloud_stats(xyz, outlier[:-1])


# ------------------------------------------------------------------------- ingest_cloud


@pytest.fixture
def small_cloud(tmp_path):
    xyz, truth = _inject_far(_tilted_plane(8000, seed=5), 40, seed=6)
    rng = np.random.default_rng(2)
    dims = {
        "intensity": rng.integers(0, 65535, len(xyz)).astype(np.uint16),
        "classification": np.full(len(xyz), 1, np.uint8),
        "gps_time": np.arange(len(xyz), dtype=np.float64) * 1e-3,
        "reflectance": rng.normal(size=len(xyz)).astype(np.float32),
    }
    path = write_cloud(tmp_path / "in" / "scan.las", xyz, dims, crs_wkt='PROJCS["demo"]')
    return path, read_cloud(path), truth


def test_ingest_end_to_end(tmp_path, small_cloud):
    src, cloud_in, truth = small_cloud
    out_cloud = tmp_path / "results" / "site" / "cloud.laz"
    out_stats = tmp_path / "results" / "site" / "cloud_stats.parquet"
    cfg = {"ingest": {"outlier_k": 16, "outlier_std_ratio": 3.0}}
    stats = ingest_cloud(src, out_cloud, out_stats, config=cfg)

    out = read_cloud(out_cloud)
    n = cloud_in.n_points
    assert out.n_points == n  # every point kept
    np.testing.assert_array_equal(out.dims["point_id"], np.arange(n, dtype=np.uint64))
    assert out.dims["point_id"].dtype == np.uint64
    np.testing.assert_array_equal(out.xyz, cloud_in.xyz)  # same 0.1 mm grid: exact
    for name in ("intensity", "gps_time", "reflectance"):
        np.testing.assert_array_equal(out.dims[name], cloud_in.dims[name])
    flags = out.dims["outlier"].astype(bool)
    assert out.dims["outlier"].dtype == np.uint8
    assert (flags & truth).sum() >= 0.95 * truth.sum()
    np.testing.assert_array_equal(out.dims["classification"], np.where(flags, 7, 1))
    assert out.crs_wkt == 'PROJCS["demo"]'
    assert laspy.open(out_cloud).header.are_points_compressed

    table = read_table(out_stats)
    assert len(table) == 1
    row = table.iloc[0]
    assert row["n_points"] == n == stats["n_points"]
    assert row["n_outliers"] == flags.sum() == stats["n_outliers"]
    for ax, j in zip("xyz", range(3), strict=True):
        assert row[f"{ax}_min"] == cloud_in.xyz[:, j].min()
        assert row[f"{ax}_max"] == cloud_in.xyz[:, j].max()
    inl = cloud_in.xyz[~flags]
    assert row["median_spacing_m"] == pytest.approx(median_spacing(inl), rel=0.05)
    # 8000 random points on a 20 m x 20*sqrt(1.49) m surface
    area = 20.0 * 20.0 * np.hypot(1.0, 0.7)
    assert row["density_pts_m2"] == pytest.approx(8000 / area, rel=0.25)
    assert row["outlier_k"] == 16 and row["outlier_std_ratio"] == 3.0

    sha = hashlib.sha256(src.read_bytes()).hexdigest()
    for prov in (read_provenance(out_stats), read_provenance(out_cloud)):
        assert prov["stage"] == "ingest"
        assert prov["inputs"] == {str(src): sha}
        assert prov["config_hash"] == config_hash(cfg)
        assert prov["wall_time_s"] >= 0
    assert sorted(p.name for p in out_cloud.parent.iterdir()) == [
        "cloud.laz",
        "cloud_stats.parquet",
    ]


def test_ingest_text_input_without_classification(tmp_path):
    xyz = np.round(_tilted_plane(500, seed=9), 4)
    src = tmp_path / "scan.xyz"
    src.write_text("".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in xyz))
    stats = ingest_cloud(src, tmp_path / "cloud.laz", tmp_path / "stats.parquet")
    out = read_cloud(tmp_path / "cloud.laz")
    assert np.abs(out.xyz - xyz).max() <= 0.5e-3
    assert stats["n_points"] == 500
    cls = out.dims["classification"]
    assert set(np.unique(cls)) <= {0, 7}
    np.testing.assert_array_equal(cls == 7, out.dims["outlier"] == 1)


def test_ingest_bad_input_writes_nothing(tmp_path):
    bad = tmp_path / "scan.laz"
    bad.write_text("not a cloud")
    with pytest.raises(InputError, match="scan.laz"):
        ingest_cloud(bad, tmp_path / "out" / "cloud.laz", tmp_path / "out" / "stats.parquet")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())
