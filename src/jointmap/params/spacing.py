"""Set spacing, frequency and RQD.

Frame: x = East, y = North, z = Up, metres.
"""

from __future__ import annotations

import numpy as np

__all__ = ["set_positions_m", "set_spacing_m", "rqd_priest_hudson"]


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
