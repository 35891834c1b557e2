"""The ``detect`` (labels mode) and ``roi`` stages on files."""

from __future__ import annotations

import logging
import time

import numpy as np
import pandas as pd

from jointmap.detect.yolo_labels import read_yolo_labels
from jointmap.errors import InputError
from jointmap.io import read_cloud, read_provenance, read_table, write_table
from jointmap.roi.backproject import ROI_OPTIONS, RoiResult, _empty, rois_from_boxes
from jointmap.roi.project import Camera, quat2rotmat

logger = logging.getLogger(__name__)

__all__ = ["FALLBACK_UNGUIDED", "cameras_from_table", "detect_labels_stage", "roi_stage"]

#: ``fallback`` value in the provenance of ``roi/members.parquet`` that tells the segment
#: stage to ignore the (empty) ROIs and segment the whole cloud.
FALLBACK_UNGUIDED = "unguided"


def _fallback(
    out_rois, out_members, cfg, inputs, reason: str, t0: float, coverage: dict | None = None
) -> RoiResult:
    """Empty ROI tables flagged ``fallback: unguided`` (the segment stage honours it)."""
    logger.warning("roi: DEGRADED: %s: no ROIs, the site is segmented unguided", reason)
    res = _empty()
    extra = {"fallback": FALLBACK_UNGUIDED, "degraded_reason": reason, "warnings": [reason]}
    if coverage:
        extra["coverage"] = coverage
    wall = time.perf_counter() - t0
    for df, path in ((res.rois, out_rois), (res.members, out_members)):
        write_table(df, path, stage="roi", config=cfg, inputs=inputs, wall_time_s=wall,
                    extra=extra)  # fmt: skip
    return RoiResult(res.rois, res.members, [reason])


def detect_labels_stage(labels_dir, image_dir, out_detections) -> pd.DataFrame:
    """Write ``detect/detections.parquet`` from the site's YOLO label files (score 1)."""
    t0 = time.perf_counter()
    det = read_yolo_labels(labels_dir, image_dir)
    if det.empty:
        logger.warning("detect: no boxes in %s: the site will be segmented unguided", labels_dir)
    write_table(
        det,
        out_detections,
        stage="detect",
        config={"mode": "labels"},
        inputs=[labels_dir],
        wall_time_s=time.perf_counter() - t0,
    )
    logger.info("detect: %d boxes in %d images (labels mode)", len(det), det["image"].nunique())
    return det


def cameras_from_table(cams: pd.DataFrame) -> dict[str, Camera]:
    """Registered cameras from ``register/cameras_world.parquet`` (world frame)."""
    out = {}
    for r in cams.itertuples(index=False):
        if not bool(getattr(r, "registered", True)):
            continue
        rot = quat2rotmat(r.qw, r.qx, r.qy, r.qz)
        centre = np.array([r.x, r.y, r.z], dtype=np.float64)
        out[r.image] = Camera(
            rotation=rot,
            translation=-rot @ centre,
            fx=float(r.fx),
            fy=float(r.fy),
            cx=float(r.cx),
            cy=float(r.cy),
            width=int(r.width),
            height=int(r.height),
            k1=float(getattr(r, "k1", 0.0) or 0.0),
        )
    return out


def roi_stage(
    cloud_path, detections_path, cameras_path, stats_path, out_rois, out_members, *, config=None
):
    """Back-project every detection box into the cloud: ``roi/rois.parquet`` and
    ``roi/members.parquet`` (roi_id, point_id). Outlier points are never ROI members.

    Where the boxes hold less than ``min_boxed_share`` of the points the registered cameras
    see (``coverage.boxed_share_of_seen``, counted when ``unseen_roi`` is on), the detections
    missed most of the photographed rock (a detector meeting photographs unlike its training
    set does this): no ROIs are written and the site is segmented unguided, flagged, since
    guiding by those boxes would drop every discontinuity they missed (0 disables).
    """
    t0 = time.perf_counter()
    cfg = {
        "margin_frac": 0.05,
        "min_points": 50,
        "merge_overlap": 0.5,
        "min_view_share": 0.0,
        "unseen_roi": True,
        "min_boxed_share": 0.3,
        **dict(config or {}),
    }
    min_boxed = float(cfg["min_boxed_share"])
    if not 0.0 <= min_boxed <= 1.0:
        raise InputError(f"roi.min_boxed_share must be within 0-1, got {min_boxed}")
    try:
        reg_metrics = read_provenance(cameras_path).get("metrics", {}) or {}
    except InputError:  # a cameras table from elsewhere, without provenance
        reg_metrics = {}
    if reg_metrics.get("degraded"):
        reason = f"{cameras_path}: registration degraded ({reg_metrics.get('degraded_reason')})"
        return _fallback(out_rois, out_members, cfg, [detections_path, cameras_path], reason, t0)
    det = read_table(detections_path)
    if det.empty:
        # no box at all (a detector that saw no discontinuity in these photographs, or empty
        # label files): guiding by nothing would map nothing, so the whole cloud is segmented
        reason = f"{detections_path}: no detection boxes"
        return _fallback(out_rois, out_members, cfg, [detections_path, cameras_path], reason, t0)
    cloud = read_cloud(cloud_path)
    cams = cameras_from_table(read_table(cameras_path))
    if not cams:
        reason = f"{cameras_path}: no registered camera"
        return _fallback(out_rois, out_members, cfg, [detections_path, cameras_path], reason, t0)
    spacing = float(read_table(stats_path)["median_spacing_m"].iloc[0])
    keep = np.ones(len(cloud.xyz), bool)
    if "outlier" in cloud.dims:
        keep = np.asarray(cloud.dims["outlier"]) == 0
    idx = np.flatnonzero(keep)
    pid = np.asarray(cloud.dims.get("point_id", np.arange(len(cloud.xyz))), np.uint64)
    res = rois_from_boxes(
        cloud.xyz[idx], cams, det, spacing_m=spacing, point_ids=pid[idx],
        **{k: cfg[k] for k in ROI_OPTIONS},
    )  # fmt: skip
    boxed = res.coverage.get("boxed_share_of_seen", float("nan"))
    if min_boxed > 0 and np.isfinite(boxed) and boxed < min_boxed:
        reason = (
            f"{detections_path}: the {len(det)} boxes hold {100 * boxed:.1f} % of the points "
            f"the cameras see (roi.min_boxed_share {100 * min_boxed:.0f} %): the detections "
            "miss most of the photographed rock"
        )
        return _fallback(out_rois, out_members, cfg, [detections_path, cameras_path], reason,
                         t0, res.coverage)  # fmt: skip
    if res.rois.empty:
        reason = f"{detections_path}: none of the {len(det)} boxes gave an ROI"
        return _fallback(out_rois, out_members, cfg, [detections_path, cameras_path], reason, t0)
    inputs = [cloud_path, detections_path, cameras_path]
    extra = {
        "warnings": res.warnings[:200],
        "n_warnings": len(res.warnings),
        "fallback": "",
        "coverage": res.coverage,
    }
    wall = time.perf_counter() - t0
    write_table(
        res.rois, out_rois, stage="roi", config=cfg, inputs=inputs, wall_time_s=wall, extra=extra
    )
    write_table(res.members, out_members, stage="roi", config=cfg, inputs=inputs, wall_time_s=wall)
    logger.info("roi: %d ROIs from %d boxes (%.1f s)", len(res.rois), len(det), wall)
    return res
