"""segment and analyse stages on files: every point kept in order, outliers left out, ROIs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from _synth_planes import make_sets_cloud

from jointmap.analysis.stage import analyse_stage
from jointmap.errors import InputError
from jointmap.ingest import ingest_cloud
from jointmap.io import read_cloud, read_provenance, write_cloud, write_table
from jointmap.segment.stage import read_rois, segment_config, segment_stage


def _analyse(planes, d):
    return analyse_stage(
        planes,
        d / "sets.parquet",
        d / "spacing.parquet",
        out_kinematics=d / "kin.parquet",
        out_wedges=d / "wedges.parquet",
        out_stereonet_svg=d / "st.svg",
        out_stereonet_png=d / "st.png",
        out_rose_svg=d / "rose.svg",
        slope_dip=65.0,
        slope_dip_direction=200.0,
        friction_angle=30.0,
        height_m=10.0,
    )


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    d = tmp_path_factory.mktemp("seg")
    t = make_sets_cloud(seed=5)
    raw = write_cloud(d / "raw.las", t.xyz)
    ingest_cloud(raw, d / "cloud.laz", d / "stats.parquet")
    return d, t


def test_segment_stage_writes_all_points_and_planes(ingested):
    d, t = ingested
    res = segment_stage(d / "cloud.laz", d / "labels.laz", d / "planes.parquet", seed=1)
    lab = read_cloud(d / "labels.laz")
    assert len(lab.xyz) == len(t.xyz)
    np.testing.assert_array_equal(lab.dims["point_id"], np.arange(len(t.xyz)))
    assert lab.dims["plane_id"].dtype == np.int32 and lab.dims["set_id"].dtype == np.int16
    planes = pd.read_parquet(d / "planes.parquet")
    n_true = len(np.unique(t.label[t.label >= 0]))
    assert len(planes) == n_true == len(res.planes)
    # each truth plane is (almost) exactly one predicted plane
    for p in np.unique(t.label[t.label >= 0]):
        got = lab.dims["plane_id"][t.label == p]
        assert np.mean(got == np.bincount(got[got >= 0]).argmax()) > 0.9
    prov = read_provenance(d / "planes.parquet")
    assert prov["stage"] == "segment" and prov["flags"]["status"] == "ok"

    sets = _analyse(d / "planes.parquet", d)
    assert len(sets) == 3
    # truth: parallel planes 0.4 m apart along the set normal
    np.testing.assert_allclose(sets["spacing_mean_m"], 0.4, rtol=0.03)
    sp = pd.read_parquet(d / "spacing.parquet")
    for sid, g in sp.groupby("set_id"):
        mean = sets.set_index("set_id").loc[sid, "spacing_mean_m"]
        assert g["spacing_m"].mean() == pytest.approx(mean)


def test_segment_stage_with_rois(ingested, tmp_path):
    d, t = ingested
    keep = np.flatnonzero(t.label == 0)
    members = pd.DataFrame({"roi_id": np.zeros(len(keep), np.int32), "point_id": keep})
    write_table(members, tmp_path / "members.parquet", stage="roi")
    segment_stage(
        d / "cloud.laz",
        tmp_path / "labels.laz",
        tmp_path / "planes.parquet",
        members_path=tmp_path / "members.parquet",
    )
    lab = read_cloud(tmp_path / "labels.laz")
    outside = np.ones(len(t.xyz), bool)
    outside[keep] = False
    assert (lab.dims["plane_id"][outside] == -1).all()
    assert (lab.dims["roi_id"][keep] == 0).mean() > 0.99
    assert len(pd.read_parquet(tmp_path / "planes.parquet")) == 1


def test_read_rois_rejects_foreign_point_ids(tmp_path):
    members = pd.DataFrame({"roi_id": [0, 0], "point_id": [1, 99]})
    write_table(members, tmp_path / "m.parquet", stage="roi")
    with pytest.raises(InputError, match="point_id out of range"):
        read_rois(tmp_path / "m.parquet", 50)
    assert [r.tolist() for r in read_rois(tmp_path / "m.parquet", 100)] == [[1, 99]]


def test_segment_config_rejects_unknown_key():
    with pytest.raises(ValueError, match="unknown segment option 'voxel'"):
        segment_config({"voxel": 2})


def test_segment_stage_no_planes_gives_valid_empty_outputs(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 5, (3000, 3)) + [500_000, 4_000_000, 100]  # a volume, no surfaces
    raw = write_cloud(tmp_path / "raw.las", xyz)
    ingest_cloud(raw, tmp_path / "cloud.laz", tmp_path / "stats.parquet")
    res = segment_stage(tmp_path / "cloud.laz", tmp_path / "l.laz", tmp_path / "p.parquet")
    assert res.empty and res.flags["status"] == "empty"
    assert len(pd.read_parquet(tmp_path / "p.parquet")) == 0
    assert (read_cloud(tmp_path / "l.laz").dims["plane_id"] == -1).all()
    sets = _analyse(tmp_path / "p.parquet", tmp_path)
    assert len(sets) == 0 and len(pd.read_parquet(tmp_path / "spacing.parquet")) == 0
