"""Segmentation and parameter accuracy against synthetic ground truth.

Truth facets are matched one-to-one to predicted planes by point IoU (intersection over union
of their point sets), greedily in decreasing IoU, keeping pairs with IoU >= ``min_iou`` (0.5).
Angles in degrees; orientation convention as DESIGN.md (upward normals, dip direction
clockwise from North).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from jointmap.params.fisher import fisher_stats
from jointmap.synth.truth import joint_scanline_spacing

logger = logging.getLogger(__name__)

__all__ = [
    "Matching",
    "match_planes",
    "angle_diff_deg",
    "axial_angle_deg",
    "orientation_errors_deg",
    "evaluate_segmentation",
    "MISS_REASONS",
    "missed_facet_reasons",
]


@dataclass(frozen=True)
class Matching:
    """One-to-one matches between truth facets and predicted planes."""

    facet_id: np.ndarray  # (M,) int, truth facet of each match
    plane_id: np.ndarray  # (M,) int, predicted plane of each match
    iou: np.ndarray  # (M,) float, point IoU of each match
    facet_sizes: dict[int, int]
    plane_sizes: dict[int, int]


def _sizes(labels: np.ndarray) -> dict[int, int]:
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    return dict(zip(ids.tolist(), counts.tolist(), strict=True))


def match_planes(
    truth_facet: np.ndarray, pred_plane: np.ndarray, *, min_iou: float = 0.5
) -> Matching:
    """Greedy one-to-one matching of truth facets and predicted planes by point IoU.

    Parameters
    ----------
    truth_facet, pred_plane : (N,) int arrays
        Per-point truth facet id and predicted plane id (-1 = none), same point order.
    min_iou : float
        Smallest IoU a match may have.
    """
    truth_facet = np.asarray(truth_facet, dtype=np.int64)
    pred_plane = np.asarray(pred_plane, dtype=np.int64)
    if truth_facet.shape != pred_plane.shape:
        raise ValueError(
            f"truth_facet and pred_plane must have the same shape, got {truth_facet.shape} "
            f"and {pred_plane.shape}"
        )
    fs, ps = _sizes(truth_facet), _sizes(pred_plane)
    both = (truth_facet >= 0) & (pred_plane >= 0)
    empty = np.zeros(0, dtype=np.int64)
    if not both.any():
        return Matching(empty, empty, np.zeros(0), fs, ps)
    pairs, inter = np.unique(
        np.column_stack([truth_facet[both], pred_plane[both]]), axis=0, return_counts=True
    )
    f_size = np.array([fs[f] for f in pairs[:, 0]])
    p_size = np.array([ps[p] for p in pairs[:, 1]])
    iou = inter / (f_size + p_size - inter)
    order = np.lexsort((pairs[:, 1], pairs[:, 0], -iou))  # deterministic tie-break
    used_f: set[int] = set()
    used_p: set[int] = set()
    mf, mp, mi = [], [], []
    for i in order:
        if iou[i] < min_iou:
            break
        f, p = int(pairs[i, 0]), int(pairs[i, 1])
        if f in used_f or p in used_p:
            continue
        used_f.add(f)
        used_p.add(p)
        mf.append(f)
        mp.append(p)
        mi.append(float(iou[i]))
    return Matching(
        np.array(mf, dtype=np.int64), np.array(mp, dtype=np.int64), np.array(mi), fs, ps
    )


#: Why a truth facet went unmatched (:func:`missed_facet_reasons`).
MISS_REASONS = ("unlabelled", "split", "merged_same_joint", "merged_other_joint", "merged_rock")


def missed_facet_reasons(
    truth_facet: np.ndarray,
    pred_plane: np.ndarray,
    missed: np.ndarray,
    joint_of: dict[int, int] | None = None,
) -> dict[str, list[int]]:
    """Sort unmatched truth facets by what the segmentation did with their points.

    For each facet of ``missed``: ``unlabelled`` when at least half its points lie in no
    plane; otherwise, with P the plane that holds most of its points and D the truth facet
    with most points in P (-1: points of no facet): ``split`` when D is the facet itself
    (it dominates P, but P holds under half of it or too many other points for IoU 0.5),
    ``merged_same_joint`` when D is another exposure of the facet's joint (``joint_of``:
    facet id -> joint id; two coplanar exposures joined into one plane),
    ``merged_other_joint`` when D belongs to another joint (or ``joint_of`` is not given),
    ``merged_rock`` when D is -1 (the facet went into a plane of broken rock, rubble or
    vegetation points).

    Returns
    -------
    dict
        Reason -> sorted facet ids, one key per :data:`MISS_REASONS`.
    """
    f = np.asarray(truth_facet, dtype=np.int64)
    p = np.asarray(pred_plane, dtype=np.int64)
    out: dict[str, list[int]] = {r: [] for r in MISS_REASONS}
    missed = np.unique(np.asarray(missed, dtype=np.int64))
    if not len(missed):
        return out
    base = int(p.max(initial=-1)) + 2
    key, cnt = np.unique((f + 1) * base + (p + 1), return_counts=True)
    pairs = np.column_stack([key // base - 1, key % base - 1])
    on = pairs[:, 1] >= 0
    # dominant truth facet of each plane: most points, ties to the lower facet id
    o = np.lexsort((pairs[on, 0], -cnt[on], pairs[on, 1]))
    pp, pf = pairs[on][o, 1], pairs[on][o, 0]
    first = np.r_[np.ones(min(len(pp), 1), bool), pp[1:] != pp[:-1]]
    dominant = dict(zip(pp[first].tolist(), pf[first].tolist(), strict=True))
    for fid in missed.tolist():
        sel = pairs[:, 0] == fid
        if not sel.any():
            continue
        total = int(cnt[sel].sum())
        mine = pairs[sel]
        c = cnt[sel]
        none = int(c[mine[:, 1] < 0].sum())
        if 2 * none >= total or not (mine[:, 1] >= 0).any():
            out["unlabelled"].append(fid)
            continue
        lab = mine[:, 1] >= 0
        top = int(mine[lab][np.argmax(c[lab]), 1])
        d = dominant[top]
        if d == fid:
            reason = "split"
        elif d < 0:
            reason = "merged_rock"
        elif joint_of is not None and joint_of.get(d, -1) == joint_of.get(fid, -2):
            reason = "merged_same_joint"
        else:
            reason = "merged_other_joint"
        out[reason].append(fid)
    return out


def angle_diff_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed smallest difference a - b of azimuths (deg), wrapped to [-180, 180)."""
    return (np.asarray(a, float) - np.asarray(b, float) + 180.0) % 360.0 - 180.0


