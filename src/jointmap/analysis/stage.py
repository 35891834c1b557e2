"""The ``analyse`` stage: planes.parquet -> sets, spacing, kinematics, wedges, figures.

Outputs (DESIGN.md, ``results/{site}/analyse/``): ``sets.parquet``, ``spacing.parquet``,
``kinematics.parquet``, ``wedges.parquet`` (Parquet with ``jointmap`` provenance),
``stereonet.svg``, ``stereonet.png`` and ``rose.svg``. Every file is written atomically.

Set statistics (Fisher mean, K, alpha95, spacing, frequency, RQD) are recomputed from the
plane table, so the stage can be rerun on edited or filtered planes.

Frame: x = East, y = North, z = Up, metres; orientations as dip / dip direction in degrees
(dip direction clockwise from North); the slope face is given the same way.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from jointmap.analysis.kinematics import kinematic_analysis
from jointmap.analysis.wedge import WedgeResult, wedge_table
from jointmap.io import read_provenance, read_table, write_table
from jointmap.params.orientation import dip_dipdir2normal
from jointmap.segment.pipeline import PLANE_COLUMNS, plane_set_spacing, set_table

logger = logging.getLogger(__name__)

__all__ = ["ANALYSE_DEFAULTS", "analyse_config", "spacing_table", "analyse_stage"]

SPACING_COLUMNS = {
    "set_id": "int16",
    "position_index": "int32",
    "position_m": "float64",
    "spacing_m": "float64",
}

#: Defaults of the config's ``analyse`` section.
ANALYSE_DEFAULTS = {
    # Lateral limits (+- degrees about the slope dip direction) of the planar-sliding and
    # toppling tests.
    "lateral_limit_deg": 20.0,
    # Slope height for the wedge analysis, metres; None = the ``height_m`` argument (the
    # cloud's z-range).
    "wedge_height_m": None,
    # Cohesion on both planes of a wedge, kPa.
    "cohesion_kpa": 0.0,
    # Unit weight of the rock, kN/m3.
    "unit_weight_kn_m3": 26.0,
    # Fully saturated wedge (Hoek & Bray water pressure distribution) if True.
    "water": False,
    # Keep only the set pairs whose intersection passes the wedge-sliding test in
    # wedges.parquet (True), or every pair with its ``kinematic_critical`` flag (False).
    "wedge_critical_only": False,
}

_WEDGE_DTYPES = {
    "set_a": "int64",
    "set_b": "int64",
    "kinematic_critical": "bool",
    "formed": "bool",
    "reason": "string",
    "sliding_mode": "string",
    "checks": "string",
}


def analyse_config(config: Mapping | None) -> dict:
    """The ``analyse`` config section with defaults filled in.

    Parameters
    ----------
    config : Mapping or None
        Keys of :data:`ANALYSE_DEFAULTS`; missing keys take their default.

    Returns
    -------
    dict
        Every key of :data:`ANALYSE_DEFAULTS`.

    Raises
    ------
    ValueError
        For an unknown key (a typo never passes silently) or a value out of range.
    """
    cfg = dict(config or {})
    unknown = sorted(set(cfg) - set(ANALYSE_DEFAULTS))
    if unknown:
        raise ValueError(
            f"unknown analyse option {unknown[0]!r} (allowed: {sorted(ANALYSE_DEFAULTS)})"
        )
    out = {**ANALYSE_DEFAULTS, **cfg}
    lat = float(out["lateral_limit_deg"])
    if not (math.isfinite(lat) and 0.0 < lat <= 90.0):
        raise ValueError(f"analyse.lateral_limit_deg must be in (0, 90], got {lat}")
    if out["wedge_height_m"] is not None:
        h = float(out["wedge_height_m"])
        if not (math.isfinite(h) and h > 0):
            raise ValueError(f"analyse.wedge_height_m must be > 0 or None, got {h}")
    if not float(out["cohesion_kpa"]) >= 0:
        raise ValueError(f"analyse.cohesion_kpa must be >= 0, got {out['cohesion_kpa']}")
    if not float(out["unit_weight_kn_m3"]) > 0:
        raise ValueError(f"analyse.unit_weight_kn_m3 must be > 0, got {out['unit_weight_kn_m3']}")
    return out


def spacing_table(planes: pd.DataFrame, sets: pd.DataFrame, *, min_gap_m: float) -> pd.DataFrame:
    """One row per discontinuity position of each set along its mean normal.

    Joints and their positions along the scanline through the site's reference point as
    in :func:`jointmap.segment.pipeline.plane_set_spacing` (ISRM normal set spacing).
    ``position_m`` is measured along the set's mean normal from the first (lowest) position;
    ``spacing_m`` is the normal distance to the previous position (NaN for the first), so
    its mean per set equals ``sets.spacing_mean_m``.
    """
    rows = []
    for _, s in sets.iterrows():
        normal = dip_dipdir2normal(np.array([s["dip"]]), np.array([s["dip_direction"]]))[0]
        pos = plane_set_spacing(planes, s["set_id"], normal, min_gap_m=min_gap_m).positions_m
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


def _to_arrow(df: pd.DataFrame) -> pa.Table:
    """Arrow table in which all-null (e.g. empty object) columns are typed as strings."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    for i, f in enumerate(table.schema):
        if pa.types.is_null(f.type):
            table = table.set_column(i, f.name, table.column(i).cast(pa.string()))
    return table


