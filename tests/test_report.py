"""The HTML report: self-contained, complete, escaped, and honest about stale provenance."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pandas as pd
import pytest

from jointmap.analysis.stage import analyse_stage
from jointmap.io import make_provenance, write_cloud, write_table
from jointmap.report import report_stage
from jointmap.report.stage import read_benchmark
from jointmap.segment import PLANE_COLUMNS

E0, N0, Z0 = 400_000.0, 6_000_000.0, 120.0
SITE = "cliff <A&B>"
ORIENT = {0: (40.0, 120.0), 1: (75.0, 295.0), 2: (10.0, 355.0)}
EXPECTED_STRINGS = ("40/120", "75/295", "10/355")  # dip/dip direction, whole degrees
BENCH_HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time"
EXTERNAL = re.compile(r"""\b(?:src|href)\s*=\s*["']?\s*(?:https?:)?//""", re.I)


def _normal(dip, dd):
    b, a = np.radians(dip), np.radians(dd)
    return np.array([np.sin(b) * np.sin(a), np.sin(b) * np.cos(a), np.cos(b)])


def _site(root, *, n_points=70_000):
    """results/{site} with ingest, segment and analyse outputs, and two benchmark files."""
    rng = np.random.default_rng(1)
    res = root / "results" / "s1"
    rows, pts, pid_pts, sid_pts = [], [], [], []
    for sid, (dip, dd) in ORIENT.items():
        n = _normal(dip, dd)
        e1 = np.cross(n, [0.0, 0.0, 1.0]) if dip > 1 else np.array([1.0, 0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        for j in range(3):
            c = np.array([E0 + 8.0 * sid, N0, Z0]) + n * 0.7 * j
            k = n_points // 9
            uv = rng.uniform(-1.0, 1.0, (k, 2))
            pts.append(c + uv[:, :1] * e1 + uv[:, 1:] * e2)
            pid_pts.append(np.full(k, len(rows)))
            sid_pts.append(np.full(k, sid))
            row = dict.fromkeys(PLANE_COLUMNS, 0.0)
            row.update(
                plane_id=len(rows),
                set_id=sid,
                roi_id=-1,
                n_points=k,
                nx=n[0],
                ny=n[1],
                nz=n[2],
                dip=dip,
                dip_direction=dd,
                centroid_x=c[0],
                centroid_y=c[1],
                centroid_z=c[2],
                flag_small=False,
                flag_curved=False,
                flag_unset=False,
            )
            rows.append(row)
    clutter = rng.uniform([E0, N0, Z0], [E0 + 20, N0 + 3, Z0 + 3], (500, 3))
    xyz = np.concatenate(pts + [clutter])
    plane_id = np.concatenate(pid_pts + [np.full(500, -1)]).astype(np.int32)
    set_id = np.concatenate(sid_pts + [np.full(500, -1)]).astype(np.int16)

    cloud = write_cloud(res / "cloud.laz", xyz)
    write_table(
        pd.DataFrame([{"n_points": len(xyz), "n_outliers": 0, "z_min": Z0, "z_max": Z0 + 3}]),
        res / "cloud_stats.parquet",
        stage="ingest",
        inputs=[cloud],
    )
    write_cloud(
        res / "segment" / "labels.laz",
        xyz,
        {"plane_id": plane_id, "set_id": set_id},
        provenance=make_provenance(stage="segment", inputs=[cloud]),
    )
    planes = write_table(
        pd.DataFrame(rows).astype(PLANE_COLUMNS),
        res / "segment" / "planes.parquet",
        stage="segment",
        inputs=[cloud],
    )
    a = res / "analyse"
    analyse_stage(
        planes,
        a / "sets.parquet",
        a / "spacing.parquet",
        out_kinematics=a / "kinematics.parquet",
        out_wedges=a / "wedges.parquet",
        out_stereonet_svg=a / "stereonet.svg",
        out_stereonet_png=a / "stereonet.png",
        out_rose_svg=a / "rose.svg",
        slope_dip=70.0,
        slope_dip_direction=120.0,
        friction_angle=30.0,
        height_m=20.0,
    )
    bench = root / "benchmarks" / "s1"
    bench.mkdir(parents=True)
    (bench / "segment.tsv").write_text(
        BENCH_HEADER + "\n12.5\t0:00:12\t812.3\t900\t700\t710\t1\t2\t95\t11.9\n"
    )
    (bench / "analyse.tsv").write_text(BENCH_HEADER + "\n3.25\t0:00:03\t-\t-\t-\t-\t-\t-\t-\t-\n")
    return res, bench


SITE_INFO = {"slope_dip": 70.0, "slope_dip_direction": 120.0, "friction_angle": 30.0}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    res, bench = _site(root)
    out = report_stage(
        SITE,
        res,
        res / "report" / "report.html",
        benchmarks_dir=bench,
        site_info={**SITE_INFO, "mode": "unguided", "site": SITE},
    )
    return res, bench, out, out.read_text(encoding="utf-8")


def _provenance_rows(text):
    table = re.search(r'<table id="provenance-table".*?</table>', text, re.S).group(0)
    rows = re.findall(r"<tr(?: class=\"([^\"]*)\")?>(.*?)</tr>", table, re.S)
    return [(cls, body) for cls, body in rows if "<td" in body]


def test_self_contained(site):
    _, _, out, text = site
    assert out.is_file()
    assert not EXTERNAL.findall(text), EXTERNAL.findall(text)[:3]
    assert "<link" not in text
    assert "<script src" not in text and "@import" not in text


def test_site_and_sets(site):
    _, _, _, text = site
    assert "cliff &lt;A&amp;B&gt;" in text
    assert SITE not in text  # escaped everywhere
    for s in EXPECTED_STRINGS:
        assert s in text
    assert "unguided" in text and "70/120" in text  # slope face
    # one "site" row, though the workflow's site info names the site too
    site_table = text[text.index("<h3>Site</h3>") : text.index("<h3>Cloud</h3>")]
    assert len(re.findall(r"<th[^>]*>site</th>", site_table)) == 1, site_table


def test_figures_tables_and_timings(site):
    _, _, _, text = site
    assert re.search(r'<div class="fig"><svg\b', text)
    assert 'id="stereonet-slope-face"' in text  # inlined, ids prefixed
    assert "data:image/png;base64," in text
    assert '<table id="planes-table" class="sortable">' in text
    assert "Kinematic analysis" in text and "planar_sliding" in text
    assert "Wedges" in text
    stages = re.search(r'<section id="stages">.*?</section>', text, re.S).group(0)
    assert "12.5" in stages and "812.3" in stages and "3.25" in stages


def test_viewer(site):
    _, _, _, text = site
    m = re.search(r'<canvas id="view3d"[^>]*data-n="(\d+)"', text)
    assert m
    n = int(m.group(1))
    assert 0 < n <= 60_000
    xyz_b64 = re.search(r'id="view3d-xyz">([^<]*)<', text).group(1)
    rgb_b64 = re.search(r'id="view3d-rgb">([^<]*)<', text).group(1)
    xyz = np.frombuffer(base64.b64decode(xyz_b64), dtype="<f4").reshape(-1, 3)
    rgb = np.frombuffer(base64.b64decode(rgb_b64), dtype=np.uint8).reshape(-1, 3)
    assert len(xyz) == len(rgb) == n
    assert xyz.min() >= 0 and xyz.max() < 100  # local origin, not UTM
    assert len({tuple(c) for c in rgb}) == 4  # three sets + grey
    assert "getContext('2d')" in text and "addEventListener('wheel'" in text


def test_missing_stages_say_not_run(site):
    _, _, _, text = site
    for anchor in ("register", "detect", "evaluation"):
        sec = re.search(rf'<section id="{anchor}">.*?</section>', text, re.S).group(0)
        assert "not run" in sec


def test_optional_results_shown(site, tmp_path):
    res, bench, _, _ = site
    (res / "register").mkdir(exist_ok=True)
    (res / "register" / "metrics.json").write_text(json.dumps({"rmse_m": 0.0123, "inliers": 42}))
    (res / "evaluate").mkdir(exist_ok=True)
    (res / "evaluate" / "metrics.json").write_text(json.dumps({"segmentation": {"iou": 0.871}}))
    det = pd.DataFrame({"image": ["a.jpg", "a.jpg", "b.jpg"], "score": [0.9, 0.7, 0.8]})
    write_table(det, res / "detect" / "detections.parquet", stage="detect")
    rois = pd.DataFrame(
        {
            "roi_id": [0, 1, 2],
            "n_points": [500, 700, 1234],
            "n_boxes": [1, 2, 0],
            "source_boxes": ["a.jpg:1,1,9,9", "a.jpg:2,2,8,8;b.jpg:1,1,5,5", "unseen"],
        }  # fmt: skip
    )
    (res / "roi").mkdir(exist_ok=True)
    cov = {"n_points": 10000, "n_boxed": 1200, "n_seen": 8000, "boxed_share_of_seen": 0.15}
    write_table(rois, res / "roi" / "rois.parquet", stage="roi", extra={"coverage": cov})
    try:
        text = report_stage(SITE, res, tmp_path / "r.html", benchmarks_dir=bench).read_text()
    finally:
        for p in ("register/metrics.json", "evaluate/metrics.json", "detect/detections.parquet",
                  "roi/rois.parquet"):  # fmt: skip
            (res / p).unlink()
    assert "0.0123" in text and "segmentation.iou" in text and "0.871" in text
    det_sec = re.search(r'<section id="detect">.*?</section>', text, re.S).group(0)
    assert "3 detections" in det_sec and "not run" not in det_sec
    # the stages table
    assert "2 ROIs from boxes + 1,234 points no camera saw (the boxes hold 15 % of what" in text


def test_stages_table_states_a_fallback_to_unguided(site, tmp_path):
    """A degraded registration and an roi stage that fell back (boxes under
    roi.min_boxed_share): the stages table gives both reasons, not an empty ROI count."""
    res, bench, _, _ = site
    (res / "register").mkdir(exist_ok=True)
    reason = "ICP did not converge in 60 iterations"
    (res / "register" / "metrics.json").write_text(
        json.dumps({"degraded": True, "degraded_reason": reason, "point_to_plane_rmse_m": 0.2})
    )
    (res / "roi").mkdir(exist_ok=True)
    why = "det.parquet: the 3 boxes hold 12.0 % of the points the cameras see"
    empty = pd.DataFrame(
        {"roi_id": pd.Series([], dtype="int32"), "n_points": pd.Series([], dtype="int64")}
    )
    write_table(empty, res / "roi" / "rois.parquet", stage="roi",
                extra={"fallback": "unguided", "degraded_reason": why})  # fmt: skip
    try:
        text = report_stage(SITE, res, tmp_path / "r.html", benchmarks_dir=bench).read_text()
    finally:
        for p in ("register/metrics.json", "roi/rois.parquet"):
            (res / p).unlink()
    assert f"degraded, the site is segmented unguided: {reason}" in text
    assert f"no ROIs, the site is segmented unguided: {why}" in text


def test_provenance_flags_stale_input(site, tmp_path):
    res, bench, _, text = site
    rows = _provenance_rows(text)
    files = {re.search(r"<td>([^<]*)</td>", body).group(1) for _, body in rows}
    assert {"analyse/sets.parquet", "segment/labels.laz", "cloud_stats.parquet"} <= files
    assert not [cls for cls, _ in rows if cls == "stale"]
    # Edit the plane table after analyse ran: every analyse output is now stale.
    planes = pd.read_parquet(res / "segment" / "planes.parquet")
    write_table(planes.iloc[:-1], res / "segment" / "planes.parquet", stage="segment")
    text2 = report_stage(SITE, res, tmp_path / "r.html", benchmarks_dir=bench).read_text()
    stale = [body for cls, body in _provenance_rows(text2) if cls == "stale"]
    assert any("analyse/sets.parquet" in b for b in stale)
    assert all("analyse/" in b for b in stale)
    assert "STALE" in text2


def test_empty_results_never_crash(tmp_path):
    out = report_stage("empty", tmp_path / "nothing", tmp_path / "report.html")
    text = out.read_text()
    assert text.count("not run") >= 8
    assert "<canvas" not in text
    assert not EXTERNAL.findall(text)


def test_read_benchmark(tmp_path):
    p = tmp_path / "x.tsv"
    p.write_text(
        BENCH_HEADER + "\n2.0\t0\t100\t0\t0\t0\t0\t0\t0\t1\n4.0\t0\t300\t0\t0\t0\t0\t0\t0\t3\n"
    )
    b = read_benchmark(p)
    assert b == {"wall_s": 3.0, "max_rss_mb": 300.0, "cpu_time_s": 2.0, "repeats": 2}


def test_residual_histogram_shows_the_inliers_in_mm():
    """Inliers N(0, 5 mm) and a few sparse points metres off: the bars span +- the 99th
    percentile of the inliers (mm), hold every inlier inside it, and the title counts those
    outside; the outliers (not inliers) are not drawn; +- half the spacing is marked."""
    from jointmap.report.stage import residual_histogram

    rng = np.random.default_rng(3)
    inl = rng.normal(0.0, 0.005, 2000)
    out = np.array([-1.2, -0.8, 0.9, 1.1])
    res = pd.DataFrame(
        {
            "residual_m": np.r_[inl, out],
            "inlier": np.r_[np.ones(2000, bool), np.zeros(4, bool)],
        }
    )
    fig = residual_histogram(res, half_spacing_m=0.0125)
    ax = fig.axes[0]
    lim = np.percentile(np.abs(inl * 1000), 99.0)
    assert ax.get_xlim()[0] >= -lim * 1.1 and ax.get_xlim()[1] <= lim * 1.1
    heights = sum(p.get_height() for p in ax.patches)
    inside = int((np.abs(inl * 1000) <= lim).sum())
    assert heights == inside
    assert f"{2000 - inside} beyond" in ax.get_title() and "n = 2000" in ax.get_title()
    marks = sorted(ln.get_xdata()[0] for ln in ax.get_lines() if len(ln.get_xdata()))
    assert marks == pytest.approx([-12.5, 12.5])
    assert "(mm)" in ax.get_xlabel()
    # no inlier column: every finite row; no finite residual: no figure
    assert residual_histogram(res.drop(columns="inlier").iloc[:2000]).axes[0].patches
    assert residual_histogram(pd.DataFrame({"residual_m": [np.nan]})) is None


def test_sets_section_says_how_the_sets_were_made(site, tmp_path):
    """The plane table's provenance says automatic sets or hand-drawn windows; the sets
    section shows which, with the windows; without the flag it says nothing."""
    import shutil

    from jointmap.io import read_table

    res, bench, _, text = site
    assert "Sets drawn by hand" not in text and "Sets found automatically" not in text
    for source, flags, expected in (
        (
            "windows",
            {"set_source": "windows", "config": {"set_windows": [[80.0, 225.0, 25.0]]}},
            "Sets drawn by hand (segment.set_windows): set 0: 80/225 within 25 deg.",
        ),
        ("automatic", {"set_source": "automatic"}, "Sets found automatically"),
    ):
        r2 = tmp_path / source
        shutil.copytree(res, r2)
        p = r2 / "segment" / "planes.parquet"
        write_table(read_table(p), p, stage="segment", extra={"flags": flags})
        out = report_stage(SITE, r2, r2 / "report" / "report.html", benchmarks_dir=bench)
        assert expected in out.read_text(encoding="utf-8")


def test_evaluation_scores_first_sets_as_a_table(site, tmp_path):
    """The evaluation section leads with the issue's scores in a fixed order, shows the
    per-set comparison as a table (one row per matched set), and leaves the metrics file's
    provenance block to the Provenance section."""
    res, bench, _, _ = site
    (res / "evaluate").mkdir(exist_ok=True)
    m = {
        "precision": 0.9655,
        "recall": 0.7778,
        "mean_iou": 0.9161,
        "jointmap": {"config_hash": "abc123def", "stage": "evaluate"},
        "sets": [
            {"truth_set_id": 1, "pred_set_id": 2, "spacing_rel_error": 0.2464},
            {"truth_set_id": 0, "pred_set_id": 0, "spacing_rel_error": 0.0413},
        ],
        "n_points": 300000,
    }
    (res / "evaluate" / "metrics.json").write_text(json.dumps(m))
    try:
        text = report_stage(SITE, res, tmp_path / "r.html", benchmarks_dir=bench).read_text()
    finally:
        (res / "evaluate" / "metrics.json").unlink()
    sec = re.search(r'<section id="evaluation">.*?</section>', text, re.S).group(0)
    scores = sec[sec.index("Scores") : sec.index("Sets against the truth")]
    assert scores.index("recall") < scores.index("precision") < scores.index("mean_iou")
    assert "0.7778" in scores and "n_points" not in scores
    sets = sec[sec.index("Sets against the truth") : sec.index("All figures")]
    assert len(re.findall(r"<tr>\s*<td", sets)) == 2 and "0.2464" in sets and "0.0413" in sets
    assert "abc123def" not in sec and "300000" in sec[sec.index("All figures") :]
