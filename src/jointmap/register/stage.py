"""The register stage: SfM model -> world frame (GNSS similarity, then scaled ICP to TLS).

Outputs under ``out_dir`` (DESIGN.md, register row):

``transform.json``
    ``matrix`` (4x4, SfM -> world, incl. scale), ``scale``, ``rmse`` (point-to-plane, m),
    plus the GNSS-only ``similarity_matrix`` for reference.
``residuals.parquet``
    one row per sparse SfM point: point_index, x, y, z (world), residual_m (signed
    point-to-plane to the TLS surface, NaN where no TLS point is near), distance_m (to the
    nearest TLS point), inlier (used by the final ICP iteration), track_length, error_px.
``cameras_world.parquet``
    image, x, y, z (centre, world), qw, qx, qy, qz, tx, ty, tz (world -> camera, COLMAP
    cam_from_world), registered, and the camera's intrinsics (camera_model, fx, fy, cx, cy,
    k1, width, height) for back-projection.
``metrics.json``
    GNSS correspondences and inliers, ICP inlier correspondences, point-to-plane RMSE,
    share of residuals under half the TLS median spacing, and, with truth cameras, the
    checkpoint camera-centre RMSE before (similarity only) and after ICP.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from jointmap.errors import InputError
from jointmap.io import atomic_output, read_cloud, read_table, write_table
from jointmap.register.icp import scaled_icp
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
    "gnss_sigma_m": 3.0,  # consumer GNSS, vertical rms (m); 0.03 for RTK
    "ransac_k": 3.0,  # inlier threshold = k x gnss_sigma_m
    "icp_max_dist_m": None,  # default from the GNSS fit
    "icp_voxels_m": [1.0, 0.3, None],
    "icp_tol_m": 5e-4,  # the paper: 0.5 mm change of the mean residual
    "icp_max_iter": 60,
    "icp_trim": 0.95,
    "icp_with_scale": True,
    "icp_starts": 32,  # multi-start of the coarse levels (1: trust the GNSS similarity)
    "icp_start_rot_deg": 15.0,
    "seed": 0,
}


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

    Camera positions come from ``poses_csv`` (image,x,y,z, cloud CRS), else from the EXIF
    GPS of the images in ``image_dir`` (converted to the cloud CRS with pyproj).
    ``config``: the run config or its ``register`` section (see ``DEFAULTS``).

    Raises :class:`InputError` where fewer than 3 registered images have a position
    (purely geometric registration is not implemented).
    """
    t0 = time.perf_counter()
    cfg = dict(DEFAULTS)
    c_in = dict(config or {})
    cfg.update({k: v for k, v in dict(c_in.get("register", c_in)).items() if k in DEFAULTS})
    sfm_dir, out = Path(sfm_dir), Path(out_dir)
    for f in ("images.parquet", "sparse.laz"):
        if not (sfm_dir / f).exists():
            raise InputError(f"{sfm_dir / f}: SfM output missing (run the sfm stage)")
    images = read_table(sfm_dir / "images.parquet")
    cams_tab = (
        read_table(sfm_dir / "cameras.parquet") if (sfm_dir / "cameras.parquet").exists() else None
    )
    sparse = read_cloud(sfm_dir / "sparse.laz")
    cloud = read_cloud(cloud_path)
    reg = images[images["registered"]].reset_index(drop=True)

    # (a) GNSS similarity
    if poses_csv:
        gnss = read_poses_csv(poses_csv, list(reg["image"]))
        source = str(poses_csv)
    elif image_dir:
        gnss = exif_centres([Path(image_dir) / n for n in reg["image"]], cloud.crs_wkt)
        source = "exif"
    else:
        gnss = pd.DataFrame(columns=["image", "x", "y", "z"])
        source = "none"
    m = reg.merge(gnss, on="image", suffixes=("", "_gnss"))
    if len(m) < 3:
        raise InputError(
            f"{poses_csv or image_dir or sfm_dir}: {len(m)} registered image(s) have a GNSS "
            "position, 3 needed (geometric-only registration is not implemented)"
        )
    src_c = m[["x", "y", "z"]].to_numpy(float)
    dst_c = m[["x_gnss", "y_gnss", "z_gnss"]].to_numpy(float)
    origin = np.round(np.median(cloud.xyz, axis=0))  # local frame: keeps UTM digits exact
    thr = float(cfg["ransac_k"]) * float(cfg["gnss_sigma_m"])
    T_sim_local, g_inl = ransac_similarity(src_c, dst_c - origin, thr, seed=int(cfg["seed"]))
    g_res = np.linalg.norm(T_sim_local.apply(src_c) - (dst_c - origin), axis=1)
    gnss_rmse = float(np.sqrt(np.mean(g_res[g_inl] ** 2)))
    logger.info(
        "register: GNSS similarity from %d/%d centres, scale %.5f, rms %.3f m",
        int(g_inl.sum()), len(m), T_sim_local.s, gnss_rmse,
    )  # fmt: skip

    # (c) scaled ICP of the sparse points to the TLS cloud (cropped around them)
    P0 = T_sim_local.apply(sparse.xyz)
    max_dist = cfg["icp_max_dist_m"] or float(np.clip(3.0 * gnss_rmse, 1.0, 10.0))
    lo, hi = P0.min(0) - max_dist - 1.0, P0.max(0) + max_dist + 1.0
    tls = cloud.xyz - origin
    keep = np.all((tls >= lo) & (tls <= hi), axis=1)
    if keep.sum() < 100:
        raise InputError(f"{cloud_path}: the TLS cloud does not overlap the SfM model")
    tls = tls[keep]
    res = scaled_icp(
        sparse.xyz, tls, T_sim_local, voxels=tuple(cfg["icp_voxels_m"]), max_dist=max_dist,
        max_iter=int(cfg["icp_max_iter"]), tol=float(cfg["icp_tol_m"]),
        trim=float(cfg["icp_trim"]), with_scale=bool(cfg["icp_with_scale"]),
        n_starts=int(cfg["icp_starts"]), start_rot_deg=float(cfg["icp_start_rot_deg"]),
        start_trans_m=float(np.clip(gnss_rmse, 0.05, 5.0)), seed=int(cfg["seed"]),
    )  # fmt: skip
    shift = Similarity(1.0, np.eye(3), origin)
    T_world = shift.compose(res.transform)
    T_sim = shift.compose(T_sim_local)

    tree = cKDTree(tls)
    spacing = _median_spacing(tree, tls, seed=int(cfg["seed"]))
    r = res.residual_m
    finite = np.isfinite(r)
    half = 0.5 * spacing
    rin = r[res.inlier]
    metrics = {
        "position_source": source,
        "gnss_correspondences": len(m),
        "gnss_inliers": int(g_inl.sum()),
        "gnss_threshold_m": thr,
        "gnss_rmse_m": gnss_rmse,
        "similarity_scale": T_sim.s,
        "n_sparse_points": int(len(r)),
        "inlier_correspondences": int(res.inlier.sum()),
        "inlier_ratio": float(res.inlier.mean()) if len(r) else 0.0,
        "point_to_plane_rmse_m": res.rmse,
        "point_to_plane_rmse_all_m": float(np.sqrt(np.mean(r[finite] ** 2))),
        "tls_median_spacing_m": spacing,
        "half_spacing_m": half,
        "share_below_half_spacing": float(np.mean(np.abs(np.nan_to_num(r, nan=np.inf)) < half)),
        "share_below_half_spacing_inliers": float(np.mean(np.abs(rin) < half)) if len(rin) else 0.0,
        "scale": T_world.s,
        "icp_iterations": res.iterations,
        "icp_converged": bool(res.converged),
        "icp_tol_m": float(cfg["icp_tol_m"]),
    }
    cams_sim = cameras_to_world(images, T_sim)
    cams_w = cameras_to_world(images, T_world)
    if cams_tab is not None and len(cams_tab):
        by_id = cams_tab.set_index("camera_id")
        cid = images.get("camera_id", pd.Series(-1, index=images.index))
        intr = {"camera_model": "model", "fx": "fx", "fy": "fy", "cx": "cx", "cy": "cy",
                "k1": "k1", "width": "width", "height": "height"}  # fmt: skip
        for col, src_col in intr.items():
            cams_w[col] = [by_id[src_col].get(i, by_id[src_col].iloc[0]) for i in cid]
    if truth_cameras and Path(truth_cameras).exists():
        sim_e = checkpoint_errors(cams_sim, truth_cameras)
        icp_e = checkpoint_errors(cams_w, truth_cameras)
        metrics["checkpoints"] = icp_e.get("n_checkpoints", 0)
        for k in ("centre_rmse_m", "centre_max_m", "rotation_mean_deg"):
            if k in icp_e:
                metrics[k] = icp_e[k]
                metrics[f"similarity_{k}"] = sim_e[k]
    wall = time.perf_counter() - t0
    metrics["wall_time_s"] = wall
    logger.info("register: %s", {k: v for k, v in metrics.items() if isinstance(v, float | int)})

    out.mkdir(parents=True, exist_ok=True)
    inputs = [sfm_dir / "images.parquet", sfm_dir / "sparse.laz", cloud_path]
    if poses_csv:
        inputs.append(poses_csv)
    Pw = T_world.apply(sparse.xyz)
    dims = sparse.dims
    resid = pd.DataFrame({
        "point_index": np.arange(len(Pw), dtype=np.int64),
        "x": Pw[:, 0], "y": Pw[:, 1], "z": Pw[:, 2],
        "residual_m": r, "distance_m": res.distance_m, "inlier": res.inlier,
        "track_length": np.asarray(dims.get("track_length", np.zeros(len(Pw))), np.int32),
        "error_px": np.asarray(dims.get("error", np.full(len(Pw), np.nan)), np.float32),
    })  # fmt: skip
    write_table(resid, out / "residuals.parquet", stage=STAGE, config=cfg, inputs=inputs,
                wall_time_s=wall)  # fmt: skip
    write_table(cams_w, out / "cameras_world.parquet", stage=STAGE, config=cfg, inputs=inputs,
                wall_time_s=wall, extra={"metrics": metrics})  # fmt: skip
    _write_json(out / "transform.json", {
        "matrix": T_world.matrix().tolist(), "scale": T_world.s, "rmse": res.rmse,
        "similarity_matrix": T_sim.matrix().tolist(), "similarity_scale": T_sim.s,
        "frame": "sfm -> world (cloud CRS): X = M @ [x, 1]",
    })  # fmt: skip
    _write_json(out / "metrics.json", metrics)
    return metrics
