"""``benchmarks/segmentation.py`` end to end on canned runs: every section it is asked for
is written, and a ``--segment`` override reaches every run of ours (the per-site table,
the robustness variants and the scaling sizes), without generating or segmenting a site."""

from __future__ import annotations

import pytest
from conftest import load_benchmark

FULL = {
    "recall": 0.9,
    "recall_all": 0.9,
    "precision": 0.8,
    "mean_iou": 0.95,
    "dip_rmse_deg": 0.4,
    "spacing_rel_error": 0.1,
    "wall_s": 2.0,
    "peak_rss_mb": 100.0,
    "n_matched_sets": 3,
    "n_sets_truth": 3,
}


def _canned(tmp_path, monkeypatch, seg, specs):
    """Replace the site generator and the worker runs of ``seg`` by canned ones; every
    run's spec is appended to ``specs`` and returns ``FULL``."""

    def fake_site_dir(scenario, n_points, seed):
        d = tmp_path / f"{scenario}_{n_points}_{seed}"
        d.mkdir(exist_ok=True)
        return d

    def fake_run_sub(spec, timeout=3600):
        specs.append(spec)
        return dict(FULL)

    monkeypatch.setattr(seg, "site_dir", fake_site_dir)
    monkeypatch.setattr(seg, "run_sub", fake_run_sub)


def test_scaling_and_robustness_runs_carry_the_segment_override(tmp_path, monkeypatch):
    seg = load_benchmark("segmentation")
    specs = []
    _canned(tmp_path, monkeypatch, seg, specs)
    out = tmp_path / "bench.md"
    argv = ["--scenarios", "limestone_blocky", "--seeds", "1", "--n-points", "1000"]
    argv += ["--scaling", "2000", "--robustness", "--segment", "min_plane_points=300"]
    assert seg.main([*argv, "--out", str(out)]) == 0
    md = out.read_text()
    assert "## Robustness" in md and "## Scaling (ours)" in md
    assert "| 2,000 |" in md  # the scaling row of the requested size
    # 1 per-site run + 6 robustness variants + 1 scaling size, all ours, all overridden
    assert len(specs) == 8
    assert all(s["method"] == "jointmap" for s in specs)
    assert all(s.get("segment") == {"min_plane_points": 300} for s in specs)
    assert sorted(s.get("thin", 1.0) for s in specs) == [0.25, 0.5] + [1.0] * 6
    assert sum(s.get("quantize_mm", 0) == 10 for s in specs) == 1
    assert sum(s.get("misregister_mm", 0) == 10 for s in specs) == 1
    # the scaling row is also scored at the base size's facet floor (1 000 points here)
    assert [s.get("equal_area_of") for s in specs if "equal_area_of" in s] == [1000]


def test_scanner_artefacts_hand_values():
    """Quantization to 1 cm of UTM values; the misregistered second scan moves about half
    the points by the rigid transform (10 mm at the centroid, the turn adds 0.02 deg x the
    distance from it) and leaves the others exactly where they were."""
    import numpy as np

    seg = load_benchmark("segmentation")
    q = seg.quantize(np.array([[500000.01234, 4000000.0049, 300.0151]]), 0.01)
    np.testing.assert_allclose(q, [[500000.01, 4000000.0, 300.02]], atol=1e-9)
    rng = np.random.default_rng(0)
    xyz = np.array([500000.0, 4000000.0, 300.0]) + rng.uniform(-5, 5, (20000, 3))
    out, moved = seg.second_scan_misregistered(xyz, 0.01, 0.02, np.random.default_rng(1))
    assert 0.48 < moved.mean() < 0.52
    np.testing.assert_array_equal(out[~moved], xyz[~moved])
    d = np.linalg.norm(out[moved] - xyz[moved], axis=1)
    r = np.linalg.norm(xyz[moved] - xyz.mean(axis=0), axis=1)
    assert np.all(np.abs(d - 0.01) <= np.radians(0.02) * r + 1e-9)
    near = r < 0.5
    np.testing.assert_allclose(d[near], 0.01, atol=np.radians(0.02) * 0.5 + 1e-9)


def test_bare_baselines_flag_runs_every_baseline(tmp_path, monkeypatch):
    seg = load_benchmark("segmentation")
    specs = []
    _canned(tmp_path, monkeypatch, seg, specs)
    argv = ["--scenarios", "limestone_blocky", "--seeds", "1", "--n-points", "1000"]
    assert seg.main([*argv, "--baselines", "--out", str(tmp_path / "a.md")]) == 0
    assert [s["method"] for s in specs] == ["jointmap", *seg.BASELINES]
    specs.clear()
    assert seg.main([*argv, "--baselines", "ransac", "--out", str(tmp_path / "b.md")]) == 0
    assert [s["method"] for s in specs] == ["jointmap", "ransac"]
    specs.clear()
    assert seg.main([*argv, "--out", str(tmp_path / "c.md")]) == 0
    assert [s["method"] for s in specs] == ["jointmap"]
    specs.clear()  # --full with a bare flag: every baseline too (it ran none)
    assert seg.main([*argv, "--full", "--baselines", "--out", str(tmp_path / "d.md")]) == 0
    assert {s["method"] for s in specs} == {"jointmap", *seg.BASELINES}


def test_unknown_baseline_is_a_usage_error(tmp_path, monkeypatch, capsys):
    seg = load_benchmark("segmentation")
    specs = []
    _canned(tmp_path, monkeypatch, seg, specs)
    argv = ["--scenarios", "limestone_blocky", "--seeds", "1", "--baselines", "ransack"]
    with pytest.raises(SystemExit) as e:
        seg.main([*argv, "--out", str(tmp_path / "a.md")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "ransack" in err and "region_growing" in err
    assert specs == []