def _typed_wedges(wedges: pd.DataFrame) -> pd.DataFrame:
    cols = ["set_a", "set_b", "kinematic_critical"] + list(WedgeResult.__dataclass_fields__)
    out = wedges.reindex(columns=cols)
    for c in cols:
        t = _WEDGE_DTYPES.get(c, "float64")
        out[c] = out[c].astype(t) if len(out) else pd.Series([], dtype=t)
    return out


def _plot_intersections(fig, inter: pd.DataFrame) -> None:
    """Add the set-pair intersection lines (trend, plunge, degrees) to a stereonet figure.

    Drawn here as one marker artist (gid ``intersections``) rather than through
    ``plot_stereonet(intersections=...)``, which unpacks one artist per line and so
    accepts only a single intersection.
    """
    import mplstereonet

    ok = np.isfinite(inter[["trend", "plunge"]].to_numpy(dtype=np.float64)).all(axis=1)
    it = inter[ok]
    if len(it) == 0:
        return
    ax = next(a for a in fig.axes if a.name == "equal_area_stereonet")
    lon, lat = mplstereonet.line(
        np.array(it["plunge"], dtype=np.float64), np.array(it["trend"], dtype=np.float64)
    )
    (li,) = ax.plot(
        np.ravel(lon),
        np.ravel(lat),
        "^",
        linestyle="none",
        color="gold",
        ms=6,
        mec="k",
        label=f"set intersections ({len(it)})",
    )
    li.set_gid("intersections")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, frameon=False)


def _ensure_plane_columns(planes: pd.DataFrame, path) -> pd.DataFrame:
    missing = [c for c in ("set_id", "dip", "dip_direction") if c not in planes.columns]
    if not missing:
        return planes
    if len(planes):
        raise ValueError(f"{path}: plane table lacks columns {missing}")
    return pd.DataFrame({c: pd.Series([], dtype=t) for c, t in PLANE_COLUMNS.items()})


