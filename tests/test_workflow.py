"""The Snakemake workflow end to end on the shipped example site (real runs, not dry runs)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import EXAMPLE_SITE, run_snakemake, site_row

from jointmap.cli import write_site_table
from jointmap.io import read_cloud, read_provenance

STAGE_FILES = [
    "cloud.laz",
    "cloud_stats.parquet",
    "segment/labels.laz",
    "segment/planes.parquet",
    "analyse/sets.parquet",
    "analyse/spacing.parquet",
    "analyse/kinematics.parquet",
    "analyse/wedges.parquet",
    "analyse/stereonet.svg",
    "export/planes.csv",
    "export/dips.csv",
    "export/3dec_joints.dat",
    "export/udec_joints.dat",
    "export/planes.ply",
    "evaluate/metrics.json",
    "report/report.html",
]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One full run on the example site with another site table and results folder."""
    d = tmp_path_factory.mktemp("wf")
    write_site_table(d / "my_sites.tsv", [site_row(EXAMPLE_SITE, "alpha")])
    res = run_snakemake(d, "--config", "sites=my_sites.tsv", "results=out")
    assert res.returncode == 0, res.stderr[-4000:]
    return d


def test_every_stage_output_written(run_dir):
    for rel in STAGE_FILES:
        assert (run_dir / "out" / "alpha" / rel).is_file(), rel
    for stage in ("ingest", "segment", "analyse", "export", "evaluate", "report"):
        assert (run_dir / "logs" / "alpha" / f"{stage}.log").is_file(), stage
        assert (run_dir / "benchmarks" / "alpha" / f"{stage}.tsv").is_file(), stage
    # no temporary files left behind anywhere
    leftovers = [p for p in (run_dir / "out").rglob("*") if ".tmp" in p.name]
    assert leftovers == []


def test_ingest_keeps_every_point_in_order(run_dir):
    src = read_cloud(next(EXAMPLE_SITE.glob("cloud.la*")))
    out = read_cloud(run_dir / "out" / "alpha" / "cloud.laz")
    assert len(out.xyz) == len(src.xyz)
    np.testing.assert_array_equal(out.dims["point_id"], np.arange(len(src.xyz), dtype=np.uint64))
    assert np.abs(out.xyz - src.xyz).max() <= 5e-4
    stats = run_dir / "out" / "alpha" / "cloud_stats.parquet"
    assert int(pd.read_parquet(stats)["n_points"].iloc[0]) == len(src.xyz)
    assert read_provenance(stats)["stage"] == "ingest"
    labels = read_cloud(run_dir / "out" / "alpha" / "segment" / "labels.laz")
    assert len(labels.xyz) == len(src.xyz)


def test_evaluation_and_report(run_dir):
    m = json.loads((run_dir / "out" / "alpha" / "evaluate" / "metrics.json").read_text())
    assert m["n_points"] == 30_000 and m["jointmap"]["stage"] == "evaluate"
    assert 0.0 <= m["recall"] <= 1.0
    html = (run_dir / "out" / "alpha" / "report" / "report.html").read_text()
    assert "alpha" in html and "<svg" in html


def test_rerun_has_nothing_to_do(run_dir):
    again = run_snakemake(run_dir, "--config", "sites=my_sites.tsv", "results=out")
    assert again.returncode == 0
    assert "Nothing to be done" in again.stdout + again.stderr


def test_bad_site_table_stops_before_any_rule(tmp_path):
    write_site_table(tmp_path / "sites.tsv", [site_row(EXAMPLE_SITE, "bad site")])
    res = run_snakemake(tmp_path, "--config", "sites=sites.tsv", "results=out")
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("jointmap: config error:")]
    assert len(lines) == 1, res.stderr
    assert "site 'bad site': column 'site'" in lines[0]
    assert not (tmp_path / "out").exists()


def test_bad_config_value_stops_before_any_rule(tmp_path):
    write_site_table(tmp_path / "sites.tsv", [site_row(EXAMPLE_SITE, "alpha")])
    res = run_snakemake(tmp_path, "--config", "sites=sites.tsv", "results=out", "seed=-4")
    assert res.returncode != 0
    assert "jointmap: config error: config: key 'seed': bad value -4 (allowed: >= 0" in res.stderr
    assert not (tmp_path / "out").exists()


