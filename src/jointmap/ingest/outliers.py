"""Statistical outlier flagging (SOR criterion of Rusu et al. 2008), without deletion.

Frame: any metric Cartesian frame (the cloud's projected CRS, metres). The test is relative:
no absolute distance is hard-coded, the threshold is derived from the cloud itself.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["flag_outliers", "OutlierResult", "sor_outliers", "check_points", "build_tree"]

logger = logging.getLogger(__name__)

#: Query points per k-NN chunk: memory ~ chunk * (k + 1) * 16 bytes (72 MB at k = 16).
CHUNK_POINTS = 262_144


@dataclass(frozen=True)
class OutlierResult:
    """Outcome of the statistical outlier test.

    Attributes
    ----------
    outlier : (N,) bool ndarray
        True for flagged points.
    mean_knn_m : (N,) float64 ndarray
        Mean distance of each point to its `k` nearest neighbours, metres.
    mu_m, sigma_m : float
        Mean and standard deviation of `mean_knn_m` over the cloud, metres.
    threshold_m : float
        ``mu_m + std_ratio * sigma_m``; points with a larger mean distance are outliers.
    k : int
        Neighbours actually used (``min(k, N - 1)``).
    """

    outlier: np.ndarray
    mean_knn_m: np.ndarray
    mu_m: float
    sigma_m: float
    threshold_m: float
    k: int


def check_points(xyz: np.ndarray, name: str = "xyz") -> np.ndarray:
    """Validate an (N, 3) finite array and return it as float64."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {xyz.shape}")
    if not np.isfinite(xyz).all():
        raise ValueError(f"{name} must be finite; it has NaN or inf values")
    return xyz


def _workers(workers: int | None) -> int:
    return -1 if workers is None or workers <= 0 else int(workers)


def build_tree(xyz: np.ndarray) -> cKDTree:
    """k-d tree over `xyz`, centred on its first point to keep UTM digits out of the tree.

    Query points must be centred the same way: ``xyz - xyz[0]`` (see :func:`centre`).
    """
    n = len(xyz)
    if n >= 1_000_000:
        logger.info("building k-d tree on %d points", n)
    # balanced_tree=False (sliding midpoint) builds several times faster on big clouds.
    return cKDTree(centre(xyz), balanced_tree=False, compact_nodes=False)


def centre(xyz: np.ndarray) -> np.ndarray:
    """``xyz - xyz[0]``: local coordinates (exact to float64 rounding) for k-NN searches."""
    return xyz - xyz[:1] if len(xyz) else xyz


