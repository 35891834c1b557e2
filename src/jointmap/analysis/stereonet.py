"""Stereonets and rose diagrams of discontinuity orientations (matplotlib + mplstereonet).

Conventions (DESIGN.md): equal-area (Schmidt) net, lower hemisphere; planes as dip / dip
direction in degrees, converted to mplstereonet's right-hand-rule strike = dip direction - 90.
Poles trend dip direction + 180 and plunge 90 - dip. The Agg backend is used throughout
(no display needed); figures are built with :class:`matplotlib.figure.Figure` directly, so
nothing is registered with pyplot.

Artists carry gids (``poles-set-<id>``, ``set-plane-<id>``, ``alpha95-<id>``, ``slope-face``,
``friction-cone``, ``daylight-envelope``, ``lateral-limit``, ``intersections``, ``density``),
which show up as element ids in SVG output.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import mplstereonet  # noqa: E402,F401  (registers the 'equal_area_stereonet' projection)
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from jointmap.analysis.kinematics import apparent_dip  # noqa: E402
from jointmap.io.atomic import atomic_output  # noqa: E402

__all__ = ["plot_stereonet", "plot_rose", "save_figure", "savefig_reproducible", "set_colors"]

logger = logging.getLogger(__name__)

_UNASSIGNED = "0.55"  # grey for set_id -1


def set_colors(set_ids) -> dict:
    """Stable colour per set id (tab10 cycle); -1 (no set) is grey."""
    cmap = matplotlib.colormaps["tab10"]
    out = {}
    for k, sid in enumerate(sorted({int(s) for s in set_ids if int(s) >= 0})):
        out[sid] = cmap(k % 10)
    out[-1] = _UNASSIGNED
    return out


def _finite(df: pd.DataFrame, name: str) -> pd.DataFrame:
    missing = {"dip", "dip_direction"} - set(df.columns)
    if missing:
        raise ValueError(f"{name} lacks columns {sorted(missing)}")
    ok = np.isfinite(df[["dip", "dip_direction"]].to_numpy(dtype=np.float64)).all(axis=1)
    if not ok.all():
        logger.warning("%s: %d rows with NaN orientation not plotted", name, int((~ok).sum()))
    return df[ok]


def _curve(ax, plunge, bearing, *args, **kwargs):
    """Plot a polyline through lines (plunge, bearing), degrees, as one Line2D."""
    lon, lat = mplstereonet.line(np.asarray(plunge, float), np.asarray(bearing, float))
    return ax.plot(np.ravel(lon), np.ravel(lat), *args, **kwargs)


def plot_stereonet(
    planes: pd.DataFrame | None = None,
    sets: pd.DataFrame | None = None,
    *,
    slope_dip: float | None = None,
    slope_dip_direction: float | None = None,
    friction_angle: float | None = None,
    lateral_limit: float = 20.0,
    intersections: pd.DataFrame | None = None,
    contours: bool = True,
    contour_method: str = "exponential_kamb",
    contour_sigma: float = 3.0,
    title: str | None = None,
    figsize: tuple[float, float] = (7.0, 7.0),
) -> Figure:
    """Equal-area lower-hemisphere stereonet of poles, sets and the slope overlays.

    Parameters
    ----------
    planes : DataFrame, optional
        Needs dip, dip_direction; set_id (optional) colours the poles (-1 grey).
    sets : DataFrame, optional
        Needs set_id, dip, dip_direction; alpha95_deg (optional) draws the confidence cone
        around each mean pole. Each mean is drawn as a great circle.
    slope_dip, slope_dip_direction : float, optional
        Slope face (great circle); with `friction_angle` also the friction cone (small circle
        of radius phi about the centre: poles inside have dip < phi), the planar-sliding
        daylight envelope (poles of planes with dip = apparent face dip) and the lateral
        limits (+-`lateral_limit` about the pole trend of the face).
    intersections : DataFrame, optional
        Lines to plot, columns trend, plunge (e.g. wedge intersections), optional element.
    contours : bool
        Fisher-type density contours of the poles (mplstereonet ``density_contourf``; needs
        at least 3 poles).
    contour_method : {"exponential_kamb", "schmidt", "kamb", "linear_kamb"}
        Density estimator; ``exponential_kamb`` is a Fisher distribution kernel (Vollmer 1995).
    contour_sigma : float
        Kernel width in standard deviations (Kamb methods).

    Returns
    -------
    matplotlib.figure.Figure

    References
    ----------
    Vollmer, F. W. (1995). C program for automatic contouring of spherical orientation data
    using a modified Kamb method. Computers & Geosciences 21(1), 31-49.
    """
    fig = Figure(figsize=figsize)
    ax = fig.add_subplot(111, projection="equal_area_stereonet")
    colors = set_colors([])
    n_poles = 0
    if planes is not None and len(planes):
        p = _finite(planes, "planes")
        sid = np.array(p["set_id"], dtype=np.int64) if "set_id" in p else np.full(len(p), -1)
        colors = set_colors(sid)
        strike = np.array(p["dip_direction"], dtype=np.float64) - 90.0  # writable copies:
        dip = np.array(p["dip"], dtype=np.float64)  # mplstereonet edits inputs in place
        if contours and len(p) >= 3:
            cf = ax.density_contourf(
                strike,
                dip,
                measurement="poles",
                method=contour_method,
                sigma=contour_sigma,
                cmap="Greys",
                alpha=0.45,
            )
            cf.set_gid("density")
        for s in sorted(set(sid.tolist())):
            m = sid == s
            (line,) = ax.pole(
                strike[m],
                dip[m],
                "o",
                ms=3.5,
                color=colors.get(int(s), _UNASSIGNED),
                mec="k",
                mew=0.3,
                label=f"set {s} ({int(m.sum())})" if s >= 0 else f"no set ({int(m.sum())})",
            )
            line.set_gid(f"poles-set-{s}")
            n_poles += int(m.sum())
    if sets is not None and len(sets):
        s_df = _finite(sets, "sets")
        if not colors or len(colors) <= 1:
            colors = set_colors(s_df["set_id"])
        for row in s_df.itertuples():
            c = colors.get(int(row.set_id), "k")
            strike = row.dip_direction - 90.0
            (gc,) = ax.plane(strike, row.dip, "-", color=c, lw=1.6)
            gc.set_gid(f"set-plane-{row.set_id}")
            (mp,) = ax.pole(
                strike,
                row.dip,
                "s",
                ms=7,
                color=c,
                mec="k",
                label=f"set {row.set_id} mean {row.dip:.0f}/{row.dip_direction:03.0f}",
            )
            mp.set_gid(f"set-pole-{row.set_id}")
            a95 = getattr(row, "alpha95_deg", np.nan)
            if np.isfinite(a95) and a95 > 0:
                cone = ax.cone(
                    90.0 - row.dip,
                    (row.dip_direction + 180.0) % 360.0,
                    a95,
                    facecolor="none",
                    edgecolor=c,
                    bidirectional=False,
                )
                cone.set_gid(f"alpha95-{row.set_id}")
    if slope_dip is not None and slope_dip_direction is not None:
        (face,) = ax.plane(
            slope_dip_direction - 90.0,
            slope_dip,
            "k--",
            lw=1.8,
            label=f"slope {slope_dip:.0f}/{slope_dip_direction:03.0f}",
        )
        face.set_gid("slope-face")
        if friction_angle is not None:
            cone = ax.cone(
                90.0,
                0.0,
                friction_angle,
                facecolor="none",
                edgecolor="tab:red",
                bidirectional=False,
            )
            cone.set_gid("friction-cone")
            cone.set_label(f"friction circle {friction_angle:.0f}°")
        az = slope_dip_direction + np.linspace(-89.5, 89.5, 181)
        app = apparent_dip(slope_dip, slope_dip_direction, az)
        (env,) = _curve(
            ax, 90.0 - app, (az + 180.0) % 360.0, "-", color="m", lw=1.2, label="daylight envelope"
        )
        env.set_gid("daylight-envelope")
        pole_trend = (slope_dip_direction + 180.0) % 360.0
        for sign in (-1.0, 1.0):
            t = (pole_trend + sign * lateral_limit) % 360.0
            (lat,) = _curve(ax, np.linspace(0.0, 90.0, 10), np.full(10, t), ":", color="m")
            lat.set_gid("lateral-limit")
            if sign > 0:
                lat.set_label(f"lateral limits ±{lateral_limit:g}°")
    if intersections is not None and len(intersections):
        ok = np.isfinite(intersections[["trend", "plunge"]].to_numpy(dtype=np.float64)).all(1)
        it = intersections[ok]
        # mplstereonet's line() returns one Line2D per point: label and tag them all.
        lines = ax.line(
            np.array(it["plunge"], dtype=float),
            np.array(it["trend"], dtype=float),
            "^",
            color="gold",
            ms=6,
            mec="k",
        )
        for i, li in enumerate(lines):
            li.set_gid("intersections")
            li.set_label(f"intersections ({len(it)})" if i == 0 else "_nolegend_")
    # cardinal points on the net's own (aspect-adjusted, square) box: mplstereonet's
    # azimuth ticks sit on a twin polar axes that keeps the unadjusted box, so with the
    # legend beside the net they land off the circle (E far right, W clipped, N on the title)
    ax.set_azimuth_ticks([])
    for label, (x, y, ha, va) in {
        "N": (0.5, 1.01, "center", "bottom"),
        "E": (1.01, 0.5, "left", "center"),
        "S": (0.5, -0.01, "center", "top"),
        "W": (-0.01, 0.5, "right", "center"),
    }.items():
        ax.text(x, y, label, transform=ax.transAxes, ha=ha, va=va, fontsize=11, gid="cardinal")
    ax.grid(True, alpha=0.4)
    if title:
        ax.set_title(title, y=1.06)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, frameon=False)
    fig.subplots_adjust(left=0.06, right=0.72)
    logger.info("stereonet: %d poles, %d sets", n_poles, 0 if sets is None else len(sets))
    return fig


def plot_rose(
    planes: pd.DataFrame,
    *,
    bin_width_deg: float = 10.0,
    weights: str | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (5.5, 5.5),
) -> Figure:
    """Rose diagram of strikes (right-hand rule, strike = dip direction - 90), bidirectional.

    Parameters
    ----------
    planes : DataFrame
        Needs dip_direction (and dip).
    bin_width_deg : float
        Width of the petals, degrees; must divide 180.
    weights : str, optional
        Column to weight the petals by (e.g. "trace_length_m"); counts by default.

    Returns
    -------
    matplotlib.figure.Figure
        Polar axes, North up, clockwise; the bars have gid ``rose``.

    Notes
    -----
    Strikes are axial: each strike s is counted at s and s + 180, so the diagram is
    symmetric.
    """
    if not (
        0 < bin_width_deg <= 90 and abs(180.0 / bin_width_deg - round(180.0 / bin_width_deg)) < 1e-9
    ):
        raise ValueError(f"bin_width_deg must divide 180, got {bin_width_deg}")
    fig = Figure(figsize=figsize)
    ax = fig.add_subplot(111, projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    p = _finite(planes, "planes") if len(planes) else planes
    strike = (
        (p["dip_direction"].to_numpy(dtype=np.float64) - 90.0) % 180.0 if len(p) else np.zeros(0)
    )
    w = np.ones_like(strike) if weights is None else p[weights].to_numpy(dtype=np.float64)
    edges = np.arange(0.0, 360.0 + bin_width_deg / 2, bin_width_deg)
    counts, _ = np.histogram(
        np.concatenate([strike, strike + 180.0]), bins=edges, weights=np.concatenate([w, w])
    )
    bars = ax.bar(
        np.radians(edges[:-1] + bin_width_deg / 2),
        counts,
        width=np.radians(bin_width_deg),
        edgecolor="k",
        color="tab:blue",
        alpha=0.7,
    )
    for bar in bars:
        bar.set_gid("rose")
    ax.set_title(title or f"Strike rose (n = {len(strike)})", y=1.08)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int = 200) -> Path:
    """Write a figure to `path` (format from the suffix: .svg, .png, .pdf) atomically.

    The figure is rendered to a temporary file in the same folder and renamed over `path`
    (:func:`jointmap.io.atomic.atomic_output`), so an interrupted run never leaves a partial
    image.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in ("svg", "png", "pdf"):
        raise ValueError(f"path must end in .svg, .png or .pdf, got {str(path)!r}")
    with atomic_output(path) as tmp:
        savefig_reproducible(fig, tmp, format=fmt, dpi=dpi, bbox_inches="tight")
    logger.info("wrote %s", path)
    return path


#: Salt of the SVG element ids (matplotlib draws a random one per save otherwise).
SVG_HASHSALT = "jointmap"
#: Metadata that would change between runs of the same input (creation dates), per format.
_VOLATILE_METADATA = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}


def savefig_reproducible(fig: Figure, fname, *, format: str, **kwargs) -> None:  # noqa: A002
    """``fig.savefig`` whose SVG/PNG/PDF bytes depend only on the figure, not on the run.

    SVG element ids are drawn from a fixed salt (``svg.hashsalt``, set for this call only
    with :func:`matplotlib.rc_context`) and the creation date is left out, so two runs on
    the same input write identical files (reruns stay byte-identical; checksums and report
    diffs are meaningful). PNG carries no date (only ``Software``, the matplotlib version).
    """
    fmt = format.lower()
    metadata = {**_VOLATILE_METADATA.get(fmt, {}), **(kwargs.pop("metadata", None) or {})}
    with matplotlib.rc_context({"svg.hashsalt": SVG_HASHSALT}):
        fig.savefig(fname, format=fmt, metadata=metadata or None, **kwargs)
