"""Baseline segmentations, selectable by name and scored by the same evaluation code.

Frame: the cloud's projected CRS, x = East, y = North, z = Up, metres; plane normals upward
(n_z >= 0); dip / dip direction in degrees (DESIGN.md). Coordinates are shifted to a local
origin (the median point) in float64 before any arithmetic.

Every method returns the :class:`~jointmap.segment.SegmentResult` of
:func:`~jointmap.segment.segment_cloud`: per-point ``plane_id`` / ``set_id`` / ``roi_id`` /
``normals`` in input order and a plane table with :data:`~jointmap.segment.PLANE_COLUMNS`.
The plane table, the set clustering and the carry-back from the thinned working set to all
points are shared code (:func:`plane_table`, :func:`finish_labels`), so methods differ only in
how they label the working points (Liu et al. 2026, Sec. 3.3.1, Table 6):

``jointmap``
    :func:`jointmap.segment.segment_cloud` (the project's method).
``ransac``
    Global sequential RANSAC (Fischler & Bolles 1981): best plane by inlier count, remove its
    inliers, repeat. No connectivity split, so coplanar separate exposures become one plane.
``region_growing``
    Rabbani et al. (2006): seeds in order of increasing curvature, growth over the k-NN graph
    while the normal angle to the current seed is below theta; neighbours with curvature
    below c become seeds themselves.
``dbscan_ransac``
    The paper's cascade without ROIs: PCA normals, DBSCAN (Ester et al. 1996) on the axial
    normals of planar points, sequential RANSAC inside each normal cluster. No connectivity
    split and no merging.
``open3d_patches``
    :meth:`open3d.geometry.PointCloud.detect_planar_patches` (Araujo & Oliveira 2020); a point
    belongs to a patch when it lies inside the patch's oriented box and within a distance band
    of its plane.
``cloudcompare``
    CloudCompare's RANSAC shape detection (Schnabel et al. 2007) run headless, planes split
    into connected exposures (:mod:`jointmap.segment.cloudcompare`).

Thresholds are multiples of the median point spacing s and of the measured noise, never
absolute distances: the inlier distance is max(3 sigma, 0.25 s) with sigma the median
local scatter of planar working points (the same rule as ``segment_cloud``), and angle
thresholds are multiples of the measured normal noise.

References
----------
.. [1] Fischler, M. A., Bolles, R. C. (1981). Random sample consensus. Commun. ACM 24(6),
   381-395. :DOI:`10.1145/358669.358692`
.. [2] Rabbani, T., van den Heuvel, F. A., Vosselman, G. (2006). Segmentation of point clouds
   using smoothness constraint. IAPRS 36(5), 248-253.
.. [3] Ester, M., Kriegel, H.-P., Sander, J., Xu, X. (1996). A density-based algorithm for
   discovering clusters in large spatial databases with noise. KDD-96, 226-231.
.. [4] Araujo, A. M. C., Oliveira, M. M. (2020). A robust statistics approach for plane
   detection in unorganized point clouds. Pattern Recognition 100, 107115.
   :DOI:`10.1016/j.patcog.2019.107115`
.. [5] Schnabel, R., Wahl, R., Klein, R. (2007). Efficient RANSAC for point-cloud shape
   detection. Computer Graphics Forum 26(2), 214-226. :DOI:`10.1111/j.1467-8659.2007.01016.x`
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import pandas as pd

from jointmap.segment.normals import (
    LocalGeometry,
    local_geometry,
    median_spacing_m,
    working_set,
)
from jointmap.segment.pipeline import (
    PLANE_COLUMNS,
    SET_COLUMNS,
    SegmentConfig,
    SegmentResult,
    _empty_frame,
    _plane_table,
    _point_plane_res,
    _robust_sigma,
    roi_union,
    segment_cloud,
    set_table,
)
from jointmap.segment.planes import fit_plane_lsq, moments_fit
from jointmap.segment.sets import assign_sets, find_sets

__all__ = [
    "METHODS",
    "segment_with",
    "plane_table",
    "finish_labels",
    "sequential_ransac",
    "ransac_baseline",
    "region_growing_baseline",
    "dbscan_ransac_baseline",
    "open3d_patches_baseline",
]

logger = logging.getLogger(__name__)

# Baselines thin harder than segment_cloud: DBSCAN and the pure-Python parts need it.
_BASELINE_MAX_WORKING = 400_000


# ----------------------------------------------------------------------------------------
# shared machinery
# ----------------------------------------------------------------------------------------
@dataclass
class Workspace:
    """Prepared cloud shared by the baselines (internal; documented for maintainers).

    ``p`` are the active input points relative to ``origin``; ``w`` the voxel working set
    (``inv`` maps each active point to its voxel), ``geo`` its PCA geometry, ``planar`` its
    locally planar points. ``thr_m`` is the inlier distance for working points and
    ``thr_raw_m`` the one for input points; ``r_conn_m`` the longest neighbour edge.
    """

    method: str
    cfg: SegmentConfig
    t0: float
    n_all: int
    act: np.ndarray
    origin: np.ndarray
    p: np.ndarray
    roi_id: np.ndarray
    sp: float = np.nan
    w: np.ndarray | None = None
    inv: np.ndarray | None = None
    geo: LocalGeometry | None = None
    planar: np.ndarray | None = None
    thr_m: float = np.nan
    thr_raw_m: float = np.nan
    r_conn_m: float = np.nan
    min_work: int = 10
    normal_noise_deg: float = np.nan
    warnings: list[str] = field(default_factory=list)
    flags: dict = field(default_factory=dict)

    def result(self, plane_id=None, set_id=None, normals=None, planes=None, sets=None):
        """Assemble the SegmentResult (empty where arguments are None)."""
        n = self.n_all
        pid = np.full(n, -1, np.int32) if plane_id is None else plane_id
        sid = np.full(n, -1, np.int16) if set_id is None else set_id
        nrm = np.full((n, 3), np.nan, np.float32) if normals is None else normals
        planes = _empty_frame(PLANE_COLUMNS) if planes is None else planes
        sets = _empty_frame(SET_COLUMNS) if sets is None else sets
        if len(planes) == 0:
            self.flags["status"] = "empty"
            if not self.flags["reasons"]:
                self.flags["reasons"].append("no_planes")
                self.warnings.append("no plane passed the size and fit criteria")
        self.flags["wall_s"] = time.perf_counter() - self.t0
        for w_ in self.warnings:
            logger.warning("%s: %s", self.method, w_)
        logger.info(
            "%s: %d points -> %d planes, %d sets in %.1f s (status %s)",
            self.method,
            n,
            len(planes),
            len(sets),
            self.flags["wall_s"],
            self.flags["status"],
        )
        return SegmentResult(pid, sid, self.roi_id, nrm, planes, sets, self.warnings, self.flags)

    def fail(self, code: str, msg: str) -> SegmentResult:
        self.flags["reasons"].append(code)
        self.warnings.append(msg)
        return self.result()

    def normals_out(self) -> np.ndarray:
        out = np.full((self.n_all, 3), np.nan, np.float32)
        if self.geo is not None:
            out[self.act] = self.geo.normals[self.inv].astype(np.float32)
        return out


def _active_points(xyz, rois, n_all):
    """ROI union and first-ROI ids, as segment_cloud does."""
    active, roi_id, empty = roi_union(rois, n_all)
    finite = np.isfinite(xyz).all(axis=1)
    return np.flatnonzero(active & finite), roi_id, empty, int((~finite).sum())


def prepare(
    method: str,
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None,
    spacing_m: float | None,
    config: SegmentConfig,
    max_working_points: int = _BASELINE_MAX_WORKING,
) -> Workspace | SegmentResult:
    """Validate, shift to a local origin, thin to a working set and compute PCA geometry.

    Returns a :class:`Workspace`, or an empty flagged SegmentResult when the data cannot be
    segmented (too few points, degenerate geometry, no planar surface).

    Raises
    ------
    ValueError
        If ``xyz`` is not (N, 3), ``spacing_m`` <= 0 or an ROI index is out of range.
    """
    t0 = time.perf_counter()
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    if spacing_m is not None and not spacing_m > 0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    xyz = xyz.astype(np.float64, copy=False)
    n_all = len(xyz)
    act, roi_id, empty_rois, n_bad = _active_points(xyz, rois, n_all)
    origin = np.median(xyz[act], axis=0) if len(act) else np.zeros(3)
    cfg = config
    ws = Workspace(
        method=method,
        cfg=cfg,
        t0=t0,
        n_all=n_all,
        act=act,
        origin=origin,
        p=xyz[act] - origin,
        roi_id=roi_id,
        flags={
            "status": "ok",
            "reasons": [],
            "method": method,
            "config": asdict(cfg),
            "n_input": n_all,
            "n_active": len(act),
            "origin": origin.tolist(),
        },
    )
    if empty_rois:
        ws.flags["reasons"].append("empty_rois")
        ws.flags["empty_rois"] = empty_rois
        ws.warnings.append(f"{len(empty_rois)} ROI(s) without points: {empty_rois[:20]}")
    if n_bad:
        ws.flags["reasons"].append("nonfinite_points")
        ws.warnings.append(f"{n_bad} points with non-finite coordinates ignored")
    if len(act) < cfg.min_points:
        return ws.fail(
            "too_few_points",
            f"{len(act)} valid points to segment, need at least min_points={cfg.min_points}",
        )
    p = ws.p
    ev = np.linalg.eigvalsh(np.cov(p[:: max(1, len(p) // 200_000)].T))
    if not ev[2] > 0:
        return ws.fail("duplicated", "all points coincide (duplicated)")
    if ev[1] < 1e-10 * ev[2]:
        return ws.fail("collinear", "all points are collinear: no plane can be defined")
    sp = spacing_m if spacing_m is not None else median_spacing_m(p, rng=cfg.seed)
    if not (np.isfinite(sp) and sp > 0):
        return ws.fail("duplicated", "point spacing is zero or undefined (duplicated points)")
    ws.sp = float(sp)
    thinned = working_set(
        p,
        sp,
        voxel_spacings=cfg.voxel_spacings,
        max_points=min(cfg.max_working_points, max_working_points),
    )
    w, inv, voxel = thinned.xyz, thinned.inverse, thinned.voxel_m
    s_w = max(voxel, sp)
    k = int(np.clip(round(np.pi * (cfg.normal_radius_spacings * sp / s_w) ** 2), 10, 48))
    if len(w) < 30:
        return ws.fail("too_few_points", f"only {len(w)} working points after thinning")
    geo = local_geometry(w, k=k)
    fin = np.isfinite(geo.normals[:, 0])
    curv = geo.curvature
    cthr = float(
        min(max(cfg.curvature_max, 2.0 * np.nanmedian(curv[fin]) if fin.any() else 0.0), 0.1)
    )
    planar = fin & (curv <= cthr)
    ws.w, ws.inv, ws.geo, ws.planar = w, inv, geo, planar
    if planar.sum() < max(30, 0.01 * len(w)):
        return ws.fail(
            "no_planar_surfaces",
            f"only {int(planar.sum())} of {len(w)} working points lie on locally planar surfaces",
        )
    sigma_w = float(np.nanmedian(geo.sigma_m[planar]))
    # input-point noise: offsets of the points from their voxel's tangent plane
    pl_pt = planar[inv]
    res_raw = np.abs(np.einsum("ij,ij->i", p[pl_pt] - w[inv[pl_pt]], geo.normals[inv[pl_pt]]))
    sigma_raw = float(1.4826 * np.median(res_raw)) if len(res_raw) else sigma_w
    ws.thr_m = max(3.0 * sigma_w, 0.25 * sp)
    ws.thr_raw_m = max(3.0 * max(sigma_raw, sigma_w), 0.25 * sp)
    ws.r_conn_m = cfg.connect_spacings * s_w
    ws.min_work = max(10, int(0.5 * cfg.min_plane_points / thinned.points_per_voxel))
    # normal noise: median angle between a planar point's normal and its neighbours'
    nb = geo.knn_idx[planar, 1 : min(9, geo.knn_idx.shape[1])]
    cos_nb = np.abs(np.einsum("ij,ikj->ik", geo.normals[planar], np.nan_to_num(geo.normals[nb])))
    ws.normal_noise_deg = float(np.degrees(np.arccos(np.clip(np.median(cos_nb), 0.0, 1.0))))
    ws.flags.update(
        spacing_m=ws.sp,
        voxel_m=voxel,
        n_working=len(w),
        k=k,
        curvature_threshold=cthr,
        n_planar_working=int(planar.sum()),
        sigma_working_m=sigma_w,
        sigma_input_m=sigma_raw,
        distance_m=ws.thr_m,
        distance_input_m=ws.thr_raw_m,
        normal_noise_deg=ws.normal_noise_deg,
    )
    logger.info(
        "%s: %d active points -> %d working (voxel %.4f m, spacing %.4f m), k=%d, "
        "inlier distance %.4f m (input %.4f m), normal noise %.2f deg",
        method,
        len(p),
        len(w),
        voxel,
        sp,
        k,
        ws.thr_m,
        ws.thr_raw_m,
        ws.normal_noise_deg,
    )
    return ws


def plane_sets(normals: np.ndarray, counts: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """Cluster plane normals into sets (density peaks, weighted by plane size).

    Each plane's normal is repeated in proportion to its point count (5000 samples in all,
    at least one per plane) and handed to :func:`jointmap.segment.sets.find_sets`; planes are
    then assigned to the nearest set mean within ``cfg.assign_max_deg``.

    Returns
    -------
    (P,) int16 ndarray
        Set per plane, -1 none.
    """
    normals = np.asarray(normals, float)
    out = np.full(len(normals), -1, np.int16)
    ok = np.isfinite(normals[:, 0]) if len(normals) else np.zeros(0, bool)
    if ok.sum() == 0:
        return out
    c = np.asarray(counts, float)[ok]
    rep = np.maximum(1, np.round(5000 * c / c.sum())).astype(int)
    sample = np.repeat(normals[ok], rep, axis=0)
    model = find_sets(
        sample,
        kde_cone_deg=cfg.kde_cone_deg,
        peak_separation_deg=cfg.peak_separation_deg,
        min_set_share=cfg.min_set_share,
        assign_max_deg=cfg.assign_max_deg,
        max_sets=cfg.max_sets,
        rng=cfg.seed,
    )
    if len(model.means):
        out[ok] = assign_sets(normals[ok], model.means, assign_max_deg=cfg.assign_max_deg)
    return out


def plane_table(
    xyz: np.ndarray,
    plane_id: np.ndarray,
    *,
    set_of_plane: np.ndarray | None = None,
    roi_id: np.ndarray | None = None,
    spacing_m: float | None = None,
    config: SegmentConfig | None = None,
    origin: np.ndarray | None = None,
) -> pd.DataFrame:
    """Plane table (:data:`PLANE_COLUMNS`) of labelled points, the same code for every method.

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
        Points, world frame (or already local when ``origin`` is given).
    plane_id : (N,) int ndarray
        Plane per point, 0..P-1, -1 none; every id in 0..P-1 must hold >= 3 points.
    set_of_plane : (P,) int ndarray, optional
        Set per plane (-1 none); None: all -1.
    roi_id : (N,) int ndarray, optional
        ROI per point; a plane gets the ROI holding most of its points.
    spacing_m : float, optional
        Median point spacing (roughness step, area cell); estimated when None.
    config : SegmentConfig, optional
        Parameter settings (roughness window, aperture limits, slope face, size flag).
    origin : (3,) ndarray, optional
        If given, ``xyz`` is relative to it and the table is returned in world coordinates.

    Returns
    -------
    pandas.DataFrame
        Fit (least squares over all the plane's points), orientation, centroid (world), RMS,
        trace length, area, persistence, roughness, JRC, aperture and flags, computed by
        :func:`jointmap.segment.pipeline._plane_table` exactly as for ``segment_cloud``.
    """
    cfg = config or SegmentConfig()
    xyz = np.asarray(xyz, np.float64)
    lab = np.asarray(plane_id, np.int64)
    if origin is None:
        fin = np.isfinite(xyz).all(axis=1)
        origin = np.median(xyz[fin], axis=0) if fin.any() else np.zeros(3)
        p = xyz - origin
    else:
        p = xyz
    n_pl = int(lab.max()) + 1 if (lab >= 0).any() else 0
    if n_pl == 0:
        return _empty_frame(PLANE_COLUMNS)
    sp = spacing_m if spacing_m is not None else median_spacing_m(p[lab >= 0], rng=cfg.seed)
    pn, pd_, cen, rms, cnt = moments_fit(p, lab, n_pl)
    psets = np.full(n_pl, -1) if set_of_plane is None else np.asarray(set_of_plane)
    roi = np.full(len(p), -1) if roi_id is None else np.asarray(roi_id)
    return _plane_table(p, lab, pn, pd_, cen, rms, cnt, psets, roi, origin, sp, cfg)


def finish_labels(
    ws: Workspace, lab: np.ndarray, *, on_working: bool = True, band_test: bool = True
) -> SegmentResult:
    """Shared tail of every baseline: carry back, size filter, sets, tables, result.

    Parameters
    ----------
    ws : Workspace
    lab : int ndarray
        Plane per working point (``on_working``) or per active input point, -1 none.
    on_working : bool
        ``lab`` labels the working set; each input point then takes its voxel's plane.
    band_test : bool
        Input points farther from their plane's least-squares fit than
        clip(band_sigma x 1.4826 MAD of the plane's residuals, input inlier distance,
        band_max_spacings x s) lose their label (one refit, then the final fit).
    """
    cfg = ws.cfg
    lab = np.asarray(lab, np.int64)
    if on_working:
        lab = lab[ws.inv]
    n_pl = int(lab.max()) + 1 if (lab >= 0).any() else 0
    if n_pl == 0:
        return ws.fail("no_planes", "the method found no plane")
    p = ws.p
    band = np.full(n_pl, ws.thr_raw_m)
    if band_test:
        band_max = cfg.band_max_spacings * ws.sp
        for _ in range(2):
            pn, pd_, _c, _r, _n = moments_fit(p, lab, n_pl)
            ok = np.isfinite(pn[:, 0])
            pn = np.where(ok[:, None], pn, 0.0)
            pd_ = np.where(ok, pd_, np.inf)
            res = _point_plane_res(p, lab, pn, pd_)
            sig = _robust_sigma(np.where(np.isfinite(res), res, 0.0), lab, n_pl)
            band = np.clip(cfg.band_sigma * np.nan_to_num(sig, nan=0.0), ws.thr_raw_m, band_max)
            lab = np.where(res <= band[np.maximum(lab, 0)], lab, -1)
    pn, _pd, _c, _r, cnt = moments_fit(p, lab, n_pl)
    keep = (cnt >= cfg.min_plane_points) & np.isfinite(pn[:, 0])
    if not keep.any():
        return ws.fail(
            "no_planes", f"no plane with at least min_plane_points={cfg.min_plane_points} points"
        )
    psets_all = plane_sets(pn, cnt, cfg)
    kept = np.flatnonzero(keep)
    kept = kept[np.lexsort((-cnt[kept], np.where(psets_all[kept] < 0, 10**6, psets_all[kept])))]
    new_id = np.full(n_pl, -1, np.int64)
    new_id[kept] = np.arange(len(kept))
    lab = np.where(lab >= 0, new_id[np.maximum(lab, 0)], -1)
    psets = psets_all[kept].astype(np.int16)
    band = band[kept]
    plane_id = np.full(ws.n_all, -1, np.int32)
    set_id = np.full(ws.n_all, -1, np.int16)
    plane_id[ws.act] = lab.astype(np.int32)
    set_id[ws.act] = np.where(lab >= 0, psets[np.maximum(lab, 0)], -1).astype(np.int16)
    ws.flags["n_points_in_planes"] = int((lab >= 0).sum())
    planes = plane_table(
        p,
        lab,
        set_of_plane=psets,
        roi_id=ws.roi_id[ws.act],
        spacing_m=ws.sp,
        config=cfg,
        origin=ws.origin,
    )
    gap = max(2.0 * float(np.median(band)), 2.0 * ws.sp)
    ws.flags["merge_distance_m"] = gap
    sets = set_table(planes, min_gap_m=gap)
    logger.info(
        "%s: %d planes hold %d of %d points (%.1f %%)",
        ws.method,
        len(kept),
        int((lab >= 0).sum()),
        len(p),
        100.0 * (lab >= 0).sum() / max(len(p), 1),
    )
    return ws.result(plane_id, set_id, ws.normals_out(), planes, sets)


def _config(config: SegmentConfig | None, seed: int, options: dict) -> SegmentConfig:
    """Baseline config: ``config`` (or defaults) with the seed and any SegmentConfig fields."""
    cfg = config or SegmentConfig()
    fields = set(asdict(cfg))
    upd = {k: options.pop(k) for k in list(options) if k in fields}
    return replace(cfg, seed=int(seed), **upd)


def _reject(options: dict, method: str, allowed: Sequence[str]) -> None:
    if options:
        raise TypeError(
            f"unknown option(s) {sorted(options)} for method {method!r} "
            f"(allowed: {sorted(allowed)} and SegmentConfig fields)"
        )


# ----------------------------------------------------------------------------------------
# sequential RANSAC (shared by "ransac" and "dbscan_ransac")
# ----------------------------------------------------------------------------------------
def sequential_ransac(
    xyz_m: np.ndarray,
    *,
    threshold_m: float,
    min_inliers: int,
    max_planes: int = 500,
    max_trials: int = 2000,
    probability: float = 0.99,
    score_points: int = 2000,
    batch: int = 256,
    rng: np.random.Generator | int | None = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain sequential RANSAC: best plane, remove its inliers, repeat.

    Parameters
    ----------
    xyz_m : (M, 3) float64 ndarray
        Points, metres (local origin).
    threshold_m : float
        Inlier distance, metres.
    min_inliers : int
        Stop when the best plane has fewer inliers (or fewer points remain).
    max_planes : int
    max_trials : int
        Upper bound on the 3-point samples per plane.
    probability : float
        Adaptive stop: after N trials with best inlier ratio e, stop once
        N >= log(1 - p) / log(1 - e^3) (Fischler & Bolles 1981).
    score_points : int
        Hypotheses are scored by their inlier count on a random subset of this size; each
        batch is first ranked on 256 of these points and only its best 16 hypotheses are
        scored on all of them (a preliminary test in the spirit of Chum & Matas 2002).
    batch : int
        Hypotheses evaluated at once.
    rng : Generator or int, optional

    Returns
    -------
    label : (M,) int64 ndarray
        Plane per point, in order of detection, -1 none.
    normals : (P, 3) ndarray
    d : (P,) ndarray
        Least-squares refits of the inliers, n . x + d = 0.
    """
    if not threshold_m > 0:
        raise ValueError(f"threshold_m must be > 0, got {threshold_m}")
    q = np.asarray(xyz_m, np.float64)
    rng = np.random.default_rng(rng)
    label = np.full(len(q), -1, np.int64)
    remaining = np.arange(len(q))
    normals, ds = [], []
    log_p = np.log(1.0 - probability)
    while len(normals) < max_planes and len(remaining) >= max(min_inliers, 3):
        r = q[remaining]
        m = len(r)
        score = r if m <= score_points else r[rng.choice(m, score_points, replace=False)]
        score = score[rng.permutation(len(score))]
        pre_points = min(len(score), 256)
        best_cnt, best_n, best_d = -1, None, 0.0
        trials, needed = 0, max_trials
        while trials < needed:
            s = rng.integers(0, m, size=(batch, 3))
            a, b, c = r[s[:, 0]], r[s[:, 1]], r[s[:, 2]]
            nrm = np.cross(b - a, c - a)
            ln = np.linalg.norm(nrm, axis=1)
            ok = ln > 1e-12
            trials += batch
            if not ok.any():
                continue
            nrm = nrm[ok] / ln[ok, None]
            d = -np.sum(nrm * a[ok], axis=1)
            # preliminary test on a small subset, full score for the best few only
            pre = (np.abs(score[:pre_points] @ nrm.T + d) <= threshold_m).sum(axis=0)
            top = np.argsort(-pre)[:16]
            nrm, d = nrm[top], d[top]
            cnt = (np.abs(score @ nrm.T + d) <= threshold_m).sum(axis=0)
            i = int(np.argmax(cnt))
            if cnt[i] > best_cnt:
                best_cnt, best_n, best_d = int(cnt[i]), nrm[i], float(d[i])
                e = best_cnt / len(score)
                if 0 < e < 1:
                    needed = min(max_trials, int(np.ceil(log_p / np.log(1.0 - e**3))))
                elif e >= 1:
                    needed = 0
        if best_n is None:
            break
        n_, d_ = best_n, best_d
        inl = np.abs(r @ n_ + d_) <= threshold_m
        for _ in range(2):  # least-squares refinement on the inliers
            f = fit_plane_lsq(r[inl]) if inl.sum() >= 3 else None
            if f is None:
                break
            n_, d_ = f.normal, f.d
            inl = np.abs(r @ n_ + d_) <= threshold_m
        if inl.sum() < min_inliers:
            break
        label[remaining[inl]] = len(normals)
        normals.append(n_)
        ds.append(d_)
        remaining = remaining[~inl]
    return label, np.array(normals).reshape(-1, 3), np.array(ds)


def ransac_baseline(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    config: SegmentConfig | None = None,
    distance_m: float | None = None,
    max_trials: int = 2000,
    probability: float = 0.99,
    max_planes: int = 500,
    **options,
) -> SegmentResult:
    """Global sequential RANSAC over the whole (working) cloud, no connectivity split.

    ``distance_m`` None: max(3 sigma, 0.25 s). The search stops when the best plane holds
    fewer working points than ``min_plane_points`` input points represent; planes under
    ``min_plane_points`` input points after the carry-back are dropped. See
    :func:`sequential_ransac`.
    """
    cfg = _config(config, seed, options)
    _reject(options, "ransac", ["distance_m", "max_trials", "probability", "max_planes"])
    ws = prepare("ransac", xyz, rois=rois, spacing_m=spacing_m, config=cfg)
    if isinstance(ws, SegmentResult):
        return ws
    thr = distance_m or ws.thr_m
    ws.flags.update(distance_m=thr, max_trials=max_trials, probability=probability)
    min_inl = max(ws.min_work, int(cfg.min_plane_points * len(ws.w) / len(ws.p)))
    lab, _n, _d = sequential_ransac(
        ws.w,
        threshold_m=thr,
        min_inliers=min_inl,
        max_planes=max_planes,
        max_trials=max_trials,
        probability=probability,
        rng=cfg.seed,
    )
    ws.flags["n_ransac_planes"] = int(lab.max()) + 1
    return finish_labels(ws, lab)


# ----------------------------------------------------------------------------------------
# region growing (Rabbani et al. 2006)
# ----------------------------------------------------------------------------------------
def _grow_py(order, knn_idx, knn_dist, normals, curv, cos_th, c_th, radius):  # pragma: no cover
    """Region-growing loop (compiled with numba on first use)."""
    m = knn_idx.shape[0]
    k = knn_idx.shape[1]
    lab = np.full(m, -1, np.int64)
    stack = np.empty(m, np.int64)
    n_lab = 0
    for s in order:
        if lab[s] >= 0:
            continue
        if curv[s] > c_th:
            break  # seeds are sorted by curvature
        lab[s] = n_lab
        stack[0] = s
        top = 1
        while top > 0:
            top -= 1
            i = stack[top]
            for jj in range(1, k):
                j = knn_idx[i, jj]
                if lab[j] >= 0 or knn_dist[i, jj] > radius or np.isnan(normals[j, 0]):
                    continue
                c = abs(
                    normals[i, 0] * normals[j, 0]
                    + normals[i, 1] * normals[j, 1]
                    + normals[i, 2] * normals[j, 2]
                )
                if c < cos_th:
                    continue
                lab[j] = n_lab
                if curv[j] <= c_th:
                    stack[top] = j
                    top += 1
        n_lab += 1
    return lab


_GROW = None


def region_growing_labels(
    geo: LocalGeometry, *, angle_deg: float, curvature_max: float, radius_m: float
) -> np.ndarray:
    """Rabbani et al. (2006) smoothness-constraint region growing on a k-NN graph.

    Points are visited in order of increasing curvature; an unlabelled point with curvature
    <= ``curvature_max`` starts a region; a neighbour (edge <= ``radius_m``) joins when the
    angle between its normal and the current seed's normal is below ``angle_deg``, and
    becomes a seed itself when its curvature is <= ``curvature_max``.

    Returns
    -------
    (M,) int64 ndarray
        Region per point, -1 none.
    """
    global _GROW
    if _GROW is None:
        from numba import njit

        _GROW = njit(cache=True)(_grow_py)
    curv = np.where(np.isfinite(geo.curvature), geo.curvature, np.inf)
    fin = np.isfinite(geo.normals[:, 0])
    order = np.flatnonzero(fin)
    order = order[np.argsort(curv[order], kind="stable")].astype(np.int64)
    return _GROW(
        order,
        geo.knn_idx.astype(np.int64),
        geo.knn_dist_m.astype(np.float64),
        np.ascontiguousarray(geo.normals),
        curv.astype(np.float64),
        float(np.cos(np.radians(angle_deg))),
        float(curvature_max),
        float(radius_m),
    )


def region_growing_baseline(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    config: SegmentConfig | None = None,
    angle_deg: float | None = None,
    curvature_max: float | None = None,
    **options,
) -> SegmentResult:
    """Region growing by normal angle and curvature (Rabbani et al. 2006).

    ``angle_deg`` None: clip(4 x measured normal noise, 5, 15) degrees; ``curvature_max``
    None: the planarity threshold of ``segment_cloud`` (max(curvature_max, 2 x median
    curvature), <= 0.1). Regions are not split or merged afterwards.
    """
    cfg = _config(config, seed, options)
    _reject(options, "region_growing", ["angle_deg", "curvature_max"])
    ws = prepare("region_growing", xyz, rois=rois, spacing_m=spacing_m, config=cfg)
    if isinstance(ws, SegmentResult):
        return ws
    theta = angle_deg or float(np.clip(4.0 * ws.normal_noise_deg, 5.0, 15.0))
    cmax = curvature_max or ws.flags["curvature_threshold"]
    ws.flags.update(angle_deg=theta, seed_curvature_max=cmax)
    lab = region_growing_labels(ws.geo, angle_deg=theta, curvature_max=cmax, radius_m=ws.r_conn_m)
    sizes = np.bincount(lab[lab >= 0]) if (lab >= 0).any() else np.zeros(0, int)
    big = sizes >= ws.min_work
    remap = np.where(big, np.cumsum(big) - 1, -1)
    lab = np.where(lab >= 0, remap[np.maximum(lab, 0)], -1)
    ws.flags["n_regions"] = int(big.sum())
    return finish_labels(ws, lab)


# ----------------------------------------------------------------------------------------
# unguided DBSCAN + RANSAC
# ----------------------------------------------------------------------------------------
def axial_embedding(normals: np.ndarray) -> np.ndarray:
    """Map unit axes to R^6 so that Euclidean distance is sign-invariant.

    Notes
    -----
    f(n) = (nx^2, ny^2, nz^2, sqrt2 nx ny, sqrt2 nx nz, sqrt2 ny nz) is the upper triangle of
    n n^T with off-diagonal terms scaled so that |f(n) - f(m)| = |n n^T - m m^T|_F =
    sqrt(2) sin(theta), theta the angle between the axes (eq. 1); f(n) = f(-n), so
    subvertical sets are not split across the horizon.
    """
    n = np.asarray(normals, float)
    r2 = np.sqrt(2.0)
    return np.column_stack(
        [
            n[:, 0] ** 2,
            n[:, 1] ** 2,
            n[:, 2] ** 2,
            r2 * n[:, 0] * n[:, 1],
            r2 * n[:, 0] * n[:, 2],
            r2 * n[:, 1] * n[:, 2],
        ]
    )


def dbscan_normals(normals: np.ndarray, *, eps_deg: float, min_samples: int) -> np.ndarray:
    """DBSCAN (sklearn) of axial normals, on weighted cells for memory.

    The embeddings (:func:`axial_embedding`) are binned on a grid of step eps/3; each
    occupied cell is one sample at its mean, weighted by its count (``sample_weight``), so
    memory grows with the number of occupied cells, not of points. Every normal takes its
    cell's cluster.

    Returns
    -------
    (M,) int64 ndarray
        Cluster per normal, -1 noise.
    """
    from sklearn.cluster import DBSCAN

    f = axial_embedding(normals)
    eps = np.sqrt(2.0) * np.sin(np.radians(eps_deg))
    key = np.floor(f / (eps / 3.0)).astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    cen = np.stack([np.bincount(inv, f[:, a]) / cnt for a in range(6)], axis=1)
    cl = DBSCAN(eps=eps, min_samples=min_samples).fit(cen, sample_weight=cnt).labels_
    return cl[inv].astype(np.int64)


def dbscan_ransac_baseline(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    config: SegmentConfig | None = None,
    eps_deg: float | None = None,
    min_samples: int | None = None,
    distance_m: float | None = None,
    max_trials: int = 2000,
    **options,
) -> SegmentResult:
    """The paper's DBSCAN + RANSAC cascade without ROIs (Liu et al. 2026, Table 6 (c)).

    PCA normals of the working set; DBSCAN on the axial normals of all working points with a
    normal (``eps_deg`` None: clip(3 x normal noise, 3, 10) degrees; ``min_samples`` None:
    max(10, 0.5 % of those points)); sequential RANSAC inside each cluster with the
    noise-adaptive inlier distance. No connectivity split and no merging.
    """
    cfg = _config(config, seed, options)
    _reject(options, "dbscan_ransac", ["eps_deg", "min_samples", "distance_m", "max_trials"])
    ws = prepare("dbscan_ransac", xyz, rois=rois, spacing_m=spacing_m, config=cfg)
    if isinstance(ws, SegmentResult):
        return ws
    eps = eps_deg or float(np.clip(3.0 * ws.normal_noise_deg, 3.0, 10.0))
    # all points with a normal, as the paper (Sec. 2.3.2): DBSCAN's noise label, not a
    # planarity filter, rejects edges and clutter
    idx = np.flatnonzero(np.isfinite(ws.geo.normals[:, 0]))
    ms = min_samples or max(10, int(0.005 * len(idx)))
    thr = distance_m or ws.thr_m
    cl = dbscan_normals(ws.geo.normals[idx], eps_deg=eps, min_samples=ms)
    n_cl = int(cl.max()) + 1
    ws.flags.update(eps_deg=eps, min_samples=ms, distance_m=thr, n_clusters=n_cl)
    logger.info("dbscan_ransac: %d normal clusters (eps %.1f deg, min_samples %d)", n_cl, eps, ms)
    rng = np.random.default_rng(cfg.seed)
    lab = np.full(len(ws.w), -1, np.int64)
    n_pl = 0
    for c in range(n_cl):
        members = idx[cl == c]
        if len(members) < ws.min_work:
            continue
        sub, _n, _d = sequential_ransac(
            ws.w[members],
            threshold_m=thr,
            min_inliers=ws.min_work,
            max_trials=max_trials,
            rng=rng,
        )
        ok = sub >= 0
        lab[members[ok]] = sub[ok] + n_pl
        n_pl += int(sub.max()) + 1 if ok.any() else 0
    return finish_labels(ws, lab)


# ----------------------------------------------------------------------------------------
# Open3D planar patches
# ----------------------------------------------------------------------------------------
def open3d_patches_baseline(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    config: SegmentConfig | None = None,
    normal_variance_threshold_deg: float = 60.0,
    coplanarity_deg: float = 75.0,
    outlier_ratio: float = 0.75,
    min_plane_edge_length_m: float | None = None,
    min_num_points: int | None = None,
    knn: int | None = None,
    **options,
) -> SegmentResult:
    """Open3D ``detect_planar_patches`` (Araujo & Oliveira 2020) on the working set.

    The angle and outlier parameters keep Open3D's defaults. ``min_plane_edge_length_m``
    None: 10 s; ``min_num_points`` None: the working-point equivalent of half
    ``min_plane_points``; ``knn`` None: the PCA k. The PCA normals are passed to Open3D. A
    working point belongs to a patch if it lies inside the patch's oriented box (in-plane
    extents grown by one working spacing) and within max(half the box thickness, inlier
    distance) of the patch plane, the plane's offset being the median offset of the points
    in the box footprint near it (Open3D's box can sit slightly off its points); a point in
    several patches takes the nearest plane.
    """
    import open3d as o3d

    cfg = _config(config, seed, options)
    _reject(
        options,
        "open3d_patches",
        [
            "normal_variance_threshold_deg",
            "coplanarity_deg",
            "outlier_ratio",
            "min_plane_edge_length_m",
            "min_num_points",
            "knn",
        ],
    )
    ws = prepare("open3d_patches", xyz, rois=rois, spacing_m=spacing_m, config=cfg)
    if isinstance(ws, SegmentResult):
        return ws
    fin = np.flatnonzero(np.isfinite(ws.geo.normals[:, 0]))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ws.w[fin]))
    pcd.normals = o3d.utility.Vector3dVector(ws.geo.normals[fin])
    edge = min_plane_edge_length_m or 10.0 * ws.sp
    mnp = min_num_points or ws.min_work
    k = knn or int(ws.flags["k"])
    ws.flags.update(
        normal_variance_threshold_deg=normal_variance_threshold_deg,
        coplanarity_deg=coplanarity_deg,
        outlier_ratio=outlier_ratio,
        min_plane_edge_length_m=edge,
        min_num_points=mnp,
        knn=k,
    )
    o3d.utility.random.seed(int(cfg.seed))
    boxes = pcd.detect_planar_patches(
        normal_variance_threshold_deg=normal_variance_threshold_deg,
        coplanarity_deg=coplanarity_deg,
        outlier_ratio=outlier_ratio,
        min_plane_edge_length=edge,
        min_num_points=mnp,
        search_param=o3d.geometry.KDTreeSearchParamKNN(knn=k),
    )
    ws.flags["n_patches"] = len(boxes)
    logger.info("open3d_patches: %d patches", len(boxes))
    best = np.full(len(ws.w), np.inf)
    lab = np.full(len(ws.w), -1, np.int64)
    grow = ws.r_conn_m / max(ws.cfg.connect_spacings, 1e-9)  # one working spacing
    for i, box in enumerate(boxes):
        r = np.asarray(box.R)
        ext = np.asarray(box.extent)
        u = (ws.w - np.asarray(box.center)) @ r
        band = max(ext[2] / 2.0, ws.thr_m)
        foot = (np.abs(u[:, 0]) <= ext[0] / 2 + grow) & (np.abs(u[:, 1]) <= ext[1] / 2 + grow)
        # Open3D 0.20 can place a thin box off its points along the normal (by ~1-2 box
        # thicknesses): re-centre the slab on the median offset of the nearby points.
        near = foot & (np.abs(u[:, 2]) <= band + 2.0 * ws.thr_m)
        z0 = float(np.median(u[near, 2])) if near.any() else 0.0
        dz = np.abs(u[:, 2] - z0)
        inside = foot & (dz <= band)
        take = inside & (dz < best)
        lab[take] = i
        best[take] = dz[take]
    return finish_labels(ws, lab)


