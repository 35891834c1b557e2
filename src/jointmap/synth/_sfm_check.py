"""SfM self-check of rendered imagery (pycolmap, CPU): registration, centre error, points.

Used by the tests and ``benchmarks/render_speed.py``; not part of the pipeline.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from jointmap.register import umeyama
from jointmap.sfm import run_sfm


def sfm_check(
    out_dir: Path, model, work: Path, *, num_threads: int = 2, calibrated: bool = True
) -> dict:
    """Registered images, centre RMS after a similarity to the true centres (m), and the
    median distance of SfM points to the true surface (m, along the surface normal)."""
    out_dir = Path(out_dir)
    cams = pd.read_csv(out_dir / "truth" / "cameras.csv")
    c0 = cams.iloc[0]
    intr = {"fx": c0.fx, "cx": c0.cx, "cy": c0.cy, "k1": c0.k1} if calibrated else None
    res = run_sfm(
        out_dir / "images", Path(work), intrinsics=intr, num_threads=num_threads,
        max_num_features=4000, min_registered=1, min_registered_share=0.0,
    )  # fmt: skip
    rec = res.reconstruction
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
    sim = umeyama(est, ref)
    s, R, t = sim.s, sim.R, sim.t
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
