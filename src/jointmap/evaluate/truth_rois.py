"""ROIs made from synthetic truth, for testing the ROI-guided path before imagery exists.

Each truth facet gives an axis-aligned box around its points, grown by a margin (like a
detection box back-projected with some slack); a share of facets is "missed" (no box) and
some "false" boxes are placed at random cloud points with the size of a typical facet box.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["truth_rois"]


def truth_rois(
    xyz: np.ndarray,
    facet_id: np.ndarray,
    *,
    margin_m: float = 0.1,
    miss_share: float = 0.05,
    false_share: float = 0.05,
    min_points: int = 200,
    seed: int = 0,
) -> tuple[list[np.ndarray], dict]:
    """Index arrays of ROIs built from per-point truth facet ids.

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
    facet_id : (N,) int ndarray
        Truth facet per point (-1 none).
    margin_m : float
        Growth of each facet's bounding box on every side, metres.
    miss_share, false_share : float
        Share of facets without a box, and number of false boxes as a share of facets.
    min_points : int
        Facets with fewer points get no box (as a detector would not see them).

    Returns
    -------
    rois : list of (M_i,) int64 ndarrays
        Point indices inside each box (true boxes first, then false ones).
    info : dict
        n_true, n_missed, n_false, missed facet ids.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    local = xyz - xyz.min(axis=0)
    fid = np.asarray(facet_id)
    rng = np.random.default_rng(seed)
    ids, counts = np.unique(fid[fid >= 0], return_counts=True)
    ids = ids[counts >= min_points]
    missed = np.sort(rng.choice(ids, size=int(round(miss_share * len(ids))), replace=False))
    tree = cKDTree(local)
    rois: list[np.ndarray] = []
    sizes = []
    for f in ids:
        p = local[fid == f]
        lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
        sizes.append(hi - lo)
        if f in missed:
            continue
        centre, half = (lo + hi) / 2, (hi - lo) / 2
        cand = np.asarray(tree.query_ball_point(centre, np.linalg.norm(half)), dtype=np.int64)
        inside = np.all(np.abs(local[cand] - centre) <= half, axis=1)
        rois.append(np.sort(cand[inside]))
    n_false = int(round(false_share * len(ids)))
    typical = np.median(np.array(sizes), axis=0) if sizes else np.full(3, 2 * margin_m)
    for i in rng.choice(len(local), size=n_false, replace=False) if n_false else []:
        centre, half = local[i], typical / 2
        cand = np.asarray(tree.query_ball_point(centre, np.linalg.norm(half)), dtype=np.int64)
        inside = np.all(np.abs(local[cand] - centre) <= half, axis=1)
        rois.append(np.sort(cand[inside]))
    info = {
        "n_true": len(ids) - len(missed),
        "n_missed": len(missed),
        "n_false": n_false,
        "missed_facets": missed.tolist(),
    }
    return rois, info
