"""Tiled vs untiled segmentation: wall time, peak RSS and accuracy against cloud size.

Clouds: cached ``limestone_blocky`` synthetic sites (seed 1) in ``benchmarks/_sites``, made
by :func:`jointmap.synth.generate_site` when missing and named, as in
``benchmarks/segmentation.py``, with the generator hash of the code that made them (reused
whatever the current hash; the table names the hash its figures come from). Default sizes:
1.5 M (tiling forced with ``tile_points`` 400 k, see ``--tile-points``), 12.8 M and 50 M
points. 50 M is built from the 12.8 M site, because the generator is slow at such sizes:
copies of the site laid side by side along strike (shifted by the site's along-strike
extent + 1 m), each copy with a fresh 1 mm Gaussian jitter of every coordinate so no point
is duplicated, subsampled to the target count; cached as ``.npy``.

Each run is a fresh subprocess: load the cloud (float64 xyz), reset the kernel's peak-RSS
mark (``/proc/self/clear_refs``), run :func:`jointmap.segment.segment_cloud` (untiled) or
:func:`jointmap.segment.tiling.segment_tiled` (default config unless ``--tile-points``), and
report the segmentation wall time, the resident size before it (cloud in memory) and the
peak during it (``VmHWM``; ``ru_maxrss`` of the whole process as a cross-check). The
irreducible per-point memory of a segmentation is the input (float64 xyz, 24 B per point,
already in 'RSS before') plus its per-point result (``plane_id`` int32, ``set_id`` int16,
``roi_id`` int32, normals 3 x float32: 22 B per point); 'above floor' is the peak minus
both, the part that should not grow with the cloud beyond one tile. Where both modes ran
at one size, the share of untiled planes matched one-to-one by a tiled plane at point
IoU >= 0.9 is reported; sites with truth are scored with
:func:`jointmap.evaluate.evaluate_segmentation`.

Usage::

    python benchmarks/tiling.py                     # 1.5 M (forced tiles), 12.8 M, 50 M
    python benchmarks/tiling.py --sizes 1500000 --rerun

Writes ``benchmarks/results/tiling.md`` (table, command, date, machine, generator hash).
"""

from __future__ import annotations

import argparse
import hashlib
import json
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
RUNS = SITES / "_tiling"
RESULTS = ROOT / "results"
SCENARIO = "limestone_blocky"
BASE_SIZES = (1_500_000, 12_800_000)
BUILT_FROM = 12_800_000
RESULT_BYTES_PER_POINT = 4 + 2 + 4 + 12  # plane_id, set_id, roi_id, normals
CODE = ("pipeline.py", "planes.py", "sets.py", "normals.py")  # + tiling.py for tiled runs


def _proc_kb(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1])
    return float("nan")


def code_hash(mode: str = "tiled") -> str:
    """Hash of the segmentation sources a run of ``mode`` uses (part of the run-cache key)."""
    import jointmap.segment as seg

    h = hashlib.sha256()
    for name in CODE + (("tiling.py",) if mode == "tiled" else ()):
        h.update((Path(seg.__file__).parent / name).read_bytes())
    return h.hexdigest()[:10]


def base_site(n: int) -> Path:
    """Cached site folder of ``n`` points (any generator version, newest first), generated
    when missing (named with the current generator hash)."""
    found = sorted(
        (d for d in SITES.glob(f"{SCENARIO}_{n}_1_*") if (d / "truth" / "sets.parquet").exists()),
        key=lambda d: d.stat().st_mtime,
    )
    if found:
        return found[-1]
    sys.path.insert(0, str(ROOT))
    from segmentation import synth_hash

    from jointmap.synth import generate_site

    d = SITES / f"{SCENARIO}_{n}_1_{synth_hash()}"
    print(f"generating {d.name} ...", file=sys.stderr, flush=True)
    generate_site(SCENARIO, n_points=n, seed=1, out_dir=d)
    return d


def gen_hash(site: Path) -> str:
    return site.name.rsplit("_", 1)[-1]


