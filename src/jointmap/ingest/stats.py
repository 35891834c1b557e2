"""Cloud statistics: point count, bounds, median spacing and surface density.

Frame: the cloud's projected CRS, metres. Spacing and density are measured on the
non-outlier points, on a deterministic subsample of query points for big clouds (the
neighbours are always searched among all points, so subsampling does not inflate spacing).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from jointmap.ingest.outliers import _workers, build_tree, check_points, knn_distances

__all__ = ["median_spacing", "cloud_stats", "z_range_m", "DENSITY_K"]

logger = logging.getLogger(__name__)

#: Neighbours used for the k-NN surface-density estimate (eq. 2 in :func:`cloud_stats`).
DENSITY_K = 16


def _sample(candidates: np.ndarray, sample: int, seed: int) -> np.ndarray:
    """Sorted deterministic subsample (indices) of `candidates`, at most `sample` long."""
    if sample < 1:
        raise ValueError(f"sample must be >= 1, got {sample!r}")
    if len(candidates) <= sample:
        return candidates
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(candidates, size=sample, replace=False))


def _spacing_density(
    xyz: np.ndarray,
    query_idx: np.ndarray,
    *,
    tree: cKDTree | None,
    k: int,
    workers: int | None,
) -> tuple[float, float]:
    n = len(xyz)
    k_used = min(k, n - 1)
    if k_used < 1 or len(query_idx) == 0:
        return float("nan"), float("nan")
    tree = build_tree(xyz) if tree is None else tree
    # Query in the tree's leaf order (faster; the medians do not depend on the order).
    rank = np.empty(n, dtype=np.intp)
    rank[tree.indices] = np.arange(n)
    query_idx = query_idx[np.argsort(rank[query_idx], kind="stable")]
    d = knn_distances(tree, xyz[query_idx] - xyz[0], k_used, _workers(workers))
    spacing = float(np.median(d[:, 0]))
    r_k = d[:, -1]
    with np.errstate(divide="ignore"):
        density = float(np.median(k_used / (np.pi * r_k**2)))
    return spacing, density


def median_spacing(
    xyz: np.ndarray,
    *,
    sample: int = 200_000,
    seed: int = 0,
    workers: int | None = -1,
    tree: cKDTree | None = None,
) -> float:
    """Median nearest-neighbour distance, metres.

    Parameters
    ----------
    xyz : (N, 3) float64 array_like
        Points, metres.
    sample : int
        At most this many query points, drawn without replacement with
        ``numpy.random.default_rng(seed)`` (deterministic); their nearest neighbours are
        searched among all N points.
    seed : int
        Seed of the subsample.
    workers : int
        k-NN threads (-1 = all cores).
    tree : cKDTree, optional
        A :func:`jointmap.ingest.outliers.build_tree` tree over the same `xyz`.

    Returns
    -------
    spacing_m : float
        Median over the query points of the distance to the nearest other point; NaN for
        fewer than 2 points. Exact duplicates count as spacing 0.
    """
    xyz = check_points(xyz)
    idx = _sample(np.arange(len(xyz)), sample, seed)
    return _spacing_density(xyz, idx, tree=tree, k=1, workers=workers)[0]


def cloud_stats(
    xyz: np.ndarray,
    outlier: np.ndarray,
    *,
    crs_wkt: str | None = None,
    sample: int = 200_000,
    seed: int = 0,
    workers: int | None = -1,
    tree: cKDTree | None = None,
) -> dict:
    """Summary statistics of a cloud (one row of ``cloud_stats.parquet``).

    Parameters
    ----------
    xyz : (N, 3) float64 array_like
        Points, metres (projected CRS).
    outlier : (N,) bool array_like
        Outlier flags (:func:`jointmap.ingest.flag_outliers`).
    crs_wkt : str, optional
        The cloud's CRS, copied into the result.
    sample, seed, workers, tree
        Subsampling and k-NN options, as in :func:`median_spacing`.

    Returns
    -------
    stats : dict
        ``n_points``, ``n_outliers``; ``x_min, x_max, y_min, y_max, z_min, z_max`` (m, all
        points); ``median_spacing_m`` (m) and ``density_pts_m2`` (points per m² of scanned
        surface) over non-outlier points; ``crs`` (WKT or None).

    Notes
    -----
    Spacing is the median nearest-neighbour distance. Density treats the scan as a surface:
    with :math:`r_k` the distance from a point to its k-th nearest neighbour (k =
    :data:`DENSITY_K`), the disc of radius :math:`r_k` on the surface holds k neighbours, so

    .. math:: \\rho = \\operatorname{median}_i \\; k / (\\pi r_{k,i}^2)      (2)

    On a square grid of spacing s this gives about :math:`1/s^2` (1.02/s² at k = 16).
    """
    xyz = check_points(xyz)
    outlier = np.asarray(outlier)
    if outlier.shape != (len(xyz),):
        raise ValueError(f"outlier must have shape ({len(xyz)},), got {outlier.shape}")
    outlier = outlier.astype(bool)
    n = len(xyz)
    if n:
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    else:
        lo = hi = np.full(3, np.nan)
    inliers = np.flatnonzero(~outlier)
    idx = _sample(inliers, sample, seed)
    # One k-NN query gives both: column 0 = nearest neighbour, column k-1 = r_k.
    spacing, density = _spacing_density(xyz, idx, tree=tree, k=DENSITY_K, workers=workers)
    stats = {
        "n_points": int(n),
        "n_outliers": int(outlier.sum()),
        "x_min": float(lo[0]),
        "x_max": float(hi[0]),
        "y_min": float(lo[1]),
        "y_max": float(hi[1]),
        "z_min": float(lo[2]),
        "z_max": float(hi[2]),
        "median_spacing_m": spacing,
        "density_pts_m2": density,
        "crs": crs_wkt,
    }
    logger.info(
        "cloud stats: %d points, %d outliers, median spacing %.4g m, density %.4g pts/m2 "
        "(on %d sampled inliers)",
        n,
        stats["n_outliers"],
        spacing,
        density,
        len(idx),
    )
    return stats


def z_range_m(stats_path) -> float:
    """Height of the cloud (z_max - z_min of the inliers, m) from ``cloud_stats.parquet``.

    Used as the default slope height of the wedge analysis.
    """
    from jointmap.io import read_table

    row = read_table(stats_path).iloc[0]
    return float(row["z_max"] - row["z_min"])
