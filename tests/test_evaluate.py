"""Plane matching and accuracy metrics against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from jointmap.evaluate import (
    angle_diff_deg,
    evaluate_segmentation,
    match_planes,
    missed_facet_reasons,
)


def test_match_planes_greedy_iou():
    # truth: facet 0 = points 0-9, facet 1 = points 10-19; prediction: plane 7 = 0-7,
    # plane 8 = 8-19 (covers facet 1 plus 2 points of facet 0), plane 9 = nothing of truth.
    truth = np.array([0] * 10 + [1] * 10 + [-1] * 5)
    pred = np.array([7] * 8 + [8] * 12 + [9] * 5)
    m = match_planes(truth, pred)
    got = dict(zip(m.facet_id.tolist(), m.plane_id.tolist(), strict=True))
    assert got == {0: 7, 1: 8}
    # IoU(0,7) = 8 / (10 + 8 - 8) = 0.8 ; IoU(1,8) = 10 / (10 + 12 - 10) = 10/12
    np.testing.assert_allclose(sorted(m.iou), [0.8, 10 / 12])


def test_match_is_one_to_one_and_thresholded():
    # One plane covering two facets equally: IoU 1/2 each (>= 0.5) but only one may match.
    truth = np.array([0] * 10 + [1] * 10)
    pred = np.array([5] * 20)
    m = match_planes(truth, pred)
    assert len(m.plane_id) == 1 and m.iou[0] == pytest.approx(0.5)
    m = match_planes(truth, pred, min_iou=0.6)
    assert len(m.plane_id) == 0


def test_angle_diff_wraps():
    np.testing.assert_allclose(
        angle_diff_deg([359.0, 1.0, 90.0], [1.0, 359.0, 270.0]), [-2, 2, -180]
    )


def _tables():
    truth_f = pd.DataFrame(
        {
            "facet_id": [0, 1],
            "dip": [60.0, 30.0],
            "dip_direction": [359.0, 120.0],
            "nx": [0.0, 0.0],
            "ny": [0.0, 0.0],
            "nz": [1.0, 1.0],
            "trace_length_m": [4.0, 2.0],
            "jrc": [10.0, 6.0],
            "aperture_mm": [5.0, math.nan],
        }
    )
    pred_p = pd.DataFrame(
        {
            "plane_id": [3, 4],
            "dip": [61.0, 30.0],
            "dip_direction": [1.0, 117.0],
            "nx": [0.0, 0.0],
            "ny": [0.0, 0.0],
            "nz": [1.0, 1.0],
            "trace_length_m": [4.4, 2.0],
            "jrc": [12.0, 6.0],
            "aperture_mm": [6.0, 3.0],
        }
    )
    return truth_f, pred_p


def test_evaluate_segmentation_hand_values():
    truth = np.array([0] * 300 + [1] * 300 + [-1] * 300)
    pred = np.array([3] * 300 + [4] * 300 + [5] * 250 + [-1] * 50)
    tf, pp = _tables()
    ts = pd.DataFrame(
        {"set_id": [0], "dip": [60.0], "dip_direction": [0.0], "spacing_mean_m": [2.0]}
    )
    ps = pd.DataFrame(
        {"set_id": [9], "dip": [62.0], "dip_direction": [0.0], "spacing_mean_m": [2.1]}
    )
    m = evaluate_segmentation(truth, pred, tf, pp, ts, ps, min_points=200)
    assert m["recall"] == 1.0
    assert m["precision"] == pytest.approx(2 / 3)  # plane 5 (250 points) matches nothing
    assert m["mean_iou"] == 1.0
    assert m["dip_rmse_deg"] == pytest.approx(math.sqrt((1 + 0) / 2))
    assert m["dip_direction_rmse_deg"] == pytest.approx(math.sqrt((4 + 9) / 2))  # wrap 359->1
    assert m["trace_length_rel_error"] == pytest.approx((0.1 + 0.0) / 2)
    assert m["jrc_rmse"] == pytest.approx(math.sqrt(4 / 2))
    assert m["aperture_rmse_mm"] == pytest.approx(1.0) and m["n_aperture_pairs"] == 1
    assert m["spacing_rel_error"] == pytest.approx(0.05)
    assert m["set_orientation_error_deg"] == pytest.approx(2.0)


def test_orientation_against_the_scanned_part_of_the_facets():
    """With the truth's ``scanned_dip`` columns, the same matches are also scored against
    the plane of the part of each facet the scan saw (NaN there: left out); without them
    the figures are not reported."""
    truth = np.array([0] * 300 + [1] * 300 + [2] * 300)
    pred = np.array([3] * 300 + [4] * 300 + [6] * 300)
    tf, pp = _tables()
    tf = pd.concat([tf, tf.iloc[[1]].assign(facet_id=2)], ignore_index=True)
    pp = pd.concat([pp, pp.iloc[[1]].assign(plane_id=6)], ignore_index=True)
    m0 = evaluate_segmentation(truth, pred, tf, pp, min_points=200)
    assert "dip_rmse_scanned_deg" not in m0
    # facet 0 seen in part: plane at 63 / 358 (the estimate 61 / 1 is 2 and 3 deg off);
    # facet 1 as a whole (30 / 120: 0 and 3 deg); facet 2 not scanned enough (NaN)
    tf = tf.assign(
        scanned_dip=[63.0, 30.0, math.nan], scanned_dip_direction=[358.0, 120.0, math.nan]
    )
    m = evaluate_segmentation(truth, pred, tf, pp, min_points=200)
    assert m["dip_rmse_scanned_deg"] == pytest.approx(math.sqrt((4 + 0) / 2))
    assert m["dip_direction_rmse_scanned_deg"] == pytest.approx(math.sqrt((9 + 9) / 2))
    # the whole-exposure figures are unchanged by the extra columns
    assert m["dip_rmse_deg"] == m0["dip_rmse_deg"] == pytest.approx(math.sqrt(1 / 3))


def test_set_orientation_against_the_seen_facets():
    # set 0: two facets of 300 points dipping 30 deg to 000 and one of 50 points dipping
    # 10 deg; the truth table's mean (over all facets) dips 23 deg, the predicted set 30:
    # 7 deg off the table, 0 deg off the mean of the facets the scan saw (>= 200 points)
    def nrm(dip):
        return [0.0, np.sin(np.radians(dip)), np.cos(np.radians(dip))]

    tf = pd.DataFrame(
        {
            "facet_id": [0, 1, 2],
            "set_id": [0, 0, 0],
            "n_points": [300, 300, 50],
            "dip": [30.0, 30.0, 10.0],
            "dip_direction": [0.0, 0.0, 0.0],
            "trace_length_m": [3.0, 3.0, 1.0],
        }
    )
    tf[["nx", "ny", "nz"]] = [nrm(30.0), nrm(30.0), nrm(10.0)]
    truth = np.array([0] * 300 + [1] * 300 + [2] * 50)
    pp = tf.rename(columns={"facet_id": "plane_id"}).iloc[:2]
    pred = np.array([0] * 300 + [1] * 300 + [-1] * 50)
    ts = pd.DataFrame({"set_id": [0], "dip": [23.0], "dip_direction": [0.0]})
    ps = pd.DataFrame({"set_id": [0], "dip": [30.0], "dip_direction": [0.0]})
    m = evaluate_segmentation(truth, pred, tf, pp, ts, ps, min_points=200)
    assert m["set_orientation_error_deg"] == pytest.approx(7.0)
    assert m["set_orientation_error_seen_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["sets"][0]["orientation_error_seen_deg"] == pytest.approx(0.0, abs=1e-6)
    # a predicted set 5 deg steeper is 5 deg off the seen facets
    ps["dip"] = 35.0
    m = evaluate_segmentation(truth, pred, tf, pp, ts, ps, min_points=200)
    assert m["set_orientation_error_seen_deg"] == pytest.approx(5.0)


def test_evaluate_no_prediction_is_flagged_not_crashing():
    truth = np.array([0] * 300)
    tf, pp = _tables()
    m = evaluate_segmentation(truth, np.full(300, -1), tf, pp.iloc[:0])
    assert m["recall"] == 0.0
    assert math.isnan(m["precision"]) and math.isnan(m["dip_rmse_deg"])
    assert "no matches" in m["flags"]


def test_truth_rois_boxes_missed_and_false():
    from jointmap.evaluate.truth_rois import truth_rois

    rng = np.random.default_rng(0)
    # 20 facets: 1 m squares on a horizontal plane, 2 m apart, 400 points each
    xyz, fid = [], []
    for f in range(20):
        p = rng.uniform(0, 1, (400, 3)) * [1, 1, 0] + [2.0 * f, 0, 0]
        xyz.append(p)
        fid.append(np.full(400, f))
    xyz = np.vstack(xyz) + [500_000, 4_000_000, 50]
    fid = np.concatenate(fid)
    rois, info = truth_rois(xyz, fid, margin_m=0.1, miss_share=0.1, false_share=0.1, seed=1)
    assert info["n_missed"] == 2 and info["n_false"] == 2 and info["n_true"] == 18
    assert len(rois) == 20
    covered = set(np.concatenate(rois[:18]).tolist())
    for f in range(20):
        seen = np.isin(np.flatnonzero(fid == f), list(covered)).all()
        assert seen == (f not in info["missed_facets"])
    # a true box holds its whole facet and nothing of the neighbours 1 m away
    assert all(len(np.unique(fid[r])) == 1 and len(r) == 400 for r in rois[:18])


def test_orientation_errors_fold_vertical_flips_only():
    from jointmap.evaluate.metrics import orientation_errors_deg

    # truth 89/010 vs prediction 89.5/190: the same near-vertical plane, normal flipped
    dip_e, dd_e = orientation_errors_deg(
        np.array([89.5, 30.0]),
        np.array([190.0, 190.0]),
        np.array([89.0, 30.0]),
        np.array([10.0, 10.0]),
    )
    np.testing.assert_allclose(dip_e, [1.5, 0.0])
    np.testing.assert_allclose(np.abs(dd_e), [0.0, 180.0])  # a 30-deg plane is not folded


def test_exposed_sets_and_seen_joint_spacing_hand_values():
    # truth set 0 (horizontal planes, normal +z), reference point x0 = (0, 0, 0): joint 10
    # = facets 0 and 1 of one joint plane z = 0.3 (facet centroids 0.28 / 0.33: waviness);
    # joint 11 = facet 2 on z = 2.0; joint 12 = facet 3 on z = 5.0 but with 50 cloud points
    # (unseen). Seen ISRM spacing along the scanline through x0 = 2.0 - 0.3 = 1.7 m; the
    # all-instances value in the table is 2.5 m. Set 1 has one seen facet: not exposed.
    # Facet 5 is a random joint (set_id -1).
    tf = pd.DataFrame(
        {
            "facet_id": [0, 1, 2, 3, 4, 5],
            "set_id": [0, 0, 0, 0, 1, -1],
            "joint_id": [10, 10, 11, 12, 20, 30],
            "n_points": [300, 300, 300, 50, 300, 300],
            "area_m2": [1.0, 3.0, 2.0, 2.0, 1.0, 1.0],
            "centroid_x": [0.0, 3.0, 1.0, 2.0, 0.0, 4.0],
            "centroid_y": [0.0, 1.0, 2.0, 0.0, 0.0, 4.0],
            "centroid_z": [0.28, 0.33, 2.0, 5.0, 0.0, 1.0],
            "dip": [0.0, 0.0, 0.0, 0.0, 80.0, 45.0],
            "dip_direction": [0.0, 0.0, 0.0, 0.0, 90.0, 0.0],
            "nx": [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            "ny": [0.0, 0.0, 0.0, 0.0, 0.0, 0.7071],
            "nz": [1.0, 1.0, 1.0, 1.0, 0.0, 0.7071],
            "trace_length_m": [1.0] * 6,
            "joint_nx": [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            "joint_ny": [0.0, 0.0, 0.0, 0.0, 0.0, 0.7071],
            "joint_nz": [1.0, 1.0, 1.0, 1.0, 0.0, 0.7071],
            "joint_d": [-0.3, -0.3, -2.0, -5.0, 0.0, -3.5355],
        }
    )
    pp = pd.DataFrame(
        {
            "plane_id": [0, 7],
            "dip": [0.0, 45.0],
            "dip_direction": [0.0, 0.0],
            "nx": [0.0, 0.0],
            "ny": [0.0, 0.7071],
            "nz": [1.0, 0.7071],
            "trace_length_m": [1.0, 1.0],
        }
    )
    truth = np.array([0] * 300 + [1] * 300 + [2] * 300 + [3] * 50 + [4] * 300 + [5] * 300)
    pred = np.where(truth == 0, 0, np.where(truth == 5, 7, -1))
    ts = pd.DataFrame(
        {
            "set_id": [0, 1],
            "dip": [0.0, 80.0],
            "dip_direction": [0.0, 90.0],
            "spacing_mean_m": [1.7, 1.0],
            "spacing_all_m": [2.5, 1.0],
            "ref_x": [0.0, 0.0],
            "ref_y": [0.0, 0.0],
            "ref_z": [0.0, 0.0],
        }
    )
    ps = pd.DataFrame(
        {"set_id": [0], "dip": [1.0], "dip_direction": [0.0], "spacing_mean_m": [1.87]}
    )
    m = evaluate_segmentation(truth, pred, tf, pp, ts, ps, min_points=200)
    assert m["n_truth_sets"] == 2 and m["n_truth_sets_exposed"] == 1
    assert m["n_matched_sets"] == 1 and m["n_matched_exposed_sets"] == 1
    (s,) = m["sets"]
    assert s["spacing_true_m"] == pytest.approx(1.7)
    assert m["spacing_rel_error"] == pytest.approx(0.1)
    assert m["spacing_rel_error_all"] == pytest.approx(abs(1.87 - 2.5) / 2.5)
    # recall over the 4 seen set facets (facets 0, 1, 2, 4), 1 matched; the plane on the
    # random joint is a true positive (precision 2/2), recall_all counts it (2 of 5)
    assert m["recall"] == pytest.approx(1 / 4)
    assert m["recall_all"] == pytest.approx(2 / 5)
    assert m["precision"] == 1.0 and m["n_random_facets_counted"] == 1
    # the seen spacing follows min_points: with 50 the unseen joint counts, (5 - 0.3) / 2
    m50 = evaluate_segmentation(truth, pred, tf, pp, ts, ps, min_points=50)
    assert m50["sets"][0]["spacing_true_m"] == pytest.approx(2.35)
    # without joint planes the truth table's value is used; without set columns the
    # exposed figures are absent, not wrong
    m2 = evaluate_segmentation(
        truth, pred, tf.drop(columns=["set_id", "joint_id"]), pp, ts, ps, min_points=200
    )
    assert "n_truth_sets_exposed" not in m2
    assert m2["sets"][0]["spacing_true_m"] == pytest.approx(1.7)


def test_missed_facet_reasons_hand_example():
    # facet 0: 8 of 10 points in no plane; 1: halves in planes 10 and 11; 2: all in plane
    # 12, which facet 3 (same joint 7) dominates; 4: in plane 13, dominated by facet 5 of
    # joint 9; 6: in plane 14, dominated by 12 points of no facet (broken rock)
    f = np.r_[[0] * 10, [1] * 10, [2] * 6, [3] * 10, [4] * 4, [5] * 10, [6] * 5, [-1] * 12]
    p = np.r_[[-1] * 8, [20] * 2, [10] * 5, [11] * 5, [12] * 16, [13] * 14, [14] * 17]
    joint = {0: 0, 1: 1, 2: 7, 3: 7, 4: 8, 5: 9, 6: 10}
    r = missed_facet_reasons(f, p, [0, 1, 2, 4, 6], joint)
    assert r == {
        "unlabelled": [0],
        "split": [1],
        "merged_same_joint": [2],
        "merged_other_joint": [4],
        "merged_rock": [6],
    }
    # without joint ids, a merge into another facet's plane cannot be told apart
    r = missed_facet_reasons(f, p, [2], None)
    assert r["merged_other_joint"] == [2] and not r["merged_same_joint"]
    assert all(not v for v in missed_facet_reasons(f, p, [], joint).values())


def _same_orientation(n: int, **cols) -> pd.DataFrame:
    """A facet or plane table of ``n`` rows, all dipping 60 deg to 000 with 1 m traces
    (the columns ``evaluate_segmentation`` reads), plus ``cols``."""
    base = {
        "dip": [60.0] * n,
        "dip_direction": [0.0] * n,
        "trace_length_m": [1.0] * n,
        "nx": [0.0] * n,
        "ny": [0.0] * n,
        "nz": [1.0] * n,
    }
    return pd.DataFrame({**base, **cols})


def test_evaluate_counts_missed_facets_by_reason():
    truth = np.array([0] * 300 + [1] * 300 + [2] * 300)
    pred = np.array([3] * 300 + [3] * 300 + [-1] * 300)  # 0 and 1 merged, 2 unlabelled
    tf = _same_orientation(3, facet_id=[0, 1, 2], joint_id=[5, 5, 6])
    pp = _same_orientation(1, plane_id=[3], trace_length_m=[2.0])
    m = evaluate_segmentation(truth, pred, tf, pp, min_points=200)
    # the 600-point plane has IoU 0.5 with each 300-point facet and goes to facet 0 (the
    # tie breaks to the lower id), so facet 1 (same joint as 0) and facet 2 are missed
    assert m["recall"] == pytest.approx(1 / 3)
    assert m["missed_by_reason"]["merged_same_joint"] == 1
    assert m["missed_by_reason"]["unlabelled"] == 1
    assert sum(m["missed_by_reason"].values()) == 2


def test_seen_facets_are_counted_in_the_evaluated_cloud():
    # three facets of set 0 with 300 points each in the truth table; the evaluated copy
    # of the cloud was thinned and holds only 150 points of facet 2: the set then shows
    # two facets of >= 200 points, too few (min_set_facets=3) to count as exposed
    truth = np.array([0] * 300 + [1] * 300 + [2] * 150)
    pred = np.array([3] * 300 + [4] * 300 + [-1] * 150)
    tf = _same_orientation(3, facet_id=[0, 1, 2], set_id=[0, 0, 0], n_points=[300] * 3)
    pp = _same_orientation(2, plane_id=[3, 4])
    ts = pd.DataFrame({"set_id": [0], "dip": [60.0], "dip_direction": [0.0]})
    ps = pd.DataFrame({"set_id": [0], "dip": [60.0], "dip_direction": [0.0]})
    m = evaluate_segmentation(truth, pred, tf, pp, ts, ps, min_points=200)
    assert m["recall"] == 1.0  # facet 2 (150 points here) is not counted
    assert m["n_truth_sets_exposed"] == 0
    full = np.array([0] * 300 + [1] * 300 + [2] * 300)
    m = evaluate_segmentation(full, np.r_[pred, [-1] * 150], tf, pp, ts, ps, min_points=200)
    assert m["n_truth_sets_exposed"] == 1 and m["recall"] == pytest.approx(2 / 3)
