"""The analyse stage on plane tables of known orientation and spacing (and an empty one)."""

from __future__ import annotations

import itertools
import logging

import numpy as np
import pandas as pd
import pytest

from jointmap.analysis.stage import analyse_config, analyse_stage
from jointmap.io import read_provenance, read_table, write_table
from jointmap.segment import PLANE_COLUMNS, SET_COLUMNS

E0, N0, Z0 = 500_000.0, 4_000_000.0, 250.0
# Slope 70/120, phi 30: set 0 slides (planar), set 1 topples (flexural), set 2 is a base plane.
SLOPE = dict(slope_dip=70.0, slope_dip_direction=120.0, friction_angle=30.0)
SET_ORIENT = {0: (40.0, 120.0), 1: (75.0, 295.0), 2: (10.0, 355.0)}
SPACING_M = {0: 0.5, 1: 0.8, 2: 1.2}
N_PER_SET = 4


def _normal(dip, dd):
    b, a = np.radians(dip), np.radians(dd)
    return np.array([np.sin(b) * np.sin(a), np.sin(b) * np.cos(a), np.cos(b)])


def known_planes() -> pd.DataFrame:
    """N_PER_SET parallel planes per set, SPACING_M apart along the set normal."""
    rows = []
    pid = 0
    for sid, (dip, dd) in SET_ORIENT.items():
        n = _normal(dip, dd)
        base = np.array([E0 + 20.0 * sid, N0, Z0])
        for j in range(N_PER_SET):
            c = base + n * SPACING_M[sid] * j
            rows.append(
                dict(
                    plane_id=pid,
                    set_id=sid,
                    roi_id=-1,
                    n_points=500,
                    nx=n[0],
                    ny=n[1],
                    nz=n[2],
                    d=-float(n @ c),
                    dip_direction=dd,
                    dip=dip,
                    centroid_x=c[0],
                    centroid_y=c[1],
                    centroid_z=c[2],
                    rms_m=0.002,
                    trace_length_m=2.0,
                    trace_face_length_m=2.0,
                    area_m2=1.5,
                    persistence=0.5,
                    roughness_rms_mm=1.0,
                    z2=0.1,
                    jrc=6.0,
                    aperture_mm=np.nan,
                    flag_small=False,
                    flag_curved=False,
                    flag_unset=False,
                )
            )
            pid += 1
    return pd.DataFrame(rows).astype(PLANE_COLUMNS)


def _outputs(d):
    a = d / "analyse"
    return dict(
        out_sets=a / "sets.parquet",
        out_spacing=a / "spacing.parquet",
        out_kinematics=a / "kinematics.parquet",
        out_wedges=a / "wedges.parquet",
        out_stereonet_svg=a / "stereonet.svg",
        out_stereonet_png=a / "stereonet.png",
        out_rose_svg=a / "rose.svg",
    )


def _run(tmp_path, planes, *, config=None, height_m=30.0):
    planes_path = tmp_path / "segment" / "planes.parquet"
    write_table(planes, planes_path, stage="segment", extra={"flags": {"merge_distance_m": 0.05}})
    out = _outputs(tmp_path)
    sets = analyse_stage(
        planes_path,
        out.pop("out_sets"),
        out.pop("out_spacing"),
        **out,
        height_m=height_m,
        config=config,
        **SLOPE,
    )
    return sets, _outputs(tmp_path), planes_path


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("analyse")
    sets, out, planes_path = _run(tmp, known_planes())
    return sets, out, planes_path


def test_sets_recover_orientation_and_spacing(analysed):
    sets, out, _ = analysed
    on_disk = read_table(out["out_sets"])
    assert list(on_disk.columns) == list(SET_COLUMNS)
    assert len(on_disk) == 3
    pd.testing.assert_frame_equal(on_disk.reset_index(drop=True), sets.reset_index(drop=True))
    for row in on_disk.itertuples():
        dip, dd = SET_ORIENT[row.set_id]
        assert row.dip == pytest.approx(dip, abs=1e-6)
        assert row.dip_direction == pytest.approx(dd, abs=1e-6)
        assert row.n_planes == N_PER_SET
        assert row.spacing_mean_m == pytest.approx(SPACING_M[row.set_id], rel=1e-6)


def test_spacing_rows(analysed):
    _, out, _ = analysed
    sp = read_table(out["out_spacing"])
    assert len(sp) == 3 * N_PER_SET
    for sid, grp in sp.groupby("set_id"):
        assert list(grp["position_index"]) == list(range(N_PER_SET))
        np.testing.assert_allclose(
            grp["position_m"], SPACING_M[sid] * np.arange(N_PER_SET), atol=1e-6
        )
        assert np.isnan(grp["spacing_m"].iloc[0])
        np.testing.assert_allclose(grp["spacing_m"].iloc[1:], SPACING_M[sid], atol=1e-6)


