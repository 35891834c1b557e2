# Site table, config validation and input functions shared by all rules.
import sys

from jointmap.config import (
    REPO_ROOT,
    check_site_set_windows,
    load_sites,
    site_set_windows,
    validate_config,
)
from jointmap.errors import ConfigError


def _stop(message):
    """Print one line and stop before any rule runs."""
    print(f"jointmap: config error: {message}", file=sys.stderr)
    sys.exit(1)


try:
    config.update(validate_config(config, source="config"))
    SITES = {s.site: s for s in load_sites(config["sites"])}
    check_site_set_windows(config["segment"], SITES)
except ConfigError as exc:
    _stop(exc)

RESULTS = config["results"].rstrip("/")
LOGS = config["logs"].rstrip("/")
BENCH = config["benchmarks"].rstrip("/")


wildcard_constraints:
    site="|".join(re.escape(s) for s in SITES),


def get_cloud(wildcards):
    """The site's input cloud (absolute path from the site table)."""
    return str(SITES[wildcards.site].cloud)


def get_ingest_mem_mb(wildcards, input):
    """~160 bytes per point (float64 xyz, kNN, LAZ buffers); at least 1 GB."""
    return max(1000, int(input.size_mb * 12))


def get_images(wildcards):
    """The site's photograph folder."""
    return str(SITES[wildcards.site].images)


def get_labels(wildcards):
    """The site's folder of YOLO label files (labels mode)."""
    return str(SITES[wildcards.site].labels)


# Shipped detector weights (jointmap.detect.infer.DEFAULT_WEIGHTS); used where detect.weights
# is null, for sites with images and no labels.
SHIPPED_DETECTOR = REPO_ROOT / "resources" / "detector" / "jointmap-n.pt"
TRAINED_DETECTOR = f"{RESULTS}/detector/detector.pt"


def detector_weights():
    """Weights the detector rules use: detect.weights, else the shipped file, else None."""
    if config["detect"]["weights"] is not None:
        return config["detect"]["weights"]
    return str(SHIPPED_DETECTOR) if SHIPPED_DETECTOR.is_file() else None


def detect_mode(name):
    """How site ``name`` gets its boxes: "model", "labels" or None (no boxes: unguided).

    Configured weights run on every site with images; otherwise labels win over the shipped
    weights (user boxes beat the model), which serve sites with images and no labels.
    """
    s = SITES[name]
    if s.images is not None and config["detect"]["weights"] is not None:
        return "model"
    if s.labels is not None:
        return "labels"
    if s.images is not None and detector_weights() is not None:
        return "model"
    return None


for _s in SITES.values():
    if _s.mode == "guided" and detect_mode(_s.site) is None:
        print(
            f"jointmap: warning: site '{_s.site}': images without labels and no detector "
            "weights (detect.weights unset, resources/detector/jointmap-n.pt missing), so "
            "it is segmented unguided (SfM and registration still run)",
            file=sys.stderr,
        )


def get_detect_input(wildcards):
    """Labels mode: label folder + images; model mode: images + weights."""
    s = SITES[wildcards.site]
    mode = detect_mode(wildcards.site)
    if mode is None:
        raise ValueError(f"site '{wildcards.site}': no labels and no detector weights")
    out = {"images": str(s.images)}
    if mode == "labels":
        out["labels"] = str(s.labels)
    else:
        out["weights"] = detector_weights()
    return out


def get_detect_mode(wildcards):
    return detect_mode(wildcards.site)


def get_detect_params(wildcards):
    """Inference settings only (training/evaluation keys do not rerun detect)."""
    skip = ("weights", "dataset", "train", "evaluate")
    return {k: v for k, v in config["detect"].items() if k not in skip}


def get_evaluate_detector_weights(wildcards):
    """Configured or shipped weights, else those trained by train_detector."""
    return detector_weights() or TRAINED_DETECTOR


def get_detector_dataset(wildcards):
    """detect.dataset (data.yaml); the detector rules need it."""
    data = config["detect"]["dataset"]
    if data is None:
        raise ValueError(
            "config key 'detect.dataset': set it to a data.yaml to train/evaluate"
        )
    return data


def get_sfm_dir(wildcards):
    return f"{RESULTS}/{wildcards.site}/sfm"


def get_register_dir(wildcards):
    return f"{RESULTS}/{wildcards.site}/register"


def get_register_input(wildcards):
    """SfM outputs, the ingested cloud, the photographs (EXIF GPS) and the poses file."""
    s = SITES[wildcards.site]
    base = f"{RESULTS}/{wildcards.site}"
    out = {
        "cloud": f"{base}/cloud.laz",
        "images_table": f"{base}/sfm/images.parquet",
        "sparse": f"{base}/sfm/sparse.laz",
        "images": str(s.images),
    }
    if s.poses is not None:
        out["poses"] = str(s.poses)
    return out


def get_truth_cameras(wildcards):
    """truth/cameras.csv of a synthetic site with rendered images (checkpoints), or None."""
    truth = SITES[wildcards.site].truth
    path = truth / "cameras.csv" if truth is not None else None
    return str(path) if path is not None and path.is_file() else None


def get_segment_input(wildcards):
    """The cloud, plus the ROI members for sites with boxes (labels or model mode)."""
    base = f"{RESULTS}/{wildcards.site}"
    out = {"cloud": f"{base}/cloud.laz"}
    if detect_mode(wildcards.site) is not None:
        out["members"] = f"{base}/roi/members.parquet"
    return out


