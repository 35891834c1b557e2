"""Segmentation + parameter accuracy and speed on the project's synthetic sites.

Sites come from :func:`jointmap.synth.generate_site` and are cached under
``benchmarks/_sites/`` (gitignored), keyed by scenario, size, seed and a hash of the
generator's source, so a changed generator regenerates them. Each (site, method) run is a
fresh subprocess (clean timing and peak RSS): read the cloud, flag outliers with
:func:`jointmap.ingest.flag_outliers` and drop them (as the segment stage drops the ingest
flags), segment (+ per-plane and per-set parameters), evaluate against the truth with
:func:`jointmap.evaluate.evaluate_segmentation`. Timed: segmentation + parameters only
(``segment_cloud`` / ``segment_with``), not reading, outlier flagging or evaluation.

Usage::

    python benchmarks/segmentation.py --quick   # 3 scenarios x 1 seed, 300 k points, ours
    python benchmarks/segmentation.py --full    # 3 x 3 at 1 M + baselines + scaling + robustness
    python benchmarks/segmentation.py --scenarios limestone_blocky --seeds 1 2 --n-points 500000

Tables are printed (markdown) and written to ``benchmarks/results/segmentation.md``
(``--quick``: ``segmentation_quick.md``), with the command line, date and machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import platform
import resource
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
SITES = ROOT / "_sites"
RESULTS = ROOT / "results"
SCENARIOS = ("limestone_blocky", "sandstone_bedded", "granite_steep")
BASELINES = ("ransac", "region_growing", "dbscan_ransac", "open3d_patches", "cloudcompare")
TARGETS = {
    "recall": (">=", 0.95),
    "precision": (">=", 0.90),
    "mean_iou": (">=", 0.95),
    "dip_rmse_deg": ("<=", 0.5),
    "dip_direction_rmse_deg": ("<=", 1.0),
    "spacing_rel_error": ("<=", 0.03),
    "trace_length_rel_error": ("<=", 0.05),
    "jrc_rmse": ("<=", 2.0),
    "aperture_rmse_mm": ("<=", 1.0),
}


# ---------------------------------------------------------------------------- sites
# The generator modules that shape the cloud and its truth (image-side modules excluded).
CLOUD_MODULES = (
    "_kernels.py",
    "generate.py",
    "model.py",
    "orient.py",
    "roughness.py",
    "scanner.py",
    "scenarios.py",
    "truth.py",
)
REUSE_ANY = False
USE_CACHE = True


def synth_hash() -> str:
    """Hash of the generator's cloud-side source and scenario files (the cache key)."""
    import jointmap.synth as synth

    h = hashlib.sha256()
    base = Path(synth.__file__).parent
    files = [base / m for m in CLOUD_MODULES] + sorted((base / "scenarios").glob("*.yaml"))
    for f in files:
        if f.exists():
            h.update(f.relative_to(base).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:10]