def cloud_file(n: int) -> tuple[Path, str, Path]:
    """A cached .npy of ``n`` points, how it was made, and the site it comes from."""
    import yaml

    from jointmap.io.cloud import read_cloud

    RUNS.mkdir(parents=True, exist_ok=True)
    if n in BASE_SIZES:
        site = base_site(n)
        out = RUNS / f"cloud_{n}_{gen_hash(site)}.npy"
        how = f"generated site `{site.name}`"
        if not out.exists():
            np.save(out, read_cloud(site / "cloud.las").xyz.astype(np.float64))
        return out, how, site
    site = base_site(BUILT_FROM)
    out = RUNS / f"cloud_{n}_{gen_hash(site)}.npy"
    dd = float(yaml.safe_load((site / "site.yaml").read_text())["slope"]["dip_direction"])
    strike = np.array([np.sin(np.radians(dd - 90.0)), np.cos(np.radians(dd - 90.0)), 0.0])
    n_copies = int(np.ceil(n / BUILT_FROM))
    how = (
        f"{n_copies} copies of `{site.name}` along strike (azimuth {(dd - 90) % 360:.0f}°), "
        "fresh 1 mm jitter per copy, subsampled"
    )
    if not out.exists():
        xyz = read_cloud(site / "cloud.las").xyz.astype(np.float64)
        s = xyz @ strike
        shift = float(s.max() - s.min()) + 1.0
        rng = np.random.default_rng(7)
        big = np.empty((len(xyz) * n_copies, 3))
        for c in range(n_copies):
            blk = big[c * len(xyz) : (c + 1) * len(xyz)]
            blk[:] = xyz + c * shift * strike
            blk += rng.normal(0.0, 0.001, blk.shape)
        del xyz
        keep = np.sort(rng.choice(len(big), n, replace=False))
        tmp = out.with_suffix(".tmp.npy")
        np.save(tmp, big[keep])
        tmp.rename(out)
    return out, how, site


def worker(spec: dict) -> dict:
    import logging

    from jointmap.segment import SegmentConfig, segment_cloud
    from jointmap.segment.tiling import segment_tiled

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(message)s")
    xyz = np.load(spec["cloud"])
    rss_before = _proc_kb("VmRSS")
    try:  # reset the peak mark so VmHWM is the segmentation's peak
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    cfg = SegmentConfig(**spec.get("config", {}))
    t0 = time.perf_counter()
    if spec["mode"] == "tiled":
        res = segment_tiled(xyz, config=cfg)
    else:
        res = segment_cloud(xyz, config=cfg)
    wall = time.perf_counter() - t0
    peak = _proc_kb("VmHWM") / 1024.0
    np.save(spec["labels"], res.plane_id)
    res.planes.to_parquet(spec["labels"].replace(".npy", "_planes.parquet"))
    res.sets.to_parquet(spec["labels"].replace(".npy", "_sets.parquet"))
    return {
        "n_points": len(xyz),
        "wall_s": wall,
        "rss_before_mb": rss_before / 1024.0,
        "peak_mb": peak,
        "peak_reset": reset,
        "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "n_planes": len(res.planes),
        "n_sets": len(res.sets),
        "n_tiles": res.flags.get("n_tiles", 1),
        "voxel_m": res.flags.get("voxel_m"),
        "tile_size_m": res.flags.get("tile_size_m"),
        "tile_overlap_m": res.flags.get("tile_overlap_m"),
        "max_tile_points": res.flags.get("max_tile_points", len(xyz)),
        "status": res.flags.get("status"),
        "points_in_planes": float((res.plane_id >= 0).mean()),
        "label_dtype": str(res.plane_id.dtype),
    }


