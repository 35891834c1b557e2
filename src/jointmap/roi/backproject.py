"""Detection boxes -> 3D regions of interest (paper section 2.3.2).

Each box is back-projected through its registered camera: the cloud points that project
inside the box (enlarged by a margin) and are visible from that camera form a candidate
ROI; candidates of one discontinuity seen in several images (point-set IoU at least
``merge_overlap``) are merged. Optionally (``min_view_share`` > 0) a point stays in a
candidate only when at least that share of the cameras that see it (among the cameras with
boxes) put it inside one of their boxes: a box is a rectangle around an irregular exposure,
and its corners take in other ground (soil, broken rock) that other viewpoints box out.

A photograph can rule a discontinuity out only where it looked: optionally
(``unseen_roi``) the points that no registered camera sees (outside every frame, or
hidden behind other rock in every view) form one more ROI, ``source_boxes`` = ``unseen``,
so that the segmentation maps them as an unguided run would, instead of dropping the part
of the scan the flight did not cover.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from jointmap.arrays import sorted_unique
from jointmap.roi.project import BlockGrid, Camera, project_rows, visible_mask

logger = logging.getLogger(__name__)

__all__ = ["RoiResult", "rois_from_boxes", "ROI_OPTIONS", "UNSEEN_SOURCE"]

#: ``source_boxes`` of the ROI of the points no registered camera sees (``unseen_roi``).
UNSEEN_SOURCE = "unseen"
#: the keys of the ``roi`` config section that :func:`rois_from_boxes` takes
ROI_OPTIONS = ("margin_frac", "min_points", "merge_overlap", "min_view_share", "unseen_roi")

#: Visible points are binned on tiles of this many pixels to find each box's points.
TILE_PX = 32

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
    #: how much of the cloud the cameras see and the boxes hold (:func:`_coverage`)
    coverage: dict = field(default_factory=dict)


def _empty() -> RoiResult:
    rois = pd.DataFrame({c: pd.Series([], dtype=t) for c, t in ROI_COLUMNS.items()})
    members = pd.DataFrame(
        {"roi_id": pd.Series([], dtype="int32"), "point_id": pd.Series([], dtype="uint64")}
    )
    return RoiResult(rois, members, [])


class _TileIndex:
    """Points (u, v) in the image binned on ``TILE_PX`` tiles, row-major: the points of a
    run of tiles along one tile row are one contiguous slice of :attr:`order`."""

    def __init__(self, u: np.ndarray, v: np.ndarray, width: int, height: int):
        self.ntx = int(np.ceil(width / TILE_PX)) + 1
        self.nty = int(np.ceil(height / TILE_PX)) + 1
        tx = np.clip((u // TILE_PX).astype(np.int64), 0, self.ntx - 1)
        ty = np.clip((v // TILE_PX).astype(np.int64), 0, self.nty - 1)
        key = ty * self.ntx + tx
        self.order = np.argsort(key, kind="stable")
        self.start = np.searchsorted(key[self.order], np.arange(self.ntx * self.nty + 1))

    def query(self, x1: float, x2: float, y1: float, y2: float) -> np.ndarray:
        """Ascending indices of the points on tiles overlapping ``[x1, x2) x [y1, y2)``."""
        tx0, tx1 = (int(np.clip(np.floor(a / TILE_PX), 0, self.ntx - 1)) for a in (x1, x2))
        ty0, ty1 = (int(np.clip(np.floor(a / TILE_PX), 0, self.nty - 1)) for a in (y1, y2))
        parts = [
            self.order[self.start[ty * self.ntx + tx0] : self.start[ty * self.ntx + tx1 + 1]]
            for ty in range(ty0, ty1 + 1)
        ]
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)


def _union_sorted(parts: list[np.ndarray]) -> np.ndarray:
    """Sorted union of ascending, duplicate-free index arrays."""
    if len(parts) == 1:
        return parts[0]
    a = np.sort(np.concatenate(parts))
    return a[np.r_[True, a[1:] != a[:-1]]]


def _visible(cam: Camera, xyz: np.ndarray, grid, spacing_m: float):
    """Indices of the points ``cam`` sees (z-buffer; only the blocks of ``grid`` that can
    fall in its view are projected, all points without a grid) and their pixels."""
    sub = grid.candidates(cam) if grid is not None else np.arange(len(xyz))
    uv, depth = project_rows(cam, xyz, sub)
    vis = visible_mask(cam, None, spacing_m=spacing_m, uv=uv, depth=depth)
    return sub[vis], uv[vis]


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
    cull: bool = True,
    min_view_share: float = 0.0,
    unseen_roi: bool = False,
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
    cull : bool
        Project only the points of the cloud blocks that can fall in each camera's view
        (:class:`~jointmap.roi.project.BlockGrid`); the ROIs are the same either way.
    min_view_share : float
        0 (default): a candidate is every visible point inside the box (the union over the
        views). Above 0: a point is kept only where n_in >= ``min_view_share`` x n_vis, with
        n_vis the cameras with boxes that see it (z-buffer) and n_in those of them that put
        it inside a box (margin included); 0.5 is a majority vote. With a detector that
        misses many boxes, views that missed a joint vote against its points, so keep it at
        0 unless the boxes are reliable.
    unseen_roi : bool
        Add one ROI (last ``roi_id``, ``n_boxes`` 0, ``source_boxes`` :data:`UNSEEN_SOURCE`)
        of the points that no camera of ``cameras`` sees (z-buffer visibility, boxes or
        not), when it has at least ``min_points`` points: no photograph looked there, so
        nothing says there is no discontinuity.
    """
    if not 0.0 <= min_view_share <= 1.0:
        raise ValueError(f"min_view_share must be within 0-1, got {min_view_share}")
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
    grid = BlockGrid(xyz) if cull and len(detections) else None
    vote = min_view_share > 0
    seen = np.zeros(len(xyz), bool)  # seen by some registered camera (z-buffer)
    if vote:
        n_vis = np.zeros(len(xyz), np.int16)  # cameras (with boxes) that see each point
        n_in = np.zeros(len(xyz), np.int16)  # ... that put it inside one of their boxes
    for image, boxes in detections.groupby("image", sort=True):
        cam = cameras.get(image)
        if cam is None:
            warnings.append(f"image {image}: no registered camera, {len(boxes)} boxes skipped")
            continue
        vidx, uv = _visible(cam, xyz, grid, spacing_m)
        seen[vidx] = True
        u, v = uv[:, 0], uv[:, 1]
        tiles = _TileIndex(u, v, cam.width, cam.height)
        if vote:
            n_vis[vidx] += 1
            boxed = []
        logger.debug("roi: %s: %d of %d points visible", image, len(vidx), len(xyz))
        for row in boxes.itertuples(index=False):
            w, h = row.x2 - row.x1, row.y2 - row.y1
            x1, x2 = row.x1 - margin_frac * w, row.x2 + margin_frac * w
            y1, y2 = row.y1 - margin_frac * h, row.y2 + margin_frac * h
            near = tiles.query(x1, x2, y1, y2)
            sel = vidx[near[(u[near] >= x1) & (u[near] < x2) & (v[near] >= y1) & (v[near] < y2)]]
            label = f"{image}:{row.x1:.0f},{row.y1:.0f},{row.x2:.0f},{row.y2:.0f}"
            if vote:
                boxed.append(sel)
            if len(sel) < min_points:
                warnings.append(f"box {label}: {len(sel)} visible points, dropped")
                continue
            cand_points.append(sel)
            cand_boxes.append(label)
        if vote and boxed:
            n_in[sorted_unique(np.concatenate(boxed))] += 1  # once per camera, however many boxes
    if unseen_roi:  # the cameras without boxes saw their view too
        for image in sorted(set(cameras) - set(detections["image"])):
            seen[_visible(cameras[image], xyz, grid, spacing_m)[0]] = True
    if vote and cand_points:
        ok = n_in >= min_view_share * n_vis - 1e-9
        before = sum(len(c) for c in cand_points)
        kept = [(c[ok[c]], b) for c, b in zip(cand_points, cand_boxes, strict=True)]
        for c, b in kept:
            if len(c) < min_points:
                warnings.append(
                    f"box {b}: {len(c)} points boxed in >= {min_view_share:g} of the views "
                    "that see them, dropped"
                )
        kept = [(c, b) for c, b in kept if len(c) >= min_points]
        cand_points = [c for c, _ in kept]
        cand_boxes = [b for _, b in kept]
        logger.info(
            "roi: view vote (share %.2f) kept %d of %d candidate memberships",
            min_view_share,
            sum(len(c) for c in cand_points),
            before,
        )
    for w in warnings:
        logger.warning("roi: %s", w)
    boxed = np.zeros(len(xyz), bool)
    for c in cand_points:
        boxed[c] = True
    coverage = _coverage(len(xyz), seen if unseen_roi else None, int(boxed.sum()))
    if not cand_points:
        res = _empty()
        return RoiResult(res.rois, res.members, warnings + ["no ROI with enough points"], coverage)

    # candidate x point incidence; C = A A^T holds the pairwise intersections
    # (each candidate's points are ascending and distinct: its CSR row as it is)
    sizes = np.array([len(c) for c in cand_points])
    cols = np.concatenate(cand_points)
    a = sparse.csr_matrix(
        (np.ones(len(cols), dtype=np.int32), cols, np.r_[0, np.cumsum(sizes)]),
        shape=(len(cand_points), len(xyz)),
    )
    inter = (a @ a.T).tocoo()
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
        members = _union_sorted([cand_points[i] for i in np.flatnonzero(comp == r)])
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
    if unseen_roi:
        members = np.flatnonzero(~seen)
        if len(members) >= min_points:
            lo, hi = xyz[members].min(axis=0), xyz[members].max(axis=0)
            roi_rows.append(
                {
                    "roi_id": n_roi,
                    "n_points": len(members),
                    "n_boxes": 0,
                    "source_boxes": UNSEEN_SOURCE,
                    **{f"{a}_min": lo[i] for i, a in enumerate("xyz")},
                    **{f"{a}_max": hi[i] for i, a in enumerate("xyz")},
                }
            )
            mem_roi.append(np.full(len(members), n_roi, dtype=np.int32))
            mem_pid.append(np.asarray(point_ids)[members].astype(np.uint64))
            logger.info(
                "roi: %d points (%.1f %%) seen by no camera: ROI %d (unseen)",
                len(members),
                100.0 * len(members) / max(1, len(xyz)),
                n_roi,
            )
        elif len(members):
            msg = f"{len(members)} points seen by no camera: fewer than min_points, no ROI"
            logger.warning("roi: %s", msg)
            warnings.append(msg)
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
    return RoiResult(rois, members_df, warnings, coverage)


def _coverage(n_points: int, seen: np.ndarray | None, n_boxed: int) -> dict:
    """Shares of the cloud in the boxes and, where every registered camera was projected
    (``seen`` given), seen by some camera; logged, and written by the roi stage."""
    cov = {"n_points": int(n_points), "n_boxed": n_boxed}
    cov["boxed_share"] = n_boxed / n_points if n_points else float("nan")
    msg = f"roi: the boxes hold {100 * cov['boxed_share']:.1f} % of the cloud"
    if seen is not None:
        n_seen = int(seen.sum())
        cov.update(n_seen=n_seen, seen_share=n_seen / n_points if n_points else float("nan"))
        cov["boxed_share_of_seen"] = n_boxed / n_seen if n_seen else float("nan")
        msg += (
            f"; the cameras see {100 * cov['seen_share']:.1f} % of it, and the boxes hold "
            f"{100 * cov['boxed_share_of_seen']:.1f} % of what they see"
        )
    logger.info(msg)
    return cov
