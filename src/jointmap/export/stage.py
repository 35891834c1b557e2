"""The ``export`` stage: labels.laz + planes.parquet + sets.parquet -> files for other tools.

Outputs (DESIGN.md, ``results/{site}/export/``): ``planes.csv`` (every plane column),
``dips.csv`` (Rocscience Dips), ``3dec_joints.dat`` (Itasca 3DEC 7 joint sets),
``udec_joints.dat`` (UDEC joint sets in a vertical section) and ``planes.ply`` (labelled
cloud for CloudCompare). Every file is written atomically; an empty plane or set table gives
valid files with headers only.

Frame: x = East, y = North, z = Up, metres (world CRS); angles in degrees, dip direction
clockwise from North.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import laspy
import numpy as np
import pandas as pd

from jointmap.export.dips import write_dips_csv
from jointmap.export.itasca import write_3dec_joints, write_udec_joints
from jointmap.export.ply import write_planes_ply
from jointmap.export.tables import write_planes_csv
from jointmap.io import read_cloud, read_table
from jointmap.segment.pipeline import PLANE_COLUMNS, SET_COLUMNS

logger = logging.getLogger(__name__)

__all__ = ["EXPORT_DEFAULTS", "ExportResult", "export_config", "subsample_indices", "export_stage"]

#: Defaults of the config's ``export`` section.
EXPORT_DEFAULTS = {
    # Above this many points planes.ply holds a deterministic subsample of labels.laz.
    "ply_max_points": 5_000_000,
    # UDEC command syntax: "udec6" (classic 'jset') or "udec7" ('block cut joint-set').
    "udec_dialect": "udec6",
    # Shift 3DEC coordinates and put the UDEC section origin at the floor of the cloud's
    # minimum (a local origin near the model; the shift is written in the file header).
    "local_origin": True,
}


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_stage` wrote (counts, and the choices it made).

    Attributes
    ----------
    n_planes, n_sets : int
        Rows of the plane and set tables.
    n_points_ply, n_points_total : int
        Points written to the PLY, and points in labels.laz.
    udec_section_azimuth_deg : float
        Azimuth of the UDEC section's x axis, degrees clockwise from North.
    shift_m : tuple of float
        Subtracted from world coordinates in the 3DEC file (and the UDEC section origin).
    """

    n_planes: int
    n_sets: int
    n_points_ply: int
    n_points_total: int
    udec_section_azimuth_deg: float
    shift_m: tuple[float, float, float]


def export_config(config: Mapping | None) -> dict:
    """The ``export`` config section with defaults filled in.

    Raises
    ------
    ValueError
        For an unknown key or a bad value.
    """
    cfg = dict(config or {})
    unknown = sorted(set(cfg) - set(EXPORT_DEFAULTS))
    if unknown:
        raise ValueError(
            f"unknown export option {unknown[0]!r} (allowed: {sorted(EXPORT_DEFAULTS)})"
        )
    out = {**EXPORT_DEFAULTS, **cfg}
    if int(out["ply_max_points"]) < 1:
        raise ValueError(f"export.ply_max_points must be >= 1, got {out['ply_max_points']}")
    if out["udec_dialect"] not in ("udec6", "udec7"):
        raise ValueError(
            f"export.udec_dialect must be 'udec6' or 'udec7', got {out['udec_dialect']!r}"
        )
    return out


def subsample_indices(n_points: int, max_points: int, *, seed: int = 0) -> np.ndarray:
    """Deterministic subsample of ``range(n_points)`` of at most `max_points`, in order.

    Parameters
    ----------
    n_points : int
        Size of the full cloud.
    max_points : int
        Largest subsample; all indices are returned where ``n_points <= max_points``.
    seed : int
        Seed of the uniform random choice (without replacement), so the same cloud always
        gives the same subsample.

    Returns
    -------
    idx : (M,) int64 ndarray
        Sorted indices, M = min(n_points, max_points).
    """
    if n_points <= max_points:
        return np.arange(n_points, dtype=np.int64)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_points, size=int(max_points), replace=False)).astype(np.int64)


