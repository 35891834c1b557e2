"""The ``segment`` stage: ingested cloud (+ optional ROI members) -> labels.laz, planes.parquet.

Points flagged as outliers by ``ingest`` take no part in segmentation (they keep
``plane_id = -1``); every input point is written back in input order.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jointmap.arrays import sorted_unique
from jointmap.errors import InputError
from jointmap.io import (
    make_provenance,
    read_cloud,
    read_provenance,
    read_table,
    write_cloud,
    write_table,
)
from jointmap.segment.pipeline import SegmentConfig, SegmentResult, segment_cloud
from jointmap.segment.tiling import segment_tiled

logger = logging.getLogger(__name__)

__all__ = ["guided_config", "segment_config", "read_rois", "segment_stage"]


def segment_config(
    cfg: Mapping | None,
    *,
    slope_dip: float | None = None,
    slope_dip_direction: float | None = None,
    seed: int = 0,
) -> SegmentConfig:
    """Build a :class:`SegmentConfig` from the config's ``segment`` section (unknown keys are
    an error, so a typo never passes silently)."""
    cfg = dict(cfg or {})
    known = {f.name for f in dataclasses.fields(SegmentConfig)}
    unknown = sorted(set(cfg) - known)
    if unknown:
        raise ValueError(f"unknown segment option {unknown[0]!r} (allowed: {sorted(known)})")
    cfg.update(slope_dip_deg=slope_dip, slope_dip_direction_deg=slope_dip_direction, seed=int(seed))
    return SegmentConfig(**cfg)


def guided_config(cfg: SegmentConfig, n_active: int, n_points: int) -> SegmentConfig:
    """The config of an ROI-guided run: the working set keeps the density of an unguided run.

    :func:`segment_cloud` thins its active points to at most ``max_working_points``. In an
    unguided run of a large cloud that cap sets the voxel; a guided run with the same cap
    would spend the points it skipped outside the ROIs on a finer voxel inside them and
    save no time. Scaling the cap by the ROI share (``n_active / n_points``) gives the
    guided run the unguided voxel, so it does the unguided work restricted to the ROIs.
    Below the cap (small clouds) nothing changes.
    """
    share = min(1.0, max(0.0, n_active / max(1, n_points)))
    cap = max(10_000, int(round(cfg.max_working_points * share)))
    return dataclasses.replace(cfg, max_working_points=min(cfg.max_working_points, cap))


def read_rois(members_path: str | Path, n_points: int) -> list[np.ndarray]:
    """ROI member lists from ``roi/members.parquet`` (roi_id, point_id) as index arrays.

    ``point_id`` is the row index of the ingested cloud. ROIs are returned in roi_id order;
    an empty table gives an empty list (the caller falls back or flags).
    """
    df = read_table(members_path)
    for col in ("roi_id", "point_id"):
        if col not in df.columns:
            raise InputError(f"{members_path}: missing column '{col}'")
    pid = df["point_id"].to_numpy(np.int64)
    if len(pid) and (pid.min() < 0 or pid.max() >= n_points):
        raise InputError(
            f"{members_path}: point_id out of range 0..{n_points - 1} (is it for another cloud?)"
        )
    rid = df["roi_id"].to_numpy(np.int64)
    order = np.argsort(rid, kind="stable")
    rid, pid = rid[order], pid[order]
    ids, starts = np.unique(rid, return_index=True)
    return [sorted_unique(chunk) for chunk in np.split(pid, starts[1:])] if len(ids) else []


def segment_stage(
    cloud_path: str | Path,
    out_labels: str | Path,
    out_planes: str | Path,
    *,
    members_path: str | Path | None = None,
    config: Mapping | None = None,
    slope_dip: float | None = None,
    slope_dip_direction: float | None = None,
    seed: int = 0,
) -> SegmentResult:
    """Run :func:`segment_cloud` on an ingested cloud and write the DESIGN.md outputs.

    ``labels.laz`` holds every input point in input order with extra dims ``point_id``,
    ``plane_id`` (int32, -1 none), ``set_id`` (int16), ``roi_id`` (int32), ``nx, ny, nz``.
    ``planes.parquet`` carries the run's flags and warnings in its provenance. Clouds with
    more than ``tile_max_points`` segmented points go through
    :func:`jointmap.segment.tiling.segment_tiled` (same outputs).
    """
    t0 = time.perf_counter()
    cfg = segment_config(
        config, slope_dip=slope_dip, slope_dip_direction=slope_dip_direction, seed=seed
    )
    cloud = read_cloud(cloud_path)
    n = len(cloud.xyz)
    keep = np.ones(n, dtype=bool)
    if "outlier" in cloud.dims:
        keep = np.asarray(cloud.dims["outlier"]) == 0
    idx = np.flatnonzero(keep)
    logger.info("segment: %d points, %d flagged outliers left out", n, n - len(idx))

    rois = None
    fallback = ""
    members_given = members_path
    if members_path is not None:
        try:
            prov = read_provenance(members_path)
        except InputError:  # a members file from elsewhere, without provenance
            prov = {}
        if prov.get("fallback") == "unguided":  # roi stage: registration/ROIs unusable
            fallback = f"unguided ({prov.get('degraded_reason', 'no usable ROIs')})"
            logger.warning("segment: %s: no usable ROIs, whole cloud segmented (fallback %s)",
                           members_path, fallback)  # fmt: skip
            members_path = None
    if members_path is not None:
        rois_full = read_rois(members_path, n)
        inv = np.full(n, -1, dtype=np.int64)
        inv[idx] = np.arange(len(idx))
        rois = [inv[r][inv[r] >= 0] for r in rois_full]
        logger.info("segment: %d ROIs, %d member points", len(rois), sum(map(len, rois)))
        n_active = int(sorted_unique(np.concatenate(rois)).size) if rois else 0
        cfg = guided_config(cfg, n_active, len(idx))

    xyz = cloud.xyz if len(idx) == n else cloud.xyz[idx]  # no copy without outliers
    if cfg.tile_max_points and len(idx) > cfg.tile_max_points:
        logger.info(
            "segment: %d points > tile_max_points=%d: segmenting in tiles",
            len(idx),
            cfg.tile_max_points,
        )
        res = segment_tiled(xyz, rois=rois, config=cfg)
    else:
        res = segment_cloud(xyz, rois=rois, config=cfg)
    del xyz
    for w in res.warnings:
        logger.warning("segment: %s", w)

    plane_id = np.full(n, -1, dtype=np.int32)
    set_id = np.full(n, -1, dtype=np.int16)
    roi_id = np.full(n, -1, dtype=np.int32)
    normals = np.full((n, 3), np.nan, dtype=np.float32)
    plane_id[idx], set_id[idx], roi_id[idx], normals[idx] = (
        res.plane_id,
        res.set_id,
        res.roi_id,
        res.normals,
    )
    point_id = cloud.dims.get("point_id", np.arange(n, dtype=np.uint64))
    inputs = [cloud_path] + ([members_given] if members_given is not None else [])
    cfg_dict = dataclasses.asdict(cfg)
    extra = {"flags": _jsonable(res.flags), "warnings": list(res.warnings)}
    if fallback:
        res.flags["fallback"] = fallback
        extra = {**extra, "flags": _jsonable(res.flags), "fallback": fallback}
    write_cloud(
        out_labels,
        cloud.xyz,
        {
            "point_id": np.asarray(point_id, dtype=np.uint64),
            "plane_id": plane_id,
            "set_id": set_id,
            "roi_id": roi_id,
            "nx": normals[:, 0],
            "ny": normals[:, 1],
            "nz": normals[:, 2],
        },
        crs_wkt=cloud.crs_wkt,
        provenance=make_provenance(
            stage="segment",
            config=cfg_dict,
            inputs=inputs,
            wall_time_s=time.perf_counter() - t0,
            extra=extra,
        ),
    )
    write_table(
        res.planes,
        out_planes,
        stage="segment",
        config=cfg_dict,
        inputs=inputs,
        wall_time_s=time.perf_counter() - t0,
        extra=extra,
    )
    logger.info(
        "segment: %d planes in %d sets, status %s (%.1f s)",
        len(res.planes),
        len(res.sets),
        res.flags.get("status"),
        time.perf_counter() - t0,
    )
    return res


def _jsonable(obj):
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