def analyse_stage(
    planes_path: str | Path,
    out_sets: str | Path,
    out_spacing: str | Path,
    *,
    out_kinematics: str | Path,
    out_wedges: str | Path,
    out_stereonet_svg: str | Path,
    out_stereonet_png: str | Path,
    out_rose_svg: str | Path,
    slope_dip: float,
    slope_dip_direction: float,
    friction_angle: float,
    height_m: float | None,
    config: Mapping | None = None,
) -> pd.DataFrame:
    """Write the ``analyse`` outputs of one site from its plane table.

    Parameters
    ----------
    planes_path : path-like
        ``segment/planes.parquet`` (columns :data:`jointmap.segment.PLANE_COLUMNS`); its
        provenance ``flags.merge_distance_m`` is the minimum gap between two set positions.
    out_sets, out_spacing : path-like
        ``analyse/sets.parquet`` (:func:`jointmap.segment.set_table`) and
        ``analyse/spacing.parquet`` (:func:`spacing_table`).
    out_kinematics : path-like
        ``analyse/kinematics.parquet``: :func:`jointmap.analysis.kinematic_analysis` of the
        planes and of the set means.
    out_wedges : path-like
        ``analyse/wedges.parquet``: :func:`jointmap.analysis.wedge_table` over the pairs of
        set means.
    out_stereonet_svg, out_stereonet_png : path-like
        Equal-area lower-hemisphere stereonet (poles by set, set means, slope face, friction
        cone, daylight envelope, lateral limits, set-pair intersections).
    out_rose_svg : path-like
        Strike rose diagram of the planes.
    slope_dip, slope_dip_direction : float
        Slope face orientation, degrees.
    friction_angle : float
        Friction angle of the discontinuities, degrees.
    height_m : float or None
        Slope height for the wedge analysis, metres (the lead passes the cloud's z-range);
        ``config["wedge_height_m"]`` overrides it where set.
    config : Mapping, optional
        The ``analyse`` config section (:data:`ANALYSE_DEFAULTS`); stored as a hash, with the
        slope values and the height used, in every Parquet output's provenance.

    Returns
    -------
    sets : DataFrame
        The set table written to `out_sets`.

    Notes
    -----
    A site with no planes still gets every output: empty tables with their columns, a
    stereonet with only the slope overlays and an empty rose (a warning is logged). Where no
    valid wedge height is available (None, NaN or <= 0) the wedge table is empty and a
    warning says so.
    """
    from jointmap.analysis.stereonet import plot_rose, plot_stereonet, save_figure

    t0 = time.perf_counter()
    cfg = analyse_config(config)
    planes = _ensure_plane_columns(read_table(planes_path), planes_path)
    prov = read_provenance(planes_path)
    flags = prov.get("flags", {}) if isinstance(prov, dict) else {}
    min_gap = float((flags or {}).get("merge_distance_m", 0.0) or 0.0)
    if len(planes) == 0:
        logger.warning("analyse: %s has no planes; writing empty outputs", planes_path)

    sets = set_table(planes, min_gap_m=min_gap)
    spacing = spacing_table(planes, sets, min_gap_m=min_gap)
    lateral = float(cfg["lateral_limit_deg"])
    slope = dict(
        slope_dip=float(slope_dip),
        slope_dip_direction=float(slope_dip_direction),
        friction_angle=float(friction_angle),
    )
    kin = kinematic_analysis(planes, sets, lateral_limit=lateral, **slope)

    height = cfg["wedge_height_m"] if cfg["wedge_height_m"] is not None else height_m
    height = float("nan") if height is None else float(height)
    if math.isfinite(height) and height > 0:
        wedges = wedge_table(
            sets,
            height_m=height,
            cohesion_kpa=float(cfg["cohesion_kpa"]),
            unit_weight=float(cfg["unit_weight_kn_m3"]),
            water=bool(cfg["water"]),
            critical_only=bool(cfg["wedge_critical_only"]),
            **slope,
        )
    else:
        logger.warning("analyse: no valid wedge height (%s m); wedge table left empty", height)
        wedges = pd.DataFrame()
    wedges = _typed_wedges(wedges)

    run_config = {**cfg, **slope, "height_m": height if math.isfinite(height) else None}
    extra = {
        "min_gap_m": min_gap,
        "n_planes": len(planes),
        "n_sets": len(sets),
        "wedge_height_m": height if math.isfinite(height) else None,
    }
    outputs = (
        (sets, out_sets),
        (spacing, out_spacing),
        (kin, out_kinematics),
        (wedges, out_wedges),
    )
    for table, path in outputs:
        write_table(
            _to_arrow(table),
            path,
            stage="analyse",
            config=run_config,
            inputs=[planes_path],
            wall_time_s=time.perf_counter() - t0,
            extra=extra,
        )

    inter = kin[
        (kin["mode"] == "wedge_sliding")
        & (kin["source"] == "sets")
        & (kin["element_type"] == "intersection")
    ]
    fig = plot_stereonet(
        planes if len(planes) else None,
        sets if len(sets) else None,
        lateral_limit=lateral,
        title=f"Poles (n = {len(planes)}), equal area, lower hemisphere",
        **slope,
    )
    _plot_intersections(fig, inter)
    save_figure(fig, out_stereonet_svg)
    save_figure(fig, out_stereonet_png, dpi=150)
    save_figure(plot_rose(planes), out_rose_svg)
    logger.info(
        "analyse: %d planes -> %d sets, %d kinematic rows, %d wedges (%.1f s)",
        len(planes),
        len(sets),
        len(kin),
        len(wedges),
        time.perf_counter() - t0,
    )
    return sets