def orientation_errors_deg(
    dip_pred: np.ndarray, dd_pred: np.ndarray, dip_true: np.ndarray, dd_true: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Dip and dip-direction errors (deg) of predicted planes against truth, axially.

    A plane's upward normal is undefined for a vertical plane: a near-vertical plane whose
    fitted normal crossed the horizon is reported as (dip, dd) while the truth reads
    (~dip, dd + 180). Both normals of the prediction are therefore compared, the lower
    hemisphere one written as (180 - dip, dd + 180), and the representation nearer the
    truth (in dip-direction) is used; for planes with dip well below 90 deg this is always
    the upward one, so nothing changes there.
    """
    alt_dip = 180.0 - dip_pred
    alt_dd = (dd_pred + 180.0) % 360.0
    d_up = angle_diff_deg(dd_pred, dd_true)
    d_alt = angle_diff_deg(alt_dd, dd_true)
    use_alt = (np.abs(d_alt) < np.abs(d_up)) & (np.abs(alt_dip - dip_true) < 10.0)
    dip_err = np.where(use_alt, alt_dip - dip_true, dip_pred - dip_true)
    dd_err = np.where(use_alt, d_alt, d_up)
    return dip_err, dd_err


def axial_angle_deg(n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """Angle (deg, 0-90) between unit axes (sign of the normals ignored)."""
    n1 = np.atleast_2d(n1)
    n2 = np.atleast_2d(n2)
    cos = np.abs(np.sum(n1 * n2, axis=1)) / (
        np.linalg.norm(n1, axis=1) * np.linalg.norm(n2, axis=1)
    )
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def _rmse(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def _mean(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.mean(x)) if x.size else math.nan


def _normals(df: pd.DataFrame) -> np.ndarray:
    return df[["nx", "ny", "nz"]].to_numpy(float)


def _set_normals(df: pd.DataFrame) -> np.ndarray:
    dip = np.radians(df["dip"].to_numpy(float))
    dd = np.radians(df["dip_direction"].to_numpy(float))
    return np.column_stack([np.sin(dip) * np.sin(dd), np.sin(dip) * np.cos(dd), np.cos(dip)])


def _match_sets(truth_sets: pd.DataFrame, pred_sets: pd.DataFrame, max_deg: float):
    """Greedy one-to-one matching of sets by the axial angle between mean normals."""
    if truth_sets.empty or pred_sets.empty:
        return []
    tn, pn = _set_normals(truth_sets), _set_normals(pred_sets)
    ang = np.array([[axial_angle_deg(t, p)[0] for p in pn] for t in tn])
    pairs = []
    used_t: set[int] = set()
    used_p: set[int] = set()
    for flat in np.argsort(ang, axis=None, kind="stable"):
        i, j = np.unravel_index(flat, ang.shape)
        if ang[i, j] > max_deg:
            break
        if i in used_t or j in used_p:
            continue
        used_t.add(int(i))
        used_p.add(int(j))
        pairs.append((int(i), int(j), float(ang[i, j])))
    return pairs


JOINT_COLUMNS = ("set_id", "joint_id", "n_points", "joint_nx", "joint_ny", "joint_nz", "joint_d")


def seen_joint_spacing_m(
    truth_facets: pd.DataFrame,
    set_id: int,
    mean_normal: np.ndarray,
    ref_point: np.ndarray,
    *,
    min_points: int,
) -> float:
    """Truth ISRM normal set spacing of one set over the joints the scan saw.

    The generator's definition (``jointmap.synth.truth``): each joint of the set with a
    facet of at least ``min_points`` cloud points crosses the scanline through the site's
    reference point x0 along the set mean normal m at t = -(d + n . x0) / (n . m), (n, d)
    its joint plane (``joint_nx, joint_ny, joint_nz, joint_d``); the spacing is the mean
    of the gaps between the sorted t. NaN with fewer than two seen joints or without the
    columns it needs.
    """
    if not set(JOINT_COLUMNS).issubset(truth_facets.columns):
        return math.nan
    gaps = joint_scanline_spacing(
        truth_facets, set_id, mean_normal, ref_point, min_points=min_points
    )
    return float(gaps.mean()) if len(gaps) else math.nan


def _seen_set_angle_deg(
    truth_facets: pd.DataFrame, set_id: int, pred_normal: np.ndarray, min_points: int
) -> float:
    """Axial angle (deg) between a predicted set mean and the Fisher mean of the truth
    facets of the set that the scan saw (>= ``min_points`` points, as the spacing truth
    counts them); NaN without such facets or normal columns."""
    need = {"set_id", "n_points", "nx", "ny", "nz"}
    if not need.issubset(truth_facets.columns):
        return math.nan
    f = truth_facets[(truth_facets["set_id"] == set_id) & (truth_facets["n_points"] >= min_points)]
    if not len(f):
        return math.nan
    m = fisher_stats(f[["nx", "ny", "nz"]].to_numpy(float)).mean_normal
    return float(axial_angle_deg(m, pred_normal)[0])


def evaluate_segmentation(
    truth_facet: np.ndarray,
    pred_plane: np.ndarray,
    truth_facets: pd.DataFrame,
    pred_planes: pd.DataFrame,
    truth_sets: pd.DataFrame | None = None,
    pred_sets: pd.DataFrame | None = None,
    *,
    min_iou: float = 0.5,
    min_points: int = 200,
    set_match_deg: float = 20.0,
    min_set_facets: int = 3,
) -> dict:
    """Accuracy metrics of a segmentation against truth (the paper's Tables 6-8 columns).

    Recall is over the truth *set* facets (``set_id`` >= 0 where the column exists) with
    at least ``min_points`` points; plane precision is the share of predicted planes with
    at least ``min_points`` points that match a truth facet, a set facet or a random joint
    (``set_id = -1``: a real discontinuity of no set, see ``jointmap.synth.truth``), so a
    plane found on a random joint is no false positive. ``recall_all`` counts the random
    joints too. Orientation, trace, JRC and aperture errors are over all matches (random
    joints are measured like any discontinuity); set metrics are over the truth sets
    (``set_id`` >= 0). Relative errors are ``|pred - true| / true``, averaged over
    matches. Every method (ours, the baselines, CloudCompare) is scored by this function.

    Returns
    -------
    dict
        recall, precision, mean_iou, dip_rmse_deg, dip_direction_rmse_deg (wrapped),
        normal_angle_rmse_deg, where the truth facets carry ``scanned_dip`` /
        ``scanned_dip_direction`` (the plane of the part of the facet the scan saw,
        :mod:`jointmap.synth.truth`) also dip_rmse_scanned_deg and
        dip_direction_rmse_scanned_deg against those, trace_length_rel_error, jrc_rmse,
        aperture_rmse_mm,
        spacing_rel_error (mean over matched sets), set_orientation_error_deg (against the
        truth set table's mean, which the generator takes over all facets of the set, also
        those of a few points; per set and mean), set_orientation_error_seen_deg (against
        the Fisher mean of the set's facets of >= ``min_points`` points, those the scan saw),
        counts, and ``flags`` (reasons a figure could not be computed). With truth facets
        that carry ``set_id`` (and ``joint_id``, centroids, areas), also
        ``n_truth_sets_exposed`` (truth sets with at least ``min_set_facets`` facets of
        ``min_points`` points: the sets the cloud can show), ``n_matched_exposed_sets``.
        ``spacing_rel_error`` is against the truth ISRM normal set spacing of the joints
        the scan saw (:func:`seen_joint_spacing_m` at ``min_points``, where the truth has
        joint planes and a reference point; else the truth table's ``spacing_mean_m``);
        ``spacing_rel_error_all`` against every instance of the set in the model
        (``spacing_all_m``). ``missed_by_reason``: the unmatched set facets of
        ``min_points`` points counted by :func:`missed_facet_reasons`. A facet's points
        are counted in ``truth_facet`` (the evaluated cloud), not taken from the table's
        ``n_points``, everywhere a facet must have ``min_points`` points.
    """
    m = match_planes(truth_facet, pred_plane, min_iou=min_iou)
    flags: list[str] = []
    if {"facet_id", "n_points"}.issubset(truth_facets.columns):
        # "seen" (spacing joints, seen-set means, exposed sets) counts the facet's points
        # in the evaluated cloud, as recall does: a thinned or cropped copy of a site sees
        # fewer points of each facet than the truth table's full-density ``n_points``
        sizes = truth_facets["facet_id"].map(m.facet_sizes).fillna(0).astype(np.int64)
        truth_facets = truth_facets.assign(n_points=sizes.to_numpy())
    big_all = {f for f, n in m.facet_sizes.items() if n >= min_points}
    big_f = big_all
    if "set_id" in truth_facets.columns:
        random_ids = set(
            truth_facets.loc[truth_facets["set_id"] < 0, "facet_id"].astype(int).tolist()
        )
        big_f = big_all - random_ids
    big_p = {p for p, n in m.plane_sizes.items() if n >= min_points}
    n_rec = sum(1 for f in m.facet_id if int(f) in big_f)
    n_rec_all = sum(1 for f in m.facet_id if int(f) in big_all)
    n_prec = sum(1 for p in m.plane_id if int(p) in big_p)
    recall = n_rec / len(big_f) if big_f else math.nan
    precision = n_prec / len(big_p) if big_p else math.nan
    if not big_f:
        flags.append("no truth facet has enough points")
    if not big_p:
        flags.append("no predicted plane has enough points")

    tf = truth_facets.set_index("facet_id").loc[m.facet_id] if len(m.facet_id) else None
    pp = pred_planes.set_index("plane_id").loc[m.plane_id] if len(m.plane_id) else None
    out: dict = {
        "n_points": int(np.asarray(truth_facet).size),
        "n_truth_facets": len(m.facet_sizes),
        "n_truth_facets_counted": len(big_f),
        "n_pred_planes": len(m.plane_sizes),
        "n_pred_planes_counted": len(big_p),
        "n_matches": len(m.facet_id),
        "min_iou": min_iou,
        "min_points": min_points,
        "recall": recall,
        "recall_all": n_rec_all / len(big_all) if big_all else math.nan,
        "n_random_facets_counted": len(big_all) - len(big_f),
        "precision": precision,
        "mean_iou": _mean(m.iou),
    }
    joint_of = None
    if {"facet_id", "joint_id"}.issubset(truth_facets.columns):
        joint_of = dict(
            zip(
                truth_facets["facet_id"].astype(int).tolist(),
                truth_facets["joint_id"].astype(int).tolist(),
                strict=True,
            )
        )
    unmatched = np.array(sorted(big_f - {int(x) for x in m.facet_id}), dtype=np.int64)
    why = missed_facet_reasons(truth_facet, pred_plane, unmatched, joint_of)
    out["missed_by_reason"] = {k: len(v) for k, v in why.items()}
    if tf is not None:
        t, p = tf.reset_index(), pp.reset_index()
        dip_err, dd_err = orientation_errors_deg(
            p["dip"].to_numpy(float),
            p["dip_direction"].to_numpy(float),
            t["dip"].to_numpy(float),
            t["dip_direction"].to_numpy(float),
        )
        out["dip_rmse_deg"] = _rmse(dip_err)
        out["dip_direction_rmse_deg"] = _rmse(dd_err)
        out["normal_angle_rmse_deg"] = _rmse(axial_angle_deg(_normals(p), _normals(t)))
        if {"scanned_dip", "scanned_dip_direction"}.issubset(t.columns):
            # against the plane of the part of each facet the scan saw (generator truth)
            ok = np.isfinite(t["scanned_dip"].to_numpy(float))
            dip_s, dd_s = orientation_errors_deg(
                p["dip"].to_numpy(float)[ok],
                p["dip_direction"].to_numpy(float)[ok],
                t["scanned_dip"].to_numpy(float)[ok],
                t["scanned_dip_direction"].to_numpy(float)[ok],
            )
            out["dip_rmse_scanned_deg"] = _rmse(dip_s)
            out["dip_direction_rmse_scanned_deg"] = _rmse(dd_s)
        out["trace_length_rel_error"] = _mean(
            np.abs(p["trace_length_m"].to_numpy() - t["trace_length_m"].to_numpy())
            / t["trace_length_m"].to_numpy()
        )
        out["jrc_rmse"] = (
            _rmse(p["jrc"].to_numpy() - t["jrc"].to_numpy())
            if "jrc" in p and "jrc" in t
            else math.nan
        )
        if "aperture_mm" in p and "aperture_mm" in t:
            both = np.isfinite(p["aperture_mm"].to_numpy()) & np.isfinite(
                t["aperture_mm"].to_numpy()
            )
            out["aperture_rmse_mm"] = _rmse(
                (p["aperture_mm"].to_numpy() - t["aperture_mm"].to_numpy())[both]
            )
            out["n_aperture_pairs"] = int(both.sum())
        else:
            out["aperture_rmse_mm"] = math.nan
    else:
        flags.append("no matches")
        for key in (
            "dip_rmse_deg",
            "dip_direction_rmse_deg",
            "normal_angle_rmse_deg",
            "trace_length_rel_error",
            "jrc_rmse",
            "aperture_rmse_mm",
        ):
            out[key] = math.nan

    per_set = []
    exposed: set[int] | None = None
    if "set_id" in truth_facets.columns and "n_points" in truth_facets.columns:
        seen = truth_facets[truth_facets["n_points"] >= min_points]
        cnt = seen.groupby("set_id").size()
        exposed = {int(k) for k, v in cnt.items() if k >= 0 and v >= min_set_facets}
    if truth_sets is not None and pred_sets is not None:
        if "set_id" in truth_sets.columns:
            truth_sets = truth_sets[truth_sets["set_id"] >= 0]
        tnorm = _set_normals(truth_sets) if len(truth_sets) else np.zeros((0, 3))
        has_ref = {"ref_x", "ref_y", "ref_z"}.issubset(truth_sets.columns)
        pnorm = _set_normals(pred_sets) if len(pred_sets) else np.zeros((0, 3))
        for i, j, ang in _match_sets(truth_sets, pred_sets, set_match_deg):
            ts, ps_ = truth_sets.iloc[i], pred_sets.iloc[j]
            ang_seen = _seen_set_angle_deg(truth_facets, int(ts["set_id"]), pnorm[j], min_points)
            p_sp = float(ps_.get("spacing_mean_m", math.nan))
            t_sp = math.nan
            if has_ref:
                ref = ts[["ref_x", "ref_y", "ref_z"]].to_numpy(float)
                t_sp = seen_joint_spacing_m(
                    truth_facets, int(ts["set_id"]), tnorm[i], ref, min_points=min_points
                )
            if not t_sp > 0:
                t_sp = float(ts.get("spacing_mean_m", math.nan))
            a_sp = float(ts.get("spacing_all_m", math.nan))
            per_set.append(
                {
                    "truth_set_id": int(ts["set_id"]),
                    "pred_set_id": int(ps_["set_id"]),
                    "orientation_error_deg": ang,
                    "orientation_error_seen_deg": ang_seen,
                    "spacing_true_m": t_sp,
                    "spacing_pred_m": p_sp,
                    "spacing_rel_error": abs(p_sp - t_sp) / t_sp if t_sp > 0 else math.nan,
                    "spacing_true_all_m": a_sp,
                    "spacing_rel_error_all": (abs(p_sp - a_sp) / a_sp if a_sp > 0 else math.nan),
                    "exposed": None if exposed is None else int(ts["set_id"]) in exposed,
                }
            )
        out["n_truth_sets"] = len(truth_sets)
        out["n_pred_sets"] = len(pred_sets)
        out["n_matched_sets"] = len(per_set)
        if exposed is not None:
            out["n_truth_sets_exposed"] = len(exposed)
            out["n_matched_exposed_sets"] = sum(1 for s in per_set if s["exposed"])
    out["sets"] = per_set
    out["spacing_rel_error"] = _mean([s["spacing_rel_error"] for s in per_set])
    out["spacing_rel_error_all"] = _mean([s["spacing_rel_error_all"] for s in per_set])
    out["set_orientation_error_deg"] = _mean([s["orientation_error_deg"] for s in per_set])
    out["set_orientation_error_seen_deg"] = _mean(
        [s["orientation_error_seen_deg"] for s in per_set]
    )
    out["flags"] = flags
    logger.info(
        "evaluate: %d/%d facets matched (recall %.3f, precision %.3f, mean IoU %.3f)",
        n_rec,
        len(big_f),
        recall,
        precision,
        out["mean_iou"],
    )
    return out
