"""`labels` mode of the detect stage: YOLO-format boxes given by the user are the detections.

A YOLO label file ``<image stem>.txt`` holds one line per box: ``class cx cy w h`` with
centre and size normalised to the image width/height (0-1). Detections come out in pixels
(x1, y1, x2, y2, top-left origin), score 1.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image

from jointmap.errors import InputError

logger = logging.getLogger(__name__)

__all__ = ["DETECTION_COLUMNS", "IMAGE_SUFFIXES", "read_yolo_labels"]

DETECTION_COLUMNS = {
    "image": "string",
    "x1": "float64",
    "y1": "float64",
    "x2": "float64",
    "y2": "float64",
    "score": "float64",
    "class": "int32",
}
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


def read_yolo_labels(labels_dir: str | Path, image_dir: str | Path) -> pd.DataFrame:
    """Detections table from a folder of YOLO label files named like the images.

    Images without a label file have no boxes; label files without an image are skipped
    with a warning; a malformed line is an :class:`InputError` naming file and line.
    """
    labels_dir, image_dir = Path(labels_dir), Path(image_dir)
    images = {p.stem: p for p in sorted(image_dir.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    rows = []
    for txt in sorted(labels_dir.glob("*.txt")):
        img = images.get(txt.stem)
        if img is None:
            logger.warning("detect: %s has no image in %s, skipped", txt.name, image_dir)
            continue
        try:
            with Image.open(img) as im:
                width, height = im.size
        except OSError as exc:
            logger.warning("detect: cannot read %s (%s), its boxes are skipped", img, exc)
            continue
        for lineno, line in enumerate(txt.read_text(encoding="utf-8").splitlines(), start=1):
            if not line.strip():
                continue
            parts = line.split()
            try:
                cls, cx, cy, w, h = int(parts[0]), *map(float, parts[1:5])
            except (ValueError, IndexError):
                raise InputError(
                    f"{txt}: line {lineno}: expected 'class cx cy w h', got {line.strip()!r}"
                ) from None
            if not all(np.isfinite([cx, cy, w, h])) or w <= 0 or h <= 0:
                raise InputError(f"{txt}: line {lineno}: box size must be positive and finite")
            rows.append(
                {
                    "image": img.name,
                    "x1": (cx - w / 2) * width,
                    "y1": (cy - h / 2) * height,
                    "x2": (cx + w / 2) * width,
                    "y2": (cy + h / 2) * height,
                    "score": 1.0,
                    "class": cls,
                }
            )
    if not rows:
        return pd.DataFrame({c: pd.Series([], dtype=t) for c, t in DETECTION_COLUMNS.items()})
    return pd.DataFrame(rows).astype(DETECTION_COLUMNS)
