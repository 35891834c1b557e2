"""ROI-guided segmentation skips the work outside the ROIs (segment.stage.guided_config)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _synth_planes import make_sets_cloud

from jointmap.segment import segment_cloud
from jointmap.segment.pipeline import SegmentConfig
from jointmap.segment.stage import guided_config


def test_guided_config_scales_the_working_cap_by_the_roi_share():
    cfg = SegmentConfig()
    g = guided_config(cfg, 3_000_000, 12_000_000)
    assert g.max_working_points == round(cfg.max_working_points * 0.25)
    assert dataclasses.replace(g, max_working_points=cfg.max_working_points) == cfg
    assert guided_config(cfg, 12_000_000, 12_000_000) == cfg  # whole cloud: unchanged
    assert guided_config(cfg, 0, 100).max_working_points == 10_000  # floor


@pytest.fixture(scope="module")
def cloud():
    # 9 rectangles (3 sets x 3) at 1 cm spacing: ~108 000 points
    return make_sets_cloud(point_spacing=0.01, clutter=0, seed=4)


def test_guided_run_keeps_the_unguided_density_and_does_less_work(cloud):
    cfg = SegmentConfig(max_working_points=20_000)  # the cap binds for the whole cloud
    set_of_point = np.where(cloud.label >= 0, cloud.set_of_plane[np.maximum(cloud.label, 0)], -1)
    roi = np.flatnonzero(set_of_point <= 1)  # sets 0 and 1: two thirds of the points
    share = len(roi) / len(cloud.xyz)
    un = segment_cloud(cloud.xyz, config=cfg)
    gd = segment_cloud(cloud.xyz, rois=[roi], config=guided_config(cfg, len(roi), len(cloud.xyz)))
    fine = segment_cloud(cloud.xyz, rois=[roi], config=cfg)  # the same cap: a finer voxel
    assert un.flags["n_working"] <= 20_000
    # guided: the unguided voxel, about `share` of its working points
    assert gd.flags["voxel_m"] == pytest.approx(un.flags["voxel_m"], rel=0.1)
    assert gd.flags["n_working"] == pytest.approx(share * un.flags["n_working"], rel=0.15)
    # without the scaled cap the ROIs would be thinned less: no work saved
    assert fine.flags["voxel_m"] < 0.95 * gd.flags["voxel_m"]
    assert fine.flags["n_working"] > 1.2 * gd.flags["n_working"]
    # only ROI points are labelled, and the six ROI planes are found
    assert (gd.plane_id[set_of_point == 2] == -1).all()
    truth_in_roi = {int(p) for p in np.unique(cloud.label[roi])}
    found = set()
    for p in truth_in_roi:
        lab = gd.plane_id[cloud.label == p]
        top = np.bincount(lab[lab >= 0]).max() if (lab >= 0).any() else 0
        if top >= 0.8 * len(lab):
            found.add(p)
    assert found == truth_in_roi


def _cut_rois(cloud):
    """One ROI per plane of sets 0 and 1 holding only its western half (a box edge)."""
    set_of_point = np.where(cloud.label >= 0, cloud.set_of_plane[np.maximum(cloud.label, 0)], -1)
    rois = []
    for p in np.unique(cloud.label[(set_of_point >= 0) & (set_of_point <= 1)]):
        idx = np.flatnonzero(cloud.label == p)
        x = cloud.xyz[idx, 0]
        rois.append(idx[x < np.median(x)])
    return rois, set_of_point


def _best_share(res, cloud, p):
    lab = res.plane_id[cloud.label == p]
    return np.bincount(lab[lab >= 0]).max() / len(lab) if (lab >= 0).any() else 0.0


def test_guided_planes_grow_beyond_the_roi_edge_to_the_whole_exposure(cloud):
    cfg = SegmentConfig(max_working_points=20_000)
    rois, set_of_point = _cut_rois(cloud)
    n_act = len(np.unique(np.concatenate(rois)))
    gcfg = guided_config(cfg, n_act, len(cloud.xyz))
    grown = segment_cloud(cloud.xyz, rois=rois, config=gcfg)
    cut = segment_cloud(cloud.xyz, rois=rois, config=dataclasses.replace(gcfg, roi_grow=False))
    in_roi = {int(cloud.label[r[0]]) for r in rois}
    for p in in_roi:
        # the ROI holds half of each plane: without growth a plane stops at the ROI edge,
        # with it the plane reaches the rectangle's far edge
        assert _best_share(cut, cloud, p) <= 0.55
        assert _best_share(grown, cloud, p) >= 0.95
        lab = grown.plane_id[cloud.label == p]
        top = np.bincount(lab[lab >= 0]).argmax()
        row = grown.planes.set_index("plane_id").loc[top]
        assert row["trace_length_m"] == pytest.approx(np.hypot(1.2, 1.0), rel=0.05)
    assert grown.flags["n_grown_beyond_rois"] > 0.9 * sum(map(len, rois))
    # growth follows the plane only: the third set (no ROI) stays unlabelled, and the points
    # taken outside the ROIs keep roi_id -1 and get a normal
    assert (grown.plane_id[set_of_point == 2] == -1).all()
    outside = np.ones(len(cloud.xyz), bool)
    outside[np.concatenate(rois)] = False
    took = outside & (grown.plane_id >= 0)
    assert took.sum() > 0
    assert (grown.roi_id[took] == -1).all()
    assert np.isfinite(grown.normals[took]).all()
    assert "n_grown_beyond_rois" not in cut.flags


def test_two_rois_on_one_exposure_grow_into_one_plane(cloud):
    # each plane of sets 0 and 1 in two ROIs, its western and eastern thirds: the two
    # pieces grow into the middle third, meet and merge into one plane
    cfg = SegmentConfig(max_working_points=20_000)
    set_of_point = np.where(cloud.label >= 0, cloud.set_of_plane[np.maximum(cloud.label, 0)], -1)
    rois, planes = [], []
    for p in np.unique(cloud.label[(set_of_point >= 0) & (set_of_point <= 1)]):
        idx = np.flatnonzero(cloud.label == p)
        x = cloud.xyz[idx, 0]
        lo, hi = np.quantile(x, [1 / 3, 2 / 3])
        rois += [idx[x < lo], idx[x > hi]]
        planes.append(int(p))
    n_act = len(np.unique(np.concatenate(rois)))
    res = segment_cloud(cloud.xyz, rois=rois, config=guided_config(cfg, n_act, len(cloud.xyz)))
    assert res.flags["n_merged_grown"] >= len(planes) - 1
    for p in planes:
        assert _best_share(res, cloud, p) >= 0.95
