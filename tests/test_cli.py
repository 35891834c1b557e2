"""`jointmap` CLI: stages on plain files; bad input is one line on stderr, exit status 2."""

from __future__ import annotations

import subprocess

import numpy as np
import pandas as pd
import pytest
from conftest import tool

from jointmap.io import read_cloud, write_cloud


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([tool("jointmap"), *args], capture_output=True, text=True, timeout=300)


def _error_line(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("jointmap: ")]
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    return lines[0]


def test_ingest_cli_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    xyz = np.column_stack(
        [
            500_000 + rng.uniform(0, 10, 5000),
            4_100_000 + rng.uniform(0, 10, 5000),
            300 + rng.normal(0, 0.01, 5000),
        ]
    )
    src = write_cloud(tmp_path / "in.las", xyz)
    res = _cli(
        "ingest",
        str(src),
        "--out-cloud",
        str(tmp_path / "o.laz"),
        "--out-stats",
        str(tmp_path / "s.parquet"),
    )
    assert res.returncode == 0, res.stderr
    out = read_cloud(tmp_path / "o.laz")
    assert np.abs(out.xyz - xyz).max() <= 5e-4
    assert int(pd.read_parquet(tmp_path / "s.parquet")["n_points"].iloc[0]) == 5000


@pytest.mark.parametrize("kind", ["missing", "prose", "empty_las"])
def test_ingest_cli_bad_input_one_line(tmp_path, kind):
    if kind == "missing":
        path = tmp_path / "nope.las"
    elif kind == "prose":
        path = tmp_path / "notes.las"
        path.write_text("this is not a point cloud\n" * 20)
    else:
        path = write_cloud(tmp_path / "empty.las", np.zeros((0, 3)))
    res = _cli(
        "ingest",
        str(path),
        "--out-cloud",
        str(tmp_path / "o.laz"),
        "--out-stats",
        str(tmp_path / "s.parquet"),
    )
    line = _error_line(res)
    assert path.name in line
    assert not (tmp_path / "o.laz").exists() and not (tmp_path / "s.parquet").exists()


def test_synth_cli_unknown_scenario():
    line = _error_line(
        _cli("synth", "--scenario", "no_such_rock", "--points", "5000", "--out", "x")
    )
    assert "no_such_rock" in line


def test_check_config_bad_table(tmp_path):
    p = tmp_path / "s.tsv"
    p.write_text(
        "site\tcloud\tslope_dip_direction\tslope_dip\tfriction_angle\na\tnone.las\t1\t2\t3\n"
    )
    line = _error_line(_cli("check-config", "--sites", str(p)))
    assert "site 'a': column 'cloud': file not found" in line


