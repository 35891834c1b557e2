"""Similarity transforms: Umeyama (1991) in closed form, RANSAC over triplets, GNSS centres.

A similarity maps SfM coordinates ``x`` to world coordinates ``X = s R x + t``; it is kept
as ``(s, R, t)`` or as the 4x4 matrix ``[[s R, t], [0, 1]]``.
"""

from __future__ import annotations

import itertools
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from jointmap.errors import InputError

__all__ = [
    "Similarity",
    "umeyama",
    "ransac_similarity",
    "read_poses_csv",
    "exif_centres",
]

logger = logging.getLogger(__name__)


@dataclass
class Similarity:
    """``X = s R x + t``."""

    s: float
    R: np.ndarray
    t: np.ndarray

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3))

    @classmethod
    def from_matrix(cls, M: np.ndarray) -> Similarity:
        M = np.asarray(M, float)
        A = M[:3, :3]
        s = float(np.cbrt(np.linalg.det(A)))
        return cls(s, A / s, M[:3, 3].copy())

    def apply(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        return self.s * (x @ self.R.T) + self.t

    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M

    def compose(self, other: Similarity) -> Similarity:
        """``self ∘ other`` (apply ``other`` first)."""
        return Similarity(self.s * other.s, self.R @ other.R, self.s * self.R @ other.t + self.t)

    def inverse(self) -> Similarity:
        Ri = self.R.T
        return Similarity(1.0 / self.s, Ri, -(Ri @ self.t) / self.s)


def umeyama(
    src: np.ndarray,
    dst: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    with_scale: bool = True,
) -> Similarity:
    """Least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991), optionally weighted.

    ``src``, ``dst``: (N, 3), N >= 3 non-collinear points. ``with_scale=False`` gives the
    rigid (Kabsch) solution with s = 1.
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"umeyama needs two (N>=3, 3) arrays, got {src.shape}, {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    ms, md = w @ src, w @ dst
    a, b = src - ms, dst - md
    cov = (b * w[:, None]).T @ a
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    var = float(w @ (a**2).sum(1))
    s = float(np.trace(np.diag(S) @ D) / var) if with_scale else 1.0
    return Similarity(s, R, md - s * R @ ms)


def _triplet_ok(p: np.ndarray, min_ratio: float = 0.05) -> bool:
    """Not (nearly) collinear: triangle's smallest height vs its longest side."""
    e = [p[1] - p[0], p[2] - p[0], p[2] - p[1]]
    longest = max(np.linalg.norm(v) for v in e)
    if longest <= 0:
        return False
    area2 = np.linalg.norm(np.cross(e[0], e[1]))
    return area2 / longest**2 > min_ratio


def ransac_similarity(
    src: np.ndarray,
    dst: np.ndarray,
    threshold: float,
    *,
    max_trials: int = 2000,
    seed: int = 0,
) -> tuple[Similarity, np.ndarray]:
    """Robust similarity ``dst ≈ s R src + t``: RANSAC over point triplets, then Umeyama on
    the largest consensus set (ties: smallest residual).

    ``threshold``: inlier distance in ``dst`` units (e.g. 3 x the GNSS noise). All triplets
    are tried where there are at most ``max_trials`` of them.

    Returns (similarity, inlier mask).
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    n = len(src)
    if n < 3:
        raise ValueError(f"need at least 3 correspondences, got {n}")
    rng = np.random.default_rng(seed)
    n_all = n * (n - 1) * (n - 2) // 6
    if n_all <= max_trials:
        trials = itertools.combinations(range(n), 3)
    else:
        trials = (tuple(rng.choice(n, 3, replace=False)) for _ in range(max_trials))
    best, best_key = None, (-1, np.inf)
    for tri in trials:
        idx = list(tri)
        if not (_triplet_ok(src[idx]) and _triplet_ok(dst[idx])):
            continue
        T = umeyama(src[idx], dst[idx])
        if not np.isfinite(T.s) or T.s <= 0:
            continue
        e = np.linalg.norm(T.apply(src) - dst, axis=1)
        inl = e < threshold
        key = (int(inl.sum()), float(np.mean(np.minimum(e, threshold) ** 2)))
        if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
            best, best_key = inl, key
    if best is None or best.sum() < 3:
        raise InputError(
            f"no consistent similarity between {n} SfM and GNSS camera centres "
            f"(threshold {threshold:.3g} m): centres nearly collinear or GNSS wrong"
        )
    inl = best
    T = umeyama(src[inl], dst[inl])
    for _ in range(3):  # re-estimate the consensus set with the refined model
        e = np.linalg.norm(T.apply(src) - dst, axis=1)
        new = e < threshold
        if new.sum() < 3 or np.array_equal(new, inl):
            break
        inl = new
        T = umeyama(src[inl], dst[inl])
    return T, inl


def _key(name: str) -> str:
    return Path(str(name)).stem


def read_poses_csv(path: str | os.PathLike, images: Sequence[str]) -> pd.DataFrame:
    """GNSS centres ``image,x,y,z`` (world, metres) matched to ``images`` (by file name or
    stem). Returns rows for the matched images only (columns image, x, y, z); images missing
    from the file are logged."""
    p = Path(path)
    try:
        df = pd.read_csv(p)
    except Exception as exc:  # noqa: BLE001
        raise InputError(f"{p}: cannot read poses CSV: {str(exc).splitlines()[0]}") from None
    missing = {"image", "x", "y", "z"} - set(df.columns)
    if missing:
        raise InputError(f"{p}: poses CSV lacks column(s) {sorted(missing)} (need image,x,y,z)")
    df = df[["image", "x", "y", "z"]].copy()
    for c in ("x", "y", "z"):
        df[c] = pd.to_numeric(df[c], errors="coerce")
    bad = ~np.isfinite(df[["x", "y", "z"]].to_numpy(float)).all(1)
    if bad.any():
        logger.warning("%s: %d row(s) with non-numeric coordinates ignored", p, int(bad.sum()))
        df = df[~bad]
    by_key = {_key(r.image): (r.x, r.y, r.z) for r in df.itertuples()}
    rows = [(im, *by_key[_key(im)]) for im in images if _key(im) in by_key]
    absent = [im for im in images if _key(im) not in by_key]
    if absent:
        logger.warning(
            "%s: no position for %d of %d image(s) (%s%s)",
            p, len(absent), len(images), ", ".join(absent[:3]), ", ..." if len(absent) > 3 else "",
        )  # fmt: skip
    return pd.DataFrame(rows, columns=["image", "x", "y", "z"])


def exif_centres(image_paths: Sequence[str | os.PathLike], crs_wkt: str | None) -> pd.DataFrame:
    """EXIF GPS centres converted to the cloud CRS (pyproj); images without GPS are skipped.

    Altitude is taken as the cloud's z (metres). Returns columns image, x, y, z.
    """
    from jointmap.synth.exif import read_gps

    if not crs_wkt:
        raise InputError("the cloud has no CRS: EXIF GPS cannot be converted (give poses.csv)")
    from pyproj import CRS, Transformer

    tr = Transformer.from_crs("EPSG:4326", CRS.from_wkt(crs_wkt), always_xy=True)
    rows = []
    for p in image_paths:
        try:
            g = read_gps(p)
        except Exception:  # noqa: BLE001 - unreadable image: no position
            g = None
        if g is None:
            continue
        lat, lon, alt = g
        x, y = tr.transform(lon, lat)
        rows.append((Path(p).name, float(x), float(y), float(alt)))
    return pd.DataFrame(rows, columns=["image", "x", "y", "z"])
