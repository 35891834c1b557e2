"""Plane orientation conversions.

Frame: the cloud's projected CRS, x = East, y = North, z = Up (metres). Plane normals point
upward (n_z >= 0). Dip beta = arccos(n_z) in [0, 90] deg, downward from horizontal; dip
direction alpha = atan2(n_x, n_y) in [0, 360) deg, clockwise from North (DESIGN.md). Strike
(right-hand rule) = alpha - 90 deg.

All functions accept scalars or arrays and always return arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "normal2dip_dipdir",
    "dip_dipdir2normal",
    "orient_upward",
    "axial_angle_deg",
]


def orient_upward(normals: np.ndarray) -> np.ndarray:
    """Flip unit normals to the upper hemisphere (n_z >= 0).

    Horizontal normals (n_z == 0) are made unique by requiring n_y > 0, or n_x > 0 when
    n_y == 0, so that axial duplicates collapse onto one vector.

    Parameters
    ----------
    normals : (N, 3) or (3,) array_like
        Normal vectors (x = E, y = N, z = up).

    Returns
    -------
    (N, 3) float64 ndarray
        Copies of the normals with n_z >= 0.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64)).copy()
    if n.shape[-1] != 3:
        raise ValueError(f"normals must have shape (N, 3), got {n.shape}")
    z0 = n[:, 2] == 0
    flip = (n[:, 2] < 0) | (z0 & ((n[:, 1] < 0) | ((n[:, 1] == 0) & (n[:, 0] < 0))))
    n[flip] *= -1.0
    return n


def normal2dip_dipdir(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normal(s) -> dip and dip direction in degrees.

    Parameters
    ----------
    normal : (N, 3) or (3,) array_like
        Plane normals, x = East, y = North, z = Up; need not be unit length or upward.

    Returns
    -------
    dip_deg : (N,) ndarray
        Dip, degrees downward from horizontal, in [0, 90].
    dip_direction_deg : (N,) ndarray
        Dip direction, degrees clockwise from North, in [0, 360).

    Notes
    -----
    Eq. (4) of Liu et al. (2026): alpha = atan2(n_x, n_y), beta = arccos(|n_z|). The
    normal is flipped to the upper hemisphere first so that the dip direction is the
    azimuth of the horizontal projection of the upward normal. Zero vectors give NaN.
    """
    n = orient_upward(normal)
    norm = np.linalg.norm(n, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm[:, None]
    dip_deg = np.degrees(np.arccos(np.clip(n[:, 2], -1.0, 1.0)))
    dipdir_deg = np.degrees(np.arctan2(n[:, 0], n[:, 1])) % 360.0
    # % 360 can return 360.0 for tiny negative angles through rounding.
    dipdir_deg = np.where(dipdir_deg >= 360.0, 0.0, dipdir_deg)
    bad = ~(norm > 0) | ~np.isfinite(norm)
    dip_deg[bad] = np.nan
    dipdir_deg[bad] = np.nan
    return dip_deg, dipdir_deg


def dip_dipdir2normal(dip_deg: np.ndarray, dip_direction_deg: np.ndarray) -> np.ndarray:
    """Dip and dip direction (degrees) -> upward unit normal(s).

    Parameters
    ----------
    dip_deg : float or (N,) array_like
        Dip in degrees, [0, 90].
    dip_direction_deg : float or (N,) array_like
        Dip direction in degrees clockwise from North (any value; wrapped).

    Returns
    -------
    (N, 3) float64 ndarray
        n = (sin(beta) sin(alpha), sin(beta) cos(alpha), cos(beta)).
    """
    dip = np.radians(np.atleast_1d(np.asarray(dip_deg, dtype=np.float64)))
    dd = np.radians(np.atleast_1d(np.asarray(dip_direction_deg, dtype=np.float64)))
    dip, dd = np.broadcast_arrays(dip, dd)
    return np.stack([np.sin(dip) * np.sin(dd), np.sin(dip) * np.cos(dd), np.cos(dip)], axis=1)


def axial_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between axes (undirected lines), folded into [0, 90].

    Parameters
    ----------
    a, b : (N, 3) or (3,) array_like
        Vectors; broadcast against each other. Need not be unit length.

    Returns
    -------
    (N,) ndarray
        arccos(|a . b| / (|a| |b|)) in degrees; the clip repairs arccos NaNs near 1.
    """
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    dot = np.abs(np.sum(a * b, axis=1))
    den = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.clip(dot / den, 0.0, 1.0)
    return np.degrees(np.arccos(c))