def test_kinematics_rows(analysed):
    _, out, _ = analysed
    kin = read_table(out["out_kinematics"])
    n_planes = 3 * N_PER_SET
    # Planes of one set are parallel (no intersection); every cross-set pair intersects.
    n_cross = 3 * N_PER_SET * N_PER_SET
    counts = kin.groupby(["mode", "source", "element_type"]).size().to_dict()
    assert counts[("planar_sliding", "planes", "pole")] == n_planes
    assert counts[("flexural_toppling", "planes", "pole")] == n_planes
    assert counts[("direct_toppling", "planes", "pole")] == n_planes
    assert counts[("wedge_sliding", "planes", "intersection")] == n_cross
    assert counts[("planar_sliding", "sets", "pole")] == 3
    assert counts[("wedge_sliding", "sets", "intersection")] == 3

    def critical(mode, source):
        sel = kin[(kin["mode"] == mode) & (kin["source"] == source) & kin["critical"]]
        return set(sel["element"])

    assert critical("planar_sliding", "sets") == {"S0"}
    assert critical("flexural_toppling", "sets") == {"S1"}
    base = kin[(kin["mode"] == "direct_toppling") & (kin["zone"] == "base_plane")]
    assert set(base.loc[base["source"] == "sets", "element"]) == {"S2"}
    planar = kin[(kin["mode"] == "planar_sliding") & (kin["source"] == "planes")]
    assert planar["mode_n_critical"].iloc[0] == N_PER_SET
    assert planar["mode_percent_critical"].iloc[0] == pytest.approx(100.0 * N_PER_SET / n_planes)


def test_wedges_all_set_pairs(analysed):
    _, out, _ = analysed
    w = read_table(out["out_wedges"])
    assert {(a, b) for a, b in zip(w["set_a"], w["set_b"], strict=True)} == set(
        itertools.combinations(range(3), 2)
    )
    assert {"fs", "formed", "kinematic_critical", "intersection_trend_deg"} <= set(w.columns)


def test_provenance_and_figures(analysed):
    _, out, planes_path = analysed
    for key in ("out_sets", "out_spacing", "out_kinematics", "out_wedges"):
        rec = read_provenance(out[key])
        assert rec["stage"] == "analyse"
        assert str(planes_path) in rec["inputs"]
        assert rec["min_gap_m"] == 0.05
        assert rec["wedge_height_m"] == 30.0
    svg = out["out_stereonet_svg"].read_text()
    assert "<svg" in svg and 'id="slope-face"' in svg and 'id="set-pole-0"' in svg
    assert out["out_stereonet_png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert 'id="rose' in out["out_rose_svg"].read_text()
    assert not list(out["out_sets"].parent.glob(".*tmp*"))


def test_config_height_overrides_argument(tmp_path):
    _, out, _ = _run(tmp_path, known_planes(), config={"wedge_height_m": 12.0}, height_m=30.0)
    assert read_provenance(out["out_wedges"])["wedge_height_m"] == 12.0


def test_unknown_config_key():
    with pytest.raises(ValueError, match="unknown analyse option 'lateral_limit'"):
        analyse_config({"lateral_limit": 20})
    assert analyse_config(None)["unit_weight_kn_m3"] == 26.0


def test_empty_plane_table(tmp_path, caplog):
    empty = pd.DataFrame({c: pd.Series([], dtype=t) for c, t in PLANE_COLUMNS.items()})
    with caplog.at_level(logging.WARNING, logger="jointmap.analysis.stage"):
        sets, out, _ = _run(tmp_path, empty)
    assert "no planes" in caplog.text
    assert len(sets) == 0
    for key in ("out_sets", "out_spacing", "out_kinematics", "out_wedges"):
        df = read_table(out[key])
        assert len(df) == 0
        assert len(df.columns) > 0
    assert list(read_table(out["out_sets"]).columns) == list(SET_COLUMNS)
    svg = out["out_stereonet_svg"].read_text()
    assert 'id="slope-face"' in svg and "poles-set" not in svg
    assert out["out_stereonet_png"].stat().st_size > 0
    assert out["out_rose_svg"].stat().st_size > 0


def test_no_height_leaves_wedges_empty(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="jointmap.analysis.stage"):
        _, out, _ = _run(tmp_path, known_planes(), height_m=None)
    assert "no valid wedge height" in caplog.text
    w = read_table(out["out_wedges"])
    assert len(w) == 0 and "fs" in w.columns


def test_set_ids_with_a_gap_from_user_windows(tmp_path):
    """Set windows keep the user's numbering, so a window that holds no plane leaves a
    gap (sets 1 and 2 only): every output is still written, the sets keep their ids and
    values, and the stereonet draws both."""
    planes = known_planes()
    planes = planes[planes["set_id"] > 0].reset_index(drop=True)
    sets, out, _ = _run(tmp_path, planes)
    assert sorted(sets["set_id"].tolist()) == [1, 2]
    for row in sets.itertuples():
        dip, dd = SET_ORIENT[row.set_id]
        assert row.dip == pytest.approx(dip, abs=1e-6)
        assert row.spacing_mean_m == pytest.approx(SPACING_M[row.set_id], rel=1e-6)
    for p in out.values():
        assert p.is_file(), p
    svg = out["out_stereonet_svg"].read_text()
    assert 'id="poles-set-1"' in svg and 'id="poles-set-2"' in svg
    assert 'id="poles-set-0"' not in svg
    wed = read_table(out["out_wedges"])
    assert len(wed) == 1
