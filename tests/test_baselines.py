"""Baseline segmentations (jointmap.segment.baselines, .cloudcompare) on clouds of known planes."""

import numpy as np
import pandas as pd
import pytest
from _synth_planes import UTM, make_sets_cloud, rectangle

from jointmap.evaluate import evaluate_segmentation, match_planes
from jointmap.params.orientation import axial_angle_deg, dip_dipdir2normal, normal2dip_dipdir
from jointmap.params.trace import plane_frame
from jointmap.segment import PLANE_COLUMNS, SET_COLUMNS
from jointmap.segment import cloudcompare as cc
from jointmap.segment.baselines import (
    METHODS,
    axial_embedding,
    plane_table,
    segment_with,
)

LOCAL = ["jointmap", "ransac", "region_growing", "dbscan_ransac", "open3d_patches"]
HAVE_CC = cc.find_cloudcompare() is not None


def _truth_facets(t):
    dip, dd = normal2dip_dipdir(t.normals)
    return pd.DataFrame(
        {
            "facet_id": np.arange(len(dip)),
            "dip": dip,
            "dip_direction": dd,
            "nx": t.normals[:, 0],
            "ny": t.normals[:, 1],
            "nz": t.normals[:, 2],
            "trace_length_m": np.hypot(t.size_m[:, 0], t.size_m[:, 1]),
        }
    )


@pytest.fixture(scope="module")
def three_sets():
    return make_sets_cloud(noise=0.002, seed=0)


@pytest.fixture(scope="module")
def results(three_sets):
    cache = {}

    def get(method):
        if method not in cache:
            cache[method] = segment_with(method, three_sets.xyz, seed=0)
        return cache[method]

    return get


def test_registry_names():
    assert set(METHODS) == set(LOCAL) | {"cloudcompare"}


def test_unknown_method_lists_names():
    with pytest.raises(ValueError, match="unknown segmentation method 'hough'") as e:
        segment_with("hough", np.zeros((10, 3)))
    for name in METHODS:
        assert name in str(e.value)


def test_unknown_option_is_a_type_error(three_sets):
    with pytest.raises(TypeError, match="eps_deg"):
        segment_with("ransac", three_sets.xyz[:100], eps_deg=3.0)


@pytest.mark.parametrize("method", LOCAL)
def test_recovers_three_sets(three_sets, results, method):
    t, r = three_sets, results(method)
    assert r.flags["status"] == "ok", r.warnings
    m = match_planes(t.label, r.plane_id, min_iou=0.5)
    assert len(m.facet_id) == len(t.normals)  # every truth plane found once
    assert m.iou.min() > 0.8, m.iou
    pl = r.planes.set_index("plane_id").loc[m.plane_id]
    ang = axial_angle_deg(pl[["nx", "ny", "nz"]].to_numpy(), t.normals[m.facet_id])
    assert ang.max() < 2.0, ang
    # three sets, with the right orientations
    assert len(r.sets) == 3
    set_n = dip_dipdir2normal(r.sets["dip"].to_numpy(), r.sets["dip_direction"].to_numpy())
    true_n = np.unique(t.normals, axis=0)
    best = np.array([axial_angle_deg(np.tile(n, (3, 1)), set_n).min() for n in true_n])
    assert best.max() < 2.0, best
    # the same scorer as the benchmark
    ev = evaluate_segmentation(t.label, r.plane_id, _truth_facets(t), r.planes)
    assert ev["recall"] == 1.0 and ev["mean_iou"] > 0.9, ev
    assert ev["dip_rmse_deg"] < 1.0


