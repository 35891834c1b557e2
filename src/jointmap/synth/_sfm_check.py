"""SfM self-check of rendered imagery (pycolmap, CPU): registration, centre error, points.

Used by the tests and ``benchmarks/render_speed.py``; not part of the pipeline.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


def umeyama(src: np.ndarray, dst: np.ndarray):
    """Similarity (s, R, t) minimising |dst - (s R src + t)|."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (a**2).sum(1).mean()
    return s, R, md - s * R @ ms


def run_sfm(image_dir: Path, work: Path, *, num_threads: int = 2, camera_params=None):
    """Incremental SfM; ``camera_params`` (SIMPLE_RADIAL f, cx, cy, k1) fixes the intrinsics
    (a calibrated camera), else they are self-calibrated."""
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    if db.exists():
        db.unlink()
    ext = pycolmap.FeatureExtractionOptions()
    ext.use_gpu = False
    ext.num_threads = num_threads
    ext.sift.max_num_features = 4000
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    if camera_params is not None:
        reader.camera_params = ",".join(f"{v:.9g}" for v in camera_params)
    pycolmap.extract_features(
        db, image_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
        extraction_options=ext, device=pycolmap.Device.cpu,
    )  # fmt: skip
    mopt = pycolmap.FeatureMatchingOptions()
    mopt.use_gpu = False
    mopt.num_threads = num_threads
    pycolmap.match_exhaustive(db, matching_options=mopt, device=pycolmap.Device.cpu)
    popt = pycolmap.IncrementalPipelineOptions()
    popt.num_threads = num_threads
    if camera_params is not None:
        popt.ba_refine_focal_length = False
        popt.ba_refine_extra_params = False
        popt.ba_refine_principal_point = False
    recs = pycolmap.incremental_mapping(db, image_dir, work / "sparse", options=popt)
    if not recs:
        return None
    return max(recs.values(), key=lambda r: r.num_reg_images())


def sfm_check(
    out_dir: Path, model, work: Path, *, num_threads: int = 2, calibrated: bool = True
) -> dict:
    """Registered images, centre RMS after a similarity to the true centres (m), and the
    median distance of SfM points to the true surface (m, along the surface normal)."""
    out_dir = Path(out_dir)
    cams = pd.read_csv(out_dir / "truth" / "cameras.csv")
    c0 = cams.iloc[0]
    params = [c0.fx, c0.cx, c0.cy, c0.k1] if calibrated else None
    rec = run_sfm(out_dir / "images", Path(work), num_threads=num_threads, camera_params=params)
    if rec is None:
        return {"registered": 0, "n_images": len(cams)}
    origin = np.asarray(model.origin, float)
    true = {r.image: np.array([r.x, r.y, r.z]) - origin for r in cams.itertuples()}
    names, est, ref = [], [], []
    for img in rec.images.values():
        if not img.has_pose:
            continue
        names.append(img.name)
        est.append(img.projection_center())
        ref.append(true[img.name])
    est, ref = np.array(est), np.array(ref)
    s, R, t = umeyama(est, ref)
    aligned = (s * (R @ est.T)).T + t
    rms = float(np.sqrt(((aligned - ref) ** 2).sum(1).mean()))
    P = np.array([p.xyz for p in rec.points3D.values()])
    Pw = (s * (R @ P.T)).T + t
    # distance to the surface: cast from a point 1 m off along the face normal
    wax = model.R[2]
    h = model.cast(Pw + wax, np.broadcast_to(-wax, Pw.shape).copy())
    ok = np.isfinite(h.t)
    Y = Pw[ok] + wax - h.t[ok, None] * wax
    d = np.abs(np.sum((Pw[ok] - Y) * h.normal[ok], axis=1))
    return {
        "registered": len(names),
        "n_images": len(cams),
        "centre_rms_m": rms,
        "scale": float(s),
        "focal_px": float(next(iter(rec.cameras.values())).params[0]),
        "n_points": len(P),
        "median_point_surface_m": float(np.median(d)),
        "p90_point_surface_m": float(np.percentile(d, 90)),
        "aligned_points": Pw,
    }