def run(n: int, mode: str, cloud: Path, config: dict, rerun: bool) -> dict:
    key = hashlib.sha256(
        json.dumps([cloud.name, mode, config, code_hash(mode)], sort_keys=True).encode()
    ).hexdigest()[:12]
    cache = RUNS / f"run_{n}_{mode}_{key}.json"
    labels = RUNS / f"labels_{n}_{mode}_{key}.npy"
    if cache.exists() and not rerun:
        return json.loads(cache.read_text())
    spec = {"cloud": str(cloud), "mode": mode, "labels": str(labels), "config": config}
    print(f"{n:,} points, {mode} {config or ''} ...", file=sys.stderr, flush=True)
    p = subprocess.run(
        [sys.executable, __file__, "--_worker", json.dumps(spec)],
        stdout=subprocess.PIPE,
        text=True,
    )
    if p.returncode != 0:
        return {"error": f"exit {p.returncode}"}
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["labels"] = str(labels)
    cache.write_text(json.dumps(out))
    print(f"  {out['wall_s']:.0f} s, peak {out['peak_mb']:.0f} MB", file=sys.stderr, flush=True)
    return out


def match_share(untiled: dict, tiled: dict) -> float:
    from jointmap.evaluate.metrics import match_planes

    a = np.load(untiled["labels"])
    b = np.load(tiled["labels"])
    m = match_planes(a, b, min_iou=0.9)
    return len(m.facet_id) / max(1, len(np.unique(a[a >= 0])))


def truth_metrics(site: Path, r: dict) -> dict:
    """Recall, precision, mean IoU, dip / dip-direction RMSE of a run against the truth."""
    import pandas as pd

    from jointmap.evaluate.metrics import evaluate_segmentation

    lab = Path(r["labels"])
    pp = lab.with_name(lab.stem + "_planes.parquet")
    tp = pd.read_parquet(site / "truth" / "points.parquet", columns=["facet_id"])
    m = evaluate_segmentation(
        tp["facet_id"].to_numpy(),
        np.load(lab),
        pd.read_parquet(site / "truth" / "facets.parquet"),
        pd.read_parquet(pp),
        pd.read_parquet(site / "truth" / "sets.parquet"),
        pd.read_parquet(lab.with_name(lab.stem + "_sets.parquet")),
    )
    keys = ("recall", "precision", "mean_iou", "dip_rmse_deg", "dip_direction_rmse_deg")
    return {k: m.get(k) for k in keys}


