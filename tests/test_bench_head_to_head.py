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
