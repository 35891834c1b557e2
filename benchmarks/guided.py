"""Guided vs unguided segmentation (the paper's Table 7) with ROIs back-projected from the
photographs, on synthetic sites up to the paper's 12.8 M points.

For each site (``--sites scenario:n_points``; the default is the partly covered
``limestone_covered`` at 12.8 M points, where a contiguous soil and grass mantle (the
scenario's ``cover`` block, 55 % of the face), a few vegetation tufts and a talus apron hide
much of the face as on real slopes, plus the four scenarios at 300 k points for comparison):

1. the site and 12 UAV photographs (1024 x 768, consumer GNSS, YOLO truth labels from the
   renderer) are generated once and cached under ``benchmarks/.cache/guided/`` (git-ignored;
   ``generator.json`` records the generator hash they came from);
2. the image path runs as the workflow runs it: :func:`jointmap.sfm.sfm_stage` (CPU,
   ``--threads``), :func:`jointmap.register.register_stage` (poses file, truth cameras as
   checkpoints), the photographs' label boxes read as detections (labels mode,
   :func:`jointmap.detect.yolo_labels.read_yolo_labels`) and back-projected through the
   registered cameras with the z-buffer (:func:`jointmap.roi.backproject.rois_from_boxes`);
3. segmentation + parameters (:func:`jointmap.segment.segment_cloud`, the outlier-flagged
   points left out as the segment stage does) in these modes:

   * **unguided** — the whole cloud;
   * **guided, labels** — inside the back-projected ROIs (config from
     :func:`jointmap.segment.stage.guided_config`, as the segment stage uses);
   * **guided, perturbed** — the label boxes with 10 % missed, 10 % false boxes (random
     position, median size) and every box shifted by a random 5 px (N(0, 5 px) per axis),
     then back-projected the same way;
   * **guided, labels / perturbed, true cameras** — the same boxes back-projected through
     the renderer's true cameras (what a perfect registration gives; shown where the
     registration is degraded and the workflow falls back to unguided);
   * optional (``--modes``): **guided, labels, true cameras, same cap** — the ROIs with the unguided
     working-set cap (the behaviour before ``guided_config``: a finer voxel inside the ROIs);
     **guided, 3D truth boxes** — the truth facets' 3D boxes grown by 0.10 m (the previous
     version of this benchmark); **guided, labels / perturbed, view vote 0.5** — the ROIs
     back-projected with ``roi.min_view_share`` 0.5 (a point stays where at least half of the
     cameras that see it box it); **guided, labels / perturbed, boxes only** — without the
     ROI of the points no camera sees (``roi.unseen_roi: false``, the paper's method; the
     default modes include that ROI, as the workflow does); **guided, shipped detector** (and
     **boxes only**) — the boxes of the shipped detector (``resources/detector/jointmap-n.pt``,
     the workflow's ``detect`` config) instead of the label boxes.

Accuracy with :func:`jointmap.evaluate.evaluate_segmentation` (recall, mean IoU, dip and
dip-direction RMSE, spacing error), and recall over the set facets in the photographs' field
of view (:func:`facets_in_view`, true cameras), the part of the slope guidance can reach.
Times: wall and process CPU seconds (all threads) per
stage; the speed-up is unguided / guided segmentation CPU time (the paper's "segmentation +
parameters"; the machine is shared, so CPU time is the steadier figure). ``--profile``
adds the top functions of a cProfile of the unguided and the labels-mode guided
segmentation runs (``labels`` and ``labels_strict``).

Usage::

    python benchmarks/guided.py                          # all default sites (~1 h on 2 cores)
    python benchmarks/guided.py --sites limestone_blocky:300000 --modes unguided labels
    python benchmarks/guided.py --sites limestone_covered:12800000 --profile

Writes ``benchmarks/results/guided.md`` (tables, command, date, machine, generator hash).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import json
import logging
import os
import platform
import pstats
import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent
REPO = ROOT.parent
CACHE = ROOT / ".cache" / "guided"
RESULTS = ROOT / "results"
sys.path.insert(0, str(ROOT))
from _report import publish  # noqa: E402
from segmentation import synth_hash  # noqa: E402  (the generator hash)

DEFAULT_SITES = (
    "limestone_covered:12800000",
    "limestone_covered:300000",
    "limestone_blocky:300000",
    "sandstone_bedded:300000",
    "granite_steep:300000",
)
MODES = ("unguided", "labels", "perturbed", "labels_truth", "perturbed_truth",
         "labels_truth_same_cap", "labels_nogrow", "truth3d", "labels_vote",
         "perturbed_vote", "labels_strict", "perturbed_strict", "detector",
         "detector_strict")  # fmt: skip
MODE_NAMES = {
    "unguided": "unguided",
    "labels": "guided, labels",
    "perturbed": "guided, perturbed",
    "labels_vote": "guided, labels, view vote 0.5",
    "perturbed_vote": "guided, perturbed, view vote 0.5",
    "labels_strict": "guided, labels, boxes only",
    "detector": "guided, shipped detector",
    "detector_strict": "guided, shipped detector, boxes only",
    "perturbed_strict": "guided, perturbed, boxes only",
    "labels_truth": "guided, labels, true cameras",
    "perturbed_truth": "guided, perturbed, true cameras",
    "labels_truth_same_cap": "guided, labels, true cameras, same cap",
    "labels_nogrow": "guided, labels, planes not grown beyond the ROIs",
    "truth3d": "guided, 3D truth boxes",
}
COLS = ["recall", "precision", "mean_iou", "iou_common", "iou_common_unguided", "n_common",
        "dip_rmse_deg",
        "dip_direction_rmse_deg", "spacing_rel_error"]  # fmt: skip


def prepare(scenario: str, n_points: int, seed: int, n_images: int, w: int, h: int) -> Path:
    """Cached site folder: cloud + truth, and ``photos/`` (images, labels, poses, truth)."""
    from jointmap.synth import generate_site
    from jointmap.synth.imagery import render_site_images

    d = CACHE / f"{scenario}_{n_points}_{seed}"
    if not (d / "truth" / "sets.parquet").exists():
        print(f"generating {d.name} ...", file=sys.stderr, flush=True)
        h0 = synth_hash()
        t0 = time.perf_counter()
        generate_site(scenario, n_points=n_points, seed=seed, out_dir=d)
        (d / "generator.json").write_text(
            json.dumps({"synth_hash": h0, "generate_s": time.perf_counter() - t0})
        )
    photos = d / "photos"
    if not (photos / "done").exists():
        print(f"rendering {n_images} photographs of {d.name} ...", file=sys.stderr, flush=True)
        render_site_images(d, photos, n_images=n_images, width=w, height=h, seed=seed)
        (photos / "done").write_text("ok\n")
    return d


def generator_of(d: Path) -> str:
    f = d / "generator.json"
    return json.loads(f.read_text()).get("synth_hash", "?") if f.exists() else "?"


class Site:
    """The cloud without the ingest outliers (as the segment stage sees it) and its truth."""

    def __init__(self, d: Path):
        from jointmap.ingest import flag_outliers, median_spacing
        from jointmap.io.cloud import read_cloud

        self.path = d
        t0 = time.perf_counter()
        xyz = read_cloud(d / "cloud.las").xyz
        fid = pd.read_parquet(d / "truth" / "points.parquet", columns=["facet_id"])
        keep = ~flag_outliers(xyz)
        self.xyz, self.fid = xyz[keep], fid["facet_id"].to_numpy()[keep]
        self.n_input = len(xyz)
        self.spacing = median_spacing(self.xyz)
        self.tf = pd.read_parquet(d / "truth" / "facets.parquet")
        self.ts = pd.read_parquet(d / "truth" / "sets.parquet")
        self.load_s = time.perf_counter() - t0
        self._tree = None
        # the set facets scored (>= 200 points of the outlier-free cloud, in a set)
        n_fac = np.bincount(self.fid[self.fid >= 0])
        tf = self.tf.set_index("facet_id")
        self.set_facets = {
            int(f)
            for f in np.flatnonzero(n_fac >= 200)
            if f in tf.index and tf.loc[f, "set_id"] >= 0
        }

    @property
    def local(self) -> np.ndarray:
        return self.xyz - self.xyz.min(axis=0)

    def segment(
        self, rois=None, *, same_cap: bool = False, grow: bool = True, profile: bool = False
    ) -> dict:
        from jointmap.evaluate.metrics import evaluate_segmentation, match_planes
        from jointmap.segment import segment_cloud
        from jointmap.segment.pipeline import SegmentConfig
        from jointmap.segment.stage import guided_config

        cfg = SegmentConfig()
        n_active = len(self.xyz)
        if rois is not None:
            n_active = int(np.unique(np.concatenate(rois)).size) if rois else 0
            if not same_cap:
                cfg = guided_config(cfg, n_active, len(self.xyz))
            cfg = dataclasses.replace(cfg, roi_grow=grow)
        prof = cProfile.Profile() if profile else None
        t0, c0 = time.perf_counter(), time.process_time()
        if prof:
            prof.enable()
        res = segment_cloud(self.xyz, rois=rois, config=cfg)
        if prof:
            prof.disable()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        m = evaluate_segmentation(self.fid, res.plane_id, self.tf, res.planes, self.ts, res.sets)
        out = {k: m.get(k, np.nan) for k in COLS}
        mt = match_planes(self.fid, res.plane_id)
        out["_matches"] = {
            int(f): float(i)
            for f, i in zip(mt.facet_id, mt.iou, strict=True)
            if int(f) in self.set_facets
        }
        out.update(
            segment_wall_s=wall,
            segment_cpu_s=cpu,
            n_planes=len(res.planes),
            n_rois=len(rois) if rois is not None else 0,
            roi_share=n_active / len(self.xyz),
            n_working=res.flags.get("n_working"),
            voxel_m=res.flags.get("voxel_m"),
        )
        if prof:
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(18)
            out["_profile"] = s.getvalue()
        return out


def image_path(site: Site, work: Path, threads: int, reuse_sfm: bool = False) -> dict:
    """sfm -> register -> label boxes, as the workflow runs them; stage times and metrics."""
    from jointmap.detect.yolo_labels import read_yolo_labels
    from jointmap.io import read_table
    from jointmap.register import register_stage
    from jointmap.roi.stage import cameras_from_table
    from jointmap.sfm import sfm_stage

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    seed = cfg.get("seed", 0)
    photos = site.path / "photos"
    t0, c0 = time.perf_counter(), time.process_time()
    if reuse_sfm and (work / "sfm" / "sparse.laz").exists():
        from jointmap.io import read_provenance
        from jointmap.sfm.colmap import SfmResult

        met = read_provenance(work / "sfm" / "images.parquet")["metrics"]
        s = SfmResult(work / "sfm", work / "sfm" / "model", None, None, None, met, None)
        t0 -= float(met.get("wall_time_s", np.nan))  # the cached run's wall time
        c0 = np.nan  # CPU time of the cached run not recorded
        shutil.rmtree(work / "register", ignore_errors=True)
    else:
        if work.exists():
            shutil.rmtree(work)
        s = sfm_stage(
            photos / "images",
            work / "sfm",
            config={**cfg["sfm"], "num_threads": threads, "seed": seed},
        )
    t1, c1 = time.perf_counter(), time.process_time()
    m = register_stage(
        work / "sfm", site.path / "cloud.las", work / "register",
        poses_csv=photos / "poses.csv", image_dir=photos / "images",
        truth_cameras=photos / "truth" / "cameras.csv",
        config={**cfg["register"], "seed": seed},
    )  # fmt: skip
    t2, c2 = time.perf_counter(), time.process_time()
    cams = cameras_from_table(read_table(work / "register" / "cameras_world.parquet"))
    det = read_yolo_labels(photos / "labels", photos / "images")
    truth_cams = cameras_from_table(pd.read_csv(photos / "truth" / "cameras.csv"))
    return {
        "cams": {} if m.get("degraded") else cams,
        "truth_cams": truth_cams,
        "det": det,
        "roi_cfg": cfg.get("roi", {}),
        "stats": {
            "sfm_wall_s": t1 - t0,
            "sfm_cpu_s": c1 - c0,
            "register_wall_s": t2 - t1,
            "register_cpu_s": c2 - c1,
            "registered": f"{s.metrics.get('registered')}/{s.metrics.get('n_images')}",
            "sfm_points": s.metrics.get("n_points"),
            "centre_err_m": m.get("centre_rmse_m"),
            "icp_inlier_rmse_mm": 1000 * m.get("point_to_plane_rmse_m", np.nan),
            "proj_offset_px": projection_offset_px(site.xyz, cams, truth_cams),
            "register_degraded": bool(m.get("degraded")),
            "degraded_reason": m.get("degraded_reason", ""),
            "n_boxes": len(det),
        },
    }


def projection_offset_px(xyz: np.ndarray, cams, truth_cams, n_max: int = 20_000) -> float:
    """Median over the registered cameras of the median pixel distance between the cloud's
    points projected through the registered and through the true camera (points inside the
    true frame; at most ``n_max`` points): how far the back-projected ROIs sit from where
    they belong. NaN without cameras."""
    from jointmap.roi.project import project_points

    pts = xyz[:: max(1, len(xyz) // n_max)]
    per_cam = []
    for name, cam in cams.items():
        t = truth_cams.get(name)
        if t is None:
            continue
        uv_t, _ = project_points(t, pts)
        uv_r, _ = project_points(cam, pts)
        u, v = uv_t[:, 0], uv_t[:, 1]
        inside = (u >= 0) & (u < t.width) & (v >= 0) & (v < t.height) & np.isfinite(uv_r[:, 0])
        if inside.any():
            per_cam.append(float(np.median(np.linalg.norm(uv_r[inside] - uv_t[inside], axis=1))))
    return float(np.median(per_cam)) if per_cam else float("nan")


def back_project(site: Site, cams, det: pd.DataFrame, roi_cfg) -> tuple[list, dict]:
    """ROIs (index arrays into ``site.xyz``) from the boxes; roi wall / CPU seconds."""
    from jointmap.roi.backproject import ROI_OPTIONS, rois_from_boxes

    keys = ROI_OPTIONS
    t0, c0 = time.perf_counter(), time.process_time()
    res = rois_from_boxes(
        site.xyz, cams, det, spacing_m=site.spacing, **{k: roi_cfg[k] for k in keys if k in roi_cfg}
    )
    mem = res.members
    rois = []
    if len(mem):
        rid = mem["roi_id"].to_numpy()
        pid = mem["point_id"].to_numpy(np.int64)
        order = np.argsort(rid, kind="stable")
        _, starts = np.unique(rid[order], return_index=True)
        rois = [np.sort(c) for c in np.split(pid[order], starts[1:])]
    t = {"roi_wall_s": time.perf_counter() - t0, "roi_cpu_s": time.process_time() - c0}
    t["boxed_share_of_seen"] = res.coverage.get("boxed_share_of_seen", np.nan)
    return rois, t


def model_detections(site: Site, work: Path, threads: int) -> tuple[pd.DataFrame, dict]:
    """Boxes of the shipped detector on the site's photographs, with the workflow's
    ``detect`` config (:func:`jointmap.detect.stage.detect_model_stage`); wall / CPU s."""
    from jointmap.detect.stage import _set_threads, detect_model_stage

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    _set_threads(threads)
    t0, c0 = time.perf_counter(), time.process_time()
    det = detect_model_stage(
        site.path / "photos" / "images",
        REPO / "resources" / "detector" / "jointmap-n.pt",
        work / "detect" / "detections.parquet",
        cfg.get("detect", {}),
    )
    return det, {
        "detect_wall_s": time.perf_counter() - t0,
        "detect_cpu_s": time.process_time() - c0,
    }


def perturb_detections(det: pd.DataFrame, cams, rng, *, miss=0.1, false=0.1, shift_px=5.0):
    """Missed (``miss``), false (``false`` x the box count, random position, median size)
    and shifted (N(0, shift_px) per axis and box) detections, clipped to the image."""
    keep = det[rng.uniform(size=len(det)) >= miss].copy()
    d = rng.normal(0.0, shift_px, (len(keep), 2))
    keep[["x1", "x2"]] = keep[["x1", "x2"]].to_numpy() + d[:, :1]
    keep[["y1", "y2"]] = keep[["y1", "y2"]].to_numpy() + d[:, 1:]
    bw = float(np.median(det["x2"] - det["x1"]))
    bh = float(np.median(det["y2"] - det["y1"]))
    names = sorted(set(det["image"]) & set(cams))
    rows = []
    for _ in range(int(round(false * len(det)))):
        if not names:
            break
        im = names[int(rng.integers(len(names)))]
        c = cams[im]
        x1 = rng.uniform(0, max(1.0, c.width - bw))
        y1 = rng.uniform(0, max(1.0, c.height - bh))
        rows.append({"image": im, "x1": x1, "y1": y1, "x2": x1 + bw, "y2": y1 + bh,
                     "score": 1.0, "class": 0})  # fmt: skip
    out = pd.concat([keep, pd.DataFrame(rows)], ignore_index=True) if rows else keep
    for im, c in cams.items():
        m = out["image"] == im
        out.loc[m, ["x1", "x2"]] = out.loc[m, ["x1", "x2"]].clip(0, c.width)
        out.loc[m, ["y1", "y2"]] = out.loc[m, ["y1", "y2"]].clip(0, c.height)
    return out[(out["x2"] > out["x1"] + 1) & (out["y2"] > out["y1"] + 1)].reset_index(drop=True)


def truth3d_rois(site: Site, margin: float = 0.10, min_points: int = 200) -> list:
    """The previous benchmark's ROIs: truth facets' axis-aligned 3D boxes + ``margin``."""
    local = site.local
    tree = cKDTree(local)
    ids, counts = np.unique(site.fid[site.fid >= 0], return_counts=True)
    order = np.argsort(site.fid, kind="stable")
    starts = np.searchsorted(site.fid[order], ids)
    out = []
    for s0, n in zip(starts, counts, strict=True):
        if n < min_points:
            continue
        p = local[order[s0 : s0 + n]]
        lo, hi = p.min(axis=0) - margin, p.max(axis=0) + margin
        c, half = (lo + hi) / 2, (hi - lo) / 2
        cand = np.asarray(tree.query_ball_point(c, float(np.linalg.norm(half))), np.int64)
        cand = cand[np.all(np.abs(local[cand] - c) <= half, axis=1)] if len(cand) else cand
        if len(cand) >= 50:
            out.append(np.sort(cand))
    return out


def facets_in_view(fid: np.ndarray, xyz: np.ndarray, cams, *, min_share: float = 0.5):
    """Truth facets with at least ``min_share`` of their points inside the frame of at
    least one camera (field of view only, no occlusion test): the part of the slope the
    photographs can guide. Returns the facet ids (sorted int array)."""
    from jointmap.roi.project import project_points

    seen = np.zeros(len(xyz), bool)
    for cam in cams.values():
        uv, _ = project_points(cam, xyz)  # NaN behind the camera: compares False
        u, v = uv[:, 0], uv[:, 1]
        seen |= (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    ok = fid >= 0
    n_all = np.bincount(fid[ok])
    n_seen = np.bincount(fid[ok & seen], minlength=len(n_all))
    return np.flatnonzero((n_all > 0) & (n_seen >= min_share * n_all))


def run_site(spec: str, a) -> tuple[list[dict], dict, list[str]]:
    scenario, n = spec.split(":")
    d = prepare(scenario, int(n), a.seed, a.n_images, *a.image_size)
    site = Site(d)
    print(f"{spec}: {len(site.xyz)} points, spacing {site.spacing:.4f} m", file=sys.stderr)
    base = {"scenario": scenario, "n_points": int(n), "generator": generator_of(d)}
    rows, profiles = [], []
    work = CACHE / "work" / f"{scenario}_{n}_{a.seed}"  # per site and seed (--reuse-sfm)
    img = image_path(site, work, a.threads, a.reuse_sfm)
    reg = {**base, **img["stats"]}
    print(reg, file=sys.stderr, flush=True)
    cams, det = img["cams"], img["det"]
    # scored set facets in the photographs' field of view (true cameras)
    in_view = set(facets_in_view(site.fid, site.xyz, img["truth_cams"]).tolist())
    view_big = site.set_facets & in_view
    reg["set_facets_in_view"] = f"{len(view_big)}/{len(site.set_facets)}"
    # the points a perfect ROI would hold: those of the scored set facets; guided work
    # scales with the ROI points, so 1 / share bounds the speed-up of any box set
    share = float(np.isin(site.fid, sorted(site.set_facets)).mean())
    reg["set_facet_share"] = round(share, 3)
    reg["speedup_bound"] = round(1.0 / share, 2) if share > 0 else np.nan
    model_det = None
    for mode in a.modes:
        row = {**base, "mode": MODE_NAMES[mode]}
        prof = a.profile and mode in ("unguided", "labels", "labels_strict")
        if mode == "unguided":
            r = site.segment(profile=prof)
        elif mode == "truth3d":
            r = site.segment(truth3d_rois(site))
        else:
            cm = img["truth_cams"] if "truth" in mode else cams
            if not cm:
                row["note"] = "registration degraded: the workflow segments unguided"
                rows.append(row)
                print(row, file=sys.stderr, flush=True)
                continue
            boxes = det
            if mode.startswith("detector"):
                if model_det is None:
                    model_det = model_detections(site, work, a.threads)
                boxes = model_det[0]
                row.update(model_det[1])
            if mode.startswith("perturbed"):
                boxes = perturb_detections(det, cm, np.random.default_rng(a.seed))
            roi_cfg = img["roi_cfg"]
            if mode.endswith("_vote"):  # a point stays where most views that see it box it
                roi_cfg = {**roi_cfg, "min_view_share": 0.5}
            if mode.endswith("_strict"):  # the paper: nothing outside the boxes
                roi_cfg = {**roi_cfg, "unseen_roi": False}
            rois, t = back_project(site, cm, boxes, roi_cfg)
            row.update(t, n_boxes=len(boxes))
            if not rois:
                row["note"] = "no ROI: unguided fallback"
                rois = None
            r = site.segment(
                rois,
                same_cap=mode.endswith("same_cap"),
                grow=not mode.endswith("nogrow"),
                profile=prof,
            )
        if "_profile" in r:
            profiles.append(f"### {spec}, {row['mode']}\n\n```\n{r.pop('_profile')}```\n")
        row.update(r)
        rows.append(row)
        print({k: v for k, v in row.items()}, file=sys.stderr, flush=True)
    unguided = [r for r in rows if r["mode"] == "unguided"]
    for r in rows:
        if unguided and "segment_cpu_s" in r:
            r["seg_speedup_cpu"] = unguided[0]["segment_cpu_s"] / r["segment_cpu_s"]
            r["seg_speedup_wall"] = unguided[0]["segment_wall_s"] / r["segment_wall_s"]
        if "_matches" in r:
            # recall over the set facets the photographs see: where guidance is possible
            hit = view_big & set(r["_matches"])
            r["recall_in_view"] = len(hit) / len(view_big) if view_big else np.nan
        if unguided and "_matches" in r:
            # mean IoU over the set facets that this mode and the unguided run both match
            mu, mr = unguided[0]["_matches"], r["_matches"]
            common = sorted(set(mu) & set(mr))
            r["n_common"] = len(common)
            r["iou_common"] = float(np.mean([mr[f] for f in common])) if common else np.nan
            r["iou_common_unguided"] = float(np.mean([mu[f] for f in common])) if common else np.nan
    for r in rows:
        r.pop("_matches", None)
    return rows, reg, profiles


def _md(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, floatfmt=".3g")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sites", nargs="+", default=list(DEFAULT_SITES),
                    help="scenario:n_points entries")  # fmt: skip
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n-images", type=int, default=12)
    ap.add_argument("--image-size", default="1024x768")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--modes", nargs="+", default=["unguided", "labels", "perturbed"],
                    choices=MODES)  # fmt: skip
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--reuse-sfm", action="store_true",
                    help="reuse a cached sfm/ of the site (its wall time is reported)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=RESULTS / "guided.md")
    a = ap.parse_args(argv)
    a.image_size = tuple(int(x) for x in a.image_size.lower().split("x"))
    logging.basicConfig(level=logging.WARNING)
    t_all = time.perf_counter()
    rows, regs, profiles = [], [], []
    for spec in a.sites:
        r, g, p = run_site(spec, a)
        rows += r
        regs.append(g)
        profiles += p
    A = pd.DataFrame(rows)
    acc = ["scenario", "n_points", "mode", "n_boxes", "roi_share", "boxed_share_of_seen",
           "n_rois", "recall", "recall_in_view",
           *COLS[1:], "n_planes"]  # fmt: skip
    tim = ["scenario", "n_points", "mode", "detect_wall_s", "detect_cpu_s", "roi_wall_s",
           "roi_cpu_s", "segment_wall_s",
           "segment_cpu_s", "seg_speedup_cpu", "seg_speedup_wall", "n_working",
           "voxel_m"]  # fmt: skip
    acc = [c for c in acc if c in A]
    tim = [c for c in tim if c in A]
    cmd = " ".join(argv if argv is not None else sys.argv[1:])
    load = os.getloadavg()[0]
    parts = [
        "# Guided vs unguided segmentation (Table 7-like), ROIs back-projected from photographs",
        "",
        f"`python benchmarks/guided.py {cmd}` — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, "
        f"{platform.machine()}, {os.cpu_count()} CPUs shared with other jobs (load average "
        f"{load:.1f} at the end), {time.perf_counter() - t_all:.0f} s in all; generator "
        f"hash of each site in the tables (current: {synth_hash()}).",
        "",
        "ROIs: the renderer's label boxes of the photographs (labels mode) back-projected "
        "through the cameras of this run's sfm + register (z-buffer visibility, the roi "
        "config of config.yaml); perturbed: 10 % missed, 10 % false, N(0, 5 px) shift. "
        "Times: segmentation + parameters (segment_cloud), wall and process CPU s (all "
        "threads); seg_speedup = unguided / guided. roi_share: share of the (outlier-free) "
        "cloud inside at least one ROI; n_working / voxel_m: the working set segment_cloud "
        "thinned the active points to. iou_common / iou_common_unguided / n_common: mean IoU "
        "of this mode and of the unguided run over the set facets (>= 200 points) that both "
        "match, and their number "
        "(mean_iou is over each mode's own matches). recall_in_view: recall over the set "
        "facets (>= 200 points) with at least half their points inside the frame of a true "
        "camera (set_facets_in_view of all), the part of the slope photographs can guide. "
        "set_facet_share: share of the cloud's points on those set facets, the points a "
        "perfect ROI would hold; speedup_bound = 1 / set_facet_share, the speed-up of such "
        "ROIs if segmentation work scaled with the ROI points (it scales a little slower). "
        "Guided planes grow beyond the ROIs "
        "(segment.roi_grow) except in the 'not grown' mode. proj_offset_px: median over the "
        "cameras of the median pixel distance between the cloud's points projected through "
        "the registered and the true camera (how far the ROIs sit from where they belong). "
        "boxed_share_of_seen: share of "
        "the points some registered camera sees that lie in a box (roi coverage); "
        "detect_*_s: the shipped detector on the photographs (detector modes).",
        "",
        "## Image path per site (sfm + register, labels)",
        "",
        _md(pd.DataFrame(regs)),
        "",
        "## Accuracy",
        "",
        _md(A[acc]),
        "",
        "## Times",
        "",
        _md(A[tim]),
    ]
    if profiles:
        parts += ["", "## Profiles (cProfile, cumulative)", "", *profiles]
    text = "\n".join(parts) + "\n"
    publish(text, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