def get_segment_config(wildcards):
    """The segment section with the site's own set windows (segment.set_windows per site)."""
    seg = dict(config["segment"])
    seg["set_windows"] = site_set_windows(seg, wildcards.site)
    return seg


def get_slope(wildcards):
    """Slope face orientation and friction angle of the site (degrees)."""
    s = SITES[wildcards.site]
    return {
        "slope_dip": s.slope_dip,
        "slope_dip_direction": s.slope_dip_direction,
        "friction_angle": s.friction_angle,
    }


def get_truth(wildcards):
    """The site's truth folder (only sites with truth get an evaluate job)."""
    return str(SITES[wildcards.site].truth)


def get_segment_mem_mb(wildcards, input):
    """Working set is capped (max_working_points); per-point arrays ~200 B/point of LAZ."""
    return max(2000, int(input.size_mb * 60))


def get_evaluate_mem_mb(wildcards, input):
    return max(1000, int(input.size_mb * 20))


def site_outputs(name):
    """Every output of the stages that exist, for one site (the report's inputs)."""
    base = f"{RESULTS}/{name}"
    out = [f"{base}/cloud.laz", f"{base}/cloud_stats.parquet"]
    out += [f"{base}/segment/{f}" for f in ("labels.laz", "planes.parquet")]
    out += [
        f"{base}/analyse/{f}"
        for f in (
            "sets.parquet",
            "spacing.parquet",
            "kinematics.parquet",
            "wedges.parquet",
            "stereonet.svg",
            "stereonet.png",
            "rose.svg",
        )
    ]
    out += [
        f"{base}/export/{f}"
        for f in (
            "planes.csv",
            "dips.csv",
            "3dec_joints.dat",
            "udec_joints.dat",
            "planes.ply",
        )
    ]
    mode = SITES[name].mode
    if mode in ("guided", "labels"):
        out += [
            f"{base}/sfm/{f}"
            for f in ("cameras.parquet", "images.parquet", "sparse.laz")
        ]
        out += [
            f"{base}/register/{f}"
            for f in (
                "transform.json",
                "residuals.parquet",
                "cameras_world.parquet",
                "metrics.json",
            )
        ]
    if detect_mode(name) is not None:
        out += [f"{base}/detect/detections.parquet", f"{base}/roi/rois.parquet"]
    if SITES[name].truth is not None:
        out.append(f"{base}/evaluate/metrics.json")
    return out


def get_report_input(wildcards):
    return site_outputs(wildcards.site)


def get_site_results(wildcards):
    return f"{RESULTS}/{wildcards.site}"


def get_site_benchmarks(wildcards):
    return f"{BENCH}/{wildcards.site}"


def get_site_info(wildcards):
    """The site-table row shown in the report."""
    s = SITES[wildcards.site]
    return {
        "site": s.site,
        "mode": s.mode,
        "cloud": str(s.cloud),
        "slope_dip": s.slope_dip,
        "slope_dip_direction": s.slope_dip_direction,
        "friction_angle": s.friction_angle,
        "truth": str(s.truth) if s.truth else "",
    }


def get_final_output():
    """The report of every site (it depends on every other output of the site)."""
    return [f"{RESULTS}/{name}/report/report.html" for name in SITES]


def get_summary_sites():
    """Name, mode and truth flag of every site, in site-table order (the summary's rows)."""
    modes = {"labels": "labels", "model": "detector"}
    return [
        {
            "site": s.site,
            "mode": modes.get(detect_mode(s.site), s.mode),
            "has_truth": s.truth is not None,
        }
        for s in SITES.values()
    ]


def get_summary_dirs(wildcards):
    """The folders holding {site}/ of every site: results, logs, benchmarks."""
    return {"results": RESULTS, "logs": LOGS, "benchmarks": BENCH}


def get_summary_output():
    return [f"{RESULTS}/summary/sites.parquet", f"{RESULTS}/summary/sites.html"]


def write_summary_after_failure():
    """onerror: the batch summary of what exists, failed sites marked (--keep-going)."""
    import logging

    from jointmap.summary import summary_stage

    # log to the summary log only: the root logger belongs to Snakemake here
    os.makedirs(f"{LOGS}/summary", exist_ok=True)
    handler = logging.FileHandler(f"{LOGS}/summary/summary.log", mode="w")
    handler.setFormatter(
        logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    )
    lib = logging.getLogger("jointmap")
    lib.addHandler(handler)
    lib.setLevel(logging.INFO)
    try:
        summary_stage(
            get_summary_sites(),
            *get_summary_output(),
            results_dir=RESULTS,
            logs_dir=LOGS,
            benchmarks_dir=BENCH,
        )
        # provisional: dated 1970 so that the summary rule rebuilds it on the next run
        # (the files have no Snakemake metadata, so params changes would go unseen)
        for path in get_summary_output():
            os.utime(path, (0, 0))
        print(
            f"jointmap: provisional summary of the failed run written to {RESULTS}/summary/",
            file=sys.stderr,
        )
    except Exception as exc:  # never mask the workflow's own error
        print(f"jointmap: summary not written: {exc}", file=sys.stderr)
    finally:
        lib.removeHandler(handler)
        handler.close()
