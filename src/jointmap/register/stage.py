"""The register stage: SfM model -> world frame (GNSS similarity or, without positions,
global geometric registration; then a scaled ICP to the TLS cloud with data-derived
distances). ``metrics.json`` records the path taken (``method``: gnss | global | none) and a
``degraded`` flag with its reason (the site is then segmented unguided).

Outputs under ``out_dir`` (DESIGN.md, register row):

``transform.json``
    ``matrix`` (4x4, SfM -> world, incl. scale), ``scale``, ``rmse`` (point-to-plane, m),
    plus the GNSS-only ``similarity_matrix`` for reference.
``residuals.parquet``
    one row per sparse SfM point: point_index, x, y, z (world), residual_m (signed
    point-to-plane to the TLS surface, NaN where no TLS point is near), distance_m (to the
    nearest TLS point), icp_point (selected for the ICP: :func:`select_icp_points`), inlier
    (an ICP inlier correspondence: :func:`jointmap.register.icp.final_inliers`),
    track_length, error_px.
``cameras_world.parquet``
    image, x, y, z (centre, world), qw, qx, qy, qz, tx, ty, tz (world -> camera, COLMAP
    cam_from_world), registered, and the camera's intrinsics (camera_model, fx, fy, cx, cy,
    k1, width, height) for back-projection.
``metrics.json``
    method, degraded, degraded_reason (and fallback), GNSS correspondences and inliers or
    the global registration's fitness and scale guess, the ICP schedule (voxels, distances),
    ICP points (n_icp_points) and inlier correspondences, ``point_to_plane_rmse_m`` (RMSE of
    the signed point-to-plane residuals over the inlier correspondences: the ICP points whose
    nearest TLS point is within the final correspondence distance and whose residual is
    within 3 robust sigmas), ``point_to_plane_rmse_all_m`` (every SfM point, no distance
    cap), ``inlier_rmse_p2p_m`` (Open3D's inlier_rmse: point-to-point distances over the
    inliers), ``share_below_half_spacing`` (every SfM point's |residual| under half the TLS
    median spacing, the paper's Table 1 figure), and, with truth cameras, the checkpoint
    camera-centre RMSE before (similarity only) and after ICP.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from jointmap.errors import InputError
from jointmap.io import atomic_output, read_cloud, read_provenance, read_table, write_table
from jointmap.register.icp import TargetSurface, adaptive_schedule, point_to_plane, scaled_icp
from jointmap.register.similarity import (
    Similarity,
    exif_centres,
    ransac_similarity,
    read_poses_csv,
)
from jointmap.roi.project import quat2rotmat
from jointmap.sfm.colmap import rotmat_to_qwxyz

__all__ = ["register_stage", "cameras_to_world", "checkpoint_errors", "STAGE"]

logger = logging.getLogger(__name__)

STAGE = "register"

DEFAULTS = {
    "method": "auto",  # auto: GNSS where >= 3 registered cameras have positions, else global
    "gnss_sigma_m": 3.0,  # consumer GNSS, vertical rms (m); 0.03 for RTK
    "ransac_k": 3.0,  # inlier threshold = k x gnss_sigma_m
    "icp_levels": 3,  # coarse-to-fine levels (the last at full resolution)
    "icp_coarse_voxel_residuals": 0.5,  # coarsest voxel / initial-alignment residual
    "icp_fine_voxel_spacings": 3.0,  # finest thinned voxel / TLS median spacing
    "icp_max_dist_residuals": 3.0,  # initial correspondence distance / initial residual
    "icp_tol_m": 5e-4,  # the paper: 0.5 mm change of the mean residual (capped at s / 20)
    "icp_max_iter": 60,
    "icp_trim": 0.95,
    "icp_with_scale": True,
    "icp_starts": 32,  # multi-start of the coarse levels (1: trust the initial alignment)
    "icp_start_rot_deg": 15.0,
    # relative half-range of the full-resolution scale search (icp.scaled_icp); 0: off
    "icp_scale_search": 0.08,
    # SfM points used by the ICP (all are still reported): seen in >= this many images,
    # reprojection error <= max(icp_max_error_px, 3 x the median), triangulation angle >=
    # icp_min_tri_angle_deg; relaxed (logged) where fewer than icp_min_points would remain
    "icp_min_track_length": 3,
    "icp_max_error_px": 1.0,
    "icp_min_tri_angle_deg": 2.0,
    "icp_min_points": 300,
    "global_cell_extent": 0.02,  # global-registration height-map cell / TLS in-plane spread
    "global_min_fitness": 0.6,  # share of SfM points on the TLS for a global consensus
    "global_min_overlap": 0.75,  # share of the SfM height-map cells the TLS must cover
    "min_inlier_share": 0.3,  # ICP inlier share below this -> degraded (unguided fallback)
    "min_share_below_half_spacing": 0.6,  # residuals under s / 2 (Table 1: 92 %); random ~0.5
    "seed": 0,
}
METHODS = ("auto", "gnss", "global")


def cameras_to_world(images: pd.DataFrame, T: Similarity) -> pd.DataFrame:
    """SfM poses (images.parquet rows) -> world poses under ``X = s R x + t``."""
    rows = []
    for r in images.itertuples():
        row = {"image": r.image, "registered": bool(r.registered)}
        if r.registered:
            Rc = quat2rotmat(r.qw, r.qx, r.qy, r.qz)
            C = T.apply(np.array([r.x, r.y, r.z]))
            Rw = Rc @ T.R.T
            q = rotmat_to_qwxyz(Rw)
            t = -Rw @ C
            row.update(x=C[0], y=C[1], z=C[2], qw=q[0], qx=q[1], qy=q[2], qz=q[3],
                       tx=t[0], ty=t[1], tz=t[2])  # fmt: skip
        rows.append(row)
    df = pd.DataFrame(rows)
    for c in ("x", "y", "z", "qw", "qx", "qy", "qz", "tx", "ty", "tz"):
        if c not in df:
            df[c] = np.nan
    return df[["image", "x", "y", "z", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "registered"]]


def checkpoint_errors(cams: pd.DataFrame, truth_csv: str | os.PathLike) -> dict:
    """Camera-centre RMSE (m) and mean rotation error (deg) of world cameras vs truth."""
    truth = pd.read_csv(truth_csv)
    key = {Path(str(n)).stem: r for n, r in zip(truth["image"], truth.itertuples(), strict=True)}
    de, ang = [], []
    for r in cams[cams["registered"]].itertuples():
        t = key.get(Path(r.image).stem)
        if t is None:
            continue
        de.append(np.array([r.x - t.x, r.y - t.y, r.z - t.z]))
        Ra = quat2rotmat(r.qw, r.qx, r.qy, r.qz)
        Rb = quat2rotmat(t.qw, t.qx, t.qy, t.qz)
        c = np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1)
        ang.append(np.degrees(np.arccos(c)))
    if not de:
        return {"n_checkpoints": 0}
    de = np.array(de)
    return {
        "n_checkpoints": len(de),
        "centre_rmse_m": float(np.sqrt((de**2).sum(1).mean())),
        "centre_max_m": float(np.linalg.norm(de, axis=1).max()),
        "rotation_mean_deg": float(np.mean(ang)),
    }


def _median_spacing(tree: cKDTree, xyz: np.ndarray, n: int = 20000, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    s = rng.choice(len(xyz), min(n, len(xyz)), replace=False)
    d, _ = tree.query(xyz[s], k=2, workers=-1)
    return float(np.median(d[:, 1]))


def _write_json(path: Path, doc: Mapping) -> None:
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2, default=float))


def _positions(reg, poses_csv, image_dir, crs_wkt) -> tuple[pd.DataFrame, str]:
    """GNSS/EXIF centres of the registered images and their source ('none' without)."""
    empty = pd.DataFrame(columns=["image", "x", "y", "z"])
    if poses_csv:
        return read_poses_csv(poses_csv, list(reg["image"])), str(poses_csv)
    if image_dir:
        try:
            got = exif_centres([Path(image_dir) / n for n in reg["image"]], crs_wkt)
        except InputError as exc:
            logger.warning("register: %s: EXIF GPS unusable (%s)", image_dir, exc)
            return empty, "none"
        if len(got) == 0:
            logger.warning("register: %s: no image has EXIF GPS and no poses file", image_dir)
            return empty, "none"
        return got, "exif"
    return empty, "none"


def _gnss_similarity(m: pd.DataFrame, origin: np.ndarray, cfg: Mapping):
    src_c = m[["x", "y", "z"]].to_numpy(float)
    dst_c = m[["x_gnss", "y_gnss", "z_gnss"]].to_numpy(float) - origin
    thr = float(cfg["ransac_k"]) * float(cfg["gnss_sigma_m"])
    T, inl = ransac_similarity(src_c, dst_c, thr, seed=int(cfg["seed"]))
    res = np.linalg.norm(T.apply(src_c) - dst_c, axis=1)
    return T, inl, float(np.sqrt(np.mean(res[inl] ** 2))), thr


def roll_starts(
    T: Similarity, centres: np.ndarray, rmse_m: float, n_used: int, step_deg: float
) -> tuple[list[Similarity], float]:
    """Extra ICP starts for a GNSS similarity whose cameras lie nearly on a line.

    Camera centres along one flight strip fix the strip's direction but hardly the turn
    about it: with GNSS residuals of RMS ``rmse_m`` over ``n_used`` centres at RMS distance
    rho from the strip's axis (the major principal axis of ``T(centres)``), that turn is
    uncertain by sigma = rmse_m / (rho sqrt(n_used)) rad. Where 3 sigma exceeds
    ``step_deg`` (the random starts' reach), returns turns of ``T`` about the axis through
    the cameras' centroid, every ``step_deg`` over +-3 sigma (at most the whole circle),
    and sigma in degrees; else no starts.
    """
    c = T.apply(np.asarray(centres, float))
    if len(c) < 3 or not np.isfinite(rmse_m) or step_deg <= 0:
        return [], float("nan")
    c0 = c.mean(axis=0)
    _, sv, vt = np.linalg.svd(c - c0, full_matrices=False)
    rho = float(np.sqrt((sv[1] ** 2 + sv[2] ** 2) / len(c)))
    sigma = float(np.degrees(rmse_m / max(rho * np.sqrt(max(n_used, 1)), 1e-9)))
    if not 3.0 * sigma > step_deg:
        return [], sigma
    reach = min(3.0 * sigma, 180.0)
    n = int(np.ceil(reach / step_deg))
    angles = [a for a in step_deg * np.arange(-n, n + 1) if a != 0 and -180.0 < a <= 180.0]
    out = []
    for a in angles:
        R = Rotation.from_rotvec(np.radians(a) * vt[0]).as_matrix()
        out.append(Similarity(1.0, R, c0 - R @ c0).compose(T))
    return out, sigma


def _subsample(xyz: np.ndarray, n: int, seed: int) -> np.ndarray:
    if len(xyz) <= n:
        return xyz
    return xyz[np.random.default_rng(seed).choice(len(xyz), n, replace=False)]


def register_stage(
    sfm_dir: str | os.PathLike,
    cloud_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    poses_csv: str | os.PathLike | None = None,
    image_dir: str | os.PathLike | None = None,
    truth_cameras: str | os.PathLike | None = None,
    config: Mapping | None = None,
) -> dict:
    """Register an SfM model (``sfm/``) to the TLS cloud; returns the metrics dict.

    With ``method: auto``, a GNSS alignment that ends degraded (positions in another frame,
    far off, or an ICP that fails from them) is followed by a global registration from the
    geometry alone, which replaces it where it is trusted; the GNSS attempt's reason stays
    in the metrics (``gnss_attempt_reason``). See :func:`_register_once` for the rest.
    """
    c_in = dict(config or {})
    flat = dict(c_in.get("register", c_in))
    kw = {"poses_csv": poses_csv, "image_dir": image_dir, "truth_cameras": truth_cameras}
    m = _register_once(sfm_dir, cloud_path, out_dir, config=flat, **kw)
    retry = m.get("method") == "gnss" and not m.get("sfm_degraded")
    if m.get("degraded") and flat.get("method", DEFAULTS["method"]) == "auto" and retry:
        logger.warning("register: the GNSS alignment is degraded (%s): trying the global "
                       "registration from the geometry alone", m["degraded_reason"])  # fmt: skip
        m = _register_once(sfm_dir, cloud_path, out_dir, config={**flat, "method": "global"},
                           extra_metrics={"gnss_attempt_reason": m["degraded_reason"]},
                           **kw)  # fmt: skip
    return m


def _register_once(
    sfm_dir, cloud_path, out_dir, *, config: Mapping, extra_metrics=None, **paths
) -> dict:
    """One registration of an SfM model (``sfm/``) to the TLS cloud; the metrics dict.
    ``paths``: ``poses_csv``, ``image_dir``, ``truth_cameras`` (each may be None).

    Initial alignment (``method``): ``gnss`` — a robust similarity of the SfM camera centres
    to their positions from ``poses_csv`` (image,x,y,z, cloud CRS), else the EXIF GPS of the
    images in ``image_dir`` (pyproj); ``global`` — FPFH + RANSAC of the sparse cloud to the
    TLS cloud with an explicit scale search (:mod:`jointmap.register.global_reg`); ``auto``
    (default) — gnss where at least 3 registered images have a position and the RANSAC finds
    a consensus, else global. Then a scaled point-to-plane ICP whose voxels and
    correspondence distances follow from the TLS spacing, the SfM cloud's spread and the
    initial residual (:func:`jointmap.register.icp.adaptive_schedule`).

    The metrics record ``method`` (gnss | global | none). A result that cannot be trusted
    (SfM degraded or without points, no global consensus, ICP not converged, with fewer
    than ``min_inlier_share`` inliers, or with fewer than ``min_share_below_half_spacing`` of
    the inlier residuals under half of max(TLS spacing, GSD)) is written all the same with
    ``degraded: true`` and a ``degraded_reason``; the roi stage then hands the site to
    unguided segmentation.
    ``method: gnss`` without 3 positioned cameras raises :class:`InputError`.
    """
    t0 = time.perf_counter()
    poses_csv, image_dir = paths.get("poses_csv"), paths.get("image_dir")
    truth_cameras = paths.get("truth_cameras")
    cfg = dict(DEFAULTS)
    c_in = dict(config or {})
    cfg.update({k: v for k, v in dict(c_in.get("register", c_in)).items() if k in DEFAULTS})
    if cfg["method"] not in METHODS:
        raise InputError(f"register.method must be one of {METHODS}, got {cfg['method']!r}")
    seed = int(cfg["seed"])
    sfm_dir, out = Path(sfm_dir), Path(out_dir)
    for f in ("images.parquet", "sparse.laz"):
        if not (sfm_dir / f).exists():
            raise InputError(f"{sfm_dir / f}: SfM output missing (run the sfm stage)")
    images = read_table(sfm_dir / "images.parquet")
    sfm_metrics = read_provenance(sfm_dir / "images.parquet").get("metrics", {}) or {}
    cams_tab = (
        read_table(sfm_dir / "cameras.parquet") if (sfm_dir / "cameras.parquet").exists() else None
    )
    if sfm_metrics.get("n_points", 1) == 0:  # a degraded SfM without points
        sparse = SimpleNamespace(xyz=np.zeros((0, 3)), dims={})
    else:
        sparse = read_cloud(sfm_dir / "sparse.laz")
    cloud = read_cloud(cloud_path)
    reg = images[images["registered"]].reset_index(drop=True)
    for name in images.loc[~images["registered"], "image"]:
        logger.warning("register: %s: not registered by SfM, camera skipped (no ROI from it)",
                       Path(image_dir or sfm_dir) / name)  # fmt: skip
    origin = np.round(np.median(cloud.xyz, axis=0))  # local frame: keeps UTM digits exact
    tls_all = cloud.xyz - origin
    tree_all = cKDTree(tls_all)
    spacing = _median_spacing(tree_all, tls_all, seed=seed)
    metrics: dict = {"method": "none", "degraded": False, "degraded_reason": "",
                     **dict(extra_metrics or {})}  # fmt: skip
    reasons: list[str] = []
    if sfm_metrics.get("degraded"):
        reasons.append(f"SfM degraded ({sfm_metrics.get('degraded_reason') or 'few images'})")
        metrics["sfm_degraded"] = True

    # (a) initial alignment: GNSS similarity, or global registration
    gnss, source = _positions(reg, poses_csv, image_dir, cloud.crs_wkt)
    m = reg.merge(gnss, on="image", suffixes=("", "_gnss"))
    metrics.update(position_source=source, gnss_correspondences=len(m))
    T_init, init_residual = None, np.nan
    extra_starts: list[Similarity] = []
    if cfg["method"] in ("auto", "gnss"):
        why = ""
        if len(m) < 3:
            why = (f"{poses_csv or image_dir or sfm_dir}: {len(m)} registered image(s) have a "
                   "GNSS position, 3 needed")  # fmt: skip
        else:
            try:
                T_init, g_inl, gnss_rmse, thr = _gnss_similarity(m, origin, cfg)
            except InputError as exc:
                why = f"{poses_csv or image_dir}: {exc}"
        if T_init is not None:
            init_residual = gnss_rmse
            metrics.update(method="gnss", gnss_inliers=int(g_inl.sum()), gnss_threshold_m=thr,
                           gnss_rmse_m=gnss_rmse)  # fmt: skip
            logger.info("register: GNSS similarity from %d/%d centres, scale %.5f, rms %.3f m",
                        int(g_inl.sum()), len(m), T_init.s, gnss_rmse)  # fmt: skip
            extra_starts, roll_sigma = roll_starts(
                T_init, m.loc[g_inl, ["x", "y", "z"]].to_numpy(float), gnss_rmse,
                int(g_inl.sum()), float(cfg["icp_start_rot_deg"]),
            )  # fmt: skip
            metrics.update(gnss_roll_sigma_deg=roll_sigma, icp_roll_starts=len(extra_starts))
            if extra_starts:
                logger.info("register: the cameras lie nearly on a line: the turn about it is "
                            "uncertain by %.0f deg, so the ICP also starts from %d turns",
                            roll_sigma, len(extra_starts))  # fmt: skip
        elif cfg["method"] == "gnss":
            raise InputError(why)
        else:
            logger.warning("register: %s: global geometric registration instead", why)
    if T_init is None and len(sparse.xyz) >= 20:
        from jointmap.register.global_reg import global_registration

        metrics["method"] = "global"
        try:
            g = global_registration(
                sparse.xyz, _subsample(tls_all, 400_000, seed),
                cameras=reg[["x", "y", "z"]].to_numpy(float), target_spacing=spacing,
                cell_extent=float(cfg["global_cell_extent"]),
                min_fitness=float(cfg["global_min_fitness"]),
                min_overlap=float(cfg["global_min_overlap"]),
            )  # fmt: skip
        except ValueError as exc:  # no hypothesis at all: nothing to refine
            reasons.append(f"{sfm_dir / 'sparse.laz'}: {exc}")
            return _degraded_output(out, images, cams_tab, metrics, reasons, sfm_dir,
                                    cloud_path, cfg, t0)  # fmt: skip
        T_init, init_residual = g.transform, g.distance_m
        metrics.update(method="global", global_fitness=g.fitness, global_rmse_m=g.rmse_m,
                       global_scale_guess=g.scale_guess, global_cell_m=g.voxel_m,
                       global_candidates=g.candidates)  # fmt: skip
        if not g.ok:
            reasons.append(f"global registration found no consensus (fitness {g.fitness:.2f})")
    if T_init is None:
        reasons.append(f"{sfm_dir / 'sparse.laz'}: {len(sparse.xyz)} SfM points, too few")
        return _degraded_output(out, images, cams_tab, metrics, reasons, sfm_dir, cloud_path,
                                cfg, t0)  # fmt: skip
    metrics["similarity_scale"] = T_init.s

    # (c) scaled ICP of the well-triangulated sparse points to the TLS cloud (cropped)
    sel, sel_info = select_icp_points(sparse.dims, len(sparse.xyz), cfg)
    metrics.update(sel_info)
    P0 = T_init.apply(sparse.xyz[sel])
    gsd = _ground_sampling_distance(P0, T_init.apply(reg[["x", "y", "z"]].to_numpy(float)),
                                    cams_tab)  # fmt: skip
    metrics["gsd_m"] = gsd
    sched = adaptive_schedule(
        spacing, P0, init_residual, levels=int(cfg["icp_levels"]), point_accuracy_m=gsd,
        coarse_voxel_residuals=float(cfg["icp_coarse_voxel_residuals"]),
        fine_voxel_spacings=float(cfg["icp_fine_voxel_spacings"]),
        max_dist_residuals=float(cfg["icp_max_dist_residuals"]), tol_m=float(cfg["icp_tol_m"]),
    )  # fmt: skip
    logger.info("register: ICP schedule %s", sched)
    lo = np.quantile(P0, 0.01, axis=0) - 2 * sched.max_dist
    hi = np.quantile(P0, 0.99, axis=0) + 2 * sched.max_dist
    keep = np.all((tls_all >= lo) & (tls_all <= hi), axis=1)
    if keep.sum() < 100:
        reasons.append(f"{cloud_path}: the TLS cloud does not overlap the aligned SfM model")
        return _degraded_output(
            out,
            images,
            cams_tab,
            metrics,
            reasons,
            sfm_dir,
            cloud_path,
            cfg,
            t0,
            T_init=Similarity(1.0, np.eye(3), origin).compose(T_init),
        )
    tls = tls_all[keep]
    # tangent planes at the scale the SfM points resolve: a neighbourhood of radius
    # ~2 max(s, GSD) (16 neighbours where the TLS spacing dominates)
    k_full = int(np.clip(round(np.pi * (2.0 * max(spacing, gsd) / spacing) ** 2), 16, 128))
    metrics["icp_normal_k"] = k_full
    surfaces = [TargetSurface.build(tls, voxel=v, k=16 if v else k_full) for v in sched.voxels]
    res = scaled_icp(
        sparse.xyz[sel], tls, T_init, surfaces=surfaces, voxels=sched.voxels,
        max_dist=sched.max_dist, min_dist=sched.min_dist, max_iter=int(cfg["icp_max_iter"]),
        tol=sched.tol_m,
        trim=float(cfg["icp_trim"]), with_scale=bool(cfg["icp_with_scale"]),
        n_starts=int(cfg["icp_starts"]), start_rot_deg=float(cfg["icp_start_rot_deg"]),
        start_trans_m=sched.start_trans_m, seed=seed,
        scale_search=float(cfg["icp_scale_search"]), extra_starts=extra_starts,
    )  # fmt: skip
    shift = Similarity(1.0, np.eye(3), origin)
    T_world = shift.compose(res.transform)
    T_sim = shift.compose(T_init)

    # residuals of every SfM point under the final transform (the ICP used ``sel``)
    r, dist, _ = point_to_plane(surfaces[-1], res.transform.apply(sparse.xyz))
    inlier = np.zeros(len(r), bool)
    inlier[sel] = res.inlier
    finite = np.isfinite(r)
    half = 0.5 * spacing
    rin = r[inlier]
    inlier_share = float(res.inlier.mean()) if len(res.inlier) else 0.0
    if not res.converged:
        reasons.append(f"ICP did not converge in {res.iterations} iterations")
    if inlier_share < float(cfg["min_inlier_share"]):
        reasons.append(f"ICP inlier share {inlier_share:.2f} < {cfg['min_inlier_share']}")
    below = float(np.mean(np.abs(np.nan_to_num(r, nan=np.inf)) < half))
    # trust check at the scale the SfM points can reach: half of max(TLS spacing, GSD), over
    # the inlier correspondences (as the paper's Table 1 counts them). Over every SfM point
    # the share also falls with the points on surfaces the scanner did not see and with
    # poorly triangulated points (a narrow-baseline flight), which say nothing of the fit.
    half_eff = 0.5 * max(spacing, gsd)
    below_eff = float(np.mean(np.abs(rin) < half_eff)) if len(rin) else 0.0
    below_eff_all = float(np.mean(np.abs(np.nan_to_num(r, nan=np.inf)) < half_eff))
    if below_eff < float(cfg["min_share_below_half_spacing"]):
        need = 100 * float(cfg["min_share_below_half_spacing"])
        reasons.append(f"only {100 * below_eff:.0f} % of the ICP inlier residuals under half "
                       f"the TLS spacing or GSD, whichever is larger ({1000 * half_eff:.1f} "
                       f"mm; < {need:.0f} %)")  # fmt: skip
    metrics.update({
        "n_sparse_points": int(len(r)),
        "inlier_correspondences": int(inlier.sum()),
        "inlier_ratio": inlier_share,
        "point_to_plane_rmse_m": res.rmse,
        "point_to_plane_sigma_m": res.sigma_m,
        "inlier_rmse_p2p_m": res.inlier_rmse_p2p,
        "point_to_plane_rmse_all_m": float(np.sqrt(np.mean(r[finite] ** 2))),
        "tls_median_spacing_m": spacing,
        "half_spacing_m": half,
        "share_below_half_spacing": below,
        "trust_threshold_m": half_eff,
        "share_below_trust_threshold": below_eff,
        "share_below_trust_threshold_all": below_eff_all,
        "share_below_half_spacing_inliers": float(np.mean(np.abs(rin) < half)) if len(rin) else 0.0,
        "scale": T_world.s,
        "icp_iterations": res.iterations,
        "icp_converged": bool(res.converged),
        "icp_tol_m": sched.tol_m,
        "icp_voxels_m": [v for v in sched.voxels],
        "icp_max_dist_m": sched.max_dist,
        "icp_min_dist_m": sched.min_dist,
        "icp_final_dist_m": res.max_dist_m,
        "icp_init_residual_m": sched.init_residual_m,
        "sfm_extent_m": sched.extent_m,
    })  # fmt: skip
    cams_sim = cameras_to_world(images, T_sim)
    cams_w = _with_intrinsics(cameras_to_world(images, T_world), images, cams_tab)
    if truth_cameras and Path(truth_cameras).exists():
        sim_e = checkpoint_errors(cams_sim, truth_cameras)
        icp_e = checkpoint_errors(cams_w, truth_cameras)
        metrics["checkpoints"] = icp_e.get("n_checkpoints", 0)
        for k in ("centre_rmse_m", "centre_max_m", "rotation_mean_deg"):
            if k in icp_e:
                metrics[k] = icp_e[k]
                metrics[f"similarity_{k}"] = sim_e[k]
    _flag(metrics, reasons)
    wall = time.perf_counter() - t0
    metrics["wall_time_s"] = wall
    logger.info("register: method %s, %s", metrics["method"],
                {k: v for k, v in metrics.items() if isinstance(v, float | int)})  # fmt: skip

    out.mkdir(parents=True, exist_ok=True)
    inputs = [sfm_dir / "images.parquet", sfm_dir / "sparse.laz", cloud_path]
    if poses_csv:
        inputs.append(poses_csv)
    Pw = T_world.apply(sparse.xyz)
    dims = sparse.dims
    resid = pd.DataFrame({
        "point_index": np.arange(len(Pw), dtype=np.int64),
        "x": Pw[:, 0], "y": Pw[:, 1], "z": Pw[:, 2],
        "residual_m": r, "distance_m": dist, "icp_point": sel, "inlier": inlier,
        "track_length": np.asarray(dims.get("track_length", np.zeros(len(Pw))), np.int32),
        "error_px": np.asarray(dims.get("error", np.full(len(Pw), np.nan)), np.float32),
    })  # fmt: skip
    _write_outputs(out, resid, cams_w, metrics, cfg, inputs, wall, T_world, T_sim, res.rmse)
    return metrics


def _ground_sampling_distance(points: np.ndarray, centres: np.ndarray, cams_tab) -> float:
    """Median ground sampling distance (m/px) of the SfM points: distance to the nearest
    camera centre / focal length (both after the initial alignment); 0 when unknown."""
    if cams_tab is None or "fx" not in cams_tab or not len(points) or not len(centres):
        return 0.0
    fx = float(np.nanmedian(cams_tab["fx"].to_numpy(float)))
    if not np.isfinite(fx) or fx <= 0:
        return 0.0
    depth, _ = cKDTree(centres).query(points)
    return float(np.median(depth) / fx)


def select_icp_points(dims: Mapping, n: int, cfg: Mapping) -> tuple[np.ndarray, dict]:
    """The SfM points the ICP uses: the well-triangulated ones.

    A sparse point's depth error grows with a short track (few views constrain it), a
    large reprojection error (a mismatched or edge feature) and a small triangulation angle
    (``~1 / sin(angle)``). Kept: ``track_length >= icp_min_track_length``, ``error <=
    max(icp_max_error_px, 3 x median error)`` and ``tri_angle_deg >= icp_min_tri_angle_deg``
    (dims missing from ``sparse.laz`` are not tested). Where fewer than ``icp_min_points``
    (or a fifth of the points) pass, the track-length bound is lowered one image at a time,
    then the selection is dropped (logged).

    Returns (mask (n,), metrics: n_icp_points and the bounds actually applied).
    """
    n_min = min(n, max(int(cfg["icp_min_points"]), n // 5))
    track = np.asarray(dims.get("track_length", np.full(n, 99)), float)
    err = np.asarray(dims.get("error", np.zeros(n)), float)
    tri = np.asarray(dims.get("tri_angle_deg", np.full(n, 90.0)), float)
    e_max = max(float(cfg["icp_max_error_px"]), 3.0 * float(np.median(err))) if n else 0.0
    base = (err <= e_max) & (tri >= float(cfg["icp_min_tri_angle_deg"]))
    t_min = int(cfg["icp_min_track_length"])
    while True:
        sel = base & (track >= t_min)
        if sel.sum() >= n_min or t_min <= 2:
            break
        t_min -= 1
    if sel.sum() < n_min:
        logger.warning("register: only %d well-triangulated SfM points, ICP uses all %d",
                       int(sel.sum()), n)  # fmt: skip
        sel, t_min, e_max = np.ones(n, bool), 0, float("inf")
    elif t_min < int(cfg["icp_min_track_length"]):
        logger.info("register: ICP points seen in >= %d images (fewer than %d in >= %d)",
                    t_min, n_min, int(cfg["icp_min_track_length"]))  # fmt: skip
    logger.info("register: %d of %d SfM points for the ICP (track >= %d, error <= %.2f px, "
                "angle >= %.1f deg)", int(sel.sum()), n, t_min, e_max,
                float(cfg["icp_min_tri_angle_deg"]))  # fmt: skip
    return sel, {
        "n_icp_points": int(sel.sum()),
        "icp_min_track_length_used": t_min,
        "icp_max_error_px_used": e_max,
    }


def _flag(metrics: dict, reasons: list[str]) -> None:
    if reasons:
        metrics["degraded"] = True
        metrics["degraded_reason"] = "; ".join(reasons)
        metrics["fallback"] = "unguided"
        logger.warning("register: DEGRADED (%s): the site falls back to unguided segmentation",
                       metrics["degraded_reason"])  # fmt: skip


def _with_intrinsics(cams_w: pd.DataFrame, images: pd.DataFrame, cams_tab) -> pd.DataFrame:
    cols = ("camera_model", "fx", "fy", "cx", "cy", "k1", "width", "height")
    if cams_tab is not None and len(cams_tab):
        by_id = cams_tab.set_index("camera_id")
        cid = images.get("camera_id", pd.Series(-1, index=images.index))
        intr = {"camera_model": "model", "fx": "fx", "fy": "fy", "cx": "cx", "cy": "cy",
                "k1": "k1", "width": "width", "height": "height"}  # fmt: skip
        for col, src_col in intr.items():
            cams_w[col] = [by_id[src_col].get(i, by_id[src_col].iloc[0]) for i in cid]
    else:
        for col in cols:
            cams_w[col] = pd.Series(dtype="string" if col == "camera_model" else "float64",
                                    index=cams_w.index)  # fmt: skip
    return cams_w


def _write_outputs(out, resid, cams_w, metrics, cfg, inputs, wall, T_world, T_sim, rmse):
    out.mkdir(parents=True, exist_ok=True)
    write_table(resid, out / "residuals.parquet", stage=STAGE, config=cfg, inputs=inputs,
                wall_time_s=wall)  # fmt: skip
    write_table(cams_w, out / "cameras_world.parquet", stage=STAGE, config=cfg, inputs=inputs,
                wall_time_s=wall, extra={"metrics": metrics})  # fmt: skip
    _write_json(out / "transform.json", {
        "matrix": T_world.matrix().tolist() if T_world is not None else None,
        "scale": T_world.s if T_world is not None else None, "rmse": rmse,
        "similarity_matrix": T_sim.matrix().tolist() if T_sim is not None else None,
        "similarity_scale": T_sim.s if T_sim is not None else None,
        "method": metrics["method"], "degraded": metrics["degraded"],
        "frame": "sfm -> world (cloud CRS): X = M @ [x, 1]",
    })  # fmt: skip
    _write_json(out / "metrics.json", metrics)


def _degraded_output(out, images, cams_tab, metrics, reasons, sfm_dir, cloud_path, cfg, t0,
                     T_init=None):  # fmt: skip
    """No usable alignment: every camera unregistered, empty residuals, flagged metrics."""
    _flag(metrics, reasons)
    T = T_init
    if T is not None:
        cams_w = cameras_to_world(images, T)
    else:
        cams_w = cameras_to_world(images.assign(registered=False), Similarity.identity())
    cams_w["registered"] = False  # nothing downstream may trust these poses
    cams_w = _with_intrinsics(cams_w, images, cams_tab)
    resid = pd.DataFrame({
        "point_index": pd.Series([], dtype="int64"),
        **{c: pd.Series([], dtype="float64") for c in ("x", "y", "z", "residual_m", "distance_m")},
        "icp_point": pd.Series([], dtype="bool"), "inlier": pd.Series([], dtype="bool"),
        "track_length": pd.Series([], dtype="int32"),
        "error_px": pd.Series([], dtype="float32"),
    })  # fmt: skip
    wall = time.perf_counter() - t0
    metrics["wall_time_s"] = wall
    inputs = [sfm_dir / "images.parquet", sfm_dir / "sparse.laz", cloud_path]
    _write_outputs(out, resid, cams_w, metrics, cfg, inputs, wall, T, T, float("nan"))
    return metrics