def paired_orientation(site: Path, untiled: dict, tiled: dict) -> dict:
    """Dip and dip-direction RMSE of both runs over the truth facets (>= 200 points) that
    both matched (IoU >= 0.5): a paired comparison that one extra, small match with a large
    error in either run cannot sway."""
    import pandas as pd

    from jointmap.evaluate.metrics import match_planes, orientation_errors_deg

    facet = pd.read_parquet(site / "truth" / "points.parquet", columns=["facet_id"])
    facet = facet["facet_id"].to_numpy()
    tf = pd.read_parquet(site / "truth" / "facets.parquet").set_index("facet_id")
    err = {}
    for name, r in (("untiled", untiled), ("tiled", tiled)):
        lab = Path(r["labels"])
        pl = pd.read_parquet(lab.with_name(lab.stem + "_planes.parquet")).set_index("plane_id")
        m = match_planes(facet, np.load(lab))
        keep = np.array([m.facet_sizes[int(f)] >= 200 for f in m.facet_id], bool)
        fi, pi = m.facet_id[keep], m.plane_id[keep]
        de, dde = orientation_errors_deg(
            pl.loc[pi, "dip"].to_numpy(float),
            pl.loc[pi, "dip_direction"].to_numpy(float),
            tf.loc[fi, "dip"].to_numpy(float),
            tf.loc[fi, "dip_direction"].to_numpy(float),
        )
        err[name] = dict(zip(fi.tolist(), zip(de, dde, strict=True), strict=True))
    common = sorted(set(err["untiled"]) & set(err["tiled"]))
    out = {"n_common": len(common)}
    for name in err:
        e = np.array([err[name][f] for f in common]).reshape(-1, 2)
        out[name] = np.sqrt(np.mean(e**2, axis=0)) if len(e) else np.full(2, np.nan)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[*BASE_SIZES, 50_000_000])
    ap.add_argument("--untiled-max", type=int, default=12_800_000, help="largest untiled run")
    ap.add_argument(
        "--tile-points",
        nargs="*",
        default=["1500000=400000"],
        metavar="SIZE=POINTS",
        help="force tiles of about POINTS points (config tile_points) at SIZE (default: "
        "1500000=400000, so a small site is tiled too; other sizes use the default config)",
    )
    ap.add_argument("--rerun", action="store_true", help="ignore cached run results")
    ap.add_argument("--no-truth", action="store_true", help="skip the metrics against the truth")
    ap.add_argument("--_worker")
    a = ap.parse_args(argv)
    if a._worker:
        print(json.dumps(worker(json.loads(a._worker))))
        return
    forced = {int(k): int(v) for k, v in (s.split("=") for s in a.tile_points)}
    rows, hows, sites = [], {}, {}
    for n in a.sizes:
        cloud, how, site = cloud_file(n)
        hows[n], sites[n] = how, site
        for mode in ("untiled", "tiled"):
            if mode == "untiled" and n > a.untiled_max:
                rows.append((n, mode, {"error": "not run (untiled above --untiled-max)"}))
                continue
            config = {"tile_points": forced[n]} if mode == "tiled" and n in forced else {}
            rows.append((n, mode, run(n, mode, cloud, config, a.rerun)))
        ref = next((r for m, mo, r in rows if m == BUILT_FROM and mo == "tiled"), {})
        if n > BUILT_FROM and ref.get("tile_size_m") and n not in forced:
            # the built cloud again, with the tile edge of the run it was built from: the
            # same tiles, so the peak differs from that run's only by the per-point floor
            edge = round(float(ref["tile_size_m"]), 3)
            label = f"tiled, {BUILT_FROM / 1e6:g} M tile edge"
            rows.append((n, label, run(n, "tiled", cloud, {"tile_size_m": edge}, a.rerun)))
    head = (
        "| points | mode | tiles | tile edge m | largest tile points | voxel m | seg. time s | "
        "s per M points | RSS before MB | peak RSS MB | above floor MB | planes | sets | "
        "in planes | planes matched (IoU ≥ 0.9) | recall | precision | mean IoU | dip RMSE ° "
        "| dip-dir. RMSE ° |"
    )
    lines = [head, "|" + "---|" * 20]
    by = {(n, mode): r for n, mode, r in rows}
    for n, mode, r in rows:
        if "error" in r:
            lines.append(f"| {n:,} | {mode} | {r['error']} |" + " |" * 18)
            continue
        share = ""
        u = by.get((n, "untiled"), {})
        if mode != "untiled" and "labels" in u:
            share = f"{match_share(u, r):.1%}"
        floor = r["rss_before_mb"] + n * RESULT_BYTES_PER_POINT / 2**20
        vox = "" if r.get("voxel_m") is None else f"{r['voxel_m']:.3f}"
        edge = "" if r.get("tile_size_m") is None else f"{r['tile_size_m']:.2f}"
        big = f"{r.get('max_tile_points', n) / 1e6:.2f} M"
        lines.append(
            f"| {n:,} | {mode} | {r['n_tiles']} | {edge} | {big} | {vox} | {r['wall_s']:.1f} | "
            f"{r['wall_s'] / (n / 1e6):.2f} | {r['rss_before_mb']:.0f} | {r['peak_mb']:.0f} | "
            f"{r['peak_mb'] - floor:.0f} | {r['n_planes']} | {r['n_sets']} | "
            f"{r['points_in_planes']:.1%} | {share} |"
        )
        has_truth = n in BASE_SIZES and not a.no_truth
        tm = truth_metrics(sites[n], r) if has_truth else {}
        keys = ("recall", "precision", "mean_iou", "dip_rmse_deg", "dip_direction_rmse_deg")
        lines[-1] += (
            " " + " | ".join("n/m" if tm.get(k) is None else f"{tm[k]:.3f}" for k in keys) + " |"
        )
    paired = [
        "| points | mode | facets matched by both | dip RMSE ° untiled / tiled | "
        "dip-dir. RMSE ° untiled / tiled |",
        "|---|---|---|---|---|",
    ]
    for n, mode, r in rows:
        u = by.get((n, "untiled"), {})
        if mode == "untiled" or "labels" not in u or "labels" not in r or a.no_truth:
            continue
        if n not in BASE_SIZES:
            continue
        po = paired_orientation(sites[n], u, r)
        paired.append(
            f"| {n:,} | {mode} | {po['n_common']} | {po['untiled'][0]:.3f} / "
            f"{po['tiled'][0]:.3f} | {po['untiled'][1]:.3f} / {po['tiled'][1]:.3f} |"
        )
    table = "\n".join(lines)
    if len(paired) > 2:
        table += (
            "\n\nOrientation errors over the truth facets (>= 200 points) matched by both "
            "runs (paired; the RMSE columns above are over each run's own matches, "
            "including facets under 200 points):\n\n" + "\n".join(paired)
        )
    print(table)
    src = "\n".join(f"- {n:,} points: {h}" for n, h in hows.items())
    hashes = sorted({gen_hash(s) for s in sites.values()})
    forced_txt = ", ".join(f"{n:,}: `tile_points` {v:,}" for n, v in forced.items())
    md = (
        "# Tiled segmentation benchmark\n\n"
        f"Command: `python benchmarks/tiling.py {' '.join(argv or sys.argv[1:])}`  \n"
        f"Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC  \n"
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs visible (shared with other "
        f"jobs), Python {platform.python_version()}, numpy {np.__version__}  \n"
        f"Generator hash of the sites: {', '.join(f'`{h}`' for h in hashes)}; segmentation "
        f"code hash `{code_hash()}` (tiled), `{code_hash('untiled')}` (untiled)\n\n"
        f"Clouds (scenario `{SCENARIO}`, seed 1):\n\n{src}\n\n"
        "Each run is a fresh process; time = segmentation + parameters only; 'RSS before' = "
        "resident size with the cloud loaded (float64 xyz: 24 B per point); 'peak RSS' = "
        "VmHWM during segmentation (reset after loading); 'above floor' = peak − RSS before − "
        f"{RESULT_BYTES_PER_POINT} B per point (the per-point result: plane_id int32, set_id "
        "int16, roi_id int32, normals 3 x float32), i.e. what is not per-point by nature. "
        "Tiled: default config (`tile_points` 5 M per tile core, automatic overlap, every "
        f"tile at the whole cloud's working voxel) except {forced_txt or 'none'}; the "
        f"'{BUILT_FROM / 1e6:g} M tile edge' row runs the built cloud with the tile edge of the "
        f"{BUILT_FROM / 1e6:g} M tiled run (`tile_size_m`), so its tiles are those of that "
        "run and only the per-point floor differs. 'largest tile' = most points (core + "
        "overlap) segmented at once. 'planes "
        "matched' = share of untiled planes matched one-to-one by a tiled plane at point "
        "IoU >= 0.9. Recall, precision, mean IoU, dip and dip-direction RMSE: against the "
        "generated site's truth (`jointmap.evaluate.evaluate_segmentation`, IoU >= 0.5, "
        "facets and planes of >= 200 points; n/m for the built cloud, which has no truth "
        "table).\n\n" + table + "\n"
    )
    RESULTS.mkdir(exist_ok=True)
    old = RESULTS / "tiling.md"
    if old.exists() and "\n## Notes" in (text := old.read_text(encoding="utf-8")):
        md += "\n## Notes" + text.split("\n## Notes", 1)[1]  # hand-written, kept
    tmp = RESULTS / "tiling.md.tmp"
    tmp.write_text(md, encoding="utf-8")
    tmp.replace(RESULTS / "tiling.md")


if __name__ == "__main__":
    main()
