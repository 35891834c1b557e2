"""`jointmap <stage> ...`: run any stage on plain files, outside Snakemake.

Every subcommand calls the same library function as the Snakemake rule of that stage. Errors
from bad input or config are printed as one line (``jointmap: error: ...``), exit status 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from jointmap import __version__
from jointmap.errors import ConfigError, JointmapError

logger = logging.getLogger("jointmap.cli")

#: Scenario, size and seed of the demo site (small enough for a laptop in a minute or two).
DEMO_SCENARIO = "limestone_blocky"
DEMO_POINTS = 300_000
DEMO_SEED = 1
DEMO_IMAGES = 12


def _cmd_ingest(args: argparse.Namespace) -> int:
    from jointmap.ingest import ingest_cloud

    cfg = {
        "outlier_k": args.outlier_k,
        "outlier_std_ratio": args.outlier_std_ratio,
        "outlier_keep_surface": args.outlier_keep_surface,
    }
    stats = ingest_cloud(
        args.cloud,
        args.out_cloud,
        args.out_stats,
        outlier_k=args.outlier_k,
        outlier_std_ratio=args.outlier_std_ratio,
        outlier_keep_surface=args.outlier_keep_surface,
        config=cfg,
        threads=args.threads,
    )
    print(json.dumps(_jsonable(stats), indent=2))
    return 0


def _load_section(configfile: str | None, section: str) -> dict:
    from jointmap.config import REPO_ROOT, load_yaml, validate_config

    path = configfile or str(REPO_ROOT / "config" / "config.yaml")
    raw = load_yaml(path) or {}
    raw.setdefault("sites", "unused.tsv")
    raw.setdefault("results", "results")
    return validate_config(raw, source=path)[section]


def _cmd_segment(args: argparse.Namespace) -> int:
    from jointmap.config import site_set_windows
    from jointmap.segment.stage import segment_stage

    seg = _load_section(args.configfile, "segment")
    seg["set_windows"] = site_set_windows(seg, args.site)
    res = segment_stage(
        args.cloud,
        args.out_labels,
        args.out_planes,
        members_path=args.members,
        config=seg,
        slope_dip=args.slope_dip,
        slope_dip_direction=args.slope_dip_direction,
        seed=args.seed,
    )
    print(f"{len(res.planes)} planes in {len(res.sets)} sets ({res.flags.get('status')})")
    return 0


#: Files `jointmap analyse` writes in --out-dir (the names of results/{site}/analyse/).
ANALYSE_OUTPUTS = {
    "out_sets": "sets.parquet",
    "out_spacing": "spacing.parquet",
    "out_kinematics": "kinematics.parquet",
    "out_wedges": "wedges.parquet",
    "out_stereonet_svg": "stereonet.svg",
    "out_stereonet_png": "stereonet.png",
    "out_rose_svg": "rose.svg",
}


def _cmd_analyse(args: argparse.Namespace) -> int:
    from jointmap.analysis.stage import analyse_stage

    out_dir = Path(args.out_dir)
    outs = {key: out_dir / name for key, name in ANALYSE_OUTPUTS.items()}
    sets = analyse_stage(
        args.planes,
        outs.pop("out_sets"),
        outs.pop("out_spacing"),
        **outs,
        slope_dip=args.slope_dip,
        slope_dip_direction=args.slope_dip_direction,
        friction_angle=args.friction_angle,
        height_m=args.height,
        config=_load_section(args.configfile, "analyse"),
    )
    print(sets.to_string(index=False) if len(sets) else "no sets")
    print(f"outputs in {out_dir}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from jointmap.evaluate.stage import evaluate_stage

    m = evaluate_stage(
        args.labels,
        args.planes,
        args.sets,
        args.truth,
        args.out,
        config=_load_section(args.configfile, "evaluate"),
    )
    keys = ("recall", "precision", "mean_iou", "dip_rmse_deg", "dip_direction_rmse_deg")
    print(json.dumps({k: m.get(k) for k in keys}, indent=2))
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    from jointmap.report.stage import provenance_table

    root = Path(args.results)
    if not root.is_dir():
        raise JointmapError(f"{root}: results folder not found")
    table = provenance_table(root)
    if table.empty:
        print(f"{root}: no jointmap outputs found")
        return 1
    cols = ["file", "stage", "version", "config_hash", "status"]
    print(table[cols].to_string(index=False))
    bad = table[table["status"] != "current"]
    for row in bad.itertuples(index=False):
        print(f"{row.file}: {row.status}" + (f" ({row.inputs})" if row.inputs else ""))
    return 1 if len(bad) else 0


def _cmd_synth(args: argparse.Namespace) -> int:
    from jointmap.synth import generate_site

    info = generate_site(args.scenario, n_points=args.points, seed=args.seed, out_dir=args.out)
    print(f"synthetic site written to {info.out_dir} (cloud {info.cloud}, truth {info.truth_dir})")
    if args.images:
        from jointmap.synth.imagery import render_site_images

        w, h = args.image_size
        img = render_site_images(
            info.out_dir, info.out_dir, n_images=args.images, width=w, height=h, seed=args.seed,
            gnss=args.gnss,
        )  # fmt: skip
        print(
            f"{len(img.images)} images ({w}x{h}, {img.n_boxes} boxes, "
            f"{img.seconds_per_image:.1f} s/image) in {img.out_dir / 'images'}"
        )
    return 0


def _image_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= w <= 8000 and 16 <= h <= 8000):
        raise argparse.ArgumentTypeError(f"image size must be 16..8000 px, got {text!r}")
    return w, h


def held_out_split(
    scenarios: list[str], seeds: list[int], test_scenarios: list[str], val_seeds: list[int]
) -> dict:
    """Split dict for :func:`jointmap.synth.dataset.make_dataset` holding ``test_scenarios``
    out of training: they are the test split; the other scenarios' ``val_seeds`` sites are
    the val split and their remaining sites the train split."""
    held = [s for s in test_scenarios if s not in scenarios]
    if held:
        raise ConfigError(f"--test-scenarios {held[0]!r} is not among --scenarios")
    seen = [s for s in scenarios if s not in test_scenarios]
    if not seen:
        raise ConfigError("--test-scenarios leaves no scenario for training")
    val = [(s, sd) for s in seen for sd in seeds if sd in val_seeds]
    train = [(s, sd) for s in seen for sd in seeds if sd not in val_seeds]
    if not train:
        raise ConfigError("--val-seeds leaves no site for training")
    return {"train": train, "val": val, "test": list(test_scenarios)}


def _cmd_synth_dataset(args: argparse.Namespace) -> int:
    from jointmap.synth import SCENARIOS
    from jointmap.synth.dataset import make_dataset

    scenarios = args.scenarios or sorted(SCENARIOS)
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown:
        raise ConfigError(
            f"unknown scenario {unknown[0]!r} (allowed: {', '.join(sorted(SCENARIOS))})"
        )
    split = (0.7, 0.15, 0.15)
    if args.test_scenarios:
        split = held_out_split(scenarios, args.seeds, args.test_scenarios, args.val_seeds)
    data_yaml = make_dataset(
        args.out, scenarios=scenarios, seeds=args.seeds,
        images_per_site=args.images_per_site, image_size=args.image_size, split=split,
    )  # fmt: skip
    print(f"dataset written: {data_yaml}")
    return 0


def _cmd_detect(args: argparse.Namespace) -> int:
    from jointmap.detect.infer import DEFAULT_WEIGHTS
    from jointmap.detect.stage import detect_model_stage

    cfg = _load_section(args.configfile, "detect")
    for key in ("tile", "img_size_px", "conf_thres", "batch_size"):
        if getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    weights = args.weights or cfg.get("weights") or DEFAULT_WEIGHTS
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    det = detect_model_stage(args.images, weights, args.out, cfg)
    print(f"{len(det)} boxes in {det['image'].nunique()} images -> {args.out}")
    return 0


def _cmd_sfm(args: argparse.Namespace) -> int:
    from jointmap.sfm import sfm_stage

    cfg = {**_load_section(args.configfile, "sfm"), "seed": args.seed}
    if args.threads is not None:
        cfg["num_threads"] = args.threads
    res = sfm_stage(args.images, args.out_dir, config=cfg)
    m = res.metrics
    print(f"{m.get('registered')}/{m.get('n_images')} images registered, "
          f"{m.get('n_points')} points -> {args.out_dir}")  # fmt: skip
    return 0


def _cmd_register(args: argparse.Namespace) -> int:
    from jointmap.register import register_stage

    m = register_stage(
        args.sfm_dir,
        args.cloud,
        args.out_dir,
        poses_csv=args.poses,
        image_dir=args.images,
        truth_cameras=args.truth_cameras,
        config={**_load_section(args.configfile, "register"), "seed": args.seed},
    )
    keys = (
        "method",
        "point_to_plane_rmse_m",
        "share_below_half_spacing",
        "centre_rmse_m",
        "degraded",
    )
    print(json.dumps({k: _jsonable(m.get(k)) for k in keys if k in m}, indent=2))
    return 0


def _cmd_roi(args: argparse.Namespace) -> int:
    from jointmap.roi.stage import roi_stage

    res = roi_stage(
        args.cloud,
        args.detections,
        args.cameras,
        args.stats,
        args.out_rois,
        args.out_members,
        config=_load_section(args.configfile, "roi"),
    )
    print(f"{len(res.rois)} ROIs, {len(res.members)} member points -> {args.out_rois}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from jointmap.export.stage import export_stage

    cfg = _load_section(args.configfile, "export")
    out = Path(args.out_dir)
    export_stage(
        args.labels,
        args.planes,
        args.sets,
        out_planes_csv=out / "planes.csv",
        out_dips_csv=out / "dips.csv",
        out_3dec=out / "3dec_joints.dat",
        out_udec=out / "udec_joints.dat",
        out_ply=out / "planes.ply",
        slope_dip_direction=args.slope_dip_direction,
        udec_section_azimuth_deg=cfg.pop("udec_section_azimuth_deg"),
        per_plane_3dec=cfg.pop("per_plane_3dec"),
        config=cfg,
    )
    print(f"outputs in {out}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from jointmap.errors import InputError
    from jointmap.report import report_stage

    if not Path(args.results).is_dir():
        raise InputError(f"{args.results}: results folder does not exist")
    info = {"site": args.site}
    for key in ("slope_dip", "slope_dip_direction", "friction_angle"):
        if getattr(args, key) is not None:
            info[key] = getattr(args, key)
    out = report_stage(
        args.site, args.results, args.out, benchmarks_dir=args.benchmarks, site_info=info
    )
    print(f"report -> {out}")
    return 0


def _cmd_check_config(args: argparse.Namespace) -> int:
    from jointmap.config import check_site_set_windows, load_config, load_sites

    overrides = {}
    if args.sites:
        overrides["sites"] = args.sites
    cfg = load_config(args.configfile, overrides)
    sites = load_sites(cfg["sites"])
    check_site_set_windows(cfg["segment"], [s.site for s in sites], source=args.configfile)
    for s in sites:
        print(f"{s.site}\t{s.mode}\t{s.cloud}")
    return 0


def write_site_table(path: Path, rows: list[dict]) -> None:
    """Write a site table (TSV) with the DESIGN.md columns."""
    from jointmap.config import SITE_COLUMNS
    from jointmap.io import atomic_output

    lines = ["\t".join(SITE_COLUMNS)]
    for row in rows:
        lines.append("\t".join(str(row.get(c, "") or "") for c in SITE_COLUMNS))
    with atomic_output(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _demo_site(workdir: Path, points: int, seed: int, n_images: int, boxes: str = "labels") -> dict:
    """Generate the demo site once (reused when its site.yaml and photographs match)."""
    import yaml

    from jointmap.synth import generate_site

    site_dir = workdir / "data" / f"demo_{DEMO_SCENARIO}"
    meta = site_dir / "site.yaml"
    doc = yaml.safe_load(meta.read_text(encoding="utf-8")) if meta.is_file() else {}
    doc = doc or {}
    n_have = len(list((site_dir / "images").glob("*.jpg"))) if site_dir.is_dir() else 0
    reuse = (
        doc.get("scenario") == DEMO_SCENARIO
        and doc.get("n_points") == points
        and doc.get("seed") == seed
        and n_have == n_images
    )
    if reuse:
        logger.info("demo site %s is up to date", site_dir)
    else:
        logger.info("generating demo site (%s, %d points, seed %d)", DEMO_SCENARIO, points, seed)
        generate_site(DEMO_SCENARIO, n_points=points, seed=seed, out_dir=site_dir)
        if n_images:
            from jointmap.synth.imagery import render_site_images

            logger.info("rendering %d demo photographs", n_images)
            render_site_images(
                site_dir, site_dir, n_images=n_images, width=1024, height=768, seed=seed
            )
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    row = {
        "site": "demo",
        "cloud": str((site_dir / "cloud.las").relative_to(workdir)),
        "truth": str((site_dir / "truth").relative_to(workdir)),
        "slope_dip_direction": doc["slope"]["dip_direction"],
        "slope_dip": doc["slope"]["dip"],
        "friction_angle": doc["friction_angle"],
    }
    if n_images:
        cols = ("images", "poses") if boxes == "detector" else ("images", "labels", "poses")
        for col in cols:
            rel = "poses.csv" if col == "poses" else col
            row[col] = str((site_dir / rel).relative_to(workdir))
    return row


def _cmd_demo(args: argparse.Namespace) -> int:
    from jointmap.config import REPO_ROOT

    workdir = Path(args.workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    from jointmap.detect.infer import DEFAULT_WEIGHTS

    boxes = args.boxes or ("detector" if DEFAULT_WEIGHTS.is_file() else "labels")
    if boxes == "detector" and not DEFAULT_WEIGHTS.is_file():
        raise ConfigError(f"--boxes detector: no shipped weights at {DEFAULT_WEIGHTS}")
    logger.info("demo boxes: %s", boxes)
    row = _demo_site(workdir, args.points, args.seed, args.images, boxes)
    write_site_table(workdir / "sites.tsv", [row])
    snakemake = shutil.which("snakemake", path=str(Path(sys.executable).parent)) or "snakemake"
    cmd = [
        snakemake,
        "--snakefile",
        str(REPO_ROOT / "Snakefile"),
        "--directory",
        str(workdir),
        "--cores",
        str(args.cores),
        "--config",
        "sites=sites.tsv",
        "results=results",
    ]
    logger.info("running: %s", " ".join(cmd))
    t0 = time.perf_counter()
    rc = subprocess.call(cmd)
    if rc != 0:
        raise JointmapError(f"demo workflow failed (exit {rc}); logs are in {workdir / 'logs'}")
    out = workdir / "results" / "demo"
    print(f"\njointmap demo finished in {time.perf_counter() - t0:.0f} s. Outputs:")
    for p in sorted(out.rglob("*")):
        if p.is_file():
            print(f"  {p}")
    report = out / "report" / "report.html"
    if report.is_file():
        print(f"Report: {report}")
    print(f"Logs: {workdir / 'logs' / 'demo'}")
    return 0


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item"):
        return obj.item()
    return obj


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from jointmap.analysis.wedge_cli import add_wedge_parser
    from jointmap.config import REPO_ROOT

    p = argparse.ArgumentParser(prog="jointmap", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"jointmap {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)

    q = sub.add_parser("ingest", help="cloud -> cloud.laz (point_id, outlier flag) + stats")
    q.add_argument("cloud", help="input cloud (LAS/LAZ/E57/PLY/text)")
    q.add_argument("--out-cloud", required=True, help="output LAZ")
    q.add_argument("--out-stats", required=True, help="output cloud_stats.parquet")
    q.add_argument("--outlier-k", type=_positive_int, default=16)
    q.add_argument("--outlier-std-ratio", type=float, default=3.0)
    q.add_argument(
        "--outlier-keep-surface",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep points above the threshold that lie on their neighbours' surface",
    )
    q.add_argument("--threads", type=_positive_int, default=os.cpu_count() or 1)
    q.set_defaults(func=_cmd_ingest)

    q = sub.add_parser("segment", help="cloud.laz -> labels.laz + planes.parquet")
    q.add_argument("cloud", help="ingested cloud (cloud.laz from `jointmap ingest`)")
    q.add_argument("--out-labels", required=True)
    q.add_argument("--out-planes", required=True)
    q.add_argument("--members", help="roi/members.parquet for ROI-guided segmentation")
    q.add_argument("--slope-dip", type=float, help="slope face dip (deg)")
    q.add_argument("--slope-dip-direction", type=float, help="slope face dip direction (deg)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--configfile", help="config.yaml whose `segment` section to use")
    q.add_argument("--site", help="site whose segment.set_windows to use (when given per site)")
    q.set_defaults(func=_cmd_segment)

    q = sub.add_parser("analyse", help="planes.parquet -> sets, spacing, kinematics, wedges, plots")
    q.add_argument("planes")
    q.add_argument("--out-dir", required=True, help="folder for the analyse/ outputs")
    q.add_argument("--slope-dip", type=float, required=True, help="slope face dip (deg)")
    q.add_argument("--slope-dip-direction", type=float, required=True, help="(deg)")
    q.add_argument("--friction-angle", type=float, required=True, help="joint friction (deg)")
    q.add_argument("--height", type=float, help="slope height for wedges (m)")
    q.add_argument("--configfile", help="config.yaml whose `analyse` section to use")
    q.set_defaults(func=_cmd_analyse)

    q = sub.add_parser("evaluate", help="score labels/planes/sets against a truth folder")
    q.add_argument("--labels", required=True)
    q.add_argument("--planes", required=True)
    q.add_argument("--sets", required=True)
    q.add_argument("--truth", required=True, help="truth folder of a synthetic site")
    q.add_argument("--out", required=True, help="metrics.json")
    q.add_argument("--configfile", help="config.yaml whose `evaluate` section to use")
    q.set_defaults(func=_cmd_evaluate)

    add_wedge_parser(sub)

    q = sub.add_parser(
        "audit", help="list a site's outputs with provenance; flag stale or foreign files"
    )
    q.add_argument("results", help="results/<site> folder")
    q.set_defaults(func=_cmd_audit)

    q = sub.add_parser("synth", help="generate a synthetic slope site with ground truth")
    q.add_argument("--scenario", required=True, help="scenario name (see jointmap.synth)")
    q.add_argument("--points", type=_positive_int, required=True, help="number of TLS points")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--out", required=True, help="output site folder")
    q.add_argument("--images", type=int, default=0, help="also render N UAV photographs")
    q.add_argument("--image-size", type=_image_size, default=(1024, 768), help="WxH pixels")
    q.add_argument(
        "--gnss", choices=["consumer", "rtk", "none"], default="consumer", help="poses.csv noise"
    )
    q.set_defaults(func=_cmd_synth)

    q = sub.add_parser("synth-dataset", help="render a YOLO detection dataset of synthetic sites")
    q.add_argument("--out", required=True, help="dataset folder (data.yaml, images/, labels/)")
    q.add_argument("--scenarios", nargs="*", help="default: all scenarios")
    q.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    q.add_argument("--images-per-site", type=_positive_int, default=20)
    q.add_argument("--image-size", type=_image_size, default=(1024, 768), help="WxH pixels")
    q.add_argument(
        "--test-scenarios",
        nargs="+",
        help="hold these scenarios out of training: they form the test split, the other "
        "scenarios' --val-seeds sites the val split (default: sites split 70/15/15 at random)",
    )
    q.add_argument("--val-seeds", type=int, nargs="*", default=[], help="with --test-scenarios")
    q.set_defaults(func=_cmd_synth_dataset)

    q = sub.add_parser("detect", help="images (files or folders) + weights -> detections.parquet")
    q.add_argument("images", nargs="+", help="image files and/or folders of images")
    q.add_argument("--weights", help="detector weights (default: detect.weights, else shipped)")
    q.add_argument("--out", required=True, help="output detections.parquet")
    q.add_argument("--tile", choices=["auto", "always", "never"], help="tiled inference")
    q.add_argument("--img-size", dest="img_size_px", type=_positive_int, help="model size (px)")
    q.add_argument("--conf", dest="conf_thres", type=float, help="score threshold (0-1)")
    q.add_argument("--batch-size", type=_positive_int, help="inputs per forward pass")
    q.add_argument("--threads", type=_positive_int, help="torch intra-op threads")
    q.add_argument("--configfile", help="config.yaml whose `detect` section to use")
    q.set_defaults(func=_cmd_detect)

    q = sub.add_parser("sfm", help="images -> sfm/ (COLMAP model, cameras, images, sparse.laz)")
    q.add_argument("images", help="folder of photographs")
    q.add_argument("--out-dir", required=True, help="sfm/ output folder")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--threads", type=_positive_int, help="COLMAP threads (default: config)")
    q.add_argument("--configfile", help="config.yaml whose `sfm` section to use")
    q.set_defaults(func=_cmd_sfm)

    q = sub.add_parser("register", help="sfm/ + cloud.laz -> register/ (SfM model in TLS frame)")
    q.add_argument("sfm_dir", help="sfm/ folder from `jointmap sfm`")
    q.add_argument("cloud", help="ingested cloud (cloud.laz)")
    q.add_argument("--out-dir", required=True, help="register/ output folder")
    q.add_argument("--poses", help="CSV image,x,y,z of camera centres (cloud CRS)")
    q.add_argument("--images", help="folder of the photographs (EXIF GPS without --poses)")
    q.add_argument("--truth-cameras", help="truth cameras.csv (checkpoint error)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--configfile", help="config.yaml whose `register` section to use")
    q.set_defaults(func=_cmd_register)

    q = sub.add_parser("roi", help="detections + world cameras -> roi/rois + roi/members")
    q.add_argument("cloud", help="ingested cloud (cloud.laz)")
    q.add_argument("--detections", required=True, help="detect/detections.parquet")
    q.add_argument("--cameras", required=True, help="register/cameras_world.parquet")
    q.add_argument("--stats", required=True, help="cloud_stats.parquet from `jointmap ingest`")
    q.add_argument("--out-rois", required=True)
    q.add_argument("--out-members", required=True)
    q.add_argument("--configfile", help="config.yaml whose `roi` section to use")
    q.set_defaults(func=_cmd_roi)

    q = sub.add_parser("export", help="labels + planes + sets -> CSV, Dips, 3DEC, UDEC, PLY")
    q.add_argument("--labels", required=True, help="segment/labels.laz")
    q.add_argument("--planes", required=True, help="segment/planes.parquet")
    q.add_argument("--sets", required=True, help="analyse/sets.parquet")
    q.add_argument("--out-dir", required=True, help="folder for the export/ outputs")
    q.add_argument(
        "--slope-dip-direction",
        type=float,
        required=True,
        help="slope face dip direction (deg): the UDEC section azimuth unless the config sets one",
    )
    q.add_argument("--configfile", help="config.yaml whose `export` section to use")
    q.set_defaults(func=_cmd_export)

    q = sub.add_parser("report", help="a site's results/ folder -> self-contained report.html")
    q.add_argument("results", help="results/<site> folder")
    q.add_argument("--site", required=True, help="site name (page title)")
    q.add_argument("--out", required=True, help="report.html")
    q.add_argument("--benchmarks", help="benchmarks/<site> folder (stage timings)")
    q.add_argument("--slope-dip", type=float)
    q.add_argument("--slope-dip-direction", type=float)
    q.add_argument("--friction-angle", type=float)
    q.set_defaults(func=_cmd_report)

    q = sub.add_parser("check-config", help="validate config.yaml and the site table")
    q.add_argument("--configfile", default=str(REPO_ROOT / "config" / "config.yaml"))
    q.add_argument("--sites", help="site table (overrides the config's `sites`)")
    q.set_defaults(func=_cmd_check_config)

    q = sub.add_parser("demo", help="generate the demo site and run the whole workflow on it")
    q.add_argument("--workdir", default="demo", help="working folder (default: ./demo)")
    q.add_argument("--points", type=_positive_int, default=DEMO_POINTS)
    q.add_argument("--seed", type=int, default=DEMO_SEED)
    q.add_argument("--cores", type=_positive_int, default=os.cpu_count() or 1)
    q.add_argument(
        "--images",
        type=int,
        default=DEMO_IMAGES,
        help="UAV photographs to render (0: TLS only, unguided); default %(default)s",
    )
    q.add_argument(
        "--boxes",
        choices=["detector", "labels"],
        help="where the photographs' boxes come from: the shipped detector (default when "
        "resources/detector/jointmap-n.pt exists) or the renderer's truth labels",
    )
    q.set_defaults(func=_cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    from jointmap.workflow import configure_logging

    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(level=logging.DEBUG if args.verbose else logging.INFO)
    try:
        return args.func(args)
    except JointmapError as exc:
        kind = "config error" if isinstance(exc, ConfigError) else "error"
        print(f"jointmap: {kind}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jointmap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