# ----------------------------------------------------------------------------------------
# registry
# ----------------------------------------------------------------------------------------
def jointmap_method(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    config: SegmentConfig | None = None,
    **options,
) -> SegmentResult:
    """The project's method, :func:`jointmap.segment.segment_cloud` (options: SegmentConfig
    fields)."""
    cfg = _config(config, seed, options)
    _reject(options, "jointmap", [])
    res = segment_cloud(xyz, rois=rois, config=cfg, spacing_m=spacing_m)
    res.flags.setdefault("method", "jointmap")
    return res


def _cloudcompare(xyz, **kw) -> SegmentResult:
    from jointmap.segment.cloudcompare import cloudcompare_baseline

    return cloudcompare_baseline(xyz, **kw)


METHODS: dict[str, Callable[..., SegmentResult]] = {
    "jointmap": jointmap_method,
    "ransac": ransac_baseline,
    "region_growing": region_growing_baseline,
    "dbscan_ransac": dbscan_ransac_baseline,
    "open3d_patches": open3d_patches_baseline,
    "cloudcompare": _cloudcompare,
}


def segment_with(
    method: str,
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    **options,
) -> SegmentResult:
    """Segment with the named method (:data:`METHODS`).

    Parameters
    ----------
    method : str
        One of ``METHODS``: "jointmap", "ransac", "region_growing", "dbscan_ransac",
        "open3d_patches", "cloudcompare".
    xyz : (N, 3) float64 ndarray
        Points, world frame (x = E, y = N, z = up, metres).
    rois : sequence of (n_i,) int ndarrays, optional
        Restrict to the union of these index sets (as ``segment_cloud``).
    spacing_m : float, optional
        Median point spacing; estimated when None.
    seed : int
        Random seed (RANSAC samples, set detection).
    **options
        ``config=SegmentConfig(...)``, any SegmentConfig field (e.g. ``min_plane_points``),
        or the method's own keywords (see each ``*_baseline`` function).

    Returns
    -------
    SegmentResult
        Same type and columns for every method; ``flags["method"]`` names it.

    Raises
    ------
    ValueError
        Unknown method (the message lists the names) or bad input.
    TypeError
        An option the method does not know.
    RuntimeError
        ``cloudcompare`` when CloudCompare is not installed or fails.
    """
    try:
        fn = METHODS[method]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown segmentation method {method!r}; choose one of {sorted(METHODS)}"
        ) from None
    return fn(xyz, rois=rois, spacing_m=spacing_m, seed=seed, **options)