def read_labels(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coordinates and labels of ``segment/labels.laz``.

    Returns
    -------
    xyz : (N, 3) float64 ndarray
        World coordinates, metres.
    plane_id, set_id : (N,) int32 ndarray
        -1 where the point belongs to no plane / set (also where the dim is absent).

    Notes
    -----
    A LAS/LAZ file with 0 points gives empty arrays (:func:`jointmap.io.read_cloud` refuses
    such files as input clouds).
    """
    with laspy.open(path) as reader:
        n = int(reader.header.point_count)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros(0, np.int32)
    cloud = read_cloud(path)
    labels = []
    for name in ("plane_id", "set_id"):
        v = cloud.dims.get(name)
        labels.append(np.full(n, -1, np.int32) if v is None else np.asarray(v, np.int32))
    return cloud.xyz, labels[0], labels[1]


def _table(path, columns: dict) -> pd.DataFrame:
    df = read_table(path)
    if len(df) == 0 and df.shape[1] == 0:
        return pd.DataFrame({c: pd.Series([], dtype=t) for c, t in columns.items()})
    return df


def export_stage(
    labels_path: str | Path,
    planes_path: str | Path,
    sets_path: str | Path,
    *,
    out_planes_csv: str | Path,
    out_dips_csv: str | Path,
    out_3dec: str | Path,
    out_udec: str | Path,
    out_ply: str | Path,
    slope_dip_direction: float | None = None,
    udec_section_azimuth_deg: float | None = None,
    per_plane_3dec: bool = False,
    config: Mapping | None = None,
) -> ExportResult:
    """Write the ``export`` outputs of one site.

    Parameters
    ----------
    labels_path : path-like
        ``segment/labels.laz`` (every point; extra dims plane_id, set_id).
    planes_path : path-like
        ``segment/planes.parquet``.
    sets_path : path-like
        ``analyse/sets.parquet``.
    out_planes_csv, out_dips_csv, out_3dec, out_udec, out_ply : path-like
        Output files (see the module docstring).
    slope_dip_direction : float, optional
        Slope dip direction, degrees; the default UDEC section runs along it.
    udec_section_azimuth_deg : float, optional
        Azimuth of the UDEC section's x axis, degrees clockwise from North. None: the
        slope's strike-normal (dip) section, azimuth = `slope_dip_direction`.
    per_plane_3dec : bool
        Also write every plane as its own 3DEC joint through its centroid.
    config : Mapping, optional
        The ``export`` config section (:data:`EXPORT_DEFAULTS`).

    Returns
    -------
    ExportResult

    Raises
    ------
    ValueError
        If neither `udec_section_azimuth_deg` nor `slope_dip_direction` is given, or for a
        bad config value.

    Notes
    -----
    The PLY holds every point of labels.laz up to ``config["ply_max_points"]`` and above it a
    seeded uniform subsample (:func:`subsample_indices`, seed 0), in input order.
    """
    t0 = time.perf_counter()
    cfg = export_config(config)
    if udec_section_azimuth_deg is None:
        if slope_dip_direction is None:
            raise ValueError("give udec_section_azimuth_deg or slope_dip_direction (degrees)")
        azimuth = float(slope_dip_direction) % 360.0
        logger.info("export: UDEC section along the slope dip direction, %.1f deg", azimuth)
    else:
        azimuth = float(udec_section_azimuth_deg)
        if not (math.isfinite(azimuth) and 0.0 <= azimuth <= 360.0):
            raise ValueError(
                f"udec_section_azimuth_deg must be in [0, 360], got {udec_section_azimuth_deg}"
            )
        azimuth %= 360.0

    planes = _table(planes_path, PLANE_COLUMNS)
    sets = _table(sets_path, SET_COLUMNS)
    if len(planes) == 0:
        logger.warning("export: %s has no planes; writing header-only files", planes_path)
    xyz, plane_id, set_id = read_labels(labels_path)

    shift = np.zeros(3)
    if cfg["local_origin"] and len(xyz):
        shift = np.floor(xyz.min(axis=0))
    write_planes_csv(planes, out_planes_csv)
    write_dips_csv(planes, out_dips_csv)
    write_3dec_joints(sets, out_3dec, planes=planes, shift=shift, per_plane=per_plane_3dec)
    write_udec_joints(
        sets,
        out_udec,
        section_azimuth=azimuth,
        section_origin=(shift[0], shift[1]),
        planes=planes,
        dialect=cfg["udec_dialect"],
    )

    idx = subsample_indices(len(xyz), int(cfg["ply_max_points"]))
    comment = None
    if len(idx) < len(xyz):
        comment = f"uniform random subsample (seed 0) of {len(idx)} of {len(xyz)} points"
        logger.info("export: PLY %s", comment)
    write_planes_ply(xyz[idx], plane_id[idx], set_id[idx], out_ply, comment=comment)
    result = ExportResult(
        n_planes=len(planes),
        n_sets=len(sets),
        n_points_ply=len(idx),
        n_points_total=len(xyz),
        udec_section_azimuth_deg=azimuth,
        shift_m=tuple(float(v) for v in shift),
    )
    logger.info(
        "export: %d planes, %d sets, %d of %d points to PLY (%.1f s)",
        result.n_planes,
        result.n_sets,
        result.n_points_ply,
        result.n_points_total,
        time.perf_counter() - t0,
    )
    return result