def test_site_with_bad_cloud_fails_with_one_line_in_log(tmp_path):
    bad = tmp_path / "broken.las"
    bad.write_bytes(b"LASF" + b"\0" * 50)
    row = site_row(EXAMPLE_SITE, "beta") | {"cloud": str(bad), "truth": ""}
    write_site_table(tmp_path / "sites.tsv", [row])
    res = run_snakemake(tmp_path, "--config", "sites=sites.tsv", "results=out")
    assert res.returncode != 0
    log = (tmp_path / "logs" / "beta" / "ingest.log").read_text()
    errors = [ln for ln in log.splitlines() if "ingest: error:" in ln]
    assert len(errors) == 1 and "broken.las" in errors[0]
    assert "Traceback" not in log
    assert not (tmp_path / "out" / "beta" / "cloud.laz").exists()


CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
]


def _chromium(page, profile, *extra):
    import shutil
    import subprocess

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    assert exe, "chromium is not installed (envs/apt.txt, envs/setup.sh)"
    cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *extra, page.as_uri()]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def _console_errors(stderr: str) -> list[str]:
    return [
        ln for ln in stderr.splitlines() if "CONSOLE" in ln and ("rror" in ln or "Uncaught" in ln)
    ]


def test_report_renders_in_headless_chromium(run_dir, tmp_path):
    # the check can fail: a page with a script error is caught
    bad = tmp_path / "bad.html"
    bad.write_text("<html><body><script>undefinedFunction();</script></body></html>")
    assert _console_errors(_chromium(bad, tmp_path / "p0", "--dump-dom").stderr)

    page = run_dir / "out" / "alpha" / "report" / "report.html"
    res = _chromium(page, tmp_path / "p1", "--dump-dom")
    assert res.returncode == 0
    assert _console_errors(res.stderr) == [], res.stderr[-2000:]
    dom = res.stdout
    assert "<canvas" in dom and "Provenance" in dom and "<svg" in dom
    shot = tmp_path / "report.png"
    _chromium(page, tmp_path / "p2", "--window-size=1200,1600", f"--screenshot={shot}")
    assert shot.is_file() and shot.stat().st_size > 20_000


def test_snakemake_report(run_dir):
    res = run_snakemake(
        run_dir, "--config", "sites=my_sites.tsv", "results=out", "--report", "smk_report.html"
    )
    assert res.returncode == 0, res.stderr[-2000:]
    html = (run_dir / "smk_report.html").read_text(errors="replace")
    assert "stereonet.svg" in html and "report.html" in html


def test_set_windows_per_site_reach_the_segment_rule(run_dir):
    """segment.set_windows given per site (here one window of 90 deg: every plane) reaches
    the site's segment rule: the rerun of segment and what follows it writes one set."""
    import shutil

    shutil.copytree(run_dir / "out", run_dir / "out_w", copy_function=shutil.copy2)
    (run_dir / "windows.yaml").write_text(
        "segment:\n  set_windows:\n    alpha:\n      - {dip: 45, dip_direction: 90, cone_deg: 90}\n"
    )
    res = run_snakemake(
        run_dir,
        "--configfile",
        str(run_dir / "windows.yaml"),
        "--config",
        "sites=my_sites.tsv",
        "results=out_w",
        "--forcerun",
        "segment",
    )
    assert res.returncode == 0, res.stderr[-4000:]
    planes = pd.read_parquet(run_dir / "out_w" / "alpha" / "segment" / "planes.parquet")
    auto = pd.read_parquet(run_dir / "out" / "alpha" / "segment" / "planes.parquet")
    assert auto["set_id"].nunique() > 1 and len(planes) == len(auto)
    assert (planes["set_id"] == 0).all()
    sets = pd.read_parquet(run_dir / "out_w" / "alpha" / "analyse" / "sets.parquet")
    assert sets["set_id"].tolist() == [0]
    flags = read_provenance(run_dir / "out_w" / "alpha" / "segment" / "planes.parquet")["flags"]
    assert flags["set_source"] == "windows"
