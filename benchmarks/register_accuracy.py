"""Registration accuracy against the image resolution (issue 6 target: ICP point-to-plane
RMSE <= 1.5 x the cloud's range noise).

The test site of ``tests/test_sfm.py`` (limestone_blocky, 120 000 points, seed 2, 8
photographs, consumer GNSS, the true intrinsics held fixed) is rendered at each
``--sizes`` and run through :func:`jointmap.sfm.run_sfm` and
:func:`jointmap.register.register_stage` with the default config. Site, photographs and
SfM models are cached under ``benchmarks/.cache/register_accuracy/`` (git-ignored);
registration always reruns.

Reported per size: ground sampling distance (median over the cameras of depth / fx, m/px),
SfM points and ICP points, the ICP inlier share, the point-to-plane RMSE over the ICP
inlier correspondences (the figure the target is checked on), the robust sigma, Open3D's
inlier_rmse (point-to-point), the RMSE over every SfM point, the share of every point's
|residual| under half the TLS spacing (paper Table 1), camera-centre error. The range noise
is the RMS of the generator's per-point noise on the rock facets (truth ``noise_m``); the
floor is what a TLS point itself scores (a held-out TLS point against the rest of the
cloud, same residual and 3-sigma inlier gate).

Usage::

    python benchmarks/register_accuracy.py --sizes 640x480 1280x960 2560x1920

Writes ``benchmarks/results/register_accuracy.md``.
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent
CACHE = ROOT / ".cache" / "register_accuracy"
RESULTS = ROOT / "results"
sys.path.insert(0, str(ROOT))
from _report import publish  # noqa: E402
from segmentation import synth_hash  # noqa: E402


def noise_and_floor(site: Path) -> tuple[float, float]:
    """(range-noise RMS on facets, 3-sigma inlier RMSE of held-out TLS points) in m."""
    from jointmap.io import read_cloud
    from jointmap.register.icp import TargetSurface, final_inliers, point_to_plane

    pts = pd.read_parquet(site / "truth" / "points.parquet")
    fac = (pts["kind"] == "facet").to_numpy()
    noise = float(np.sqrt(np.mean(pts["noise_m"].to_numpy()[fac] ** 2)))
    xyz = read_cloud(site / "cloud.las").xyz
    xyz = xyz - np.median(xyz, axis=0)
    idx = np.random.default_rng(0).choice(np.flatnonzero(fac), 3000, replace=False)
    rest = np.ones(len(xyz), bool)
    rest[idx] = False
    surf = TargetSurface.build(xyz[rest])
    spacing = np.median(surf.tree.query(xyz[rest][::50], k=2)[0][:, 1])
    r, _, _ = point_to_plane(surf, xyz[idx], 5 * spacing)
    inl, _ = final_inliers(r)
    return noise, float(np.sqrt(np.mean(r[inl] ** 2)))


def main(argv=None) -> int:
    from jointmap.register import register_stage
    from jointmap.sfm import run_sfm
    from jointmap.synth import generate_site
    from jointmap.synth.imagery import render_site_images

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", nargs="+", default=["640x480", "1280x960", "2560x1920"])
    ap.add_argument("--out", type=Path, default=RESULTS / "register_accuracy.md")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    site = CACHE / "site"
    if not (site / "site.yaml").exists():
        generate_site("limestone_blocky", n_points=120_000, seed=2, out_dir=site)
        (CACHE / "generator.txt").write_text(synth_hash() + "\n")
    gen = (
        (CACHE / "generator.txt").read_text().strip() if (CACHE / "generator.txt").exists() else "?"
    )
    noise, floor = noise_and_floor(site)
    rows = []
    for size in a.sizes:
        w, h = (int(x) for x in size.lower().split("x"))
        img, sfm, reg = CACHE / f"img_{w}", CACHE / f"sfm_{w}", CACHE / f"reg_{w}"
        if not (img / "poses.csv").exists():
            render_site_images(site, img, n_images=8, width=w, height=h, seed=2)
        cams = pd.read_csv(img / "truth" / "cameras.csv")
        c = cams.iloc[0]
        if not (sfm / "sparse.laz").exists():
            run_sfm(img / "images", sfm, intrinsics={"fx": c.fx, "cx": c.cx, "cy": c.cy,
                                                     "k1": c.k1})  # fmt: skip
        m = register_stage(
            sfm, site / "cloud.las", reg, poses_csv=img / "poses.csv",
            truth_cameras=img / "truth" / "cameras.csv", config={"register": {"seed": 0}},
        )  # fmt: skip
        res = pd.read_parquet(reg / "residuals.parquet")
        P = res[["x", "y", "z"]].to_numpy()
        C = cams[["x", "y", "z"]].to_numpy()
        depth = float(np.median(np.linalg.norm(P[:, None] - C[None], axis=2).min(axis=1)))
        rows.append({
            "size": f"{w}x{h}",
            "gsd_mm": 1000 * depth / float(c.fx),
            "sfm_points": m["n_sparse_points"],
            "icp_points": m.get("n_icp_points"),
            "inlier_share": m.get("inlier_ratio"),
            "rmse_inliers_mm": 1000 * m["point_to_plane_rmse_m"],
            "rmse_inliers_over_noise": m["point_to_plane_rmse_m"] / noise,
            "sigma_mm": 1000 * m.get("point_to_plane_sigma_m", np.nan),
            "open3d_inlier_rmse_mm": 1000 * m.get("inlier_rmse_p2p_m", np.nan),
            "rmse_all_mm": 1000 * m["point_to_plane_rmse_all_m"],
            "share_below_half_spacing": m["share_below_half_spacing"],
            "centre_err_mm": 1000 * m.get("centre_rmse_m", np.nan),
            "target_met": m["point_to_plane_rmse_m"] <= 1.5 * noise,
        })  # fmt: skip
        print(rows[-1], file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    cmd = " ".join(argv if argv is not None else sys.argv[1:])
    text = "\n".join([
        "# Registration accuracy vs image resolution (issue 6: ICP RMSE <= 1.5 x range noise)",
        "",
        f"`python benchmarks/register_accuracy.py {cmd}`"
        f" — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}; site limestone_blocky, "
        f"120 000 points, seed 2 (generator hash {gen}), 8 photographs, consumer GNSS, true "
        "intrinsics fixed; default register config.",
        "",
        f"Range noise (RMS of the truth noise on the facets): {1000 * noise:.2f} mm, so the "
        f"target is {1500 * noise:.2f} mm. A held-out TLS point scores {1000 * floor:.2f} mm "
        "against the rest of the cloud (the floor any point on the surface reaches with "
        "this residual: the reference point's own noise and the surface between samples).",
        "",
        "rmse_inliers_mm: point-to-plane RMSE over the ICP inlier correspondences (ICP points "
        "whose nearest TLS point is within the final correspondence distance and whose "
        "residual is within 3 robust sigmas) — the figure the target is checked on. "
        "open3d_inlier_rmse_mm: Open3D's inlier_rmse (point-to-point distance) over the same "
        "inliers; rmse_all_mm: every SfM point, no distance cap; share_below_half_spacing: "
        "every SfM point (paper Table 1).",
        "",
        df.to_markdown(index=False, floatfmt=".3g"),
        "",
    ])  # fmt: skip
    publish(text, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
