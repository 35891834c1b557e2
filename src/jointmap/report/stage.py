"""The ``report`` stage: one site's results folder -> ``report/report.html``.

The report is a single self-contained HTML file (no network: inline CSS and JavaScript,
inlined SVG, base64 PNG and point data) with the site summary, per-stage timings, the
registration and detection results, the stereonet and rose, the kinematic, wedge, set and
plane tables, an interactive 3D view of the labelled cloud, the evaluation metrics and the
provenance of every Parquet/LAS/LAZ output (with a check that each recorded input still has
the hash it had when the output was made).

Every input is optional: a missing or unreadable file turns its section into a note ("not
run", or the reason), never an error.

Frame: x = East, y = North, z = Up, metres; orientations as dip / dip direction in degrees.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from jointmap import __version__
from jointmap.errors import InputError
from jointmap.io import atomic_output, file_hash, read_provenance, read_table
from jointmap.report import html as H

logger = logging.getLogger(__name__)

__all__ = [
    "STAGES",
    "residual_histogram",
    "VIEWER_MAX_POINTS",
    "orientation_string",
    "read_benchmark",
    "provenance_table",
    "report_stage",
]

#: Pipeline stages in run order, with the file (relative to results/{site}) that shows the
#: stage has run.
STAGES = {
    "ingest": "cloud_stats.parquet",
    "sfm": "sfm/images.parquet",
    "register": "register/metrics.json",
    "detect": "detect/detections.parquet",
    "roi": "roi/rois.parquet",
    "segment": "segment/planes.parquet",
    "analyse": "analyse/sets.parquet",
    "export": "export/planes.csv",
    "report": "report/report.html",
    "evaluate": "evaluate/metrics.json",
}
#: Most points in the 3D view (a deterministic subsample of labels.laz above it).
VIEWER_MAX_POINTS = 60_000
#: Most rows of the plane table in the page (the full table is export/planes.csv).
PLANE_TABLE_MAX_ROWS = 5_000
_PROVENANCE_SUFFIXES = (".parquet", ".laz", ".las")


def orientation_string(dip: float, dip_direction: float) -> str:
    """``"dip/dip direction"`` in whole degrees, dip direction zero-padded: ``"40/120"``.

    The same text labels the set means on the stereonet. NaN gives ``"n/a"``.
    """
    if not (math.isfinite(dip) and math.isfinite(dip_direction)):
        return "n/a"
    return f"{dip:.0f}/{int(round(dip_direction)) % 360:03d}"


def _read_json(path: Path) -> dict:
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    return data if isinstance(data, dict) else {"value": data}


def _flatten(d: Mapping, prefix: str = "") -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out += _flatten(v, key + ".")
        elif isinstance(v, list) and len(v) > 20:
            out.append((key, f"[{len(v)} values]"))
        else:
            out.append((key, v))
    return out


def _figure_svg(fig) -> str:
    from jointmap.analysis.stereonet import savefig_reproducible

    buf = io.StringIO()
    savefig_reproducible(fig, buf, format="svg", bbox_inches="tight")
    return buf.getvalue()


# ------------------------------------------------------------------------- benchmarks
def read_benchmark(path: str | os.PathLike) -> dict:
    """Wall time and peak memory from one Snakemake benchmark TSV.

    Parameters
    ----------
    path : path-like
        ``benchmarks/{site}/{stage}.tsv`` (columns s, h:m:s, max_rss, max_vms, max_uss,
        max_pss, io_in, io_out, mean_load, cpu_time; one row per repeat).

    Returns
    -------
    dict
        ``wall_s`` (mean over repeats), ``max_rss_mb`` (maximum), ``cpu_time_s`` (mean),
        ``repeats``; NaN where a column is absent or "-".
    """
    df = pd.read_csv(path, sep="\t", na_values=["-", "NA", ""])

    def col(name: str, how: str) -> float:
        if name not in df.columns or len(df) == 0:
            return float("nan")
        v = pd.to_numeric(df[name], errors="coerce")
        return float(getattr(v, how)()) if v.notna().any() else float("nan")

    return {
        "wall_s": col("s", "mean"),
        "max_rss_mb": col("max_rss", "max"),
        "cpu_time_s": col("cpu_time", "mean"),
        "repeats": len(df),
    }


# ------------------------------------------------------------------------- provenance
class _HashCache:
    """SHA-256 of input files, each computed once per report."""

    def __init__(self) -> None:
        self._cache: dict[Path, str | None] = {}

    def __call__(self, path: Path) -> str | None:
        if path not in self._cache:
            try:
                self._cache[path] = file_hash(path)
            except Exception as exc:  # unreadable: reported as missing
                logger.warning("report: cannot hash %s (%s)", path, exc)
                self._cache[path] = None
        return self._cache[path]


def _resolve_input(recorded: str, results_dir: Path) -> Path | None:
    """Where a recorded input path is now: as recorded (absolute, or relative to the current
    folder), else relative to each folder above `results_dir` (Snakemake records paths
    relative to its working directory)."""
    p = Path(recorded)
    if p.is_absolute():
        return p if p.exists() else None
    candidates = [Path.cwd() / p] + [a / p for a in results_dir.resolve().parents]
    candidates.insert(1, results_dir.resolve() / p)
    for c in candidates:
        if c.exists():
            return c
    return None


def provenance_table(results_dir: str | os.PathLike) -> pd.DataFrame:
    """Provenance of every Parquet / LAS / LAZ file under `results_dir`.

    Returns
    -------
    DataFrame
        One row per file: file (relative path), stage, version, config_hash (12 hex
        digits), created_utc, wall_time_s, n_inputs, inputs (``path: current|STALE|missing``
        joined with "; "), status ("current", "stale" where any recorded input's hash has
        changed, "input missing", or "no provenance: <reason>").
    """
    root = Path(results_dir)
    files = sorted(
        p
        for p in root.rglob("*")
        if p.is_file()
        and p.suffix.lower() in _PROVENANCE_SUFFIXES
        and not any(part.startswith(".") for part in p.relative_to(root).parts)
    )
    hashes = _HashCache()
    rows = []
    for p in files:
        rel = p.relative_to(root).as_posix()
        try:
            rec = read_provenance(p)
        except Exception as exc:
            rows.append({"file": rel, "status": f"no provenance: {exc}"})
            continue
        inputs = rec.get("inputs") or {}
        states = []
        n_stale = n_missing = 0
        for ipath, recorded in sorted(inputs.items()):
            where = _resolve_input(ipath, root)
            now = hashes(where) if where is not None else None
            if now is None:
                state = "missing"
                n_missing += 1
            elif now == recorded:
                state = "current"
            else:
                state = "STALE"
                n_stale += 1
            states.append(f"{ipath}: {state}")
        status = "stale" if n_stale else ("input missing" if n_missing else "current")
        ch = rec.get("config_hash")
        rows.append(
            {
                "file": rel,
                "stage": rec.get("stage"),
                "version": rec.get("version"),
                "config_hash": ch[:12] if isinstance(ch, str) else None,
                "created_utc": rec.get("created_utc"),
                "wall_time_s": rec.get("wall_time_s"),
                "n_inputs": len(inputs),
                "inputs": "; ".join(states),
                "status": status,
            }
        )
    cols = [
        "file",
        "stage",
        "version",
        "config_hash",
        "created_utc",
        "wall_time_s",
        "n_inputs",
        "inputs",
        "status",
    ]
    return pd.DataFrame(rows, columns=cols)


# ------------------------------------------------------------------------- sections
class _Site:
    """Paths and lazily read tables of one site's results."""

    def __init__(self, results_dir: Path, benchmarks_dir: Path | None) -> None:
        self.root = results_dir
        self.bench = benchmarks_dir
        self._tables: dict[str, pd.DataFrame | None] = {}

    def path(self, rel: str) -> Path:
        return self.root / rel

    def table(self, rel: str) -> pd.DataFrame | None:
        """The Parquet table at `rel`, or None where it is missing or unreadable."""
        if rel not in self._tables:
            p = self.path(rel)
            df = None
            if p.is_file():
                try:
                    df = read_table(p)
                except Exception as exc:
                    logger.warning("report: cannot read %s (%s)", p, exc)
            self._tables[rel] = df
        return self._tables[rel]


