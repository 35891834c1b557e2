"""labels mode end to end through Snakemake: photographs + YOLO boxes -> SfM -> register ->
detections -> ROIs -> ROI-guided segmentation, on a small rendered synthetic site."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from conftest import run_snakemake, site_row
from test_sfm import sfm_site

from jointmap.cli import write_site_table
from jointmap.io import read_cloud, read_provenance


def test_labels_mode_pipeline(tmp_path_factory):
    paths = sfm_site(tmp_path_factory)
    site = paths["site"]
    work = tmp_path_factory.mktemp("wf_labels")
    row = site_row(site, "lime") | {
        "images": str(site / "images"),
        "labels": str(site / "labels"),
        "poses": str(site / "poses.csv"),
    }
    write_site_table(work / "sites.tsv", [row])
    res = run_snakemake(work, "--config", "sites=sites.tsv", "results=out", timeout=900)
    assert res.returncode == 0, res.stderr[-4000:]
    out = work / "out" / "lime"
    reg = json.loads((out / "register" / "metrics.json").read_text())
    # consumer GNSS (~2 m) corrected by the ICP to the TLS cloud (8.6 cm here, self-calibrated)
    assert reg["centre_rmse_m"] < 0.25
    assert reg["centre_rmse_m"] < 0.2 * reg["similarity_centre_rmse_m"]
    det = pd.read_parquet(out / "detect" / "detections.parquet")
    n_boxes = sum(len(p.read_text().splitlines()) for p in (site / "labels").glob("*.txt"))
    assert len(det) == n_boxes and (det["score"] == 1.0).all()
    rois = pd.read_parquet(out / "roi" / "rois.parquet")
    members = pd.read_parquet(out / "roi" / "members.parquet")
    assert len(rois) > 5 and len(members) > 0
    # the points no registered camera sees are the last ROI (roi.unseen_roi, default on):
    # no box holds them, since every box point is visible to its camera
    last = rois.iloc[-1]
    assert last["source_boxes"] == "unseen" and last["n_boxes"] == 0
    unseen = members.loc[members["roi_id"] == last["roi_id"], "point_id"]
    boxed = members.loc[members["roi_id"] != last["roi_id"], "point_id"]
    assert len(unseen) == last["n_points"] and not set(unseen) & set(boxed)
    cov = read_provenance(out / "roi" / "rois.parquet")["coverage"]
    assert cov["n_seen"] + len(unseen) == cov["n_points"] and cov["n_boxed"] <= cov["n_seen"]
    labels = read_cloud(out / "segment" / "labels.laz")
    inside = np.zeros(len(labels.xyz), bool)
    inside[members["point_id"].to_numpy(np.int64)] = True
    pid = labels.dims["plane_id"]
    # planes are found inside the ROIs only; a plane may continue beyond an ROI's edge
    # (segment.roi_grow), and the points it takes there keep roi_id -1
    planes_inside = set(np.unique(pid[inside & (pid >= 0)]).tolist())
    assert set(np.unique(pid[~inside & (pid >= 0)]).tolist()) <= planes_inside
    assert (labels.dims["roi_id"][~inside] == -1).all()
    assert (labels.dims["roi_id"][inside] >= 0).all()
    m = json.loads((out / "evaluate" / "metrics.json").read_text())
    assert m["n_matches"] > 0
    assert (out / "report" / "report.html").is_file()
