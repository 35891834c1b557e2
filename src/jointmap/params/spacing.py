"""Set spacing, frequency and RQD.

Frame: x = East, y = North, z = Up, metres.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "joint_positions_m",
    "set_positions_m",
    "set_spacing_m",
    "joint_groups",
    "joint_spacing_m",
    "rqd_priest_hudson",
]


def set_positions_m(
    centroids_m: np.ndarray, set_normal: np.ndarray, *, min_gap_m: float = 0.0
) -> np.ndarray:
    """Sorted positions of a set's discontinuities along the set normal, metres.

    t_i = n . c_i of the plane centroids, sorted; positions closer than ``min_gap_m`` are
    one discontinuity (coplanar fragments) and are averaged. Adjacent differences are the
    set's spacings (see :func:`set_spacing_m`).
    """
    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(set_normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    t = np.sort(c @ n)
    if len(t) == 0:
        return t
    groups = np.concatenate([[0], np.cumsum(np.diff(t) > min_gap_m)])
    return np.bincount(groups, t) / np.bincount(groups)


def set_spacing_m(
    centroids_m: np.ndarray, set_normal: np.ndarray, *, min_gap_m: float = 0.0
) -> tuple[float, float, int]:
    """Mean normal spacing between adjacent planes of one set.

    Parameters
    ----------
    centroids_m : (P, 3) ndarray
        Centroids of the set's planes (local origin), metres.
    set_normal : (3,) ndarray
        Set mean unit normal.
    min_gap_m : float
        Planes closer than this along the normal are one discontinuity (coplanar
        fragments of one joint); their positions are averaged first.

    Returns
    -------
    mean_m, std_m : float
        Mean and sample standard deviation of the gaps between adjacent positions
        t_i = n . c_i sorted along the set normal (Liu et al. 2026, Table 2: "mean normal
        distance between adjacent planes of the same group"); NaN with fewer than two
        distinct positions (std NaN with fewer than two gaps).
    n_gaps : int
    """
    pos = set_positions_m(centroids_m, set_normal, min_gap_m=min_gap_m)
    gaps = np.diff(pos)
    if len(gaps) == 0:
        return float("nan"), float("nan"), 0
    std = float(np.std(gaps, ddof=1)) if len(gaps) > 1 else float("nan")
    return float(gaps.mean()), std, int(len(gaps))


def joint_groups(
    centroids_m: np.ndarray,
    normals: np.ndarray,
    *,
    max_angle_deg: float = 8.0,
    max_offset_m: float = 0.05,
    tilt_deg: float = 1.5,
) -> np.ndarray:
    """Group the planes of one set into joints: coplanar exposures of one discontinuity.

    Two planes are one joint when their normals differ by at most ``max_angle_deg`` and
    their centroids are coplanar: |n_ab . (c_b - c_a)| <= max(``max_offset_m``,
    |c_b - c_a| sin(``tilt_deg``)), with n_ab the mean of the two normals (waviness tilts
    each exposure by a few degrees, so the tolerance grows with their distance). The
    relation is closed transitively (single linkage), so that pieces of one joint separated
    by other blocks or persistence gaps are counted once, as a geologist counts joints
    along a scanline.

    Returns
    -------
    (P,) int64 ndarray
        Joint index per plane, 0..J-1.
    """
    from scipy.sparse.csgraph import connected_components

    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    p = len(c)
    if p == 0:
        return np.zeros(0, np.int64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    dots = n @ n.T
    cos_ok = np.abs(dots) >= np.cos(np.radians(max_angle_deg))
    sgn = np.where(dots < 0, -1.0, 1.0)
    nab = n[:, None, :] + sgn[:, :, None] * n[None, :, :]
    nab /= np.maximum(np.linalg.norm(nab, axis=2, keepdims=True), 1e-12)
    dc = c[None, :, :] - c[:, None, :]
    off = np.abs(np.einsum("ijk,ijk->ij", nab, dc))
    tol = np.maximum(max_offset_m, np.linalg.norm(dc, axis=2) * np.sin(np.radians(tilt_deg)))
    link = cos_ok & (off <= tol)
    _, lab = connected_components(link, directed=False)
    return lab.astype(np.int64)


def joint_spacing_m(
    centroids_m: np.ndarray,
    normals: np.ndarray,
    areas_m2: np.ndarray,
    set_normal: np.ndarray,
    *,
    max_angle_deg: float = 8.0,
    max_offset_m: float = 0.05,
    tilt_deg: float = 1.5,
) -> tuple[float, float, int, int]:
    """Normal spacing of a set's joints (Liu et al. 2026, Table 2), joint by joint.

    Planes are grouped into joints (:func:`joint_groups`); a joint's position is the
    area-weighted mean of m . c over its planes (m: the set's mean unit normal, c: plane
    centroids); spacing = differences of the sorted joint positions. This is the
    definition of the synthetic truth (``jointmap.synth.truth``), restricted to the joints
    the scan saw.

    Returns
    -------
    mean_m, std_m : float
        NaN with fewer than two joints (std NaN with fewer than two gaps).
    n_gaps, n_joints : int
    """
    pos = joint_positions_m(
        centroids_m,
        normals,
        areas_m2,
        set_normal,
        max_angle_deg=max_angle_deg,
        max_offset_m=max_offset_m,
        tilt_deg=tilt_deg,
    )
    nj = len(pos)
    gaps = np.diff(pos)
    if len(gaps) == 0:
        return float("nan"), float("nan"), 0, nj
    std = float(np.std(gaps, ddof=1)) if len(gaps) > 1 else float("nan")
    return float(gaps.mean()), std, int(len(gaps)), nj


def joint_positions_m(
    centroids_m: np.ndarray,
    normals: np.ndarray,
    areas_m2: np.ndarray,
    set_normal: np.ndarray,
    *,
    max_angle_deg: float = 8.0,
    max_offset_m: float = 0.05,
    tilt_deg: float = 1.5,
) -> np.ndarray:
    """Sorted joint positions along the set normal (m): planes grouped by
    :func:`joint_groups`, each joint at the area-weighted mean of m . c of its planes."""
    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    if len(c) == 0:
        return np.zeros(0)
    m = np.asarray(set_normal, dtype=np.float64)
    m = m / np.linalg.norm(m)
    a = np.asarray(areas_m2, dtype=np.float64).ravel()
    a = np.where(np.isfinite(a) & (a > 0), a, 1e-6)
    lab = joint_groups(
        c, normals, max_angle_deg=max_angle_deg, max_offset_m=max_offset_m, tilt_deg=tilt_deg
    )
    nj = int(lab.max()) + 1
    t = c @ m
    return np.sort(np.bincount(lab, a * t, nj) / np.bincount(lab, a, nj))


def rqd_priest_hudson(frequency_per_m: np.ndarray) -> np.ndarray:
    """RQD (%) from discontinuity frequency, Priest & Hudson (1976).

    Parameters
    ----------
    frequency_per_m : float or array_like
        Mean discontinuity frequency lambda, 1/m (>= 0).

    Returns
    -------
    ndarray
        RQD = 100 exp(-0.1 lambda) (0.1 lambda + 1), percent (eq. 1); 10/m -> 73.6 %.

    References
    ----------
    .. [1] Priest, S. D., Hudson, J. A. (1976). Discontinuity spacings in rock.
       Int. J. Rock Mech. Min. Sci. 13, 135-148. :DOI:`10.1016/0148-9062(76)90818-4`
    """
    lam = np.atleast_1d(np.asarray(frequency_per_m, dtype=np.float64))
    out = 100.0 * np.exp(-0.1 * lam) * (0.1 * lam + 1.0)
    return np.where(lam >= 0, out, np.nan)