def _summary(site: str, s: _Site, site_info: Mapping | None) -> str:
    parts = []
    info = dict(site_info or {})
    if str(info.get("site", site)) == str(site):
        info.pop("site", None)  # the first row already names the site
    keys = [("site", site)]
    labels = {
        "slope_dip": "slope dip (deg)",
        "slope_dip_direction": "slope dip direction (deg)",
        "friction_angle": "friction angle (deg)",
        "mode": "mode",
    }
    for k, label in labels.items():
        if k in info:
            keys.append((label, info.pop(k)))
    if "slope_dip" in (site_info or {}) and "slope_dip_direction" in (site_info or {}):
        try:
            keys.append(
                (
                    "slope face (dip/dip direction)",
                    orientation_string(
                        float(site_info["slope_dip"]), float(site_info["slope_dip_direction"])
                    ),
                )
            )
        except (TypeError, ValueError):
            pass
    keys += [(str(k), v) for k, v in info.items()]
    parts.append("<h3>Site</h3>" + H.kv_table(keys))
    if not site_info:
        parts.append(H.missing("no site information given", "site table"))
    stats = s.table("cloud_stats.parquet")
    parts.append("<h3>Cloud</h3>")
    if stats is None or len(stats) == 0:
        parts.append(H.missing("no cloud_stats.parquet (ingest)"))
    else:
        parts.append(H.kv_table({c: stats[c].iloc[0] for c in stats.columns}))
    return "".join(parts)


