"""``export/dips.csv``: a table that Rocscience Dips imports (orientation format Dip/DipDirection).

Dips reads a delimited text table whose orientation columns are chosen at import; this file
uses the "DIP/DIPDIRECTION" convention with columns ``Dip`` and ``Dip Direction`` first,
followed by extra (traverse-free) columns that Dips keeps as user-defined data: ``Set``
(Dips set numbers start at 1; unassigned planes are 0), ``Plane ID``, ``Trace Length (m)``,
``Area (m2)``, ``Roughness RMS (mm)``, ``JRC``, ``Aperture (mm)``, ``X``, ``Y``, ``Z``
(centroid, world CRS). Angles are rounded to 0.1 degree, as field data are.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pandas as pd

from jointmap.io.atomic import atomic_output

__all__ = ["DIPS_COLUMNS", "write_dips_csv"]

logger = logging.getLogger(__name__)

#: (Dips column, planes.parquet column); the first two are required.
DIPS_COLUMNS = (
    ("Dip", "dip"),
    ("Dip Direction", "dip_direction"),
    ("Set", "set_id"),
    ("Plane ID", "plane_id"),
    ("Trace Length (m)", "trace_length_m"),
    ("Area (m2)", "area_m2"),
    ("Roughness RMS (mm)", "roughness_rms_mm"),
    ("JRC", "jrc"),
    ("Aperture (mm)", "aperture_mm"),
    ("X", "centroid_x"),
    ("Y", "centroid_y"),
    ("Z", "centroid_z"),
)


def write_dips_csv(planes: pd.DataFrame, path: str | os.PathLike) -> Path:
    """Write planes as a Dips-importable CSV.

    Parameters
    ----------
    planes : DataFrame
        ``planes.parquet`` rows; dip and dip_direction are required, the other columns of
        :data:`DIPS_COLUMNS` are written where present.
    path : path-like
        Output file.

    Returns
    -------
    Path

    Notes
    -----
    Rows with a NaN orientation are dropped (logged): Dips rejects them. Dip directions are
    wrapped to [0, 360).
    """
    missing = {"dip", "dip_direction"} - set(planes.columns)
    if missing:
        raise ValueError(f"planes lacks columns {sorted(missing)}")
    ok = np.isfinite(planes[["dip", "dip_direction"]].to_numpy(dtype=np.float64)).all(axis=1)
    if not ok.all():
        logger.warning("dips export: %d planes with NaN orientation dropped", int((~ok).sum()))
    p = planes[ok]
    out = pd.DataFrame(index=p.index)
    for name, col in DIPS_COLUMNS:
        if col not in p.columns:
            continue
        v = p[col]
        if col == "dip":
            v = v.astype(float).round(1)
        elif col == "dip_direction":
            v = (v.astype(float) % 360.0).round(1) % 360.0
        elif col == "set_id":
            v = np.where(v.to_numpy() >= 0, v.to_numpy().astype(np.int64) + 1, 0)
        out[name] = v
    path = Path(path)
    with atomic_output(path) as tmp:
        out.to_csv(tmp, index=False, na_rep="", lineterminator="\n")
    logger.info("wrote %s (%d planes)", path, len(out))
    return path
