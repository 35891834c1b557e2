"""Statistical outlier flagging (SOR criterion of Rusu et al. 2008), without deletion.

Frame: any metric Cartesian frame (the cloud's projected CRS, metres). The test is relative:
no absolute distance is hard-coded, the threshold is derived from the cloud itself.

A terrestrial scanner samples at fixed angular steps, so its point density falls with
range and incidence (as 1 / (r^2 cos i)): the far and the steeply viewed parts of a face
are sparse, and the global SOR threshold flags them although they are surface. A flagged
point is therefore kept (:func:`surface_points`) when its k nearest neighbours form a
surface and the point lies on it: an outlier floats off any surface (in the air, behind
the face, a mixed pixel between two edges) or sits in a scatter that is no surface.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "flag_outliers",
    "OutlierResult",
    "sor_outliers",
    "surface_points",
    "check_points",
    "build_tree",
]

logger = logging.getLogger(__name__)

#: Query points per k-NN chunk: memory ~ chunk * (k + 1) * 16 bytes (72 MB at k = 16).
CHUNK_POINTS = 262_144
#: Largest surface variation lambda3 / (lambda1 + lambda2 + lambda3) of the neighbours of a
#: flagged point for them to count as a surface (Pauly et al. 2002; a plane with noise
#: 1/10 of the neighbourhood radius gives ~0.003, points scattered in a ball 1/3).
SURFACE_VARIATION_MAX = 0.02
#: A flagged point lies on its neighbours' surface when its distance from their plane is
#: at most this many times their RMS distance from it.
SURFACE_N_SIGMA = 3.0
#: Neighbours of the surface test: few, so that near a block edge they still lie on one
#: face (on a ray-cast block slope 8 keep 72-84 % of the sparse surface points the SOR
#: threshold flags, 16 keep 57-84 %; true outliers kept: 3 % either way).
SURFACE_K = 8
#: Largest RMS of a flagged point's neighbours about their plane, in units of the median
#: RMS of the unflagged points' neighbourhoods (a sparser part of a face has larger
#: neighbourhoods and so more relief in them; 5 allows ~10 x the median spacing at a
#: self-affine Hurst exponent of 0.7).
SURFACE_RMS_RATIO = 5.0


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
        ``mu_m + std_ratio * sigma_m``; points with a larger mean distance are outliers
        unless they lie on the surface of their neighbours (``n_on_surface``).
    k : int
        Neighbours actually used (``min(k, N - 1)``).
    n_on_surface : int
        Points above the threshold kept because they lie on their neighbours' surface.
    """

    outlier: np.ndarray
    mean_knn_m: np.ndarray
    mu_m: float
    sigma_m: float
    threshold_m: float
    k: int
    n_on_surface: int = 0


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


