"""Segmentation on a site of a generator that is not ours (``benchmarks/blockslope.py``):
convex blocks cut by three joint sets, ray-cast from a scanner, so the density falls
with range and incidence as in a real TLS scan. Defaults, nothing tuned to it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import load_benchmark


@pytest.fixture(scope="module")
def blockslope():
    return load_benchmark("blockslope")


def test_generator_truth_is_consistent(blockslope):
    xyz, facet, facets, sets = blockslope.make_site(blockslope.BlockSlope(seed=4, n_rays=40_000))
    assert len(xyz) > 20_000 and np.isfinite(xyz).all()
    # every point lies on its facet's joint plane within the noise and relief (3 + 2 mm)
    f = facets.set_index("facet_id").loc[facet]
    res = np.abs(np.einsum("ij,ij->i", xyz, f[["nx", "ny", "nz"]].to_numpy()) + f["d"].to_numpy())
    assert np.percentile(res, 99) < 0.02
    assert (facets.groupby("facet_id")["n_points"].first().sum()) == len(xyz)
    # joints of one set do not cross inside the site: the cells between them are blocks
    assert set(facets["set_id"]) <= {0, 1, 2}


def _assert_block_slope_scores(m):
    """The scores every block-slope segmentation test requires (recall, precision >= 0.9,
    IoU >= 0.93, dip RMSE <= 0.5 deg, every exposed set found)."""
    assert m["recall"] >= 0.9
    assert m["precision"] >= 0.9
    assert m["mean_iou"] >= 0.93
    assert m["dip_rmse_deg"] <= 0.5
    assert m["n_matched_exposed_sets"] == m["n_truth_sets_exposed"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_segmentation_on_an_independent_generator(blockslope, seed):
    from jointmap.ingest.outliers import sor_outliers

    xyz, facet, facets, sets = blockslope.make_site(
        blockslope.BlockSlope(seed=seed, n_rays=100_000)
    )
    # every point is surface: the outlier test keeps most of the sparse far and steep
    # faces that the plain SOR threshold flags (the rest: block edges, where the
    # neighbours are no single surface)
    plain = sor_outliers(xyz, keep_surface=False).outlier
    kept = sor_outliers(xyz).outlier
    assert plain.sum() > 0
    assert kept.sum() <= 0.4 * plain.sum()
    assert kept.mean() < 0.01
    m = blockslope.run_method("jointmap", xyz, facet, facets, sets, seed=seed)
    _assert_block_slope_scores(m)
    assert m["dip_direction_rmse_deg"] <= 1.0
    assert m["trace_length_rel_error"] <= 0.06


def test_write_site_for_the_workflow(blockslope, tmp_path):
    from jointmap.config import load_sites
    from jointmap.io import read_cloud

    table = blockslope.write_site(blockslope.BlockSlope(seed=4, n_rays=30_000), tmp_path)
    xyz, facet, facets, _ = blockslope.make_site(blockslope.BlockSlope(seed=4, n_rays=30_000))
    cloud = read_cloud(tmp_path / "cloud.las")
    assert cloud.n_points == len(xyz)
    np.testing.assert_allclose(cloud.xyz, xyz, atol=0.0005)  # LAS scale 0.5 mm
    pts = pd.read_parquet(tmp_path / "truth" / "points.parquet")
    np.testing.assert_array_equal(pts["facet_id"].to_numpy(), facet)
    (site,) = load_sites(table)
    assert site.site == "blockslope_s4" and site.truth == tmp_path / "truth"
    assert (site.slope_dip, site.slope_dip_direction) == (65.0, 180.0)


def test_two_stations_with_registration_error(blockslope):
    # two stations 16 m apart along strike share the rays; each station's cloud is moved
    # by its own rigid registration error (4 mm, 0.4 mrad per axis), so points of one
    # facet seen from both lie on two sheets a few mm apart: the segmentation still finds
    # the facets at the accuracy of one well-registered station
    cfg = blockslope.BlockSlope(seed=1, n_rays=100_000, n_stations=2, registration_error_m=0.004)
    xyz, facet, facets, sets = blockslope.make_site(cfg)
    one = blockslope.make_site(blockslope.BlockSlope(seed=1, n_rays=100_000, n_stations=2))[0]
    shift = np.linalg.norm(xyz - one, axis=1)  # same rays, same noise: only the error
    assert 0.001 < np.median(shift) < 0.02
    f = facets.set_index("facet_id").loc[facet]
    res = np.abs(np.einsum("ij,ij->i", xyz, f[["nx", "ny", "nz"]].to_numpy()) + f["d"].to_numpy())
    assert np.percentile(res, 99) < 0.03
    m = blockslope.run_method("jointmap", xyz, facet, facets, sets, seed=1)
    _assert_block_slope_scores(m)


def test_param_overrides(blockslope):
    over = blockslope.parse_params(["face_dip=80", "n_stations=2", "registration_error_m=0.004"])
    assert over == {"face_dip": 80.0, "n_stations": 2, "registration_error_m": 0.004}
    assert isinstance(over["n_stations"], int)
    assert blockslope.parse_params(["scan_grid=true"]) == {"scan_grid": True}
    assert blockslope.parse_params(["scan_grid=0"]) == {"scan_grid": False}
    for bad in ("foo=1", "face_dip", "seed=3", "face_dip=steep", "n_stations=1.5", "scan_grid=2"):
        with pytest.raises(ValueError, match="--param"):
            blockslope.parse_params([bad])


def test_block_slope_site_through_the_workflow(blockslope, tmp_path):
    # a cloud written by laspy alone (UTM-sized offsets, 0.5 mm scale, no images) through
    # every rule of the workflow, scored by the evaluate rule against this generator's truth
    import json

    from conftest import run_snakemake

    table = blockslope.write_site(blockslope.BlockSlope(seed=1, n_rays=100_000), tmp_path / "s")
    res = run_snakemake(tmp_path, "--config", f"sites={table}", f"results={tmp_path / 'out'}")
    assert res.returncode == 0, res.stderr[-3000:]
    site = tmp_path / "out" / "blockslope_s1"
    for rel in ("export/dips.csv", "export/3dec_joints.dat", "analyse/stereonet.svg"):
        assert (site / rel).is_file(), rel
    assert (site / "report" / "report.html").stat().st_size > 10_000
    m = json.loads((site / "evaluate" / "metrics.json").read_text())
    assert m["recall"] >= 0.9 and m["precision"] >= 0.9 and m["mean_iou"] >= 0.93
    assert m["dip_rmse_deg"] <= 0.5
    assert m["n_matched_exposed_sets"] == m["n_truth_sets_exposed"]
    assert m["spacing_rel_error"] <= 0.05


def test_grid_scan_is_a_regular_angular_lattice(blockslope):
    # a TLS-like scan pattern: equal azimuth and elevation steps. Without roughness the
    # range noise moves a point along its ray, so its angles from the scanner stay exact
    kw = dict(seed=1, n_rays=40_000, roughness_m=0.0)
    cfg = blockslope.BlockSlope(scan_grid=True, **kw)
    xyz = blockslope.make_site(cfg)[0]
    rnd = blockslope.make_site(blockslope.BlockSlope(**kw))[0]
    # the default face dips to 180: world = (-x, -y, z) + origin, scanner at local
    # (0, scanner_distance_m, scanner_height_m)
    eye = np.array([0.0, -cfg.scanner_distance_m, cfg.scanner_height_m]) + cfg.origin

    def angles(p):
        d = p - eye
        return np.arctan2(d[:, 0], d[:, 1]), np.arcsin(d[:, 2] / np.linalg.norm(d, axis=1))

    for ang in angles(xyz):
        u = np.unique(np.round(ang, 7))
        n_steps = np.round((u[-1] - u[0]) / np.median(np.diff(u)))
        assert len(u) < 0.05 * len(xyz)  # rows / columns, not one value per point
        k = (u - u[0]) / (u[-1] - u[0]) * n_steps
        assert np.abs(k - np.round(k)).max() < 1e-3  # on one lattice
    for ang in angles(rnd):
        assert len(np.unique(np.round(ang, 7))) > 0.9 * len(rnd)


def test_segmentation_of_a_grid_scan(blockslope):
    # rows of points that spread apart at grazing incidence (measured at 300 k rays,
    # seeds 0-2: recall 0.96-0.98, precision 0.93-0.99, IoU 0.95-0.98)
    xyz, facet, facets, sets = blockslope.make_site(
        blockslope.BlockSlope(seed=1, n_rays=100_000, scan_grid=True)
    )
    m = blockslope.run_method("jointmap", xyz, facet, facets, sets, seed=1)
    _assert_block_slope_scores(m)