def _stage_summary(stage: str, s: _Site) -> str:
    """A few words on what a stage produced."""
    try:
        if stage == "ingest":
            t = s.table("cloud_stats.parquet")
            if t is not None and len(t):
                r = t.iloc[0]
                return f"{int(r.get('n_points', 0))} points, {int(r.get('n_outliers', 0))} outliers"
        elif stage == "sfm":
            t = s.table("sfm/images.parquet")
            return f"{len(t)} images" if t is not None else ""
        elif stage == "register":
            m = _read_json(s.path("register/metrics.json"))
            if m.get("degraded"):
                return f"degraded, the site is segmented unguided: {m.get('degraded_reason', '')}"
            keys = [k for k in m if "rmse" in k.lower()]
            return ", ".join(f"{k} {H.fmt_value(m[k])}" for k in keys[:2])
        elif stage == "detect":
            t = s.table("detect/detections.parquet")
            return f"{len(t)} detections" if t is not None else ""
        elif stage == "roi":
            t = s.table("roi/rois.parquet")
            if t is None:
                return ""
            from jointmap.roi.backproject import UNSEEN_SOURCE

            unseen = t[t["source_boxes"] == UNSEEN_SOURCE] if "source_boxes" in t else t[:0]
            text = f"{len(t)} ROIs"
            if len(unseen):
                n = int(unseen["n_points"].sum())
                text = f"{len(t) - len(unseen)} ROIs from boxes + {n:,} points no camera saw"
            try:
                prov = read_provenance(s.path("roi/rois.parquet"))
            except InputError:  # a table without provenance: the counts above stand
                prov = {}
            if prov.get("fallback"):
                why = prov.get("degraded_reason", "")
                return f"no ROIs, the site is segmented {prov['fallback']}: {why}"
            cov = prov.get("coverage") or {}
            share = cov.get("boxed_share_of_seen")
            if isinstance(share, int | float) and share == share:
                text += f" (the boxes hold {100 * share:.0f} % of what the cameras see)"
            return text
        elif stage == "segment":
            t = s.table("segment/planes.parquet")
            return f"{len(t)} planes" if t is not None else ""
        elif stage == "analyse":
            t = s.table("analyse/sets.parquet")
            return f"{len(t)} sets" if t is not None else ""
        elif stage == "evaluate":
            m = _read_json(s.path("evaluate/metrics.json"))
            return f"{len(_flatten(m))} metrics"
    except Exception as exc:
        return f"unreadable ({exc})"
    return ""


