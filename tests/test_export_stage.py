"""The export stage: files re-read (CSV columns and rows, PLY header, 3DEC/UDEC lines)."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from jointmap.export import read_ply_header
from jointmap.export.dips import DIPS_COLUMNS
from jointmap.export.stage import export_stage, subsample_indices
from jointmap.io import write_cloud, write_table
from jointmap.segment import PLANE_COLUMNS, SET_COLUMNS

E0, N0, Z0 = 612_345.0, 5_123_456.0, 80.0
SETS = {0: (45.0, 110.0, 0.6), 1: (80.0, 210.0, 0.9)}  # dip, dip direction, spacing
N_PER_SET = 3


def _normal(dip, dd):
    b, a = np.radians(dip), np.radians(dd)
    return np.array([np.sin(b) * np.sin(a), np.sin(b) * np.cos(a), np.cos(b)])


def _planes() -> pd.DataFrame:
    rows = []
    for sid, (dip, dd, s) in SETS.items():
        n = _normal(dip, dd)
        for j in range(N_PER_SET):
            c = np.array([E0 + 10.0 * sid, N0, Z0]) + n * s * j
            row = dict.fromkeys(PLANE_COLUMNS, 0.0)
            row.update(
                plane_id=len(rows),
                set_id=sid,
                roi_id=-1,
                n_points=100,
                nx=n[0],
                ny=n[1],
                nz=n[2],
                d=-float(n @ c),
                dip=dip,
                dip_direction=dd,
                centroid_x=c[0],
                centroid_y=c[1],
                centroid_z=c[2],
                trace_length_m=3.0,
                aperture_mm=np.nan,
                flag_small=False,
                flag_curved=False,
                flag_unset=False,
            )
            rows.append(row)
    rows.append({**rows[0], "plane_id": len(rows), "set_id": -1, "dip_direction": 10.0})
    return pd.DataFrame(rows).astype(PLANE_COLUMNS)


def _sets() -> pd.DataFrame:
    rows = []
    for sid, (dip, dd, s) in SETS.items():
        rows.append(
            dict(
                set_id=sid,
                dip_direction=dd,
                dip=dip,
                fisher_k=200.0,
                alpha95_deg=2.0,
                n_planes=N_PER_SET,
                n_points=300,
                spacing_mean_m=s,
                spacing_std_m=0.0,
                frequency_per_m=1.0 / s,
                rqd_pct=90.0,
            )
        )
    return pd.DataFrame(rows).astype(SET_COLUMNS)


def _inputs(tmp_path, planes, sets, n_points=500):
    rng = np.random.default_rng(4)
    xyz = rng.uniform(0.0, 20.0, (n_points, 3)) + [E0, N0, Z0]
    plane_id = np.where(np.arange(n_points) % 3 == 0, -1, np.arange(n_points) % 7).astype(np.int32)
    set_id = np.where(plane_id < 0, -1, plane_id % 2).astype(np.int16)
    labels = write_cloud(
        tmp_path / "segment" / "labels.laz",
        xyz,
        {"point_id": np.arange(n_points, dtype=np.uint64), "plane_id": plane_id, "set_id": set_id},
    )
    pp = write_table(planes, tmp_path / "segment" / "planes.parquet", stage="segment")
    sp = write_table(sets, tmp_path / "analyse" / "sets.parquet", stage="analyse")
    return labels, pp, sp


def _outs(tmp_path):
    e = tmp_path / "export"
    return dict(
        out_planes_csv=e / "planes.csv",
        out_dips_csv=e / "dips.csv",
        out_3dec=e / "3dec_joints.dat",
        out_udec=e / "udec_joints.dat",
        out_ply=e / "planes.ply",
    )


def _commands(path, prefix):
    return [ln for ln in path.read_text().splitlines() if ln.startswith(prefix)]


def test_export_files_reread(tmp_path):
    planes, sets = _planes(), _sets()
    labels, pp, sp = _inputs(tmp_path, planes, sets)
    out = _outs(tmp_path)
    res = export_stage(labels, pp, sp, slope_dip_direction=115.0, **out)

    csv = pd.read_csv(out["out_planes_csv"])
    assert list(csv.columns) == list(PLANE_COLUMNS)
    assert len(csv) == len(planes)
    np.testing.assert_array_equal(csv["centroid_x"], planes["centroid_x"])  # full precision

    dips = pd.read_csv(out["out_dips_csv"])
    assert list(dips.columns) == [name for name, _ in DIPS_COLUMNS]
    assert len(dips) == len(planes)
    assert sorted(dips["Set"].unique()) == [0, 1, 2]  # Dips sets start at 1, 0 = none

    cuts = _commands(out["out_3dec"], "block cut joint-set")
    assert len(cuts) == len(sets)
    assert "dip 45.00 dip-direction 110.00" in cuts[0]
    shift = re.search(r"shift = \(([^)]*)\)", out["out_3dec"].read_text()).group(1)
    assert [float(v) for v in shift.split(",")] == [E0, N0, Z0]  # local origin
    # Origins are shifted to the local origin: no UTM-sized numbers in the commands.
    assert all(abs(float(v)) < 1000 for v in re.findall(r"\(([^)]*)\)", cuts[0])[0].split(","))

    jsets = _commands(out["out_udec"], "jset ")
    assert len(jsets) == len(sets)
    assert "azimuth 115.00" in out["out_udec"].read_text()
    # Set 0 dips toward 110, 5 deg off the section: apparent dip ~ 45 deg, angle ~ -45.
    angle = float(jsets[0].split()[1].split(",")[0])
    assert angle == pytest.approx(-np.degrees(np.arctan(np.cos(np.radians(5.0)))), abs=0.01)

    hdr = read_ply_header(out["out_ply"])
    assert hdr["vertex_count"] == 500
    assert ("int", "scalar_set_id") in hdr["properties"]
    assert res.n_points_ply == res.n_points_total == 500
    assert res.udec_section_azimuth_deg == 115.0


def test_explicit_section_and_per_plane(tmp_path):
    planes, sets = _planes(), _sets()
    labels, pp, sp = _inputs(tmp_path, planes, sets)
    out = _outs(tmp_path)
    export_stage(
        labels,
        pp,
        sp,
        udec_section_azimuth_deg=30.0,
        slope_dip_direction=115.0,
        per_plane_3dec=True,
        config={"udec_dialect": "udec7", "local_origin": False},
        **out,
    )
    cuts = _commands(out["out_3dec"], "block cut joint-set")
    assert len(cuts) == len(sets) + len(planes)
    assert "azimuth 30.00" in out["out_udec"].read_text()
    assert len(_commands(out["out_udec"], "block cut joint-set angle")) == len(sets)
    assert "shift = (0, 0, 0)" in out["out_3dec"].read_text()


def test_ply_subsample_is_deterministic(tmp_path):
    labels, pp, sp = _inputs(tmp_path, _planes(), _sets(), n_points=1000)
    out = _outs(tmp_path)
    export_stage(labels, pp, sp, slope_dip_direction=0.0, config={"ply_max_points": 100}, **out)
    hdr = read_ply_header(out["out_ply"])
    assert hdr["vertex_count"] == 100
    assert any("subsample" in c for c in hdr["comments"])
    first = out["out_ply"].read_bytes()
    export_stage(labels, pp, sp, slope_dip_direction=0.0, config={"ply_max_points": 100}, **out)
    assert out["out_ply"].read_bytes() == first
    idx = subsample_indices(1000, 100)
    assert len(np.unique(idx)) == 100 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(subsample_indices(50, 100), np.arange(50))


def test_empty_tables_give_header_only_files(tmp_path):
    planes = pd.DataFrame({c: pd.Series([], dtype=t) for c, t in PLANE_COLUMNS.items()})
    sets = pd.DataFrame({c: pd.Series([], dtype=t) for c, t in SET_COLUMNS.items()})
    labels, pp, sp = _inputs(tmp_path, planes, sets, n_points=50)
    out = _outs(tmp_path)
    export_stage(labels, pp, sp, slope_dip_direction=200.0, **out)
    csv = pd.read_csv(out["out_planes_csv"])
    assert list(csv.columns) == list(PLANE_COLUMNS) and len(csv) == 0
    dips = pd.read_csv(out["out_dips_csv"])
    assert len(dips) == 0 and list(dips.columns)[:2] == ["Dip", "Dip Direction"]
    for key in ("out_3dec", "out_udec"):
        text = out[key].read_text()
        assert text.startswith(";") and not _commands(out[key], "block cut")
        assert not _commands(out[key], "jset ")
    assert read_ply_header(out["out_ply"])["vertex_count"] == 50


def test_section_needs_an_azimuth(tmp_path):
    labels, pp, sp = _inputs(tmp_path, _planes(), _sets())
    with pytest.raises(ValueError, match="udec_section_azimuth_deg or slope_dip_direction"):
        export_stage(labels, pp, sp, **_outs(tmp_path))
    with pytest.raises(ValueError, match="unknown export option"):
        export_stage(
            labels, pp, sp, slope_dip_direction=0.0, config={"ply_max": 5}, **_outs(tmp_path)
        )
