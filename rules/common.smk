# Site table, config validation and input functions shared by all rules.
import sys

from jointmap.config import load_sites, validate_config
from jointmap.errors import ConfigError


def _stop(message):
    """Print one line and stop before any rule runs."""
    print(f"jointmap: config error: {message}", file=sys.stderr)
    sys.exit(1)


try:
    config.update(validate_config(config, source="config"))
    SITES = {s.site: s for s in load_sites(config["sites"])}
except ConfigError as exc:
    _stop(exc)

for _s in SITES.values():
    if _s.mode == "guided":
        print(
            f"jointmap: warning: site '{_s.site}': images without labels: no detector is "
            "shipped yet, so it is segmented unguided (SfM and registration still run)",
            file=sys.stderr,
        )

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
    """The cloud, plus the ROI members for sites with boxes (labels mode)."""
    base = f"{RESULTS}/{wildcards.site}"
    out = {"cloud": f"{base}/cloud.laz"}
    if SITES[wildcards.site].mode == "labels":
        out["members"] = f"{base}/roi/members.parquet"
    return out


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
    if mode == "labels":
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