def knn_distances(tree: cKDTree, query: np.ndarray, k: int, workers: int) -> np.ndarray:
    """Distances from each (centred) query point to its `k` nearest *other* points.

    Returns an (M, k) float64 array, chunked so memory stays bounded. The query points are
    assumed to be in the tree: the first neighbour (the point itself, distance 0) is dropped.
    """
    m = len(query)
    out = np.empty((m, k), dtype=np.float64)
    n_chunks = max(1, -(-m // CHUNK_POINTS))
    for i, start in enumerate(range(0, m, CHUNK_POINTS)):
        stop = min(start + CHUNK_POINTS, m)
        d, _ = tree.query(query[start:stop], k=k + 1, workers=workers)
        out[start:stop] = d[:, 1:]
        if n_chunks >= 8 and (i + 1) % max(1, n_chunks // 8) == 0:
            logger.info("k-NN query: %d / %d points", stop, m)
    return out


def sor_outliers(
    xyz: np.ndarray,
    *,
    k: int = 16,
    std_ratio: float = 3.0,
    workers: int | None = -1,
    tree: cKDTree | None = None,
) -> OutlierResult:
    """Statistical outlier test with full diagnostics; see :func:`flag_outliers`.

    Parameters
    ----------
    tree : cKDTree, optional
        A tree from :func:`build_tree` on the same `xyz` (reused to avoid a second build).
    """
    xyz = check_points(xyz)
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    if not (np.isfinite(std_ratio) and std_ratio > 0):
        raise ValueError(f"std_ratio must be a positive number, got {std_ratio!r}")
    n = len(xyz)
    k_used = min(int(k), n - 1)
    if k_used < 1:
        logger.warning("outlier test skipped: %d point(s), need at least 2", n)
        return OutlierResult(np.zeros(n, bool), np.zeros(n), 0.0, 0.0, 0.0, 0)
    if k_used < k:
        logger.warning("outlier test: only %d points, using k=%d instead of %d", n, k_used, k)
    tree = build_tree(xyz) if tree is None else tree
    # Query in the tree's leaf order (tree.indices): neighbouring queries then walk the same
    # nodes, which is ~1.5x faster than random input order; results are scattered back.
    order = tree.indices
    data = tree.data  # the centred points the tree was built on
    mean_knn = np.empty(n, dtype=np.float64)
    n_chunks = -(-n // CHUNK_POINTS)
    for i, start in enumerate(range(0, n, CHUNK_POINTS)):
        idx = order[start : start + CHUNK_POINTS]
        d, _ = tree.query(data[idx], k=k_used + 1, workers=_workers(workers))
        mean_knn[idx] = d[:, 1:].mean(axis=1)  # column 0: the point itself (distance 0)
        if n_chunks >= 8 and (i + 1) % (n_chunks // 8) == 0:
            logger.info("outlier test: k-NN of %d / %d points", min(n, start + CHUNK_POINTS), n)
    mu = float(mean_knn.mean())
    sigma = float(mean_knn.std())
    threshold = mu + float(std_ratio) * sigma
    outlier = mean_knn > threshold
    logger.info(
        "outlier test (k=%d, std_ratio=%g): mean k-NN distance %.4g m, std %.4g m, "
        "threshold %.4g m -> %d of %d points flagged",
        k_used,
        std_ratio,
        mu,
        sigma,
        threshold,
        int(outlier.sum()),
        n,
    )
    return OutlierResult(outlier, mean_knn, mu, sigma, threshold, k_used)


def flag_outliers(
    xyz: np.ndarray, *, k: int = 16, std_ratio: float = 3.0, workers: int = -1
) -> np.ndarray:
    """Flag statistical outliers: points whose mean k-NN distance is unusually large.

    Parameters
    ----------
    xyz : (N, 3) float64 array_like
        Points, metres (projected CRS; UTM offsets are fine).
    k : int
        Neighbours per point (excluding the point itself); clipped to N - 1.
    std_ratio : float
        Threshold in standard deviations of the mean k-NN distance (dimensionless).
    workers : int
        Threads for the k-NN queries (-1 = all cores).

    Returns
    -------
    outlier : (N,) bool ndarray
        True for flagged points. Nothing is deleted.

    Notes
    -----
    For each point i let :math:`\\bar d_i` be the mean distance to its k nearest neighbours
    and :math:`\\mu, \\sigma` the mean and standard deviation of :math:`\\bar d` over the cloud.
    Point i is an outlier when

    .. math:: \\bar d_i > \\mu + \\text{std\\_ratio} \\cdot \\sigma      (1)

    The test is scale-free: it adapts to the scan's own spacing. k-NN queries run in chunks
    of :data:`CHUNK_POINTS` points, so memory stays bounded for 10^7-point clouds.
    The criterion is Open3D's ``remove_statistical_outlier(nb_neighbors, std_ratio)`` and
    PCL's ``StatisticalOutlierRemoval``.

    References
    ----------
    .. [1] Rusu, R. B., Marton, Z. C., Blodow, N., Dolha, M., Beetz, M. (2008). Towards 3D
       point cloud based object maps for household environments. Robotics and Autonomous
       Systems 56(11), 927-941. :DOI:`10.1016/j.robot.2008.08.005`
    """
    return sor_outliers(xyz, k=k, std_ratio=std_ratio, workers=workers).outlier