def _stages(s: _Site) -> str:
    bench: dict[str, dict] = {}
    note = ""
    if s.bench is None:
        note = H.missing("no benchmarks folder given", "timings")
    elif not s.bench.is_dir():
        note = H.missing(f"benchmarks folder {s.bench.name} not found", "timings")
    else:
        for p in sorted(s.bench.glob("*.tsv")):
            try:
                bench[p.stem] = read_benchmark(p)
            except Exception as exc:
                logger.warning("report: cannot read benchmark %s (%s)", p, exc)
    names = list(STAGES) + sorted(set(bench) - set(STAGES))
    rows = []
    for stage in names:
        marker = STAGES.get(stage)
        done = marker is not None and s.path(marker).is_file()
        status = "done" if done else ("this report" if stage == "report" else "not run")
        if marker is None:
            status = "benchmark only"
        b = bench.get(stage, {})
        rows.append(
            {
                "stage": stage,
                "status": status,
                "wall_s": b.get("wall_s", float("nan")),
                "max_rss_mb": b.get("max_rss_mb", float("nan")),
                "cpu_time_s": b.get("cpu_time_s", float("nan")),
                "summary": _stage_summary(stage, s) if done else "",
            }
        )
    df = pd.DataFrame(rows)
    total = float(np.nansum(df["wall_s"])) if bench else float("nan")
    foot = (
        f'<p class="note">Benchmarked wall time, all stages: {H.fmt_value(total)} s.</p>'
        if bench
        else ""
    )
    return note + H.table_html(df) + foot


def _register(s: _Site) -> str:
    p = s.path("register/metrics.json")
    if not p.is_file():
        return H.missing("no register/metrics.json (site without images, or not run yet)")
    metrics = _read_json(p)
    parts = ["<h3>Metrics</h3>", H.kv_table(_flatten(metrics))]
    res = s.table("register/residuals.parquet")
    if res is not None and len(res):
        fig = residual_histogram(res, metrics.get("half_spacing_m"))
        if fig is not None:
            parts.append("<h3>Residuals</h3>" + H.inline_svg(_figure_svg(fig), prefix="resid"))
    return "".join(parts)


def residual_histogram(res: pd.DataFrame, half_spacing_m=None):
    """Histogram of the ICP residuals (mm) of the inlier correspondences, or of every row
    where ``res`` has no ``inlier`` column, over ± the 99th percentile of their size (the
    sparse points far off the cloud, metres away, would squeeze the rest into one bar; how
    many lie outside is in the title), with ± ``half_spacing_m`` marked. None where
    ``res`` has no finite residual."""
    from matplotlib.figure import Figure

    num = res.select_dtypes("number")
    cands = [c for c in num.columns if "resid" in c.lower()] or list(num.columns[-1:])
    if not cands:
        return None
    col = "residual_m" if "residual_m" in num.columns else cands[0]
    v = num[col].to_numpy(dtype=np.float64)
    use = np.isfinite(v)
    who = "all"
    if "inlier" in res.columns:
        use &= res["inlier"].to_numpy(dtype=bool)
        who = "inlier"
    v = v[use]
    if not len(v):
        return None
    to_mm = 1000.0 if col.endswith("_m") else 1.0
    v = v * to_mm
    lim = float(np.percentile(np.abs(v), 99.0)) or float(np.abs(v).max()) or 1.0
    shown = np.abs(v) <= lim
    fig = Figure(figsize=(5.0, 3.2))
    ax = fig.add_subplot(111)
    ax.hist(v[shown], bins=40, range=(-lim, lim), color="tab:blue", alpha=0.75)
    if half_spacing_m is not None and np.isfinite(float(half_spacing_m)):
        h = float(half_spacing_m) * to_mm
        for x in (-h, h):
            ax.axvline(x, color="k", ls="--", lw=1)
        ax.plot([], [], "k--", lw=1, label="half the TLS spacing")
        ax.legend(fontsize=7, frameon=False)
    unit = "mm" if to_mm != 1.0 else ""
    ax.set_xlabel(f"{col.removesuffix('_m')} ({unit})" if unit else col)
    ax.set_ylabel("count")
    out = int((~shown).sum())
    ax.set_title(
        f"ICP residuals, {who} points (n = {len(v)}"
        + (f"; {out} beyond ±{lim:.3g} {unit} not shown)" if out else ")"),
        fontsize=9,
    )
    return fig