@pytest.mark.parametrize("method", LOCAL)
def test_result_shapes_and_tables(three_sets, results, method):
    n = len(three_sets.xyz)
    r = results(method)
    assert r.plane_id.shape == (n,) and r.plane_id.dtype == np.int32
    assert r.set_id.shape == (n,) and r.set_id.dtype == np.int16
    assert r.roi_id.shape == (n,) and r.roi_id.dtype == np.int32
    assert r.normals.shape == (n, 3) and r.normals.dtype == np.float32
    assert np.all(r.roi_id == -1)  # unguided
    assert list(r.planes.columns) == list(PLANE_COLUMNS)
    assert dict(r.planes.dtypes.astype(str)) == PLANE_COLUMNS
    assert list(r.sets.columns) == list(SET_COLUMNS)
    # labels and table agree
    ids = r.planes["plane_id"].to_numpy()
    assert np.array_equal(ids, np.arange(len(ids)))
    assert set(np.unique(r.plane_id[r.plane_id >= 0])) == set(ids)
    cnt = np.bincount(r.plane_id[r.plane_id >= 0], minlength=len(ids))
    assert np.array_equal(cnt, r.planes["n_points"].to_numpy())
    sid = r.planes["set_id"].to_numpy()[np.maximum(r.plane_id, 0)]
    assert np.array_equal(np.where(r.plane_id >= 0, sid, -1), r.set_id)
    # world-frame plane equations through world centroids, upward normals
    c = r.planes[["centroid_x", "centroid_y", "centroid_z"]].to_numpy()
    nrm = r.planes[["nx", "ny", "nz"]].to_numpy()
    assert np.allclose(np.einsum("ij,ij->i", nrm, c) + r.planes["d"], 0, atol=1e-6)
    assert np.all(np.abs(c - UTM).max(axis=1) < 20)
    assert np.all(nrm[:, 2] >= 0)
    assert r.flags["method"] == method
    # clutter mostly unlabelled
    assert (r.plane_id[three_sets.label < 0] >= 0).mean() < 0.1


def test_plane_table_is_the_shared_code(three_sets, results):
    """Recomputing the table from jointmap's labels with the shared function gives its table."""
    r = results("jointmap")
    tab = plane_table(
        three_sets.xyz,
        r.plane_id,
        set_of_plane=r.planes["set_id"].to_numpy(),
        roi_id=r.roi_id,
        spacing_m=r.flags["spacing_m"],
    )
    assert list(tab.columns) == list(PLANE_COLUMNS)
    for col in ("nx", "ny", "nz", "dip", "centroid_x", "centroid_z", "rms_m", "n_points"):
        assert np.allclose(tab[col], r.planes[col], atol=1e-6), col
    for col in ("trace_length_m", "area_m2", "roughness_rms_mm"):
        assert np.allclose(tab[col], r.planes[col], rtol=1e-3, equal_nan=True), col


def test_plane_table_of_truth_labels(three_sets):
    t = three_sets
    tab = plane_table(t.xyz, t.label)
    ang = axial_angle_deg(tab[["nx", "ny", "nz"]].to_numpy(), t.normals)
    assert ang.max() < 0.5
    assert np.allclose(tab["trace_length_m"], np.hypot(*t.size_m[0]), rtol=0.03)


def _coplanar_pair():
    """Two coplanar rectangles 0.8 m apart along strike, plus a plane of another set."""
    rng = np.random.default_rng(1)
    n = dip_dipdir2normal(35.0, 140.0)[0]
    _e_dip, e_str = plane_frame(n)
    a, _ = rectangle(rng, 35.0, 140.0, np.zeros(3))
    b, _ = rectangle(rng, 35.0, 140.0, 1.8 * e_str)  # 1.0 m wide along strike: 0.8 m gap
    c, _ = rectangle(rng, 70.0, 260.0, np.array([0.0, -3.0, 0.5]))
    xyz = np.concatenate([a, b, c]) + UTM
    return xyz, np.repeat([0, 1, 2], [len(a), len(b), len(c)])


def _dominant(plane_id, mask):
    ids, cnt = np.unique(plane_id[mask], return_counts=True)
    return int(ids[np.argmax(cnt)]), cnt.max() / mask.sum()


def test_ransac_merges_coplanar_exposures_jointmap_keeps_them_apart():
    xyz, lab = _coplanar_pair()
    rs = segment_with("ransac", xyz)
    ja, fa = _dominant(rs.plane_id, lab == 0)
    jb, fb = _dominant(rs.plane_id, lab == 1)
    assert ja == jb >= 0 and fa > 0.9 and fb > 0.9  # one plane for both exposures
    # two coplanar exposures are one joint, and plane_min_set_planes counts joints
    # (default 3): a set of this one joint needs the minimum lowered to 1
    jm = segment_with("jointmap", xyz, plane_min_set_planes=1)
    ka, ga = _dominant(jm.plane_id, lab == 0)
    kb, gb = _dominant(jm.plane_id, lab == 1)
    assert ka >= 0 and kb >= 0 and ka != kb and ga > 0.9 and gb > 0.9
    # ... of the same set
    assert jm.planes.loc[ka, "set_id"] == jm.planes.loc[kb, "set_id"] >= 0


