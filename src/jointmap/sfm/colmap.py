"""Incremental structure from motion with pycolmap (CPU): images -> sparse model + tables.

:func:`run_sfm` checks the images (corrupt ones are skipped with a warning), extracts SIFT
features on the CPU, matches them (exhaustive up to 50 images, else spatial where the EXIF
GPS priors are in the database, else sequential), runs incremental mapping and keeps the
largest model. It writes, under ``out_dir``::

    model/             COLMAP binary model (cameras.bin, images.bin, points3D.bin, ...)
    cameras.parquet    camera_id, model, width, height, params, fx, fy, cx, cy, k1
    images.parquet     image, registered, qw,qx,qy,qz, tx,ty,tz (cam_from_world, SfM frame),
                       x,y,z (centre, SfM frame), n_points2d, n_points3d,
                       mean_reproj_error_px
    sparse.laz         the SfM points (SfM frame) + track_length, error (px) and
                       tri_angle_deg (largest angle between two rays of the track) dims

The SfM frame is arbitrary (scale, rotation, origin); :mod:`jointmap.register` maps it to
the world frame.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image
from scipy.spatial.transform import Rotation

from jointmap.errors import InputError
from jointmap.io import write_cloud, write_table

__all__ = [
    "IMAGE_SUFFIXES",
    "SfmFailed",
    "SfmResult",
    "check_images",
    "run_sfm",
    "sfm_stage",
    "rotmat_to_qwxyz",
]

logger = logging.getLogger(__name__)

STAGE = "sfm"


class SfmFailed(InputError):
    """Mapping produced no usable model (no overlap, too few registered images)."""


IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
#: Up to this many images, every pair is matched.
EXHAUSTIVE_MAX_IMAGES = 50
MATCHERS = ("auto", "exhaustive", "sequential", "spatial")


@dataclass
class SfmResult:
    """What :func:`run_sfm` produced."""

    out_dir: Path
    model_dir: Path
    images: pd.DataFrame
    cameras: pd.DataFrame
    points: np.ndarray  # (P, 3) SfM frame
    metrics: dict = field(default_factory=dict)
    reconstruction: object = None  # the pycolmap.Reconstruction kept

    @property
    def degraded(self) -> bool:
        return bool(self.metrics.get("degraded", False))


def rotmat_to_qwxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0 (COLMAP order)."""
    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def _has_exif(path: Path, im: Image.Image) -> bool:
    try:
        return len(im.getexif()) > 0
    except Exception:  # noqa: BLE001 - unreadable EXIF is "no EXIF"
        return False