def _neighbour_planes(tree: cKDTree, idx: np.ndarray, k: int, workers: int):
    """(variation, distance, rms) of each point ``idx`` against the least-squares plane of
    its ``k`` nearest neighbours (itself excluded): lambda3 / sum(lambda), the point's
    distance from the plane, sqrt(lambda3)."""
    data = tree.data
    var, dist, rms = (np.zeros(len(idx)) for _ in range(3))
    for s in range(0, len(idx), CHUNK_POINTS // 4):
        q = idx[s : s + CHUNK_POINTS // 4]
        _, nb = tree.query(data[q], k=k + 1, workers=workers)
        nbr = data[nb[:, 1:]]
        c = nbr.mean(axis=1)
        d = nbr - c[:, None, :]
        w, v = np.linalg.eigh(np.einsum("nki,nkj->nij", d, d) / d.shape[1])
        total = w.sum(axis=1)
        sl = slice(s, s + len(q))
        var[sl] = np.where(total > 0, w[:, 0] / np.where(total > 0, total, 1.0), 1.0)
        dist[sl] = np.abs(np.einsum("ni,ni->n", data[q] - c, v[:, :, 0]))
        rms[sl] = np.sqrt(np.clip(w[:, 0], 0.0, None))
    return var, dist, rms


def surface_points(
    tree: cKDTree,
    idx: np.ndarray,
    *,
    k: int,
    rms_max_m: float = np.inf,
    variation_max: float = SURFACE_VARIATION_MAX,
    n_sigma: float = SURFACE_N_SIGMA,
    workers: int = -1,
) -> np.ndarray:
    """Which of the points ``idx`` (of the cloud ``tree`` was built on) lie on the surface
    their ``k`` nearest neighbours form.

    The neighbours (the point itself excluded) are a surface when their covariance has
    surface variation lambda3 / (lambda1 + lambda2 + lambda3) <= ``variation_max`` (Pauly
    et al. 2002) and their RMS distance sqrt(lambda3) from their least-squares plane is at
    most ``rms_max_m`` (another outlier among them tilts the plane and inflates it); the
    point lies on it when its distance from that plane is at most ``n_sigma`` x their RMS.

    Returns
    -------
    (len(idx),) bool ndarray
    """
    idx = np.asarray(idx, np.int64)
    if len(idx) == 0 or k < 3:
        return np.zeros(len(idx), bool)
    var, dist, rms = _neighbour_planes(tree, idx, k, workers)
    return (var <= variation_max) & (rms <= rms_max_m) & (dist <= n_sigma * rms)


def sor_outliers(
    xyz: np.ndarray,
    *,
    k: int = 16,
    std_ratio: float = 3.0,
    workers: int | None = -1,
    tree: cKDTree | None = None,
    keep_surface: bool = True,
) -> OutlierResult:
    """Statistical outlier test with full diagnostics; see :func:`flag_outliers`.

    Parameters
    ----------
    tree : cKDTree, optional
        A tree from :func:`build_tree` on the same `xyz` (reused to avoid a second build).
    keep_surface : bool
        Keep the points above the threshold that lie on their neighbours' surface
        (:func:`surface_points`); False: the plain SOR criterion.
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
    n_surface = 0
    if keep_surface and outlier.any():
        cand = np.flatnonzero(outlier)
        ks = min(SURFACE_K, k_used)
        # the scatter of the cloud's own surfaces about their local planes (median over a
        # sample of the unflagged points): a flagged point's neighbours may scatter at
        # most SURFACE_RMS_RATIO x as much
        ref = np.flatnonzero(~outlier)[:: max(1, int((~outlier).sum()) // 4000)]
        ref_rms = float(np.median(_neighbour_planes(tree, ref, ks, _workers(workers))[2]))
        on = surface_points(
            tree,
            cand,
            k=ks,
            rms_max_m=SURFACE_RMS_RATIO * ref_rms,
            workers=_workers(workers),
        )
        outlier[cand[on]] = False
        n_surface = int(on.sum())
    logger.info(
        "outlier test (k=%d, std_ratio=%g): mean k-NN distance %.4g m, std %.4g m, "
        "threshold %.4g m -> %d of %d points flagged (%d more above it lie on the "
        "surface of their neighbours and are kept)",
        k_used,
        std_ratio,
        mu,
        sigma,
        threshold,
        int(outlier.sum()),
        n,
        n_surface,
    )
    return OutlierResult(outlier, mean_knn, mu, sigma, threshold, k_used, n_surface)


def flag_outliers(
    xyz: np.ndarray,
    *,
    k: int = 16,
    std_ratio: float = 3.0,
    workers: int = -1,
    keep_surface: bool = True,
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
    keep_surface : bool
        Keep points above the threshold that lie on the surface their neighbours form
        (sparse parts of a scan: far or steeply viewed faces); see :func:`surface_points`.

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

    With ``keep_surface``, a point above the threshold whose :data:`SURFACE_K` nearest
    neighbours form a surface (no rougher than :data:`SURFACE_RMS_RATIO` x the cloud's
    typical neighbourhood)
    (surface variation <= :data:`SURFACE_VARIATION_MAX`) it lies on (within
    :data:`SURFACE_N_SIGMA` x their RMS distance from their plane) is kept: TLS density
    falls with range and incidence, and (1) alone flags the sparse parts of a face.

    The test is scale-free: it adapts to the scan's own spacing. k-NN queries run in chunks
    of :data:`CHUNK_POINTS` points, so memory stays bounded for 10^7-point clouds.
    The criterion is Open3D's ``remove_statistical_outlier(nb_neighbors, std_ratio)`` and
    PCL's ``StatisticalOutlierRemoval``.

    References
    ----------
    .. [1] Rusu, R. B., Marton, Z. C., Blodow, N., Dolha, M., Beetz, M. (2008). Towards 3D
       point cloud based object maps for household environments. Robotics and Autonomous
       Systems 56(11), 927-941. :DOI:`10.1016/j.robot.2008.08.005`
    .. [2] Pauly, M., Gross, M., Kobbelt, L. (2002). Efficient simplification of point-
       sampled surfaces. IEEE Visualization 2002, 163-170.
    """
    return sor_outliers(
        xyz, k=k, std_ratio=std_ratio, workers=workers, keep_surface=keep_surface
    ).outlier