def _detect(s: _Site) -> str:
    p = s.path("detect/detections.parquet")
    if not p.is_file():
        return H.missing("no detect/detections.parquet (site without images, or not run yet)")
    det = s.table("detect/detections.parquet")
    if det is None:
        return H.missing("detect/detections.parquet could not be read", "unreadable")
    parts = [f"<p>{len(det)} detections.</p>"]
    if len(det) and "image" in det.columns:
        g = det.groupby("image")
        per = pd.DataFrame({"detections": g.size()})
        if "score" in det.columns:
            per["mean_score"] = g["score"].mean()
        parts.append("<h3>Per image</h3>" + H.table_html(per.reset_index(), sortable=True))
    if len(det) and "score" in det.columns:
        from matplotlib.figure import Figure

        v = pd.to_numeric(det["score"], errors="coerce").dropna().to_numpy(float)
        fig = Figure(figsize=(5.0, 3.2))
        ax = fig.add_subplot(111)
        ax.hist(v, bins=20, range=(0.0, 1.0), color="tab:orange", alpha=0.8)
        ax.set_xlabel("score")
        ax.set_ylabel("count")
        ax.set_title("Detection scores")
        parts.append(H.inline_svg(_figure_svg(fig), prefix="score"))
    return "".join(parts)


def _figures(s: _Site) -> str:
    parts = []
    for rel, prefix, title in (
        ("analyse/stereonet.svg", "stereonet", "Stereonet (poles, equal area, lower hemisphere)"),
        ("analyse/rose.svg", "rose", "Strike rose"),
    ):
        p = s.path(rel)
        if p.is_file():
            body = H.inline_svg(p.read_text(encoding="utf-8"), prefix=prefix)
        else:
            body = H.missing(f"no {rel} (analyse)")
        parts.append(f"<div><h3>{H.esc(title)}</h3>{body}</div>")
    out = '<div class="figs">' + "".join(parts) + "</div>"
    png = s.path("analyse/stereonet.png")
    if png.is_file():
        out += (
            "<details><summary>Stereonet as PNG</summary>"
            + H.png_img(png.read_bytes(), alt="stereonet")
            + "</details>"
        )
    return out


def _kinematics(s: _Site) -> str:
    from jointmap.analysis.kinematics import summarize_kinematics

    kin = s.table("analyse/kinematics.parquet")
    if kin is None:
        return H.missing("no analyse/kinematics.parquet (analyse)")
    summ = summarize_kinematics(kin)
    parts = [H.table_html(summ)]
    if len(kin):
        crit = kin[kin["critical"].astype(bool) & (kin["source"] == "sets")]
        parts.append("<h3>Critical set-level elements</h3>")
        if len(crit):
            parts.append(
                H.table_html(
                    crit,
                    columns=["mode", "element_type", "element", "zone", "trend", "plunge"],
                )
            )
        else:
            parts.append("<p>No set mean or set-pair intersection is kinematically critical.</p>")
    return "".join(parts)


def _wedges(s: _Site) -> str:
    w = s.table("analyse/wedges.parquet")
    if w is None:
        return H.missing("no analyse/wedges.parquet (analyse)")
    cols = [
        "set_a",
        "set_b",
        "kinematic_critical",
        "formed",
        "fs",
        "sliding_mode",
        "fs_dry_frictional",
        "intersection_trend_deg",
        "intersection_plunge_deg",
        "weight_kn",
        "volume_m3",
        "wedge_height_m",
        "reason",
    ]
    return H.table_html(w, columns=cols, sortable=True)


def _sets(s: _Site) -> str:
    sets = s.table("analyse/sets.parquet")
    if sets is None:
        return H.missing("no analyse/sets.parquet (analyse)")
    sets = sets.copy()
    if len(sets):
        sets.insert(
            1,
            "orientation (dip/dip dir)",
            [
                orientation_string(float(a), float(b))
                for a, b in zip(sets["dip"], sets["dip_direction"], strict=True)
            ],
        )
    return _set_source(s) + H.table_html(sets, sortable=True)


