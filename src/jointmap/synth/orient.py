"""Orientation helpers: dip/dip-direction <-> normals, Fisher (1953) sampling and means.

Conventions (DESIGN.md): x = East, y = North, z = Up; normals point upward (nz >= 0);
dip = arccos(nz) in [0, 90] deg; dip direction = atan2(nx, ny) in [0, 360) deg.
"""

from __future__ import annotations

import numpy as np


def normal_from_dip(dip_deg, dip_direction_deg) -> np.ndarray:
    """Upward unit normal(s) ``(..., 3)`` of planes with the given dip / dip direction (deg)."""
    b = np.radians(np.asarray(dip_deg, dtype=float))
    a = np.radians(np.asarray(dip_direction_deg, dtype=float))
    return np.stack([np.sin(b) * np.sin(a), np.sin(b) * np.cos(a), np.cos(b)], axis=-1)


def dip_from_normal(n) -> tuple[np.ndarray, np.ndarray]:
    """(dip, dip_direction) in degrees of normal(s) ``(..., 3)``; the sign of n is ignored."""
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(n[..., 2:3] < 0, -n, n)
    dip = np.degrees(np.arccos(np.clip(n[..., 2], -1.0, 1.0)))
    dd = np.degrees(np.arctan2(n[..., 0], n[..., 1])) % 360.0
    return dip, dd


def upward(n) -> np.ndarray:
    """Flip normal(s) so that nz >= 0."""
    n = np.asarray(n, dtype=float)
    return np.where(n[..., 2:3] < 0, -n, n)


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing unit vector ``n`` (3,) to a right-handed basis."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return e1, e2


def sample_fisher(rng: np.random.Generator, mean: np.ndarray, kappa: float, n: int) -> np.ndarray:
    """``n`` unit vectors from a Fisher (1953) distribution about unit ``mean`` (3,).

    Uses the exact inverse CDF of the colatitude: cos(theta) = 1 + ln(U + (1-U) e^{-2k}) / k.
    """
    u = rng.random(n)
    phi = rng.random(n) * 2.0 * np.pi
    cos_t = 1.0 + np.log(u + (1.0 - u) * np.exp(-2.0 * kappa)) / kappa
    cos_t = np.clip(cos_t, -1.0, 1.0)
    sin_t = np.sqrt(1.0 - cos_t**2)
    e1, e2 = orthonormal_basis(mean)
    return (
        cos_t[:, None] * mean[None, :]
        + (sin_t * np.cos(phi))[:, None] * e1[None, :]
        + (sin_t * np.sin(phi))[:, None] * e2[None, :]
    )


def fisher_mean(normals: np.ndarray, reference: np.ndarray | None = None):
    """Axial Fisher mean of unit normals ``(N, 3)``.

    Each normal is first flipped to lie in the hemisphere of ``reference`` (default: the
    principal axis), so sub-vertical sets whose upward normals straddle the horizontal
    average correctly. Returns ``(mean_unit (3,) upward, R_bar, kappa_estimate)`` with
    kappa = (N - 1) / (N - R) (Fisher 1953); kappa is inf for N < 2 or R == N.
    """
    v = np.asarray(normals, dtype=float)
    if reference is None:
        w, vec = np.linalg.eigh(v.T @ v)
        reference = vec[:, -1]
    v = np.where((v @ reference)[:, None] < 0, -v, v)
    s = v.sum(axis=0)
    r = float(np.linalg.norm(s))
    n = len(v)
    kappa = (n - 1) / (n - r) if n >= 2 and n - r > 1e-12 else float("inf")
    return upward(s / r), r / max(n, 1), kappa


def angle_between_axes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (deg) between axes (sign-insensitive) ``a`` and ``b`` (..., 3)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = np.abs(np.sum(a * b, axis=-1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, 0.0, 1.0)))


def face_frame(slope_dip: float, slope_dip_direction: float) -> np.ndarray:
    """Rotation ``R`` (3, 3) whose rows are the face-frame axes in world (E, N, U).

    Row 0 ``u``: along strike (horizontal), row 1 ``v``: up the face along its dip line,
    row 2 ``w``: the face's outward (upward) normal. Face coordinates = R @ world_local.
    """
    w = normal_from_dip(slope_dip, slope_dip_direction)
    b = np.radians(slope_dip)
    a = np.radians(slope_dip_direction)
    v = np.array([-np.cos(b) * np.sin(a), -np.cos(b) * np.cos(a), np.sin(b)])
    u = np.cross(v, w)
    return np.stack([u, v, w])