def test_audit_flags_stale_and_foreign_files(tmp_path):
    rng = np.random.default_rng(1)
    xyz = np.column_stack([rng.uniform(0, 5, 3000), rng.uniform(0, 5, 3000), np.zeros(3000)])
    src = write_cloud(tmp_path / "in.las", xyz + [500_000, 4_000_000, 10])
    site = tmp_path / "results" / "s1"
    res = _cli(
        "ingest", str(src), "--out-cloud", str(site / "cloud.laz"),
        "--out-stats", str(site / "cloud_stats.parquet"),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    ok = _cli("audit", str(site))
    assert ok.returncode == 0 and "current" in ok.stdout
    pd.DataFrame({"a": [1]}).to_parquet(site / "foreign.parquet")
    write_cloud(src, xyz + [500_000, 4_000_000, 11])  # the input changed since
    bad = _cli("audit", str(site))
    assert bad.returncode == 1
    assert "cloud.laz: stale" in bad.stdout
    assert "foreign.parquet: no provenance" in bad.stdout


def test_analyse_cli_on_a_segmented_site(tmp_path):
    """ingest -> segment -> `jointmap analyse --out-dir` on the example site, as its parser says."""
    from conftest import EXAMPLE_SITE, site_row

    from jointmap.io import read_provenance, read_table

    site = tmp_path / "results" / "ex"
    res = _cli(
        "ingest", str(EXAMPLE_SITE / "cloud.laz"), "--out-cloud", str(site / "cloud.laz"),
        "--out-stats", str(site / "cloud_stats.parquet"),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    planes = site / "segment" / "planes.parquet"
    res = _cli(
        "segment", str(site / "cloud.laz"), "--out-labels", str(site / "segment" / "labels.laz"),
        "--out-planes", str(planes),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    row = site_row(EXAMPLE_SITE, "ex")
    out = site / "analyse"
    res = _cli(
        "analyse", str(planes), "--out-dir", str(out),
        "--slope-dip", str(row["slope_dip"]),
        "--slope-dip-direction", str(row["slope_dip_direction"]),
        "--friction-angle", str(row["friction_angle"]), "--height", "12.5",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert sorted(p.name for p in out.iterdir()) == [  # DESIGN.md, results/{site}/analyse/
        "kinematics.parquet", "rose.svg", "sets.parquet", "spacing.parquet",
        "stereonet.png", "stereonet.svg", "wedges.parquet",
    ]  # fmt: skip
    n_planes = len(read_table(planes))
    sets = read_table(out / "sets.parquet")
    assert n_planes > 0 and len(sets) > 0 and sets["n_planes"].sum() <= n_planes
    assert "set_id" in res.stdout and "dip_direction" in res.stdout  # the set table
    rec = read_provenance(out / "wedges.parquet")
    assert rec["stage"] == "analyse" and rec["wedge_height_m"] == 12.5
    assert str(planes) in rec["inputs"]
    assert 'id="slope-face"' in (out / "stereonet.svg").read_text()
    # A bad planes file is one line, exit 2, and writes nothing.
    (tmp_path / "bad.parquet").write_bytes(b"PAR1 garbage")
    res = _cli(
        "analyse", str(tmp_path / "bad.parquet"), "--out-dir", str(tmp_path / "bad"),
        "--slope-dip", "60", "--slope-dip-direction", "20", "--friction-angle", "30",
    )  # fmt: skip
    assert "bad.parquet" in _error_line(res)
    assert not (tmp_path / "bad").exists() or not list((tmp_path / "bad").iterdir())
    # export and report of the same site, as their parsers say
    res = _cli(
        "export", "--labels", str(site / "segment" / "labels.laz"), "--planes", str(planes),
        "--sets", str(out / "sets.parquet"), "--out-dir", str(site / "export"),
        "--slope-dip-direction", str(row["slope_dip_direction"]),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (site / "export").iterdir()) == [
        "3dec_joints.dat", "dips.csv", "planes.csv", "planes.ply", "udec_joints.dat",
    ]  # fmt: skip
    assert len(pd.read_csv(site / "export" / "planes.csv")) == n_planes
    html = site / "report" / "report.html"
    res = _cli("report", str(site), "--site", "ex", "--out", str(html))
    assert res.returncode == 0, res.stderr
    assert "<html" in html.read_text()[:500].lower() and "ex" in html.read_text()


def test_roi_cli_adds_the_unseen_roi_and_config_turns_it_off(tmp_path):
    """`jointmap roi` on a flat 10 x 2 m grid (5 cm) and one camera 20 m above x = 8 looking
    down (f 1000 px, 1000 px wide: it sees x >= -2) with one box over x 0-4: ROI 0 is the
    box's points, 88 x 40 with the config's 5 % margin (x -0.2-4.2), ROI 1 the 60 x 40
    points at x < -2 that no camera sees; with `roi.unseen_roi: false` in the --configfile
    only the box's ROI."""
    from jointmap.io import read_table, write_table

    x, y = np.meshgrid(np.arange(-4.975, 5, 0.05), np.arange(-0.975, 1, 0.05))
    xyz = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]) + [500_000, 4_000_000, 100]
    src = write_cloud(tmp_path / "in.las", xyz)
    cloud, stats = tmp_path / "cloud.laz", tmp_path / "stats.parquet"
    res = _cli("ingest", str(src), "--out-cloud", str(cloud), "--out-stats", str(stats))
    assert res.returncode == 0, res.stderr
    cams = pd.DataFrame(
        {
            "image": ["a.jpg"],
            "x": [500_008.0],
            "y": [4_000_000.0],
            "z": [120.0],
            "qw": [0.0],
            "qx": [1.0],
            "qy": [0.0],
            "qz": [0.0],  # 180 deg about x: looks down
            "fx": [1000.0],
            "fy": [1000.0],
            "cx": [500.0],
            "cy": [500.0],
            "width": [1000],
            "height": [1000],
            "registered": [True],
        }  # fmt: skip
    )
    write_table(cams, tmp_path / "cams.parquet", stage="register")
    det = pd.DataFrame(
        {
            "image": ["a.jpg"],
            "x1": [100.0],
            "y1": [440.0],
            "x2": [300.0],
            "y2": [560.0],
            "score": [1.0],
            "class": [0],
        }  # fmt: skip
    )
    write_table(det, tmp_path / "det.parquet", stage="detect")
    (tmp_path / "strict.yaml").write_text("roi:\n  unseen_roi: false\n")
    for extra, n_rois in (((), 2), (("--configfile", str(tmp_path / "strict.yaml")), 1)):
        out = tmp_path / f"rois{n_rois}.parquet"
        res = _cli(
            "roi", str(cloud), "--detections", str(tmp_path / "det.parquet"),
            "--cameras", str(tmp_path / "cams.parquet"), "--stats", str(stats),
            "--out-rois", str(out), "--out-members", str(tmp_path / f"m{n_rois}.parquet"),
            *extra,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        rois = read_table(out)
        assert len(rois) == n_rois and rois["n_points"].iloc[0] == 88 * 40
        if n_rois == 2:
            assert rois["source_boxes"].iloc[1] == "unseen" and rois["n_points"].iloc[1] == 2400
    res = _cli(
        "roi", str(cloud), "--detections", str(tmp_path / "none.parquet"),
        "--cameras", str(tmp_path / "cams.parquet"), "--stats", str(stats),
        "--out-rois", str(tmp_path / "r.parquet"), "--out-members", str(tmp_path / "m.parquet"),
    )  # fmt: skip
    assert "none.parquet" in _error_line(res)


def test_imagery_export_report_cli_bad_input_one_line(tmp_path):
    """`jointmap sfm` on a folder without photographs, `register` on a missing sfm/ folder,
    `report` on a missing results folder, `export` of a missing planes table: one line
    naming the path, exit 2."""
    (tmp_path / "empty").mkdir()
    res = _cli("sfm", str(tmp_path / "empty"), "--out-dir", str(tmp_path / "sfm"))
    assert "empty" in _error_line(res)
    cloud = write_cloud(tmp_path / "c.las", np.random.default_rng(0).uniform(0, 1, (500, 3)))
    res = _cli("register", str(tmp_path / "nosfm"), str(cloud), "--out-dir", str(tmp_path / "r"))
    assert "nosfm" in _error_line(res)
    res = _cli(
        "report", str(tmp_path / "noresults"), "--site", "x", "--out", str(tmp_path / "r.html")
    )
    assert "noresults" in _error_line(res) and not (tmp_path / "r.html").exists()
    res = _cli(
        "export", "--labels", str(tmp_path / "l.laz"), "--planes", str(tmp_path / "p.parquet"),
        "--sets", str(tmp_path / "s.parquet"), "--out-dir", str(tmp_path / "e"),
        "--slope-dip-direction", "120",
    )  # fmt: skip
    assert "p.parquet" in _error_line(res)