def check_images(image_dir: str | os.PathLike) -> tuple[list[str], list[str], list[str]]:
    """(good, corrupt, without_exif) image names (relative to ``image_dir``), sorted.

    Raises :class:`InputError` for a missing folder or one without any image.
    """
    d = Path(image_dir)
    if not d.is_dir():
        raise InputError(f"{d}: image folder does not exist")
    names = sorted(
        p.name for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    if not names:
        raise InputError(f"{d}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    good, corrupt, no_exif = [], [], []
    for n in names:
        p = d / n
        try:
            with Image.open(p) as im:
                im.verify()
            with Image.open(p) as im:  # verify() leaves the file unusable; decode fully
                im.load()
                if min(im.size) < 16:
                    raise ValueError(f"image too small {im.size}")
                if not _has_exif(p, im):
                    no_exif.append(n)
        except Exception as exc:  # noqa: BLE001 - any decoder error means a corrupt image
            logger.warning("skipping corrupt image %s: %s", p, str(exc).splitlines()[0][:200])
            corrupt.append(n)
            continue
        good.append(n)
    if not good:
        raise InputError(f"{d}: none of the {len(names)} images can be decoded")
    if no_exif:
        logger.warning(
            "%d of %d images have no EXIF (%s%s): no GPS prior, default focal length",
            len(no_exif), len(good), ", ".join(no_exif[:3]), ", ..." if len(no_exif) > 3 else "",
        )  # fmt: skip
    return good, corrupt, no_exif


def _intrinsics_params(intrinsics, camera_model: str) -> list[float] | None:
    """Intrinsics (dict fx/fy/cx/cy/k1/k2 or a COLMAP params sequence) -> params list."""
    if intrinsics is None:
        return None
    if not isinstance(intrinsics, Mapping):
        return [float(v) for v in intrinsics]
    g = {k: float(v) for k, v in intrinsics.items() if v is not None}
    f = g.get("f", g.get("fx"))
    fx, fy = g.get("fx", f), g.get("fy", g.get("fx", f))
    cx, cy, k1, k2 = g["cx"], g["cy"], g.get("k1", 0.0), g.get("k2", 0.0)
    table = {
        "SIMPLE_PINHOLE": [f, cx, cy],
        "PINHOLE": [fx, fy, cx, cy],
        "SIMPLE_RADIAL": [f, cx, cy, k1],
        "RADIAL": [f, cx, cy, k1, k2],
        "OPENCV": [fx, fy, cx, cy, k1, k2, 0.0, 0.0],
    }
    if camera_model not in table:
        raise InputError(f"intrinsics as a dict are not supported for model {camera_model}")
    return table[camera_model]


def _camera_row(cam) -> dict:
    params = np.asarray(cam.params, float)
    model = str(cam.model.name if hasattr(cam.model, "name") else cam.model)
    fx = float(cam.focal_length_x)
    fy = float(cam.focal_length_y)
    k1 = float(params[3]) if model in ("SIMPLE_RADIAL", "RADIAL") else (
        float(params[4]) if model in ("OPENCV", "FULL_OPENCV") else 0.0
    )  # fmt: skip
    return {
        "camera_id": int(cam.camera_id),
        "model": model,
        "width": int(cam.width),
        "height": int(cam.height),
        "params": ",".join(f"{v:.12g}" for v in params),
        "fx": fx,
        "fy": fy,
        "cx": float(cam.principal_point_x),
        "cy": float(cam.principal_point_y),
        "k1": k1,
    }


def _image_rows(rec, names: Sequence[str]) -> pd.DataFrame:
    by_name = {img.name: img for img in rec.images.values()}
    rows = []
    for n in names:
        img = by_name.get(n)
        row = {"image": n, "registered": False}
        if img is not None and img.has_pose:
            pose = img.cam_from_world()
            R = np.asarray(pose.rotation.matrix(), float)
            t = np.asarray(pose.translation, float)
            q = rotmat_to_qwxyz(R)
            c = -R.T @ t
            errs = []
            for p2 in img.points2D:
                if p2.has_point3D():
                    uv = img.project_point(rec.points3D[p2.point3D_id].xyz)
                    if uv is not None:
                        errs.append(np.hypot(*(np.asarray(uv) - np.asarray(p2.xy))))
            row.update(
                registered=True, qw=q[0], qx=q[1], qy=q[2], qz=q[3], tx=t[0], ty=t[1], tz=t[2],
                x=c[0], y=c[1], z=c[2], n_points2d=int(img.num_points2D()),
                n_points3d=len(errs),
                mean_reproj_error_px=float(np.mean(errs)) if errs else np.nan,
                camera_id=int(img.camera_id),
            )  # fmt: skip
        elif img is not None:
            row.update(n_points2d=int(img.num_points2D()), camera_id=int(img.camera_id))
        rows.append(row)
    df = pd.DataFrame(rows)
    cols = ["qw", "qx", "qy", "qz", "tx", "ty", "tz", "x", "y", "z", "mean_reproj_error_px"]
    for c in cols:
        if c not in df:
            df[c] = np.nan
    for c in ("n_points2d", "n_points3d", "camera_id"):
        df[c] = df.get(c, pd.Series(np.nan, index=df.index)).fillna(-1).astype(np.int64)
    df["registered"] = df["registered"].astype(bool)
    return df[["image", "registered", *cols[:-1], "n_points2d", "n_points3d",
               "mean_reproj_error_px", "camera_id"]]  # fmt: skip


def triangulation_angles(rec, points) -> np.ndarray:
    """Largest angle (deg) between two viewing rays of each 3D point's track.

    The depth error of a triangulated point grows like ``1 / sin(angle)``: points seen
    under a small baseline angle are the SfM cloud's least reliable (the register stage
    selects its ICP points with it). ``points``: ``rec.points3D`` values; float32 (N,).
    """
    centres = {i: np.asarray(im.projection_center(), float) for i, im in rec.images.items()
               if im.has_pose}  # fmt: skip
    out = np.zeros(len(points), np.float32)
    for k, p in enumerate(points):
        ids = {e.image_id for e in p.track.elements}
        C = np.array([centres[i] for i in ids if i in centres]).reshape(-1, 3)
        if len(C) < 2:
            continue
        v = C - np.asarray(p.xyz, float)
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        cmin = float(np.clip((v @ v.T).min(), -1.0, 1.0))
        out[k] = np.degrees(np.arccos(cmin))
    return out


def run_sfm(
    image_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    camera_model: str = "SIMPLE_RADIAL",
    intrinsics=None,
    matcher: str = "auto",
    max_image_size: int = 3200,
    max_num_features: int = 8192,
    seed: int = 0,
    num_threads: int = 2,
    min_registered: int = 3,
    min_registered_share: float = 0.5,
    config: Mapping | None = None,
) -> SfmResult:
    """Incremental SfM of the images in ``image_dir``; writes the outputs under ``out_dir``.

    Parameters
    ----------
    image_dir : path-like
        Folder of images (JPEG/PNG/TIFF). Corrupt images are skipped with a warning.
    out_dir : path-like
        Output folder (``results/{site}/sfm``); see the module docstring.
    camera_model : str
        COLMAP camera model; one camera shared by all images.
    intrinsics : dict or sequence, optional
        Known intrinsics (``fx, fy, cx, cy, k1[, k2]`` in px, or COLMAP params); held
        fixed in bundle adjustment. Else self-calibrated from the EXIF focal length.
    matcher : "auto" | "exhaustive" | "sequential" | "spatial"
        ``auto``: exhaustive up to 50 images, spatial with GPS priors, else sequential.
    max_image_size : int
        Longest image side (px) used for feature extraction.
    seed : int
        Seed of COLMAP's RANSAC and mapper.
    min_registered, min_registered_share : int, float
        Fewer registered images than ``min_registered`` raise :class:`InputError`; a share
        under ``min_registered_share`` flags the result ``degraded`` (logged).

    Returns
    -------
    SfmResult
        ``metrics``: n_images, n_corrupt, n_without_exif, registered, registered_share,
        n_points, mean_reproj_error_px, mean_track_length, matcher, degraded, the step times
        time_extract_s, time_match_s, time_map_s, wall_time_s.
    """
    import pycolmap

    t0 = time.perf_counter()
    image_dir, out = Path(image_dir), Path(out_dir)
    if matcher not in MATCHERS:
        raise InputError(f"sfm matcher must be one of {MATCHERS}, got {matcher!r}")
    good, corrupt, no_exif = check_images(image_dir)
    if len(good) < min_registered:
        raise InputError(
            f"{image_dir}: {len(good)} readable image(s), SfM needs at least {min_registered}"
        )
    params = _intrinsics_params(intrinsics, camera_model)
    pycolmap.set_random_seed(int(seed))
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".sfm_work_", dir=out))
    steps: dict[str, float] = {}
    try:
        db = work / "database.db"
        ext = pycolmap.FeatureExtractionOptions()
        ext.use_gpu = False
        ext.num_threads = int(num_threads)
        ext.max_image_size = int(max_image_size)
        ext.sift.max_num_features = int(max_num_features)
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = camera_model
        if params is not None:
            reader.camera_params = ",".join(f"{v:.12g}" for v in params)
        logger.info("sfm: extracting features from %d images (CPU)", len(good))
        t_ext = time.perf_counter()
        pycolmap.extract_features(
            db, image_dir, image_names=good, camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu,
        )  # fmt: skip
        with pycolmap.Database.open(db) as database:
            n_priors = database.num_pose_priors()
        steps["extract_s"] = time.perf_counter() - t_ext
        used = matcher
        if matcher == "auto":
            if len(good) <= EXHAUSTIVE_MAX_IMAGES:
                used = "exhaustive"
            else:
                used = "spatial" if n_priors >= len(good) // 2 else "sequential"
        if used == "spatial" and n_priors == 0:
            logger.warning("sfm: no GPS priors in the images, sequential matching instead")
            used = "sequential"
        mopt = pycolmap.FeatureMatchingOptions()
        mopt.use_gpu = False
        mopt.num_threads = int(num_threads)
        logger.info("sfm: %s matching (%d GPS priors)", used, n_priors)
        match = {
            "exhaustive": pycolmap.match_exhaustive,
            "sequential": pycolmap.match_sequential,
            "spatial": pycolmap.match_spatial,
        }[used]
        t_match = time.perf_counter()
        match(db, matching_options=mopt, device=pycolmap.Device.cpu)
        steps["match_s"] = time.perf_counter() - t_match
        t_map = time.perf_counter()
        popt = pycolmap.IncrementalPipelineOptions()
        popt.num_threads = int(num_threads)
        popt.random_seed = int(seed)
        if params is not None:
            popt.ba_refine_focal_length = False
            popt.ba_refine_extra_params = False
            popt.ba_refine_principal_point = False
        recs = pycolmap.incremental_mapping(db, image_dir, work / "sparse", options=popt)
        steps["map_s"] = time.perf_counter() - t_map
        if not recs:
            raise SfmFailed(f"{image_dir}: SfM failed, no model (too little overlap/texture?)")
        rec = max(recs.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
        n_reg = int(rec.num_reg_images())
        if n_reg < min_registered:
            raise SfmFailed(
                f"{image_dir}: SfM registered {n_reg} of {len(good)} images "
                f"(at least {min_registered} needed)"
            )
        model_dir = out / "model"
        tmp_model = work / "model"
        tmp_model.mkdir()
        rec.write_binary(str(tmp_model))
        if model_dir.exists():
            shutil.rmtree(model_dir)
        os.replace(tmp_model, model_dir)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    all_names = good + corrupt
    images = _image_rows(rec, all_names)
    cameras = pd.DataFrame([_camera_row(c) for c in rec.cameras.values()])
    pts = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in pts], float).reshape(-1, 3)
    track = np.array([p.track.length() for p in pts], np.uint16)
    err = np.array([p.error for p in pts], np.float32)
    tri = triangulation_angles(rec, pts)
    share = n_reg / max(1, len(good))
    degraded = share < float(min_registered_share)
    if degraded:
        logger.warning(
            "sfm: DEGRADED: only %d of %d images registered (%.0f %% < %.0f %%)",
            n_reg, len(good), 100 * share, 100 * min_registered_share,
        )  # fmt: skip
    wall = time.perf_counter() - t0
    metrics = {
        "n_images": len(all_names),
        "n_corrupt": len(corrupt),
        "corrupt_images": corrupt,
        "n_without_exif": len(no_exif),
        "registered": n_reg,
        "registered_share": share,
        "n_points": int(len(xyz)),
        "mean_reproj_error_px": float(rec.compute_mean_reprojection_error()),
        "mean_track_length": float(rec.compute_mean_track_length()) if len(xyz) else 0.0,
        "n_models": len(recs),
        "matcher": used,
        "camera_model": camera_model,
        "intrinsics_fixed": params is not None,
        "degraded": bool(degraded),
        "max_image_size": int(max_image_size),
        "max_num_features": int(max_num_features),
        **{f"time_{k}": v for k, v in steps.items()},
        "wall_time_s": wall,
    }
    cfg = dict(config or {})
    extra = {"metrics": {k: v for k, v in metrics.items() if k != "corrupt_images"}}
    inputs = [image_dir / n for n in good]
    write_table(images, out / "images.parquet", stage=STAGE, config=cfg, inputs=inputs,
                wall_time_s=wall, extra=extra)  # fmt: skip
    write_table(cameras, out / "cameras.parquet", stage=STAGE, config=cfg, wall_time_s=wall)
    write_cloud(out / "sparse.laz", xyz, {"track_length": track, "error": err,
                "tri_angle_deg": tri}, scale_m=1e-5)  # fmt: skip
    logger.info(
        "sfm: %d/%d images registered, %d points, reprojection error %.2f px, %.1f s",
        n_reg, len(good), len(xyz), metrics["mean_reproj_error_px"], wall,
    )  # fmt: skip
    return SfmResult(out, out / "model", images, cameras, xyz, metrics, rec)


