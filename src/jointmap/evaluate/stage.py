"""The ``evaluate`` stage: a run's labels, planes and sets against a site's truth folder.

Truth folder layout (written by :mod:`jointmap.synth`): ``points.parquet`` (facet_id per
input point, in cloud order), ``facets.parquet``, ``sets.parquet``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jointmap.errors import InputError
from jointmap.evaluate.metrics import evaluate_segmentation
from jointmap.io import atomic_output, make_provenance, read_cloud, read_table

logger = logging.getLogger(__name__)

__all__ = ["evaluate_stage"]


def _clean(obj):
    """JSON-safe copy: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def evaluate_stage(
    labels_path: str | Path,
    planes_path: str | Path,
    sets_path: str | Path,
    truth_dir: str | Path,
    out_json: str | Path,
    *,
    config: Mapping | None = None,
) -> dict:
    """Write ``evaluate/metrics.json`` (see :func:`evaluate_segmentation`) with provenance."""
    t0 = time.perf_counter()
    cfg = {"min_iou": 0.5, "min_points": 200, **dict(config or {})}
    truth_dir = Path(truth_dir)
    labels = read_cloud(labels_path)
    truth_pts = read_table(truth_dir / "points.parquet")
    if len(truth_pts) != len(labels.xyz):
        raise InputError(
            f"{truth_dir / 'points.parquet'}: {len(truth_pts)} truth points but "
            f"{len(labels.xyz)} points in {labels_path} (truth is for another cloud?)"
        )
    if "point_index" in truth_pts.columns:
        truth_pts = truth_pts.sort_values("point_index")
    point_id = np.asarray(labels.dims.get("point_id", np.arange(len(labels.xyz))), np.int64)
    truth_facet = truth_pts["facet_id"].to_numpy(np.int64)[point_id]
    metrics = evaluate_segmentation(
        truth_facet,
        np.asarray(labels.dims["plane_id"], np.int64),
        read_table(truth_dir / "facets.parquet"),
        read_table(planes_path),
        read_table(truth_dir / "sets.parquet"),
        read_table(sets_path),
        min_iou=float(cfg["min_iou"]),
        min_points=int(cfg["min_points"]),
    )
    inputs = [labels_path, planes_path, sets_path, truth_dir]
    doc = {
        **_clean(metrics),
        "jointmap": make_provenance(
            stage="evaluate", config=cfg, inputs=inputs, wall_time_s=time.perf_counter() - t0
        ),
    }
    with atomic_output(out_json) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return metrics