def _set_source(s: _Site) -> str:
    """One line: whether the sets were found (mixture over the plane poles) or drawn by
    hand (segment.set_windows, listed), from the plane table's provenance."""
    p = s.path("segment/planes.parquet")
    try:
        flags = read_provenance(p).get("flags", {}) if p.is_file() else {}
    except Exception:  # provenance unreadable: the provenance section reports it
        flags = {}
    if flags.get("set_source") == "windows":
        wins = (flags.get("config") or {}).get("set_windows") or []
        desc = "; ".join(
            f"set {i}: {orientation_string(float(w[0]), float(w[1]))} within {float(w[2]):g} deg"
            for i, w in enumerate(wins)
        )
        return f"<p>Sets drawn by hand (segment.set_windows): {H.esc(desc)}.</p>"
    if flags.get("set_source") == "automatic":
        return (
            "<p>Sets found automatically (Fisher mixture over the plane poles, the number of "
            "sets by BIC).</p>"
        )
    return ""


def _planes(s: _Site) -> str:
    planes = s.table("segment/planes.parquet")
    if planes is None:
        return H.missing("no segment/planes.parquet (segment)")
    cols = [
        "plane_id",
        "set_id",
        "roi_id",
        "dip",
        "dip_direction",
        "n_points",
        "rms_m",
        "trace_length_m",
        "area_m2",
        "persistence",
        "roughness_rms_mm",
        "jrc",
        "aperture_mm",
        "centroid_x",
        "centroid_y",
        "centroid_z",
        "flag_small",
        "flag_curved",
        "flag_unset",
    ]
    return (
        '<p class="note">Click a column heading to sort. Full table: export/planes.csv.</p>'
        '<div class="scroll">'
        + H.table_html(
            planes,
            columns=cols,
            sortable=True,
            max_rows=PLANE_TABLE_MAX_ROWS,
            table_id="planes-table",
        )
        + "</div>"
    )


def _viewer(s: _Site) -> str:
    from jointmap.analysis.stereonet import set_colors
    from jointmap.export.stage import read_labels, subsample_indices

    p = s.path("segment/labels.laz")
    if not p.is_file():
        return H.missing("no segment/labels.laz (segment)")
    xyz, _, set_id = read_labels(p)
    if len(xyz) == 0:
        return H.missing("segment/labels.laz holds no points", "empty")
    idx = subsample_indices(len(xyz), VIEWER_MAX_POINTS)
    pts, sid = xyz[idx], set_id[idx].astype(np.int64)
    origin = np.floor(pts.min(axis=0))
    colors = set_colors(np.unique(sid))
    rgb = np.full((len(sid), 3), 140, dtype=np.uint8)
    legend = []
    for k, c in sorted(colors.items()):
        if isinstance(c, str):  # matplotlib grey level, e.g. "0.55"
            c = (float(c),) * 3
        v = tuple(int(round(255 * float(x))) for x in c[:3])
        m = sid == k
        if k >= 0 or m.any():
            rgb[m] = v
            legend.append((f"set {k}" if k >= 0 else "no set", v))
    caption = (
        f"{len(idx)} of {len(xyz)} points (uniform subsample, seed 0), coloured by set; "
        f"coordinates relative to the local origin E {origin[0]:.0f}, N {origin[1]:.0f}, "
        f"Z {origin[2]:.0f} m."
    )
    return H.viewer_html(pts - origin, rgb, caption=caption, legend=legend)


def _evaluation(s: _Site) -> str:
    p = s.path("evaluate/metrics.json")
    if not p.is_file():
        return H.missing("no evaluate/metrics.json (the site has no truth, or not run yet)")
    m = _read_json(p)
    if not isinstance(m, Mapping):
        return H.missing("evaluate/metrics.json is not a JSON object", "unreadable")
    m = dict(m)
    m.pop("jointmap", None)  # provenance: in the Provenance section
    per_set = m.pop("sets", None)
    head = [k for k in EVALUATION_HEADLINE if k in m]
    parts = [
        "<h3>Scores</h3>",
        H.kv_table([(k, m.pop(k)) for k in head]),
    ]
    if isinstance(per_set, list) and per_set and all(isinstance(r, Mapping) for r in per_set):
        parts += ["<h3>Sets against the truth</h3>", H.table_html(pd.DataFrame(per_set))]
    parts += ["<h3>All figures</h3>", H.kv_table(_flatten(m))]
    return "".join(parts)


#: The evaluation figures shown first (issue targets), in this order.
EVALUATION_HEADLINE = (
    "recall",
    "precision",
    "mean_iou",
    "dip_rmse_deg",
    "dip_direction_rmse_deg",
    "spacing_rel_error",
    "trace_length_rel_error",
    "jrc_rmse",
    "aperture_rmse_mm",
    "n_matches",
    "n_truth_facets_counted",
    "n_pred_planes_counted",
)


