"""Detection boxes -> 3D regions of interest (paper section 2.3.2).

Each box is back-projected through its registered camera: the cloud points that project
inside the box (enlarged by a margin) and are visible from that camera form a candidate
ROI; candidates of one discontinuity seen in several images (point-set IoU at least
``merge_overlap``) are merged.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from jointmap.roi.project import Camera, project_points, visible_mask

logger = logging.getLogger(__name__)

__all__ = ["RoiResult", "rois_from_boxes"]

ROI_COLUMNS = {
    "roi_id": "int32",
    "n_points": "int64",
    "n_boxes": "int32",
    "source_boxes": "string",
    "x_min": "float64",
    "y_min": "float64",
    "z_min": "float64",
    "x_max": "float64",
    "y_max": "float64",
    "z_max": "float64",
}


@dataclass(frozen=True)
class RoiResult:
    """ROIs (one row each, :data:`ROI_COLUMNS`) and their members (roi_id, point_id)."""

    rois: pd.DataFrame
    members: pd.DataFrame
    warnings: list[str]


def _empty() -> RoiResult:
    rois = pd.DataFrame({c: pd.Series([], dtype=t) for c, t in ROI_COLUMNS.items()})
    members = pd.DataFrame(
        {"roi_id": pd.Series([], dtype="int32"), "point_id": pd.Series([], dtype="uint64")}
    )
    return RoiResult(rois, members, [])


def rois_from_boxes(
    xyz: np.ndarray,
    cameras: Mapping[str, Camera],
    detections: pd.DataFrame,
    *,
    spacing_m: float,
    margin_frac: float = 0.05,
    min_points: int = 50,
    merge_overlap: float = 0.5,
    point_ids: np.ndarray | None = None,
) -> RoiResult:
    """Back-project detection boxes into the cloud and merge them into ROIs.

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
        The cloud, world frame.
    cameras : mapping image name -> Camera
        Registered cameras; boxes of images without a camera are skipped (warning).
    detections : DataFrame
        Columns image, x1, y1, x2, y2 (pixels), score, class.
    spacing_m : float
        Median point spacing (sets the z-buffer resolution and depth tolerance).
    margin_frac : float
        Each box grows by this fraction of its width/height on every side (detection
        boxes are loose or tight by a few pixels; registration adds a few more).
    min_points : int
        Candidate ROIs with fewer points are dropped (warning).
    merge_overlap : float
        Two candidates merge when the IoU of their point sets is at least this.
    point_ids : (N,) ndarray, optional
        Ids written to ``members.point_id`` (default 0..N-1).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if point_ids is None:
        point_ids = np.arange(len(xyz), dtype=np.uint64)
    warnings: list[str] = []
    need = {"image", "x1", "y1", "x2", "y2"}
    missing = need - set(detections.columns)
    if missing:
        raise ValueError(f"detections lack columns {sorted(missing)}")
    cand_points: list[np.ndarray] = []
    cand_boxes: list[str] = []
    for image, boxes in detections.groupby("image", sort=True):
        cam = cameras.get(image)
        if cam is None:
            warnings.append(f"image {image}: no registered camera, {len(boxes)} boxes skipped")
            continue
        uv, depth = project_points(cam, xyz)
        vis = visible_mask(cam, xyz, spacing_m=spacing_m, uv=uv, depth=depth)
        vidx = np.flatnonzero(vis)
        u, v = uv[vidx, 0], uv[vidx, 1]
        for row in boxes.itertuples(index=False):
            w, h = row.x2 - row.x1, row.y2 - row.y1
            x1, x2 = row.x1 - margin_frac * w, row.x2 + margin_frac * w
            y1, y2 = row.y1 - margin_frac * h, row.y2 + margin_frac * h
            sel = vidx[(u >= x1) & (u < x2) & (v >= y1) & (v < y2)]
            label = f"{image}:{row.x1:.0f},{row.y1:.0f},{row.x2:.0f},{row.y2:.0f}"
            if len(sel) < min_points:
                warnings.append(f"box {label}: {len(sel)} visible points, dropped")
                continue
            cand_points.append(sel)
            cand_boxes.append(label)
    for w in warnings:
        logger.warning("roi: %s", w)
    if not cand_points:
        res = _empty()
        return RoiResult(res.rois, res.members, warnings + ["no ROI with enough points"])

    # candidate x point incidence; C = A A^T holds the pairwise intersections
    rows = np.repeat(np.arange(len(cand_points)), [len(c) for c in cand_points])
    cols = np.concatenate(cand_points)
    a = sparse.csr_matrix(
        (np.ones(len(cols), dtype=np.int32), (rows, cols)), shape=(len(cand_points), len(xyz))
    )
    inter = (a @ a.T).tocoo()
    sizes = np.array([len(c) for c in cand_points])
    # point-set IoU: nested boxes (a small joint inside a big box) and neighbours that merely
    # touch stay apart, the same joint seen from two viewpoints merges
    share = inter.data / (sizes[inter.row] + sizes[inter.col] - inter.data)
    keep = share >= merge_overlap
    graph = sparse.coo_matrix(
        (np.ones(int(keep.sum())), (inter.row[keep], inter.col[keep])),
        shape=(len(cand_points),) * 2,
    )
    n_roi, comp = connected_components(graph, directed=False)
    # deterministic roi ids: by the first candidate of each component
    order = np.unique(comp, return_index=True)[1]
    remap = np.empty(n_roi, dtype=np.int64)
    remap[np.argsort(order)] = np.arange(n_roi)
    comp = remap[comp]

    roi_rows, mem_roi, mem_pid = [], [], []
    for r in range(n_roi):
        members = np.unique(np.concatenate([cand_points[i] for i in np.flatnonzero(comp == r)]))
        p = xyz[members]
        lo, hi = p.min(axis=0), p.max(axis=0)
        srcs = [cand_boxes[i] for i in np.flatnonzero(comp == r)]
        roi_rows.append(
            {
                "roi_id": r,
                "n_points": len(members),
                "n_boxes": len(srcs),
                "source_boxes": ";".join(srcs),
                "x_min": lo[0],
                "y_min": lo[1],
                "z_min": lo[2],
                "x_max": hi[0],
                "y_max": hi[1],
                "z_max": hi[2],
            }
        )
        mem_roi.append(np.full(len(members), r, dtype=np.int32))
        mem_pid.append(np.asarray(point_ids)[members].astype(np.uint64))
    rois = pd.DataFrame(roi_rows).astype(ROI_COLUMNS)
    members_df = pd.DataFrame(
        {"roi_id": np.concatenate(mem_roi), "point_id": np.concatenate(mem_pid)}
    )
    logger.info(
        "roi: %d boxes -> %d candidates -> %d ROIs, %d member points",
        len(detections),
        len(cand_points),
        n_roi,
        len(members_df),
    )
    return RoiResult(rois, members_df, warnings)