def test_rois_restrict_a_baseline(three_sets):
    t = three_sets
    roi = np.flatnonzero(t.xyz[:, 0] - UTM[0] < 2.0)  # the first set's region
    r = segment_with("ransac", t.xyz, rois=[roi])
    assert np.all(r.plane_id[np.setdiff1d(np.arange(len(t.xyz)), roi)] == -1)
    assert np.all(r.roi_id[roi] == 0)
    assert len(r.planes) == 3 and np.all(r.planes["roi_id"] == 0)


@pytest.mark.parametrize("method", ["ransac", "region_growing", "dbscan_ransac"])
def test_too_few_points_is_an_empty_result(method):
    r = segment_with(method, np.random.default_rng(0).normal(size=(50, 3)))
    assert r.empty and r.flags["status"] == "empty" and "too_few_points" in r.flags["reasons"]
    assert list(r.planes.columns) == list(PLANE_COLUMNS)


def test_axial_embedding_distance():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    m = rng.normal(size=(200, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    f, g = axial_embedding(n), axial_embedding(m)
    theta = np.radians(axial_angle_deg(n, m))
    assert np.allclose(np.linalg.norm(f - g, axis=1), np.sqrt(2) * np.sin(theta))
    assert np.allclose(axial_embedding(-n), f)


def test_ply_roundtrip_keeps_local_float32(tmp_path):
    xyz = np.random.default_rng(3).uniform(-5, 5, (1000, 3))
    q = cc.write_ply_xyz(tmp_path / "c.ply", xyz)
    back = cc.read_ply_xyz(tmp_path / "c.ply")
    assert back.shape == (1000, 3) and np.array_equal(back, q.astype(np.float64))
    assert np.abs(back - xyz).max() < 1e-6


def test_cloudcompare_missing_raises(monkeypatch, three_sets):
    monkeypatch.setattr(cc.shutil, "which", lambda *a, **k: None)
    monkeypatch.delenv("CLOUDCOMPARE", raising=False)
    with pytest.raises(RuntimeError, match="CloudCompare not found: apt-get install cloudcompare"):
        segment_with("cloudcompare", three_sets.xyz)


@pytest.mark.skipif(not HAVE_CC, reason="CloudCompare not installed (apt-get install cloudcompare)")
def test_cloudcompare_on_20k_points():
    t = make_sets_cloud(n_per_set=2, clutter=2000, seed=4)
    assert len(t.xyz) == 20_000
    r = segment_with("cloudcompare", t.xyz)
    assert r.flags["status"] == "ok", r.warnings
    info = r.flags["cloudcompare"]
    assert info["n_planes"] >= 6 and info["n_unmatched"] == 0
    assert "-RANSAC" in info["command"] and "OUTPUT_INDIVIDUAL_SUBCLOUDS" in info["command"]
    ev = evaluate_segmentation(t.label, r.plane_id, _truth_facets(t), r.planes)
    assert ev["recall"] == 1.0 and ev["mean_iou"] > 0.9, ev
    m = match_planes(t.label, r.plane_id)
    pl = r.planes.set_index("plane_id").loc[m.plane_id]
    ang = axial_angle_deg(pl[["nx", "ny", "nz"]].to_numpy(), t.normals[m.facet_id])
    assert ang.max() < 2.0
    assert len(r.sets) == 3
    assert list(r.planes.columns) == list(PLANE_COLUMNS)


@pytest.mark.skipif(not HAVE_CC, reason="CloudCompare not installed (apt-get install cloudcompare)")
def test_cloudcompare_splits_coplanar_exposures():
    xyz, lab = _coplanar_pair()
    r = segment_with("cloudcompare", xyz)
    ka, ga = _dominant(r.plane_id, lab == 0)
    kb, gb = _dominant(r.plane_id, lab == 1)
    assert ka >= 0 and kb >= 0 and ka != kb and ga > 0.9 and gb > 0.9
