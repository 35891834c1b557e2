"""Aperture: normal distance between two opposing, parallel walls of one discontinuity.

Frame: x = East, y = North, z = Up, metres. Planes are (n, d) with n . x + d = 0.
"""

from __future__ import annotations

import numpy as np

from jointmap.params.trace import project_to_plane

__all__ = ["wall_aperture_m", "pair_apertures_m"]


def wall_aperture_m(
    xyz_a: np.ndarray,
    xyz_b: np.ndarray,
    normal: np.ndarray,
) -> float:
    """Aperture between two walls as the gap of their median positions along a normal.

    Parameters
    ----------
    xyz_a, xyz_b : (Na, 3), (Nb, 3) ndarrays
        Points of the two walls, metres.
    normal : (3,) ndarray
        Common normal (e.g. the mean of the two fitted normals).

    Returns
    -------
    float
        |median(n . x_b) - median(n . x_a)|, metres (Liu et al. 2026, Table 2: "normal
        distance between opposing point clouds on both sides of the discontinuity").
    """
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    if len(xyz_a) == 0 or len(xyz_b) == 0:
        return float("nan")
    return float(abs(np.median(np.asarray(xyz_b) @ n) - np.median(np.asarray(xyz_a) @ n)))


def pair_apertures_m(
    planes_xyz: list[np.ndarray],
    normals: np.ndarray,
    set_id: np.ndarray,
    *,
    max_angle_deg: float = 3.0,
    max_gap_m: float = 0.03,
    min_overlap: float = 0.2,
) -> np.ndarray:
    """Aperture of every plane that has an opposing parallel wall, NaN otherwise.

    Parameters
    ----------
    planes_xyz : list of (n_i, 3) ndarrays
        Points of each plane, metres.
    normals : (P, 3) ndarray
        Fitted unit normals.
    set_id : (P,) int ndarray
        Only planes of the same set are paired.
    max_angle_deg : float
        Walls must be parallel within this angle.
    max_gap_m : float
        Largest aperture considered (wider pairs are separate discontinuities).
    min_overlap : float
        Fraction of the smaller wall's in-plane bounding box that must overlap the other's.

    Returns
    -------
    (P,) ndarray
        Aperture in metres; the nearest qualifying wall is used.
    """
    p = len(planes_xyz)
    out = np.full(p, np.nan)
    if p < 2:
        return out
    normals = np.asarray(normals, float)
    cen = np.array([x.mean(axis=0) for x in planes_xyz])
    cos_max = np.cos(np.radians(max_angle_deg))
    set_id = np.asarray(set_id)
    cosm = np.abs(normals @ normals.T)
    sep = np.abs(normals @ cen.T - np.einsum("ij,ij->i", normals, cen)[:, None])
    cand = np.triu((cosm >= cos_max) & (set_id[:, None] == set_id[None, :]), 1)
    cand &= (sep <= 2 * max_gap_m) & (sep.T <= 2 * max_gap_m)
    for a, b in zip(*np.nonzero(cand), strict=True):
        n = normals[a] + np.sign(normals[a] @ normals[b]) * normals[b]
        n /= np.linalg.norm(n)
        uva, _ = project_to_plane(planes_xyz[a], n, cen[a])
        uvb, _ = project_to_plane(planes_xyz[b], n, cen[a])
        lo = np.maximum(uva.min(0), uvb.min(0))
        hi = np.minimum(uva.max(0), uvb.max(0))
        inter = np.prod(np.clip(hi - lo, 0, None))
        small = min(np.prod(np.ptp(uva, 0)), np.prod(np.ptp(uvb, 0)))
        if small <= 0 or inter / small < min_overlap:
            continue
        gap = wall_aperture_m(planes_xyz[a], planes_xyz[b], n)
        if gap <= max_gap_m:
            for i in (a, b):
                if not gap >= out[i]:  # keep the nearest wall (NaN-aware)
                    out[i] = gap
    return out