def sfm_stage(image_dir, out_dir, *, config: Mapping | None = None) -> SfmResult:
    """The sfm stage: ``config`` is the whole run config or its ``sfm`` section."""
    cfg = dict(config or {})
    cfg = dict(cfg.get("sfm", cfg))
    keys = {
        "camera_model", "intrinsics", "matcher", "max_image_size", "max_num_features", "seed",
        "num_threads", "min_registered", "min_registered_share",
    }  # fmt: skip
    kwargs = {k: v for k, v in cfg.items() if k in keys}
    if "seed" not in kwargs and config and "seed" in config:
        kwargs["seed"] = int(config["seed"])
    try:
        return run_sfm(image_dir, out_dir, config=cfg, **kwargs)
    except SfmFailed as exc:
        return _degraded_sfm(image_dir, out_dir, str(exc), cfg)


def _degraded_sfm(image_dir, out_dir, reason: str, cfg: Mapping) -> SfmResult:
    """Outputs of a failed mapping: every image unregistered, no points, ``degraded`` with
    the reason in the provenance metrics; the register stage passes the flag on and the site
    is segmented unguided."""
    t0 = time.perf_counter()
    image_dir, out = Path(image_dir), Path(out_dir)
    logger.warning("sfm: DEGRADED: %s: the site falls back to unguided segmentation", reason)
    good, corrupt, no_exif = check_images(image_dir)
    names = good + corrupt
    images = pd.DataFrame({"image": names, "registered": np.zeros(len(names), bool)})
    for c in ("qw", "qx", "qy", "qz", "tx", "ty", "tz", "x", "y", "z"):
        images[c] = np.nan
    for c in ("n_points2d", "n_points3d", "camera_id"):
        images[c] = np.int64(-1)
    images["mean_reproj_error_px"] = np.nan
    cameras = pd.DataFrame({"camera_id": pd.Series([], dtype="int64")})
    metrics = {
        "n_images": len(names), "n_corrupt": len(corrupt), "n_without_exif": len(no_exif),
        "registered": 0, "registered_share": 0.0, "n_points": 0, "degraded": True,
        "degraded_reason": reason, "wall_time_s": time.perf_counter() - t0,
    }  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    model_dir = out / "model"
    model_dir.mkdir(exist_ok=True)
    write_table(images, out / "images.parquet", stage=STAGE, config=dict(cfg),
                inputs=[image_dir / n for n in good], extra={"metrics": metrics})  # fmt: skip
    write_table(cameras, out / "cameras.parquet", stage=STAGE, config=dict(cfg))
    write_cloud(out / "sparse.laz", np.zeros((0, 3)), {"track_length": np.zeros(0, np.uint16),
                "error": np.zeros(0, np.float32), "tri_angle_deg": np.zeros(0, np.float32)},
                scale_m=1e-5)  # fmt: skip
    return SfmResult(out, model_dir, images, cameras, np.zeros((0, 3)), metrics, None)