def site_dir(scenario: str, n_points: int, seed: int) -> Path:
    """Cached site folder; generated when missing (``--reuse-sites``: any generator
    version of the same scenario, size and seed, newest first)."""
    d = SITES / f"{scenario}_{n_points}_{seed}_{synth_hash()}"
    if REUSE_ANY and not (d / "truth" / "sets.parquet").exists():
        old = sorted(
            (
                x
                for x in SITES.glob(f"{scenario}_{n_points}_{seed}_*")
                if (x / "truth" / "sets.parquet").exists()
            ),
            key=lambda x: x.stat().st_mtime,
        )
        if old:
            return old[-1]
    if not (d / "truth" / "sets.parquet").exists():
        from jointmap.synth import generate_site

        t0 = time.perf_counter()
        print(f"generating {d.name} ...", file=sys.stderr, flush=True)
        generate_site(scenario, n_points=n_points, seed=seed, out_dir=d)
        print(f"  {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return d


# ------------------------------------------------------------------- scanner artefacts
def quantize(xyz: np.ndarray, step_m: float) -> np.ndarray:
    """Coordinates rounded to a grid of ``step_m`` (a LAS file written with that scale:
    0.01 m is common), on the absolute (UTM) values as the file stores them."""
    return np.round(np.asarray(xyz, float) / step_m) * step_m


def second_scan_misregistered(
    xyz: np.ndarray, shift_m: float, turn_deg: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Every point drawn with probability 1/2 (a second, interleaved scan of the same face)
    moved by a rigid misregistration: turned ``turn_deg`` about a random axis through the
    cloud's centroid, then shifted ``shift_m`` along a random direction, so every surface
    is doubled. Returns (moved cloud, mask of the moved points)."""
    xyz = np.asarray(xyz, float)
    moved = rng.uniform(size=len(xyz)) < 0.5
    from scipy.spatial.transform import Rotation

    v, ax = rng.normal(size=3), rng.normal(size=3)
    v, ax = v / np.linalg.norm(v), ax / np.linalg.norm(ax)
    rot = Rotation.from_rotvec(np.radians(turn_deg) * ax).as_matrix()
    c = xyz.mean(axis=0)
    out = xyz.copy()
    out[moved] = (xyz[moved] - c) @ rot.T + c + shift_m * v
    return out, moved


# ---------------------------------------------------------------------------- one run
def _axial_dd_rmse(tf, pp) -> float:
    """Dip-direction RMSE where a near-vertical plane whose upward normal flipped across
    the horizon (dd differs by ~180 deg, dip ~90) is compared as the same axis."""
    dt, dp = tf["dip_direction"].to_numpy(), pp["dip_direction"].to_numpy()
    d = (dp - dt + 180.0) % 360.0 - 180.0
    d2 = (dp - dt) % 180.0
    d2 = np.minimum(d2, 180.0 - d2)
    steep = (tf["dip"].to_numpy() > 75) & (pp["dip"].to_numpy() > 75)
    e = np.where(steep, np.minimum(np.abs(d), d2), d)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


def per_match(mt, facets_matched, planes_matched) -> dict:
    """Per match (``match_planes`` result ``mt``, the truth facets and predicted planes of
    its pairs in order), for the head-to-head table: facet id, IoU, dip and dip-direction
    error (deg), relative trace-length error."""
    from jointmap.evaluate.metrics import orientation_errors_deg

    a, b = facets_matched, planes_matched
    de, dde = orientation_errors_deg(
        b["dip"].to_numpy(float),
        b["dip_direction"].to_numpy(float),
        a["dip"].to_numpy(float),
        a["dip_direction"].to_numpy(float),
    )
    tl = a["trace_length_m"].to_numpy(float)
    return {
        "facet_id": [int(f) for f in mt.facet_id],
        "iou": [float(x) for x in mt.iou],
        "dip_err": [float(x) for x in de],
        "dd_err": [float(x) for x in dde],
        "trace_rel": [float(x) for x in np.abs(b["trace_length_m"].to_numpy() - tl) / tl],
    }


def run_one(spec: dict) -> dict:
    """Segment + evaluate one site with one method (runs inside the worker process)."""
    import pandas as pd

    from jointmap.evaluate.metrics import evaluate_segmentation, match_planes
    from jointmap.ingest import flag_outliers
    from jointmap.io.cloud import read_cloud
    from jointmap.segment.baselines import segment_with

    site = Path(spec["site"])
    xyz = read_cloud(site / "cloud.las").xyz
    tp = pd.read_parquet(site / "truth" / "points.parquet")
    truth_facet = tp["facet_id"].to_numpy()
    rng = np.random.default_rng(spec.get("seed", 0) + 991)
    sel = np.arange(len(xyz))
    if spec.get("thin", 1.0) < 1.0:
        sel = np.sort(rng.choice(len(xyz), int(round(spec["thin"] * len(xyz))), replace=False))
        xyz = xyz[sel]
        truth_facet = truth_facet[sel]
    if spec.get("noise_mm", 0.0) > 0:
        xyz = xyz + rng.normal(0.0, spec["noise_mm"] * 1e-3, xyz.shape)
    if spec.get("quantize_mm", 0.0) > 0:
        xyz = quantize(xyz, spec["quantize_mm"] * 1e-3)
    if spec.get("misregister_mm", 0.0) > 0:
        xyz, _ = second_scan_misregistered(xyz, spec["misregister_mm"] * 1e-3, 0.02, rng)
    keep = ~flag_outliers(xyz)
    t0 = time.perf_counter()
    # rng_offset: the same site segmented with another RANSAC seed (--rng-offsets)
    seg_seed = spec.get("seed", 0) + spec.get("rng_offset", 0)
    res = segment_with(spec["method"], xyz[keep], seed=seg_seed, **spec.get("segment", {}))
    wall = time.perf_counter() - t0
    pid = np.full(len(xyz), -1, np.int64)
    pid[keep] = res.plane_id
    tf = pd.read_parquet(site / "truth" / "facets.parquet")
    ts = pd.read_parquet(site / "truth" / "sets.parquet")
    m = evaluate_segmentation(truth_facet, pid, tf, res.planes, ts, res.sets)
    if spec.get("equal_area_of"):
        # the same physical facet size as at equal_area_of points: the 200-point floor
        # scaled with the density (scaling rows)
        mp = max(200, int(round(200 * len(xyz) / spec["equal_area_of"])))
        me = evaluate_segmentation(truth_facet, pid, tf, res.planes, ts, res.sets, min_points=mp)
        m["equal_area_min_points"] = mp
        m["recall_equal_area"] = me["recall"]
        m["precision_equal_area"] = me["precision"]
    mt = match_planes(truth_facet, pid)
    if len(mt.facet_id):
        a = tf.set_index("facet_id").loc[mt.facet_id]
        b = res.planes.set_index("plane_id").loc[mt.plane_id]
        m["dip_direction_rmse_axial_deg"] = _axial_dd_rmse(a, b)
        m["trace_ratio_median"] = float(
            np.median(b["trace_length_m"].to_numpy() / a["trace_length_m"].to_numpy())
        )
        m["matches"] = per_match(mt, a, b)
    m["wall_s"] = wall
    m["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    m["n_points_run"] = int(keep.sum())
    m["n_sets_truth"] = int(len(ts))
    m["spacing_m"] = res.flags.get("spacing_m")
    return m


def parse_segment_options(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings -> SegmentConfig overrides for our runs (``--segment``)."""
    sys.path.insert(0, str(ROOT))
    from _report import parse_overrides

    from jointmap.segment.pipeline import SegmentConfig

    return parse_overrides(items, SegmentConfig, flag="--segment", none_is_number=True)


def code_hash() -> str:
    """Hash of the segmentation and parameter code (run-cache key)."""
    import jointmap.params as params
    import jointmap.segment as segment

    h = hashlib.sha256()
    for pkg in (segment, params):
        for f in sorted(Path(pkg.__file__).parent.glob("*.py")):
            h.update(f.read_bytes())
    return h.hexdigest()[:10]


def run_sub(spec: dict, timeout: float = 3600) -> dict:
    """``run_one`` in a fresh interpreter (its own peak RSS); results are cached under
    ``_sites/_runs`` by site, run options and code hash (``--no-cache`` to rerun)."""
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
    cache = SITES / "_runs" / f"{Path(spec['site']).name}_{spec['method']}_{key}_{code_hash()}.json"
    if USE_CACHE and cache.exists():
        return json.loads(cache.read_text())
    cmd = [sys.executable, __file__, "--_worker", json.dumps(spec)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        tail = (p.stderr or "").strip().splitlines()[-3:]
        print(f"  FAILED {spec['method']} on {Path(spec['site']).name}: {tail}", file=sys.stderr)
        return {"error": " | ".join(tail), "total_s": time.perf_counter() - t0}
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["total_s"] = time.perf_counter() - t0
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(out, default=float))
    return out


# ---------------------------------------------------------------------------- tables
def _f(v, fmt="{:.3f}") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/m"
    return fmt.format(v)


ACC_COLS = [
    ("recall", "recall", "{:.3f}"),
    ("recall_all", "recall incl. random", "{:.3f}"),
    ("precision", "precision", "{:.3f}"),
    ("mean_iou", "mean IoU", "{:.3f}"),
    ("dip_rmse_deg", "dip RMSE °", "{:.2f}"),
    ("dip_direction_rmse_deg", "dip dir. RMSE °", "{:.2f}"),
    ("dip_direction_rmse_axial_deg", "dip dir. RMSE ° (axial)", "{:.2f}"),
    ("dip_rmse_scanned_deg", "dip RMSE ° (scanned part)", "{:.2f}"),
    ("dip_direction_rmse_scanned_deg", "dip dir. RMSE ° (scanned part)", "{:.2f}"),
    ("spacing_rel_error", "spacing err.", "{:.1%}"),
    ("spacing_rel_error_all", "spacing err. (all instances)", "{:.1%}"),
    ("set_orientation_error_deg", "set orient. err. °", "{:.2f}"),
    ("set_orientation_error_seen_deg", "set orient. err. ° (seen facets)", "{:.2f}"),
    ("trace_length_rel_error", "trace err.", "{:.1%}"),
    ("jrc_rmse", "JRC RMSE", "{:.2f}"),
    ("aperture_rmse_mm", "aperture RMSE mm", "{:.2f}"),
    ("n_matched_sets", "sets found/true", None),
    ("n_matched_exposed_sets", "exposed sets found/exposed", None),
    ("wall_s", "seg+param s", "{:.1f}"),
]


def acc_table(rows: list[tuple[str, str, dict]]) -> str:
    head = ["site", "method"] + [c[1] for c in ACC_COLS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for site, method, m in rows:
        if "error" in m:
            out.append(f"| {site} | {method} | failed: {m['error'][:80]} |")
            continue
        cells = [site, method]
        for key, _, fmt in ACC_COLS:
            if key == "n_matched_sets":
                cells.append(f"{m.get('n_matched_sets', 0)}/{m.get('n_sets_truth', '?')}")
            elif key == "n_matched_exposed_sets":
                cells.append(
                    f"{m.get('n_matched_exposed_sets', '?')}/{m.get('n_truth_sets_exposed', '?')}"
                )
            else:
                cells.append(_f(m.get(key), fmt))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def mean_rows(rows, by_method=True):
    """Mean of each metric over sites, per method."""
    agg: dict[str, list[dict]] = {}
    for _, method, m in rows:
        if "error" not in m:
            agg.setdefault(method, []).append(m)
    out = []
    for method, ms in agg.items():
        avg = {}
        for key, _, _ in ACC_COLS:
            v = [x.get(key) for x in ms]
            v = [x for x in v if isinstance(x, int | float) and np.isfinite(x)]
            avg[key] = float(np.mean(v)) if v else float("nan")
        avg["n_matched_sets"] = f"{np.mean([x.get('n_matched_sets', 0) for x in ms]):.1f}"
        avg["n_sets_truth"] = f"{np.mean([x.get('n_sets_truth', 0) for x in ms]):.1f}"
        for key in ("n_matched_exposed_sets", "n_truth_sets_exposed"):
            v = [x[key] for x in ms if key in x]
            avg[key] = f"{np.mean(v):.1f}" if v else "?"
        out.append((f"mean of {len(ms)}", method, avg))
    return out


MISS_NOTE = (
    "Unmatched set facets of >= 200 points, by what the segmentation did with their points "
    "(`jointmap.evaluate.metrics.missed_facet_reasons`): unlabelled (at least half in no "
    "plane), split (the facet dominates the plane that holds most of it, but IoU < 0.5), "
    "merged with another exposure of its own joint, with another joint's facet, or into a "
    "plane of points of no facet (broken rock, rubble, vegetation)."
)

RNG_NOTE = (
    "Mean over the sites of each run, ours, with the segmentation's RANSAC seed moved by the "
    "offset (same sites, same code): the spread is what a change must beat to be a result."
)

SPREAD_COLS = (
    ("recall", "recall", "{:.3f}"),
    ("precision", "precision", "{:.3f}"),
    ("mean_iou", "mean IoU", "{:.3f}"),
    ("dip_rmse_deg", "dip RMSE °", "{:.2f}"),
    ("dip_direction_rmse_deg", "dip dir. RMSE °", "{:.2f}"),
    ("spacing_rel_error", "spacing err.", "{:.1%}"),
    ("trace_length_rel_error", "trace err.", "{:.1%}"),
)


def miss_table(rows) -> str:
    """Per site (and summed): unmatched set facets by reason, from ``missed_by_reason``."""
    from jointmap.evaluate.metrics import MISS_REASONS

    head = ["site", "counted", "missed", *[r.replace("_", " ") for r in MISS_REASONS]]
    out = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    tot = np.zeros(len(MISS_REASONS) + 2, int)
    for site, _, m in rows:
        why = m.get("missed_by_reason")
        if "error" in m or not why:
            out.append(f"| {site} | n/m |" + " |" * (len(head) - 2))
            continue
        v = [int(m.get("n_truth_facets_counted", 0)), int(sum(why.values()))]
        v += [int(why.get(r, 0)) for r in MISS_REASONS]
        tot += np.array(v)
        out.append(f"| {site} | " + " | ".join(str(x) for x in v) + " |")
    out.append("| all | " + " | ".join(str(x) for x in tot) + " |")
    return "\n".join(out)


def trace_by_iou_table(rows, edges=(0.5, 0.8, 0.9, 0.95, 1.0)) -> str:
    """Relative trace-length error of ours by the IoU of the match (all sites pooled): how
    much of the mean error the partial matches (a facet cut into pieces, merged exposures)
    carry. From the per-match records (``per_match``)."""
    iou, tr = [], []
    for _, _, m in rows:
        mm = m.get("matches") or {}
        iou += list(mm.get("iou", []))
        tr += list(mm.get("trace_rel", []))
    iou, tr = np.asarray(iou, float), np.asarray(tr, float)
    ok = np.isfinite(tr)
    iou, tr = iou[ok], tr[ok]
    if not len(tr):
        return "No match with a trace length on either side."
    out = [
        "| match IoU | matches | share | mean trace err. | share of the summed error |",
        "|---|---:|---:|---:|---:|",
    ]
    total = tr.sum()
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (iou >= lo) & ((iou < hi) if hi < 1.0 else (iou <= hi))
        if not sel.any():
            continue
        out.append(
            f"| {lo:.2f}-{hi:.2f} | {int(sel.sum())} | {sel.mean():.1%} | {tr[sel].mean():.1%} "
            f"| {tr[sel].sum() / total:.0%} |"
        )
    out.append(f"| all | {len(tr)} | 100% | {tr.mean():.1%} | 100% |")
    return "\n".join(out)


def rng_table(by_offset: dict[int, list]) -> str:
    """One mean row per RANSAC-seed offset (ours), then the spread (max - min) and std."""
    head = ["seed offset", *[c[1] for c in SPREAD_COLS]]
    out = ["| " + " | ".join(head) + " |", "|---:|" + "---:|" * len(SPREAD_COLS)]
    vals = []
    for off, rows in sorted(by_offset.items()):
        ours = [r for r in rows if r[1] == "jointmap"]
        avg = next((m for _, meth, m in mean_rows(ours) if meth == "jointmap"), {})
        v = [float(avg.get(k, np.nan)) for k, _, _ in SPREAD_COLS]
        vals.append(v)
        cells = [_f(x, fmt) for x, (_, _, fmt) in zip(v, SPREAD_COLS, strict=True)]
        out.append(f"| +{off} | " + " | ".join(cells) + " |")
    arr = np.array(vals, float)
    for name, stat in (("max - min", np.ptp(arr, axis=0)), ("std", np.std(arr, axis=0, ddof=1))):
        cells = [_f(x, fmt) for x, (_, _, fmt) in zip(stat, SPREAD_COLS, strict=True)]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def head_to_head(rows, peer: str) -> str:
    """Ours against ``peer`` on the facets both match (per site, then pooled): the
    orientation, trace and IoU columns of the main table are over each method's own
    matches, and a method that finds only the large, clean facets scores well there."""
    by_site: dict[str, dict[str, dict]] = {}
    for site, method, m in rows:
        if "error" not in m and "matches" in m and method in ("jointmap", peer):
            by_site.setdefault(site, {})[method] = m["matches"]
    pooled = {k: {"jointmap": [], peer: []} for k in ("iou", "dip_err", "dd_err", "trace_rel")}
    n_common = 0
    for ms in by_site.values():
        if len(ms) < 2:
            continue
        common = sorted(set(ms["jointmap"]["facet_id"]) & set(ms[peer]["facet_id"]))
        n_common += len(common)
        for meth in ("jointmap", peer):
            pos = {f: i for i, f in enumerate(ms[meth]["facet_id"])}
            for k in pooled:
                pooled[k][meth] += [ms[meth][k][pos[f]] for f in common]
    if not n_common:
        return f"No facet matched by both jointmap and {peer}."
    out = [
        f"{n_common} facets matched by both, pooled over {len(by_site)} sites.",
        "",
        "| method | mean IoU | dip RMSE ° | dip dir. RMSE ° | trace err. |",
        "|---|---|---|---|---|",
    ]
    for meth in ("jointmap", peer):
        iou = np.mean(pooled["iou"][meth])
        dip = np.sqrt(np.mean(np.square(pooled["dip_err"][meth])))
        dd = np.sqrt(np.mean(np.square(pooled["dd_err"][meth])))
        tr = np.mean(pooled["trace_rel"][meth])
        out.append(f"| {meth} | {iou:.3f} | {dip:.2f} | {dd:.2f} | {tr:.1%} |")
    return "\n".join(out)


def target_table(avg: dict) -> str:
    out = ["| metric | target | ours (mean) | met |", "|---|---|---|---|"]
    for key, (op, t) in TARGETS.items():
        v = avg.get(key, float("nan"))
        ok = np.isfinite(v) and (v >= t if op == ">=" else v <= t)
        out.append(f"| {key} | {op} {t} | {_f(v, '{:.3f}')} | {'yes' if ok else 'no'} |")
    return "\n".join(out)


NOTES = """## Reading the numbers

* Ours = `segment_with("jointmap")` with `SegmentConfig()` defaults, unguided (whole
  cloud, no ROIs), so it is the paper's "point-cloud-only" mode, not its guided mode.
  Baselines use their own defaults (`jointmap.segment.baselines`).
* Truth (`jointmap.synth.truth`): one joint = one plane (one orientation, waviness,
  curvature and roughness per joint instance; persistence patches only decide presence);
  a facet is one connected exposure of one joint. Random joints (the generator's "break"
  family, `set_id = -1`) are facets: a plane matching one is no false positive; 'recall'
  is over set facets, 'recall incl. random' over all. None of the three scenarios needs
  the break family, so the two recall columns agree here.
* Recall / precision / IoU: truth facets and predicted planes of >= 200 points, greedy
  one-to-one matching at IoU >= 0.5 (`evaluate_segmentation`). Unmatched predicted
  planes of ours (>= 200 points, 9 sites), by the truth of their points: without the
  planarity test 130 of 169 lay on `slope_face_other` rock, the walls of height-field
  steps under overhanging block edges (broken rock with 0.25-3 m relief, fit RMS 1.5-6 cm;
  in sandstone_bedded a spurious set near 31/195), 37 were pieces of a facet matched
  elsewhere or split facets, 2 merged facets. Ours drops a plane whose noise-corrected
  relief RMS exceeds 1.5 % of its extent (`plane_max_relief_ratio`; noise = the cloud's
  measured in-cell scatter) and merges touching pieces of one wavy joint (continuous,
  no kink, union still planar): 17 rock planes, 24 pieces and 2 merged facets remain; most
  remaining pieces are coplanar parts of one facet split by scan shadows (0.2-2 m gaps).
  Since then two more broken-rock tests drop planes: scatter between neighbours 6 x the
  planes' median (`plane_max_scatter_ratio`) and relief about local planes in windows of 6
  working spacings 3 x the planes' median (`plane_max_local_relief_ratio`).
* Dip direction: `evaluate_segmentation` wraps the azimuth difference; a near-vertical
  plane whose fitted upward normal falls on the other side of the horizon than the
  truth's differs by ~180° there although the planes are 1-2° apart. The 'axial' column
  compares such planes as axes; it is the meaningful orientation error.
* Orientation truth: the facet plane is fitted to the noise-free surface over the facet's
  whole exposure on the model raster, occluded parts included, at uniform weight. A curved
  or wavy facet that the scan sees only in part has another best-fit plane where it is
  seen (granite s6: facets of 15-17 m radius 3-4° apart). '(scanned part)' scores the same
  matches against the plane of the noise-free surface at the facet's scanned points
  (`scanned_dip` in `truth/facets.parquet`), which a scan can show; the gap between the
  two columns is the part of the error that no scan of the site can remove.
* Sets: 'sets found/true' counts truth sets matched one-to-one within 20° by a predicted
  set; the truth lists every set of the scenario, also one the scan barely shows.
  'exposed sets found/exposed' counts only truth sets with >= 3 facets of >= 200 points
  (`evaluate_segmentation(min_set_facets=3)`), the sets a cloud can show.
* Spacing: ISRM (1978) normal set spacing on both sides: the mean gap between
  consecutive joints of a set along a scanline parallel to the set mean normal through
  the site's reference point (centroid of the points on discontinuities). 'spacing err.'
  is against the truth over the joints the scan saw (a facet of >= 200 points,
  `seen_joint_spacing_m`); 'spacing err. (all instances)' against every joint instance
  of the set in the model, which no scan-based method can see. Ours groups a set's
  planes into joints by coplanarity (tolerances from each plane's fit RMS and extent,
  `jointmap.params.spacing.normal_set_spacing`). The mean gap is (t_last - t_first) /
  (J - 1), so it is set by the extreme joints and by J: one spurious joint (a wall plane
  in the set) or one missed joint of the few (5-12) seen per set moves it by 10-25 %.
* Set orientation: the angle between each matched set's mean normal and the truth's:
  'set orient. err.' against the truth set table (the generator's Fisher mean over all
  facets of the set, also those of a few points that no scan resolves), '(seen facets)'
  against the Fisher mean of the set's facets of >= 200 points, the joints the spacing
  truth counts too (`evaluate_segmentation`: `set_orientation_error_seen_deg`).
* Trace length: maximum extension of the plane's points on its plane (paper, Table 2) on
  both sides: the truth uses the facet's scanned points (`trace_length_m`; the whole
  exposure on the model raster is `trace_length_model_m`). The remaining error follows
  the segmentation (its correlation with 1 - IoU over matches is ~0.86; median error
  ~2 %, mean pulled up by merged or split exposures).
* JRC: the truth is Z2 of noise-free 10 cm profiles sampled at 1.27 mm. At 1-3 cm point
  spacing and 2-3 mm range noise the asperities that set JRC are not in the cloud, so
  JRC is reported only where the profile step is <= `roughness_max_step_m` (5 mm), with a
  self-affine scale correction (H = 0.7) from that step to 1.27 mm; otherwise n/m.
* Aperture: only where both walls of an open joint are segmented as separate planes
  (walls 5-50 mm apart need point spacings well below the aperture).
"""


# ---------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 scenarios x 1 seed, 300 k, ours")
    ap.add_argument("--full", action="store_true", help="3 x 3 at 1 M + baselines + more")
    ap.add_argument("--scenarios", nargs="+", default=None)
    ap.add_argument("--seeds", nargs="+", type=int, default=None)
    ap.add_argument("--n-points", type=int, default=None)
    ap.add_argument(
        "--baselines",
        nargs="*",
        default=None,
        help=f"baseline methods to run (bare: all of {', '.join(BASELINES)})",
    )
    ap.add_argument("--scaling", nargs="*", type=int, default=None, help="sizes, points")
    ap.add_argument("--robustness", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--reuse-sites",
        action="store_true",
        help="use a cached site of another generator version when the current one is missing",
    )
    ap.add_argument("--no-cache", action="store_true", help="rerun cached (site, method) runs")
    ap.add_argument(
        "--rng-offsets",
        nargs="+",
        type=int,
        default=[0],
        help="segment every site once per offset added to its RANSAC seed (ours only); the "
        "first offset fills the main tables, all of them the run-to-run spread table",
    )
    ap.add_argument("--segment", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="SegmentConfig overrides for our runs (an experiment, e.g. "
                         "ground_max_dip_deg=0)")  # fmt: skip
    ap.add_argument("--_worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._worker:
        logging.basicConfig(level=logging.WARNING)
        print(json.dumps(run_one(json.loads(a._worker)), default=float))
        return 0
    seg_opts = parse_segment_options(a.segment)
    ours = {"segment": seg_opts} if seg_opts else {}
    global REUSE_ANY, USE_CACHE
    REUSE_ANY = a.reuse_sites
    USE_CACHE = not a.no_cache
    scen = a.scenarios or list(SCENARIOS)
    # named baselines as given; a bare --baselines every one; none given: all with --full
    baselines = a.baselines or (list(BASELINES) if a.baselines == [] or a.full else [])
    if a.full:
        seeds, n = a.seeds or [1, 2, 3], a.n_points or 1_000_000
        scaling = a.scaling or [1_000_000, 4_000_000, 12_800_000]  # bare --scaling too
        robust = True
    else:
        seeds, n = a.seeds or [1], a.n_points or 300_000
        scaling = a.scaling or []
        robust = a.robustness
    unknown = sorted(set(baselines) - set(BASELINES))
    if unknown:
        ap.error(
            f"--baselines: unknown method(s) {', '.join(unknown)}; "
            f"choose from {', '.join(BASELINES)}"
        )
    out_path = a.out or RESULTS / ("segmentation.md" if a.full else "segmentation_quick.md")
    t_start = time.perf_counter()
    md = [
        "# Segmentation benchmark",
        "",
        f"Command: `python benchmarks/{Path(__file__).name} {' '.join(sys.argv[1:])}`  ",
        f"Date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs visible (shared with other "
        f"jobs), Python {platform.python_version()}, numpy {np.__version__}  ",
        f"Sites: `jointmap.synth.generate_site`, generator hash `{synth_hash()}`, "
        f"{n:,} points unless stated; outliers flagged by `flag_outliers` and dropped.",
        "",
        "n/m = not measured (JRC: profile step coarser than `roughness_max_step_m`; aperture:"
        " no open joint with both walls matched). 'dip dir. RMSE (axial)' folds the 180° "
        "flips of near-vertical planes (dip > 75°) whose upward normal crossed the horizon.",
        "",
    ]
    rows = []
    rng_rows: dict[int, list] = {}
    for sc in scen:
        for seed0 in seeds:
            d, seed = None, seed0
            for seed in (seed0, seed0 + 100):
                try:
                    d = site_dir(sc, n, seed)
                    break
                except Exception as exc:  # a generator failure must not lose the others
                    print(f"  generator failed for {sc} seed {seed}: {exc!r}", file=sys.stderr)
                    md.append(f"Note: the generator failed for {sc} seed {seed} ({exc!r}).  ")
            if d is None:
                continue
            for method in ["jointmap", *baselines]:
                print(f"run {method} on {d.name}", file=sys.stderr, flush=True)
                offsets = a.rng_offsets if method == "jointmap" else a.rng_offsets[:1]
                for k, off in enumerate(offsets):
                    spec = {"site": str(d), "method": method, "seed": seed}
                    if method == "jointmap" and seg_opts:
                        spec["segment"] = seg_opts
                    if off:
                        spec["rng_offset"] = off
                    m = run_sub(spec)
                    label = f"{sc} s{seed} [{d.name.rsplit('_', 1)[-1]}]"
                    if k == 0:
                        rows.append((label, method, m))
                    rng_rows.setdefault(off, []).append((label, method, m))
                if "error" not in m:
                    print(
                        f"  recall {m['recall']:.3f} precision {m['precision']:.3f} "
                        f"IoU {m['mean_iou']:.3f} {m['wall_s']:.1f} s",
                        file=sys.stderr,
                        flush=True,
                    )
    our_rows = [r for r in rows if r[1] == "jointmap"]
    md += ["## Accuracy per site (ours)", "", acc_table(our_rows), ""]
    means = mean_rows(rows)
    md += ["## Mean over sites, ours and baselines", "", acc_table(means), ""]
    avg = next((m for _, meth, m in means if meth == "jointmap"), {})
    md += ["## Targets (issue 'Point-cloud core')", "", target_table(avg), ""]
    md += ["## Missed set facets by reason (ours)", "", MISS_NOTE, "", miss_table(our_rows), ""]
    md += ["## Trace-length error by match IoU (ours, all sites)", ""]
    md += [trace_by_iou_table(our_rows), ""]
    if len(a.rng_offsets) > 1:
        md += ["## Run-to-run spread (RANSAC seed)", "", RNG_NOTE, ""]
        md += [rng_table({off: r for off, r in rng_rows.items()}), ""]
    if baselines:
        md += ["## Baselines per site", "", acc_table([r for r in rows if r[1] != "jointmap"])]
        md += [""]
    if "cloudcompare" in baselines:
        md += ["## Head to head with CloudCompare on the facets both match", ""]
        md += [head_to_head(rows, "cloudcompare"), ""]
    if robust:
        rr = []
        sc, seed = scen[0], seeds[0]
        d = site_dir(sc, n, seed)
        import yaml

        sy = yaml.safe_load((d / "site.yaml").read_text()) if (d / "site.yaml").exists() else {}
        from jointmap.synth import SCENARIOS as SC

        spec = SC[sc]
        s0 = spec.sigma0_mm * (1 + spec.range_coeff_per_m * spec.scanners[0].distance_m)
        _ = sy
        for label, extra in (
            ("100 %", {}),
            ("50 % density", {"thin": 0.5}),
            ("25 % density", {"thin": 0.25}),
            ("2x noise", {"noise_mm": float(np.sqrt(3.0) * s0)}),
            ("1 cm quantization", {"quantize_mm": 10.0}),
            ("second scan 10 mm off", {"misregister_mm": 10.0}),
        ):
            m = run_sub({"site": str(d), "method": "jointmap", "seed": seed, **extra, **ours})
            rr.append((f"{sc} s{seed} {label}", "jointmap", m))
        md += [
            "## Robustness",
            "",
            f"2x noise: isotropic Gaussian of {np.sqrt(3) * s0:.1f} mm per axis added, so the "
            f"noise along a surface normal goes from ~{s0:.1f} mm to ~{2 * s0:.1f} mm. "
            "1 cm quantization: coordinates rounded to 10 mm, as in a LAS file of scale "
            "0.01 (`quantize`). Second scan 10 mm off: a random half of the points moved "
            "by a rigid misregistration of 10 mm and 0.02° (`second_scan_misregistered`): "
            "every surface doubled, as where two stations were merged without "
            "fine registration.",
            "",
            acc_table(rr),
            "",
        ]
    if scaling:
        sr = []
        for size in scaling:
            d = site_dir(scen[0], size, seeds[0])
            spec = {"site": str(d), "method": "jointmap", "seed": seeds[0], **ours}
            spec["equal_area_of"] = a.n_points  # also score the base size's facets
            m = run_sub(spec)
            sr.append((size, m))
        lines = [
            "| points | seg+param s | s per M points | peak RSS MB | recall | precision | IoU "
            "| dip RMSE ° | spacing err. | floor at the base size (points) | recall there "
            "| precision there |"
        ]
        lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for size, m in sr:
            if "error" in m:
                lines.append(f"| {size:,} | failed | | | | | | | | | | |")
                continue
            lines.append(
                f"| {size:,} | {m['wall_s']:.1f} | {m['wall_s'] / size * 1e6:.1f} | "
                f"{m['peak_rss_mb']:.0f} | {m['recall']:.3f} | {m['precision']:.3f} | "
                f"{m['mean_iou']:.3f} | {m['dip_rmse_deg']:.2f} | "
                f"{_f(m['spacing_rel_error'], '{:.1%}')} | "
                f"{m.get('equal_area_min_points', '')} | "
                f"{_f(m.get('recall_equal_area', np.nan))} | "
                f"{_f(m.get('precision_equal_area', np.nan))} |"
            )
        md += [
            "## Scaling (ours)",
            "",
            f"Site {scen[0]} seed {seeds[0]}; peak RSS of the worker process (read, outlier "
            "flagging, segmentation, evaluation). Recall and precision count facets and "
            "planes of >= 200 points at every size, so a denser cloud is scored on smaller "
            "facets (200 points cover ~0.9 m2 of face at 300 k, 0.08 m2 at 4 M, 0.03 m2 "
            "at 12.8 M); beyond "
            "`max_working_points` the working set, and so the smallest plane, stays at "
            "about the working density of a 1-2 M-point cloud. The last three columns "
            f"score the facets and planes of the size 200 points cover at {a.n_points:,} "
            "points (the floor scaled with the density), the facets the base-size rows "
            "count.",
            "",
            *lines,
            "",
        ]
    md += [NOTES, f"Total benchmark time {time.perf_counter() - t_start:.0f} s.", ""]
    text = "\n".join(md)
    print(text)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(text)
    print(f"wrote {out_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
