"""The Snakemake workflow end to end on a small synthetic site (real runs, not dry runs)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import yaml
from conftest import run_snakemake

from jointmap.cli import write_site_table
from jointmap.io import read_cloud, read_provenance


def _site_row(site_dir, name="alpha"):
    doc = yaml.safe_load((site_dir / "site.yaml").read_text())
    return {
        "site": name,
        "cloud": str(site_dir / "cloud.las"),
        "truth": str(site_dir / "truth"),
        "slope_dip_direction": doc["slope_dip_direction"],
        "slope_dip": doc["slope_dip"],
        "friction_angle": doc["friction_angle"],
    }


def test_ingest_through_snakemake_with_other_site_table(tmp_path, small_site):
    write_site_table(tmp_path / "my_sites.tsv", [_site_row(small_site)])
    res = run_snakemake(tmp_path, "--config", "sites=my_sites.tsv", "results=out")
    assert res.returncode == 0, res.stderr[-3000:]
    cloud = tmp_path / "out" / "alpha" / "cloud.laz"
    stats = tmp_path / "out" / "alpha" / "cloud_stats.parquet"
    assert cloud.is_file() and stats.is_file()
    assert (tmp_path / "logs" / "alpha" / "ingest.log").is_file()
    assert (tmp_path / "benchmarks" / "alpha" / "ingest.tsv").is_file()

    src = read_cloud(small_site / "cloud.las")
    out = read_cloud(cloud)
    assert len(out.xyz) == len(src.xyz)
    np.testing.assert_array_equal(out.dims["point_id"], np.arange(len(src.xyz), dtype=np.uint64))
    assert np.abs(out.xyz - src.xyz).max() <= 5e-4
    df = pd.read_parquet(stats)
    assert int(df["n_points"].iloc[0]) == len(src.xyz)
    prov = read_provenance(stats)
    assert prov["stage"] == "ingest"

    # A second run has nothing to do.
    again = run_snakemake(tmp_path, "--config", "sites=my_sites.tsv", "results=out")
    assert again.returncode == 0
    assert "Nothing to be done" in again.stdout + again.stderr


def test_bad_site_table_stops_before_any_rule(tmp_path, small_site):
    row = _site_row(small_site, name="bad site")
    write_site_table(tmp_path / "sites.tsv", [row])
    res = run_snakemake(tmp_path, "--config", "sites=sites.tsv", "results=out")
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("jointmap: config error:")]
    assert len(lines) == 1, res.stderr
    assert "site 'bad site': column 'site'" in lines[0]
    assert not (tmp_path / "out").exists()


def test_bad_config_value_stops_before_any_rule(tmp_path, small_site):
    write_site_table(tmp_path / "sites.tsv", [_site_row(small_site)])
    res = run_snakemake(tmp_path, "--config", "sites=sites.tsv", "results=out", "seed=-4")
    assert res.returncode != 0
    assert "jointmap: config error: config: key 'seed': bad value -4 (allowed: >= 0" in res.stderr
    assert not (tmp_path / "out").exists()
