"""Detection labels from per-image facet-id truth images: YOLO ``.txt`` and COCO JSON.

A label is one box per facet (``facet_id >= 0``: a joint exposure or an open-joint wall)
whose *visible* pixels in the truth image number at least ``min_area_px`` (occlusion-aware:
the truth image holds the first surface along each pixel's ray). The box is the pixel extent
of those pixels, ``[x0, x1) x [y0, y1)`` in COLMAP pixel coordinates. YOLO lines are
``0 cx cy w h`` (class 0 ``discontinuity``, normalised to [0, 1]); COCO boxes are
``[x, y, w, h]`` in pixels with ``category_id`` 1 (``discontinuity``) and the extra key
``facet_id``.

Where a scene has a soil / vegetation mantle (a scenario ``cover`` block), a facet seen
through several separate windows in the mantle gets one box per window (``regions``: the
connected components of the pixels that are not mantle), as an annotator boxes each exposed
patch; without a mantle there is one region and one box per facet.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jointmap.io import atomic_output

CLASS_NAME = "discontinuity"


def facet_boxes(
    facets: np.ndarray, min_area_px: int = 64, regions: np.ndarray | None = None
) -> list[dict]:
    """Boxes of the facets visible in a truth image (H, W) int32 (-1 = no facet).

    ``regions`` (H, W) int, optional: one box per facet and region (e.g. the windows of a
    mantle, :func:`mantle_windows`); each box needs ``min_area_px`` pixels of its own.
    """
    f = np.asarray(facets)
    ys, xs = np.nonzero(f >= 0)
    if len(ys) == 0:
        return []
    ids = f[ys, xs]
    if regions is not None:
        out = []
        reg = np.asarray(regions)[ys, xs]
        order = np.lexsort((reg, ids))
        ids, reg, ys, xs = ids[order], reg[order], ys[order], xs[order]
        cut = np.flatnonzero((np.diff(ids) != 0) | (np.diff(reg) != 0)) + 1
        for s, e in zip(np.r_[0, cut], np.r_[cut, len(ids)], strict=True):
            if e - s < min_area_px:
                continue
            yy, xx = ys[s:e], xs[s:e]
            out.append({"facet_id": int(ids[s]), "x0": int(xx.min()), "y0": int(yy.min()),
                        "x1": int(xx.max()) + 1, "y1": int(yy.max()) + 1,
                        "area_px": int(e - s)})  # fmt: skip
        return out
    order = np.argsort(ids, kind="stable")
    ids, ys, xs = ids[order], ys[order], xs[order]
    uniq, start, count = np.unique(ids, return_index=True, return_counts=True)
    out = []
    for fid, s, n in zip(uniq, start, count, strict=True):
        if n < min_area_px:
            continue
        yy, xx = ys[s : s + n], xs[s : s + n]
        out.append(
            {
                "facet_id": int(fid),
                "x0": int(xx.min()),
                "y0": int(yy.min()),
                "x1": int(xx.max()) + 1,
                "y1": int(yy.max()) + 1,
                "area_px": int(n),
            }
        )
    return out


def mantle_windows(kind: np.ndarray, mantle_kind: int) -> np.ndarray:
    """Connected components (8-connected) of the pixels of a kind image that are not the
    mantle: the windows through which the rock is seen."""
    from scipy import ndimage

    lab, _n = ndimage.label(np.asarray(kind) != mantle_kind, structure=np.ones((3, 3), bool))
    return lab


def yolo_lines(boxes: list[dict], width: int, height: int) -> list[str]:
    lines = []
    for b in boxes:
        cx = 0.5 * (b["x0"] + b["x1"]) / width
        cy = 0.5 * (b["y0"] + b["y1"]) / height
        w = (b["x1"] - b["x0"]) / width
        h = (b["y1"] - b["y0"]) / height
        lines.append(f"0 {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}")
    return lines


def write_yolo(path: str | Path, boxes: list[dict], width: int, height: int) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:
        text = "\n".join(yolo_lines(boxes, width, height))
        Path(tmp).write_text(text + ("\n" if text else ""), encoding="utf-8")
    return path


def read_yolo(path: str | Path, width: int, height: int) -> np.ndarray:
    """(N, 4) pixel boxes x0, y0, x1, y1 of a YOLO file."""
    rows = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    if not rows:
        return np.zeros((0, 4))
    a = np.array([[float(v) for v in r[1:5]] for r in rows])
    cx, cy, w, h = a[:, 0] * width, a[:, 1] * height, a[:, 2] * width, a[:, 3] * height
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)


def coco_document(images: list[dict], boxes_per_image: list[list[dict]]) -> dict:
    """COCO detection document; ``images`` items have file_name, width, height."""
    imgs, anns = [], []
    aid = 1
    for i, (im, boxes) in enumerate(zip(images, boxes_per_image, strict=True), start=1):
        imgs.append({"id": i, **im})
        for b in boxes:
            w, h = b["x1"] - b["x0"], b["y1"] - b["y0"]
            anns.append(
                {
                    "id": aid,
                    "image_id": i,
                    "category_id": 1,
                    "bbox": [b["x0"], b["y0"], w, h],
                    "area": b["area_px"],
                    "iscrowd": 0,
                    "facet_id": b["facet_id"],
                }
            )
            aid += 1
    return {
        "info": {"description": "jointmap synthetic UAV imagery", "version": "1"},
        "images": imgs,
        "annotations": anns,
        "categories": [{"id": 1, "name": CLASS_NAME, "supercategory": "rock"}],
    }


def write_coco(path: str | Path, images: list[dict], boxes_per_image: list[list[dict]]) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(coco_document(images, boxes_per_image)), encoding="utf-8")
    return path
