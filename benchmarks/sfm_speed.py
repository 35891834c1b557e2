"""SfM + registration speed: 30 UAV photographs of 2000 x 1500 px on 2 cores (issue 6 target:
sfm + register <= 10 min).

A synthetic site (``--scenario``, ``--n-points``, ``--seed``) and its photographs
(``--n-images`` at ``--size``, rendered by :func:`jointmap.synth.imagery.render_site_images`,
consumer GNSS in ``poses.csv`` and the EXIF tags) are generated once and cached under
``benchmarks/.cache/sfm_speed/`` (git-ignored; the key holds the generator hash). Then, for
each ``--variant`` (``default`` = the sfm / register sections of ``config/config.yaml``, or
``key=value,...`` overrides of the sfm section), the two stages run as the workflow runs them
(:func:`jointmap.sfm.sfm_stage` with ``num_threads = --threads`` and self-calibrated
intrinsics, then :func:`jointmap.register.register_stage` with the poses file, the images'
folder and the truth cameras as checkpoints), in a fresh output folder each time.

Reported per variant: feature extraction / matching / mapping / register wall seconds, the
whole sfm + register wall and process CPU seconds (all threads), registered images, SfM
points, mean reprojection error, camera-centre error after registration (and from GNSS
alone), ICP inlier point-to-plane RMSE. The machine is shared (4 jobs on 2 cores): wall
times are upper bounds; ``CPU / threads`` is what a dedicated 2-core machine would need at
least.

Usage::

    python benchmarks/sfm_speed.py                       # 30 x 2000x1500, default config
    python benchmarks/sfm_speed.py --variant default "max_num_features=4096"

Writes ``benchmarks/results/sfm_speed.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parent
REPO = ROOT.parent
CACHE = ROOT / ".cache" / "sfm_speed"
RESULTS = ROOT / "results"
sys.path.insert(0, str(ROOT))
from _report import publish  # noqa: E402
from segmentation import synth_hash  # noqa: E402  (the generator hash, the cache key)


def _parse_variant(text: str) -> dict:
    if text == "default":
        return {}
    out = {}
    for item in text.split(","):
        k, _, v = item.partition("=")
        out[k.strip()] = yaml.safe_load(v)
    return out


def prepare(scenario: str, n_points: int, seed: int, n_images: int, w: int, h: int) -> Path:
    """Cached site folder with ``images/``, ``poses.csv`` and ``truth/cameras.csv``."""
    from jointmap.synth import generate_site
    from jointmap.synth.imagery import render_site_images

    site = CACHE / f"{scenario}_{n_points}_{seed}_{synth_hash()}"
    if not (site / "truth" / "sets.parquet").exists():
        print(f"generating {site.name} ...", file=sys.stderr, flush=True)
        generate_site(scenario, n_points=n_points, seed=seed, out_dir=site)
    img = site / f"photos_{n_images}_{w}x{h}"
    if not (img / "done").exists():
        print(f"rendering {n_images} images {w}x{h} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        render_site_images(site, img, n_images=n_images, width=w, height=h, seed=seed)
        (img / "done").write_text(f"{time.perf_counter() - t0:.1f} s\n")
    return img


def run_variant(site: Path, img: Path, overrides: dict, threads: int, work: Path) -> dict:
    from jointmap.register import register_stage
    from jointmap.sfm import sfm_stage

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    sfm_cfg = {**cfg["sfm"], **overrides, "num_threads": threads, "seed": cfg.get("seed", 0)}
    reg_cfg = {**cfg["register"], "seed": cfg.get("seed", 0)}
    if work.exists():
        shutil.rmtree(work)
    t0, c0 = time.perf_counter(), time.process_time()
    res = sfm_stage(img / "images", work / "sfm", config=sfm_cfg)
    t1 = time.perf_counter()
    m = register_stage(
        work / "sfm", site / "cloud.las", work / "register", poses_csv=img / "poses.csv",
        image_dir=img / "images", truth_cameras=img / "truth" / "cameras.csv", config=reg_cfg,
    )  # fmt: skip
    t2, c2 = time.perf_counter(), time.process_time()
    s = res.metrics
    return {
        "variant": ",".join(f"{k}={v}" for k, v in overrides.items()) or "default",
        "max_image_size": s.get("max_image_size"),
        "max_num_features": s.get("max_num_features"),
        "matcher": s.get("matcher"),
        "extract_s": s.get("time_extract_s"),
        "match_s": s.get("time_match_s"),
        "map_s": s.get("time_map_s"),
        "sfm_s": t1 - t0,
        "register_s": t2 - t1,
        "total_wall_s": t2 - t0,
        "total_cpu_s": c2 - c0,
        "cpu_per_thread_s": (c2 - c0) / threads,
        "registered": f"{s.get('registered')}/{s.get('n_images')}",
        "n_points": s.get("n_points"),
        "reproj_px": s.get("mean_reproj_error_px"),
        "centre_err_m": m.get("centre_rmse_m"),
        "gnss_centre_err_m": m.get("similarity_centre_rmse_m"),
        "icp_inlier_rmse_mm": 1000 * m.get("point_to_plane_rmse_m", float("nan")),
        "degraded": m.get("degraded"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="limestone_blocky")
    ap.add_argument("--n-points", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n-images", type=int, default=30)
    ap.add_argument("--size", default="2000x1500")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variant", nargs="+", default=["default"],
                    help="'default' or sfm overrides 'key=value,key=value'")  # fmt: skip
    ap.add_argument("--out", type=Path, default=RESULTS / "sfm_speed.md")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    w, h = (int(x) for x in a.size.lower().split("x"))
    gen = synth_hash()
    img = prepare(a.scenario, a.n_points, a.seed, a.n_images, w, h)
    site = img.parent
    rows = []
    for v in a.variant:
        row = run_variant(site, img, _parse_variant(v), a.threads, CACHE / "work")
        rows.append(row)
        print(json.dumps(row, default=str), file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text = "\n".join([
        "# SfM + registration speed (issue 6: 30 images of 2000 x 1500 px, <= 10 min on 2 cores)",
        "",
        f"`python benchmarks/sfm_speed.py {' '.join(argv if argv is not None else sys.argv[1:])}`"
        f" — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, {os.cpu_count()} "
        f"CPUs shared with other jobs (load average {load:.1f} at the end), pycolmap on the CPU "
        f"with {a.threads} threads; site {a.scenario}, {a.n_points} points, seed {a.seed}, "
        f"{a.n_images} images {w}x{h}, consumer GNSS; generator hash {gen}.",
        "",
        "Times in seconds (wall). total_cpu_s: process CPU time of sfm + register (all "
        "threads); cpu_per_thread_s = total_cpu_s / threads is the least wall time on "
        "dedicated cores, total_cpu_s the most (CPU-bound work: no more wall time than CPU "
        "time once nothing else competes for the cores). centre_err_m: camera-centre RMSE "
        "against the truth cameras after "
        "registration (gnss_centre_err_m: the GNSS similarity alone). icp_inlier_rmse_mm: "
        "point-to-plane RMSE over the ICP inlier correspondences (see README, Registration).",
        "",
        df.to_markdown(index=False, floatfmt=".3g"),
        "",
    ])  # fmt: skip
    publish(text, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
