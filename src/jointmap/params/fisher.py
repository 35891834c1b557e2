"""Fisher (1953) statistics for axial orientation data (plane poles / normals).

Frame: x = East, y = North, z = Up. Normals are axial (n and -n are the same plane), so
they are flipped to a common hemisphere (that of the principal axis of the orientation
tensor) before the vector sum is taken.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from jointmap.params.orientation import orient_upward

__all__ = ["FisherStats", "fisher_stats"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FisherStats:
    """Fisher mean direction and dispersion.

    Attributes
    ----------
    mean_normal : (3,) ndarray
        Unit mean normal, upper hemisphere (n_z >= 0).
    k : float
        Precision estimate k = (N - 1) / (N - R) (eq. 2); inf when R == N, NaN when N < 2.
    alpha95_deg : float
        Semi-angle of the 95 % confidence cone about the mean (eq. 3); NaN when N < 2.
    n : float
        Number of vectors (sum of weights when weighted).
    resultant : float
        Length R of the resultant vector (eq. 1).
    """

    mean_normal: np.ndarray
    k: float
    alpha95_deg: float
    n: float
    resultant: float


def fisher_stats(normals: np.ndarray, weights: np.ndarray | None = None) -> FisherStats:
    """Fisher mean, precision k and alpha95 of axial unit vectors.

    Parameters
    ----------
    normals : (N, 3) array_like
        Plane normals (x = E, y = N, z = up); normalised internally; either sign.
    weights : (N,) array_like, optional
        Non-negative weights (e.g. point counts); N in eqs. 2-3 is then sum(weights).

    Returns
    -------
    FisherStats

    Notes
    -----
    After flipping every vector into the hemisphere of the principal eigenvector of the
    orientation tensor T = sum(w n n^T):

    (1) R = |sum_i w_i n_i|, mean = sum_i w_i n_i / R
    (2) k = (N - 1) / (N - R)                                  (Fisher 1953)
    (3) cos(alpha95) = 1 - (N - R) / R * ((1 / 0.05)^(1 / (N - 1)) - 1)

    References
    ----------
    .. [1] Fisher, R. A. (1953). Dispersion on a sphere. Proc. R. Soc. Lond. A 217,
       295-305. :DOI:`10.1098/rspa.1953.0064`
    .. [2] Fisher, N. I., Lewis, T., Embleton, B. J. J. (1987). Statistical analysis of
       spherical data. Cambridge University Press (eqs. 5.30, 5.35).
    """
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"normals must have shape (N, 3), got {n.shape}")
    w = np.ones(len(n)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if w.shape[0] != n.shape[0]:
        raise ValueError(f"weights must have shape ({n.shape[0]},), got {w.shape}")
    norm = np.linalg.norm(n, axis=1)
    ok = np.isfinite(norm) & (norm > 0) & np.isfinite(w) & (w > 0)
    nan = np.full(3, np.nan)
    if not ok.any():
        return FisherStats(nan, np.nan, np.nan, 0.0, 0.0)
    u = n[ok] / norm[ok, None]
    w = w[ok]
    t = (u * w[:, None]).T @ u
    axis = np.linalg.eigh(t)[1][:, -1]
    u = np.where((u @ axis)[:, None] < 0, -u, u)
    s = (u * w[:, None]).sum(axis=0)
    r = float(np.linalg.norm(s))
    big_n = float(w.sum())
    mean = orient_upward(s / r)[0]
    if big_n < 2 or len(u) < 2:
        return FisherStats(mean, np.nan, np.nan, big_n, r)
    gap = max(big_n - r, 0.0)
    k = np.inf if gap == 0 else (big_n - 1.0) / gap
    cos_a = 1.0 - gap / r * ((1.0 / 0.05) ** (1.0 / (big_n - 1.0)) - 1.0)
    alpha95 = float(np.degrees(np.arccos(np.clip(cos_a, -1.0, 1.0))))
    return FisherStats(mean, float(k), alpha95, big_n, r)