def _provenance(s: _Site) -> str:
    prov = provenance_table(s.root)
    if len(prov) == 0:
        return H.missing("no Parquet or LAS/LAZ files under the results folder", "none")
    classes = [
        "stale" if st == "stale" else ("missing-input" if st == "input missing" else "")
        for st in prov["status"].fillna("")
    ]
    n_stale = int((prov["status"] == "stale").sum())
    head = (
        f'<p class="bad">{n_stale} output(s) are stale: an input changed after they were made.</p>'
        if n_stale
        else '<p class="ok">Every recorded input still has the hash it had.</p>'
    )
    table = H.table_html(prov, sortable=True, row_classes=classes, table_id="provenance-table")
    return head + table


def _guard(name: str, build: Callable[[], str]) -> str:
    """Run one section builder; an unexpected error becomes a note in that section."""
    try:
        return build()
    except Exception as exc:
        logger.warning("report: section %s failed (%s: %s)", name, type(exc).__name__, exc)
        return H.missing(f"{type(exc).__name__}: {exc}", "could not be built")


def report_stage(
    site: str,
    results_dir: str | os.PathLike,
    out_html: str | os.PathLike,
    *,
    benchmarks_dir: str | os.PathLike | None = None,
    site_info: Mapping | None = None,
) -> Path:
    """Write the self-contained HTML report of one site.

    Parameters
    ----------
    site : str
        Site name (the page title).
    results_dir : path-like
        ``results/{site}``: the outputs of the other stages (all optional).
    out_html : path-like
        ``results/{site}/report/report.html``; written atomically.
    benchmarks_dir : path-like, optional
        ``benchmarks/{site}``: every ``{stage}.tsv`` found there gives that stage's wall time
        and peak memory.
    site_info : Mapping, optional
        The site-table row: slope_dip, slope_dip_direction, friction_angle, mode (and any
        further keys, shown as given).

    Returns
    -------
    Path
        `out_html`.

    Notes
    -----
    Sections: site summary (site_info, cloud_stats.parquet), stages (benchmarks),
    registration (``register/metrics.json``, ``register/residuals.parquet``), detection
    (``detect/detections.parquet``), stereonet and rose (``analyse/*.svg``, inlined),
    kinematics, wedges, sets, planes (sortable), 3D view (``segment/labels.laz``, at most
    :data:`VIEWER_MAX_POINTS` points), evaluation (``evaluate/metrics.json``) and
    provenance. A missing input leaves a "not run" note in its section.
    """
    t0 = time.perf_counter()
    s = _Site(Path(results_dir), None if benchmarks_dir is None else Path(benchmarks_dir))
    if not s.root.is_dir():
        logger.warning("report: results folder %s not found; writing an empty report", s.root)
    builders = [
        ("summary", "Site summary", lambda: _summary(site, s, site_info)),
        ("stages", "Stages and timings", lambda: _stages(s)),
        ("register", "Registration", lambda: _register(s)),
        ("detect", "Detection", lambda: _detect(s)),
        ("stereonet", "Stereonet and rose", lambda: _figures(s)),
        ("kinematics", "Kinematic analysis", lambda: _kinematics(s)),
        ("wedges", "Wedges", lambda: _wedges(s)),
        ("sets", "Discontinuity sets", lambda: _sets(s)),
        ("planes", "Planes", lambda: _planes(s)),
        ("view3d-section", "3D view", lambda: _viewer(s)),
        ("evaluation", "Evaluation", lambda: _evaluation(s)),
        ("provenance", "Provenance", lambda: _provenance(s)),
    ]
    sections = [(a, title, _guard(a, b)) for a, title, b in builders]
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    doc = H.page(
        title=f"jointmap report: {site}",
        subtitle=f"jointmap {__version__}, generated {now}",
        sections=sections,
    )
    out = Path(out_html)
    with atomic_output(out) as tmp:
        tmp.write_text(doc, encoding="utf-8")
    logger.info("report: wrote %s (%.1f kB, %.1f s)", out, len(doc) / 1e3, time.perf_counter() - t0)
    return out
