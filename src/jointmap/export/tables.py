"""``export/planes.csv``: every column of ``planes.parquet``, full float precision."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pandas as pd

from jointmap.io.atomic import atomic_output

__all__ = ["write_planes_csv"]

logger = logging.getLogger(__name__)


def write_planes_csv(planes: pd.DataFrame, path: str | os.PathLike) -> Path:
    """Write all plane columns to CSV (comma, header row, NaN as empty, UTF-8).

    Floats are written with Python's shortest round-trip representation, so world
    coordinates (e.g. UTM) read back bit-identical. An empty table gives a header-only file.
    """
    if not isinstance(planes, pd.DataFrame):
        raise TypeError(f"planes must be a DataFrame, got {type(planes).__name__}")
    path = Path(path)
    with atomic_output(path) as tmp:
        planes.to_csv(tmp, index=False, na_rep="", lineterminator="\n")
    logger.info("wrote %s (%d planes, %d columns)", path, len(planes), planes.shape[1])
    return path
