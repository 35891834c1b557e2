"""Set spacing, frequency and RQD.

Frame: x = East, y = North, z = Up, metres.

Spacing is the ISRM (1978) "normal set spacing" (Priest & Hudson 1976): the mean gap
between consecutive joints of a set along a scanline parallel to the set mean normal m,
laid through the site's reference point x0 (:func:`reference_point_m`, the centroid of
the points of all discontinuity planes). A joint is the group of coplanar planes of the
set (:func:`joint_groups`); it crosses the scanline at t = n . (c - x0) / (n . m). The
synthetic truth (``jointmap.synth.truth``) uses the same definition and convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Angle (deg) by which two exposures of one joint may differ whatever their fits' tilt
#: uncertainty: the tilt of an exposure against its joint's mean plane comes from the
#: joint's first-order waviness and gentle curvature on the scale of metres (ISRM 1978:
#: waviness angle i), which a plane fit over one exposure cannot see in its own residuals.
#: 5 deg: the exposures of one joint on the nine benchmark sites differ by 0.6 deg
#: (median) and 3.3 deg (90th percentile) while two joints of a set within the coplanarity
#: tolerance differ by 5.2 deg and more; see :func:`joint_groups`.
JOINT_WAVINESS_DEG = 5.0

__all__ = [
    "JOINT_WAVINESS_DEG",
    "set_positions_m",
    "set_spacing_m",
    "reference_point_m",
    "scanline_positions_m",
    "joint_groups",
    "SetSpacing",
    "normal_set_spacing",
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


def reference_point_m(centroids_m: np.ndarray, n_points: np.ndarray) -> np.ndarray:
    """The site's reference point x0: centroid of the points of all discontinuity planes.

    Parameters
    ----------
    centroids_m : (P, 3) ndarray
        Centroids of all planes of the site (every set and the unassigned ones), metres.
    n_points : (P,) array_like
        Points per plane (weights).

    Returns
    -------
    (3,) ndarray
        ``sum(n_i c_i) / sum(n_i)`` (plain mean when no weight is positive). The synthetic
        truth uses the same convention over its facets' scanned points
        (``jointmap.synth.truth.reference_point``).
    """
    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    if len(c) == 0:
        return np.zeros(3)
    w = np.asarray(n_points, dtype=np.float64).ravel()
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    if w.sum() <= 0:
        return c.mean(axis=0)
    return (w[:, None] * c).sum(axis=0) / w.sum()


def scanline_positions_m(
    centroids_m: np.ndarray, normals: np.ndarray, set_normal: np.ndarray, ref_point_m
) -> np.ndarray:
    """Where each plane crosses the scanline through ``ref_point_m`` along ``set_normal``.

    t_i = n_i . (c_i - x0) / (n_i . m), metres along m from x0 (eq. 1): the offset of the
    plane (n_i, through c_i) at the reference point, measured along the set mean normal m.
    NaN where the plane is parallel to the scanline (|n . m| < 1e-6).
    """
    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    m = np.asarray(set_normal, dtype=np.float64)
    m = m / np.linalg.norm(m)
    nm = n @ m
    num = np.einsum("ij,ij->i", n, c - np.asarray(ref_point_m, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(nm) > 1e-6, num / nm, np.nan)


def _tilt_sigma_rad(rms_m: np.ndarray, extent_m: np.ndarray) -> np.ndarray:
    """Standard uncertainty of a fitted plane's tilt (rad): a line fitted to residuals of
    RMS r over a uniform extent L has slope error ~ sqrt(12) r / L; correlated residuals
    (waviness) do not average down with the point count, so no 1/sqrt(N)."""
    r = np.asarray(rms_m, dtype=np.float64)
    L = np.asarray(extent_m, dtype=np.float64)
    L = np.where(np.isfinite(L) & (L > 0), L, np.nan)
    s = np.sqrt(12.0) * r / L
    return np.where(np.isfinite(s), np.minimum(s, 0.5), 0.5)


def joint_groups(
    centroids_m: np.ndarray,
    normals: np.ndarray,
    rms_m: np.ndarray,
    extent_m: np.ndarray,
    *,
    min_offset_m: float = 0.0,
    max_angle_deg: float = 8.0,
    n_sigma: float = 3.0,
    min_angle_deg: float = 0.0,
) -> np.ndarray:
    """Group the planes of one set into joints: coplanar exposures of one discontinuity.

    Two planes a, b are one joint when (i) their normals differ by at most
    ``n_sigma * sqrt(s_a^2 + s_b^2)``, raised to at least ``min_angle_deg`` (the
    waviness allowance, :data:`JOINT_WAVINESS_DEG`) and capped at ``max_angle_deg``, with
    s the tilt uncertainty of each fit from its residual RMS r and extent L,
    s = sqrt(12) r / L (eq. 1), and (ii) they are coplanar:
    |n_ab . (c_b - c_a)| <= max(``min_offset_m``,
    ``n_sigma`` sqrt(r_a^2 + r_b^2 + |c_b - c_a|^2 (s_a^2 + s_b^2) / 4)) (eq. 2), n_ab the
    mean of the two normals: the fit RMS (noise, roughness, waviness) plus the tilt error
    extrapolated over the distance between the exposures. The tolerances follow from the
    planes' own fit statistics, but for the waviness allowance: the fits' tilt
    uncertainty misses how much the exposures of one wavy, gently curved joint differ
    (:data:`JOINT_WAVINESS_DEG`). The pairs are grouped by average linkage: two groups
    are one joint when at least half of their cross pairs pass (eq. 3), so pieces of one
    joint separated by other blocks or persistence gaps count once, as a geologist counts
    joints along a scanline, while a chain of small exposures, whose tolerances are wide,
    does not join two parallel joints.

    Parameters
    ----------
    centroids_m, normals : (P, 3) ndarray
    rms_m : (P,) ndarray
        Fit residual RMS of each plane, metres.
    extent_m : (P,) ndarray
        Extent of each exposure (trace length, metres; sqrt(area) is a fair substitute).
    min_angle_deg : float
        Smallest angle tolerance (default 0: the fits' tilt uncertainty alone, as the set
        finder's pole weights use it; :func:`normal_set_spacing` passes
        :data:`JOINT_WAVINESS_DEG`).

    Returns
    -------
    (P,) int64 ndarray
        Joint index per plane, 0..J-1.
    """
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    p = len(c)
    if p == 0:
        return np.zeros(0, np.int64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    r = np.nan_to_num(np.asarray(rms_m, dtype=np.float64).ravel(), nan=0.0)
    s = _tilt_sigma_rad(r, extent_m)
    s2 = s[:, None] ** 2 + s[None, :] ** 2
    dots = n @ n.T
    ang = np.arccos(np.clip(np.abs(dots), 0.0, 1.0))
    ang_tol = np.maximum(n_sigma * np.sqrt(s2), np.radians(min_angle_deg))
    ang_ok = ang <= np.minimum(ang_tol, np.radians(max_angle_deg))
    sgn = np.where(dots < 0, -1.0, 1.0)
    nab = n[:, None, :] + sgn[:, :, None] * n[None, :, :]
    nab /= np.maximum(np.linalg.norm(nab, axis=2, keepdims=True), 1e-12)
    dc = c[None, :, :] - c[:, None, :]
    off = np.abs(np.einsum("ijk,ijk->ij", nab, dc))
    dist2 = np.einsum("ijk,ijk->ij", dc, dc)
    tol = n_sigma * np.sqrt(r[:, None] ** 2 + r[None, :] ** 2 + dist2 * s2 / 4.0)
    link = ang_ok & (off <= np.maximum(tol, min_offset_m))
    if p == 1:
        return np.zeros(1, np.int64)
    # average linkage on the pair test (eq. 3): two groups are one joint when at least
    # half of their cross pairs of exposures pass, so that a chain of small, poorly
    # fitted exposures does not join two parallel joints, as single linkage did
    d = np.where(link, 0.0, 1.0)
    np.fill_diagonal(d, 0.0)
    tree = linkage(squareform(d, checks=False), method="average")
    return (fcluster(tree, 0.5, criterion="distance") - 1).astype(np.int64)


@dataclass(frozen=True)
class SetSpacing:
    """Normal set spacing of one set (metres; see :func:`normal_set_spacing`)."""

    mean_m: float
    std_m: float
    frequency_per_m: float
    n_gaps: int
    n_joints: int
    positions_m: np.ndarray  # (J,) sorted joint positions along the scanline


def normal_set_spacing(
    centroids_m: np.ndarray,
    normals: np.ndarray,
    rms_m: np.ndarray,
    extent_m: np.ndarray,
    set_normal: np.ndarray,
    ref_point_m: np.ndarray,
    *,
    min_offset_m: float = 0.0,
    max_angle_deg: float = 8.0,
    n_sigma: float = 3.0,
    min_angle_deg: float = JOINT_WAVINESS_DEG,
) -> SetSpacing:
    """ISRM (1978) normal set spacing of one set from its planes.

    The set's planes are grouped into joints by coplanarity (:func:`joint_groups`, with
    the waviness allowance ``min_angle_deg`` between exposures of one joint); each
    joint crosses the scanline through the site's reference point x0 parallel to the set
    mean normal m at t = n . (c - x0) / (n . m) (:func:`scanline_positions_m`), averaged
    over the joint's planes with inverse-variance weights 1 / (r^2 + |c - x0|^2 s^2)
    (r: fit RMS, s: tilt uncertainty; eq. 1); the spacing is the mean of the gaps between
    consecutive sorted positions (eq. 2), the frequency its inverse (Priest & Hudson 1976).

    Parameters
    ----------
    centroids_m, normals : (P, 3) ndarray
        The set's planes (centroids in the same frame as ``ref_point_m``).
    rms_m, extent_m : (P,) ndarray
        Fit RMS and exposure extent per plane (metres), for the tolerances.
    set_normal : (3,) ndarray
        Set mean normal m.
    ref_point_m : (3,) ndarray
        Reference point x0 (:func:`reference_point_m`).

    Returns
    -------
    SetSpacing
        mean/std NaN with fewer than two joints (std NaN with fewer than two gaps),
        frequency NaN where the mean is not positive.

    References
    ----------
    .. [1] ISRM (1978). Suggested methods for the quantitative description of
       discontinuities in rock masses. Int. J. Rock Mech. Min. Sci. 15, 319-368.
       :DOI:`10.1016/0148-9062(78)91472-9`
    .. [2] Priest, S. D., Hudson, J. A. (1976). Discontinuity spacings in rock.
       Int. J. Rock Mech. Min. Sci. 13, 135-148. :DOI:`10.1016/0148-9062(76)90818-4`
    """
    c = np.asarray(centroids_m, dtype=np.float64).reshape(-1, 3)
    nan = float("nan")
    if len(c) == 0:
        return SetSpacing(nan, nan, nan, 0, 0, np.zeros(0))
    r = np.nan_to_num(np.asarray(rms_m, dtype=np.float64).ravel(), nan=0.0)
    lab = joint_groups(
        c,
        normals,
        r,
        extent_m,
        min_offset_m=min_offset_m,
        max_angle_deg=max_angle_deg,
        n_sigma=n_sigma,
        min_angle_deg=min_angle_deg,
    )
    t = scanline_positions_m(c, normals, set_normal, ref_point_m)
    s = _tilt_sigma_rad(r, extent_m)
    d2 = ((c - np.asarray(ref_point_m, dtype=np.float64)) ** 2).sum(axis=1)
    w = 1.0 / np.maximum(r**2 + d2 * s**2, 1e-12)
    ok = np.isfinite(t)
    nj = int(lab.max()) + 1
    sw = np.bincount(lab[ok], w[ok], nj)
    has = sw > 0
    pos = np.sort((np.bincount(lab[ok], w[ok] * t[ok], nj)[has]) / sw[has])
    gaps = np.diff(pos)
    if len(gaps) == 0:
        return SetSpacing(nan, nan, nan, 0, len(pos), pos)
    mean = float(gaps.mean())
    std = float(np.std(gaps, ddof=1)) if len(gaps) > 1 else nan
    return SetSpacing(mean, std, 1.0 / mean if mean > 0 else nan, len(gaps), len(pos), pos)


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
