"""Close-range scans: joint roughness (JRC) and aperture against the generator's truth.

At the benchmark sites' 1-3 cm point spacing JRC is not measured (the profile step exceeds
``segment.roughness_max_step_m``, 5 mm) and open joints are narrower than the working voxel,
so the issue's JRC (RMSE <= 2) and aperture (RMSE <= 1 mm) targets need scans taken close to
the rock. This benchmark scales a scenario of :mod:`jointmap.synth` down to such scans
(joint spacings, waviness, rubble and tufts x ``f``; scanners a few metres away; low
range noise; a share of open joints) and runs the segmentation + parameters with the
default config:

- ``face``: a 6 x 5 m face from 6 m, 6 M points (~2 mm spacing), 0.5 mm range noise;
- ``patch``: a 2.4 x 2 m patch from 3 m, 5 M points (~1.1 mm spacing), 0.2 mm noise
  (below the generator's validated bounds, so built with ``dataclasses.replace``).

The generator's facet raster stays at its 3 cm default, where the truth JRC of the facets
lies in their sets' JRC ranges. ``--scale-raster`` scales it by ``f`` too (9 mm face, 3.6 mm
patch): then the truth orientations of small facets are right (at 3 cm, 16 of the 123
facets of patch seed 1 fall back to a nominal 20.000 / 315.0) and the broken rock between
joints is no longer made of 3 cm flat cells as planar as a joint (patch seed 1: recall 0.77
-> 0.83, precision 0.33 -> 0.47, dip RMSE 2.04 -> 0.47 deg), but the truth JRC is not: many
facets of the face-parallel set score 18-20 against its 8-14 range, some 0 (the surface's
candidate search spans 2 raster cells, 7 mm at 3.6 mm, so the truth profiles cross
spurious steps). Results: ``closerange.md`` (3 cm), ``closerange_scaled_raster.md``.

The generator's joints carry self-affine roughness of a target JRC (10 plane waves of
2.5-40 mm wavelength, H = 0.7, :func:`jointmap.synth.roughness.spectral_roughness`); the
truth JRC of a facet is scored on noise-free 1.27 mm profiles at its centre
(:mod:`jointmap.synth.truth`); on these scaled sites a few facets score 0 or 20 (clipped),
outside their set's JRC range, and moving the profiles elsewhere on one facet changes the
truth JRC by 1.1-1.4 (standard deviation), a floor for any whole-plane estimate.
Columns: ``jrc_rmse`` over the matched planes with a
measured JRC and a truth JRC (``n_jrc`` of ``n_jrc_truth``), ``jrc_bias`` (mean of
measured - truth), ``jrc_median_abs`` (median absolute error: the truth has a few facets at
JRC 0 or 20, above), ``jrc_rmse_const`` / ``jrc_median_abs_const`` (what a constant guess
at the truth values' mean would score), and each of these for the config with the
roughness signal-to-noise test off (``roughness_min_snr: 0``, the code before the test)
as ``*_nosnr``. ``aperture_rmse_mm`` over matched planes with both a measured and a truth
aperture (``n_aperture_pairs``; ``n_open_truth``: open-joint walls in the truth).

Usage::

    python benchmarks/closerange.py                      # face + patch, seeds 1 2 3
    python benchmarks/closerange.py --variants patch --seeds 1
    python benchmarks/closerange.py --scale-raster        # results/closerange_scaled_raster.md
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent
SITES = ROOT / "_sites"
RESULTS = ROOT / "results"
sys.path.insert(0, str(ROOT))
from _report import publish  # noqa: E402
from segmentation import synth_hash  # noqa: E402  (the generator hash)

RASTER_M = 0.03  # the generator's facet raster at full scale (see the docstring)
# variant: (base scenario, scale f, height_m, width_m, scanner distance m, noise mm, points)
VARIANTS = {
    "face": ("limestone_blocky", 0.3, 5.0, 6.0, 6.0, 0.5, 6_000_000),
    "patch": ("limestone_blocky", 0.12, 2.0, 2.4, 3.0, 0.2, 5_000_000),
}


def close_scenario(variant: str):
    """The scaled-down scenario of ``variant`` (see the module docstring)."""
    from jointmap.synth.scenarios import ScannerSpec, get_scenario

    base, f, h, w, dist, noise_mm, _ = VARIANTS[variant]
    sc = get_scenario(base)
    sets = tuple(
        dataclasses.replace(
            s,
            spacing_mean_m=max(0.1, s.spacing_mean_m * f),
            waviness_amplitude_m=tuple(a * f for a in s.waviness_amplitude_m),
            waviness_wavelength_m=tuple(max(0.2, a * f) for a in s.waviness_wavelength_m),
            open_share=0.3,
            aperture_mm=(2.0, 10.0),
        )
        for s in sc.sets
    )
    return dataclasses.replace(
        sc,
        name=f"closerange_{variant}",
        height_m=h,
        width_m=w,
        envelope_amplitude_m=sc.envelope_amplitude_m * f,
        envelope_wavelength_m=max(2.0, sc.envelope_wavelength_m * f),
        sets=sets,
        rubble_size_m=(0.03, 0.15),
        rubble_toe_band_m=1.0,
        tuft_radius_m=(0.06, 0.18),
        sigma0_mm=noise_mm,
        range_coeff_per_m=0.0,
        sigma_max_mm=3.0,
        scanners=(
            ScannerSpec(dist, -dist / 4, 1.6, 0.5),
            ScannerSpec(dist, dist / 4, 1.6, 0.5),
        ),
    )


def site(variant: str, seed: int, scale_raster: bool = False) -> Path:
    """Cached site folder of (variant, seed), regenerated when the generator changed."""
    from jointmap.synth import generate_site
    from jointmap.synth.scenarios import SCENARIOS

    sc = close_scenario(variant)
    n = VARIANTS[variant][-1]
    res = RASTER_M * (VARIANTS[variant][1] if scale_raster else 1.0)
    tag = f"_r{1000 * res:.1f}mm" if scale_raster else ""
    d = SITES / f"{sc.name}_{n}_{seed}{tag}_{synth_hash()}"
    if not (d / "truth" / "sets.parquet").exists():
        print(f"generating {d.name} ...", file=sys.stderr, flush=True)
        SCENARIOS[sc.name] = sc  # generate_site looks scenarios up by name
        generate_site(sc.name, n_points=n, seed=seed, out_dir=d, res=res)
    return d


def _jrc_cols(planes: pd.DataFrame, tf: pd.DataFrame, mt, suffix: str = "") -> dict:
    pj = planes.set_index("plane_id").loc[mt.plane_id, "jrc"].to_numpy(float)
    tj = tf.set_index("facet_id").loc[mt.facet_id, "jrc"].to_numpy(float)
    has_t = np.isfinite(tj)
    both = has_t & np.isfinite(pj)
    e = pj[both] - tj[both]
    return {
        f"jrc_rmse{suffix}": float(np.sqrt(np.mean(e**2))) if len(e) else np.nan,
        f"jrc_bias{suffix}": float(np.mean(e)) if len(e) else np.nan,
        f"jrc_median_abs{suffix}": float(np.median(np.abs(e))) if len(e) else np.nan,
        f"n_jrc{suffix}": int(both.sum()),
        "n_jrc_truth": int(has_t.sum()),
        "jrc_rmse_const": float(np.std(tj[has_t])) if has_t.any() else np.nan,
        "jrc_median_abs_const": (
            float(np.median(np.abs(tj[has_t] - np.mean(tj[has_t])))) if has_t.any() else np.nan
        ),
    }


def run(variant: str, seed: int, scale_raster: bool = False) -> dict:
    from jointmap.evaluate.metrics import evaluate_segmentation, match_planes
    from jointmap.ingest import flag_outliers
    from jointmap.io.cloud import read_cloud
    from jointmap.segment import segment_cloud
    from jointmap.segment.pipeline import SegmentConfig

    d = site(variant, seed, scale_raster)
    xyz = read_cloud(d / "cloud.las").xyz
    fid = pd.read_parquet(d / "truth" / "points.parquet", columns=["facet_id"])
    keep = ~flag_outliers(xyz)
    xyz, fid = xyz[keep], fid["facet_id"].to_numpy()[keep]
    tf = pd.read_parquet(d / "truth" / "facets.parquet")
    ts = pd.read_parquet(d / "truth" / "sets.parquet")
    t0 = time.perf_counter()
    res = segment_cloud(xyz)
    wall = time.perf_counter() - t0
    m = evaluate_segmentation(fid, res.plane_id, tf, res.planes, ts, res.sets)
    mt = match_planes(fid, res.plane_id)
    row = {
        "variant": variant,
        "seed": seed,
        "n_points": len(xyz),
        "spacing_mm": 1000 * res.flags["spacing_m"],
        "recall": m["recall"],
        "precision": m["precision"],
        "mean_iou": m["mean_iou"],
        "dip_rmse_deg": m["dip_rmse_deg"],
        **_jrc_cols(res.planes, tf, mt),
        "aperture_rmse_mm": m.get("aperture_rmse_mm", np.nan),
        "n_aperture_pairs": m.get("n_aperture_pairs", 0),
        "n_open_truth": int(np.isfinite(tf["aperture_mm"]).sum()),
        "segment_s": wall,
    }
    # the same segmentation without the roughness signal-to-noise test (JRC only differs)
    cfg0 = SegmentConfig(roughness_min_snr=0.0)
    res0 = segment_cloud(xyz, config=cfg0)
    row.update(_jrc_cols(res0.planes, tf, match_planes(fid, res0.plane_id), "_nosnr"))
    print(json.dumps(row), file=sys.stderr, flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--scale-raster", action="store_true", help="facet raster x f (docstring)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    t_all = time.perf_counter()
    if a.out is None:
        a.out = RESULTS / ("closerange_scaled_raster.md" if a.scale_raster else "closerange.md")
    rows = [run(v, s, a.scale_raster) for v in a.variants for s in a.seeds]
    df = pd.DataFrame(rows)
    num = df.drop(columns=["seed"]).groupby("variant", sort=False).mean(numeric_only=True)
    cmd = " ".join(argv if argv is not None else sys.argv[1:])
    text = "\n".join(
        [
            "# Close-range scans: JRC and aperture",
            "",
            f"`python benchmarks/closerange.py {cmd}` — {datetime.now(UTC):%Y-%m-%d %H:%M} "
            f"UTC, {platform.machine()}, {os.cpu_count()} CPUs (load average "
            f"{os.getloadavg()[0]:.1f} at the end), {time.perf_counter() - t_all:.0f} s; "
            f"generator hash {synth_hash()}. Columns: see the docstring of "
            "`benchmarks/closerange.py`. Targets (issue 'Point-cloud core'): JRC RMSE <= 2, "
            "aperture RMSE <= 1 mm.",
            "",
            "## Per site",
            "",
            df.to_markdown(index=False, floatfmt=".3g"),
            "",
            "## Mean per variant",
            "",
            num.reset_index().to_markdown(index=False, floatfmt=".3g"),
            "",
        ]
    )
    publish(text, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
