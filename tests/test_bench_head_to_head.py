"""benchmarks/segmentation.py: the head-to-head table pools only the facets both match."""

from __future__ import annotations

import pytest
from conftest import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("segmentation", "bench_seg")


def _m(fids, iou, dip, dd, tr):
    return {
        "matches": {"facet_id": fids, "iou": iou, "dip_err": dip, "dd_err": dd, "trace_rel": tr}
    }


def test_head_to_head_pools_the_common_facets_only(bench):
    rows = [
        (
            "a",
            "jointmap",
            _m([1, 2, 3], [0.9, 0.8, 0.5], [1.0, 2.0, 9.0], [0, 0, 0], [0.1, 0.2, 0.9]),
        ),
        ("a", "cloudcompare", _m([2, 1], [0.6, 0.7], [3.0, 1.0], [1, 1], [0.3, 0.1])),
        ("b", "jointmap", _m([5], [1.0], [0.0], [0.0], [0.0])),
        ("b", "cloudcompare", _m([6], [1.0], [5.0], [5.0], [0.5])),  # no common facet
        ("c", "jointmap", {"error": "failed"}),
    ]
    md = bench.head_to_head(rows, "cloudcompare")
    assert md.startswith("2 facets matched by both")
    lines = {ln.split("|")[1].strip(): ln for ln in md.splitlines() if ln.startswith("| ")}
    # ours on facets 1, 2: IoU (0.9 + 0.8) / 2, dip RMSE sqrt((1 + 4) / 2), trace 15 %
    assert "| 0.850 | 1.58 | 0.00 | 15.0% |" in lines["jointmap"]
    assert "| 0.650 | 2.24 | 1.00 | 20.0% |" in lines["cloudcompare"]
    assert bench.head_to_head(rows[2:4], "cloudcompare").startswith("No facet")


def _acc(recall, spacing):
    keys = ("precision", "mean_iou", "dip_rmse_deg", "dip_direction_rmse_deg")
    m = {k: 0.5 for k in keys}
    m.update(recall=recall, spacing_rel_error=spacing, trace_length_rel_error=0.1)
    return m


def test_rng_table_means_per_offset_and_spread(bench):
    by_offset = {
        0: [("a", "jointmap", _acc(0.8, 0.10)), ("b", "jointmap", _acc(1.0, 0.20))],
        100: [("a", "jointmap", _acc(0.9, 0.10)), ("b", "jointmap", _acc(0.9, 0.10))],
    }
    rows = {
        r.split("|")[1].strip(): r.split("|")[2:-1]
        for r in bench.rng_table(by_offset).split("\n")[2:]
    }
    assert rows["+0"][0].strip() == "0.900" and rows["+0"][5].strip() == "15.0%"
    assert rows["+100"][0].strip() == "0.900" and rows["+100"][5].strip() == "10.0%"
    assert rows["max - min"][0].strip() == "0.000" and rows["max - min"][5].strip() == "5.0%"
    assert rows["std"][5].strip() == "3.5%"  # sample std of 15 % and 10 %


def test_miss_table_sums_the_reasons(bench):
    why = {"unlabelled": 2, "split": 0, "merged_same_joint": 1}
    rows = [
        ("a", "jointmap", {"n_truth_facets_counted": 10, "missed_by_reason": why}),
        ("b", "jointmap", {"error": "failed"}),
        ("c", "jointmap", {"n_truth_facets_counted": 5, "missed_by_reason": {"split": 1}}),
    ]
    lines = bench.miss_table(rows).split("\n")
    assert lines[2].startswith("| a | 10 | 3 | 2 | 0 | 1 |")
    assert "n/m" in lines[3]
    assert lines[-1] == "| all | 15 | 4 | 2 | 1 | 1 | 0 | 0 |"


def test_trace_by_iou_pools_the_matches_of_every_site(bench):
    rows = [
        ("a", "jointmap", _m([1, 2, 3], [0.6, 0.97, 1.0], [0] * 3, [0] * 3, [0.4, 0.02, 0.0])),
        ("b", "jointmap", _m([4], [0.85], [0], [0], [0.18])),
        ("c", "jointmap", {"error": "failed"}),
    ]
    md = bench.trace_by_iou_table(rows)
    lines = {ln.split("|")[1].strip(): ln for ln in md.splitlines() if ln.startswith("| ")}
    # 4 matches, summed error 0.6: IoU 0.5-0.8 holds one (0.4, two thirds of the sum),
    # 0.8-0.9 one (0.18, 30 %), 0.95-1.00 two (mean 1 %, 3 %), 0.9-0.95 none (no row)
    assert "| 1 | 25.0% | 40.0% | 67% |" in lines["0.50-0.80"]
    assert "| 1 | 25.0% | 18.0% | 30% |" in lines["0.80-0.90"]
    assert "| 2 | 50.0% | 1.0% | 3% |" in lines["0.95-1.00"]
    assert "0.90-0.95" not in lines
    assert "| 4 | 100% | 15.0% | 100% |" in lines["all"]


def test_segment_overrides_take_the_field_types(bench):
    got = bench.parse_segment_options(
        ["ground_max_dip_deg=0", "split_at_crossings=false", "min_plane_points=150",
         "ransac_distance_m=0.01"]
    )  # fmt: skip
    assert got == {
        "ground_max_dip_deg": 0.0,
        "split_at_crossings": False,
        "min_plane_points": 150,
        "ransac_distance_m": 0.01,
    }
    assert isinstance(got["min_plane_points"], int)
    for bad in ("nope=1", "min_plane_points", "min_plane_points=1.5", "roi_grow=maybe"):
        with pytest.raises(ValueError, match="--segment"):
            bench.parse_segment_options([bad])
