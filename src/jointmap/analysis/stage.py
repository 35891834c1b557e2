"""The ``analyse`` stage: planes.parquet -> sets.parquet, spacing.parquet.

Set statistics (Fisher mean, K, alpha95, spacing, frequency, RQD) are recomputed from the
plane table, so the stage can be rerun on edited or filtered planes.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

from jointmap.io import read_provenance, read_table, write_table
from jointmap.params.orientation import dip_dipdir2normal
from jointmap.params.spacing import set_positions_m
from jointmap.segment.pipeline import set_table

logger = logging.getLogger(__name__)

__all__ = ["spacing_table", "analyse_stage"]

SPACING_COLUMNS = {
    "set_id": "int16",
    "position_index": "int32",
    "position_m": "float64",
    "spacing_m": "float64",
}


def spacing_table(planes: pd.DataFrame, sets: pd.DataFrame, *, min_gap_m: float) -> pd.DataFrame:
    """One row per discontinuity position of each set along its mean normal.

    ``position_m`` is measured along the set's mean normal from the first (lowest) position;
    ``spacing_m`` is the normal distance to the previous position (NaN for the first), so
    its mean per set equals ``sets.spacing_mean_m``.
    """
    rows = []
    for _, s in sets.iterrows():
        sel = planes[planes["set_id"] == s["set_id"]]
        cen = sel[["centroid_x", "centroid_y", "centroid_z"]].to_numpy(float)
        normal = dip_dipdir2normal(np.array([s["dip"]]), np.array([s["dip_direction"]]))[0]
        pos = set_positions_m(cen - cen.mean(axis=0), normal, min_gap_m=min_gap_m)
        if len(pos) == 0:
            continue
        pos = pos - pos[0]
        gaps = np.concatenate([[np.nan], np.diff(pos)])
        for i, (p, g) in enumerate(zip(pos, gaps, strict=True)):
            rows.append(
                {"set_id": s["set_id"], "position_index": i, "position_m": p, "spacing_m": g}
            )
    if not rows:
        return pd.DataFrame({c: pd.Series([], dtype=t) for c, t in SPACING_COLUMNS.items()})
    return pd.DataFrame(rows).astype(SPACING_COLUMNS)


def analyse_stage(
    planes_path: str | Path,
    out_sets: str | Path,
    out_spacing: str | Path,
    *,
    config: dict | None = None,
) -> pd.DataFrame:
    """Write ``analyse/sets.parquet`` and ``analyse/spacing.parquet`` from a plane table."""
    t0 = time.perf_counter()
    planes = read_table(planes_path)
    prov = read_provenance(planes_path)
    flags = prov.get("flags", {}) if isinstance(prov, dict) else {}
    min_gap = float(flags.get("merge_distance_m", 0.0) or 0.0)
    sets = set_table(planes, min_gap_m=min_gap)
    spacing = spacing_table(planes, sets, min_gap_m=min_gap)
    extra = {"min_gap_m": min_gap, "n_planes": len(planes)}
    write_table(
        sets,
        out_sets,
        stage="analyse",
        config=config,
        inputs=[planes_path],
        wall_time_s=time.perf_counter() - t0,
        extra=extra,
    )
    write_table(
        spacing,
        out_spacing,
        stage="analyse",
        config=config,
        inputs=[planes_path],
        wall_time_s=time.perf_counter() - t0,
        extra=extra,
    )
    logger.info("analyse: %d planes -> %d sets", len(planes), len(sets))
    return sets
