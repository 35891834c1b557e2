"""Point spacing, voxel thinning and PCA local geometry (normals, curvature, planarity).

Frame: the cloud's projected CRS, x = East, y = North, z = Up, metres. Callers pass
coordinates relative to a local origin (UTM-sized values lose precision in the
covariance otherwise); all arrays here are float64.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from jointmap.arrays import sorted_unique, unique_inverse_counts
from jointmap.params.orientation import orient_upward
from jointmap.segment.groups import CellGrid

__all__ = [
    "LocalGeometry",
    "median_spacing_m",
    "voxel_downsample",
    "local_geometry",
    "shift_neighbourhoods",
]

logger = logging.getLogger(__name__)

_CHUNK = 131072


def _check_xyz(xyz: np.ndarray, name: str = "xyz") -> np.ndarray:
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {xyz.shape}")
    return xyz


def median_spacing_m(
    xyz: np.ndarray, *, max_points: int = 400_000, rng: np.random.Generator | int | None = 0
) -> float:
    """Median nearest-neighbour distance of a cloud (its typical point spacing).

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
        Finite coordinates, metres (local origin recommended).
    max_points : int
        Above this size the estimate uses whole coarse grid cells (edge 1/128 of the
        largest extent) drawn at random until ``max_points`` points are gathered, so the
        local density, and hence the spacing, is not changed by the sampling.
    rng : Generator or int, optional
        Seed for the cell draw.

    Returns
    -------
    float
        Median distance to the nearest distinct point, metres; NaN if fewer than two
        distinct points.
    """
    xyz = _check_xyz(xyz)
    if len(xyz) < 2:
        return float("nan")
    rng = np.random.default_rng(rng)
    pts = xyz
    if len(xyz) > max_points:
        lo = xyz.min(axis=0)
        cell = max(float(np.ptp(xyz, axis=0).max()) / 128.0, 1e-9)
        ijk = np.floor((xyz - lo) / cell).astype(np.int64)
        key = (ijk[:, 0] * 129 + ijk[:, 1]) * 129 + ijk[:, 2]
        ukey, inv, cnt = unique_inverse_counts(key)
        order = rng.permutation(len(ukey))
        take = order[: np.searchsorted(np.cumsum(cnt[order]), max_points) + 1]
        sel = np.zeros(len(ukey), dtype=bool)
        sel[take] = True
        pts = xyz[sel[inv]]
    tree = cKDTree(pts)
    q = pts if len(pts) <= 100_000 else pts[rng.choice(len(pts), 100_000, replace=False)]
    dist, _ = tree.query(q, k=min(len(pts), 8), workers=-1)
    dist = np.atleast_2d(dist)
    # nearest *distinct* neighbour: skip exact duplicates.
    dist = np.where(dist > 0, dist, np.inf)
    nn = dist.min(axis=1)
    nn = nn[np.isfinite(nn)]
    return float(np.median(nn)) if len(nn) else float("nan")


def voxel_downsample(
    xyz: np.ndarray, voxel_m: float, *, hashed: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace the points of each occupied voxel by their centroid.

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
        Coordinates, metres.
    voxel_m : float
        Voxel edge length, metres (> 0).
    hashed : bool
        Group the voxel keys by hashing (:func:`jointmap.arrays.unique_inverse_counts`),
        faster where voxels hold many points; the same result as the sort.

    Returns
    -------
    centroids : (M, 3) float64 ndarray
        One working point per occupied voxel.
    inverse : (N,) int64 ndarray
        Index of each input point's voxel in ``centroids`` (carries results back).
    counts : (M,) int64 ndarray
        Input points per voxel.
    """
    xyz = _check_xyz(xyz)
    if not voxel_m > 0:
        raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
    if len(xyz) == 0:
        return np.empty((0, 3)), np.empty(0, np.int64), np.empty(0, np.int64)
    key = _voxel_keys(xyz, voxel_m)
    # at the unenlarged voxel most keys are distinct, where a sort is faster than a hash
    # (spatially ordered input); see jointmap.arrays.unique_inverse_counts
    if hashed:
        _, inverse, counts = unique_inverse_counts(key)
    else:
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        inverse = inverse.ravel()
    cen = np.empty((len(counts), 3))
    for a in range(3):
        cen[:, a] = np.bincount(inverse, weights=xyz[:, a], minlength=len(counts)) / counts
    return cen, inverse, counts


def _voxel_keys(xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """Voxel number of each point: (i x D1 + j) x D2 + k of its voxel (i, j, k) =
    floor((x - min) / voxel_m), D the voxels per axis."""
    return CellGrid(xyz, voxel_m).keys()


@dataclass(frozen=True)
class WorkingSet:
    """Voxel-thinned working set of a cloud (:func:`working_set`).

    Attributes
    ----------
    xyz, inverse, counts
        As :func:`voxel_downsample` returns them.
    voxel_m : float
        Voxel edge used.
    points_per_voxel : float
        Mean input points per working point at the unenlarged voxel
        (``voxel_spacings`` x spacing): the thinning a cloud of this density gets when no
        cap applies. Sizes in working points derive from it, so that a cloud thinned
        harder because it is denser keeps the working-point sizes of an unthinned one.
    """

    xyz: np.ndarray
    inverse: np.ndarray
    counts: np.ndarray
    voxel_m: float
    points_per_voxel: float


def working_set(
    xyz: np.ndarray, spacing_m: float, *, voxel_spacings: float, max_points: int
) -> WorkingSet:
    """Voxel working set of edge ``voxel_spacings`` x ``spacing_m``, the edge enlarged
    until at most ``max_points`` working points remain."""
    voxel = voxel_spacings * spacing_m
    per_voxel = 1.0
    for it in range(6):
        if it == 0 and len(xyz) > max_points:
            # only the number of voxels matters where the cap will enlarge them
            n_vox = len(sorted_unique(_voxel_keys(_check_xyz(xyz), voxel)))
            per_voxel = len(xyz) / max(n_vox, 1)
            if n_vox > max_points:
                voxel *= 1.05 * np.sqrt(n_vox / max_points)
                continue
        # enlarged voxels hold many points each: hashing groups them faster than a sort
        w, inv, cnt = voxel_downsample(xyz, voxel, hashed=it > 0)
        if it == 0:
            per_voxel = len(xyz) / max(len(w), 1)
        if len(w) <= max_points:
            break
        voxel *= 1.05 * np.sqrt(len(w) / max_points)
    return WorkingSet(w, inv, cnt, float(voxel), float(per_voxel))


@dataclass(frozen=True)
class LocalGeometry:
    """PCA local geometry of each point over its k nearest neighbours.

    Attributes
    ----------
    normals : (M, 3) float64 ndarray
        Unit normals, upward (n_z >= 0); NaN where the neighbourhood is degenerate.
    curvature : (M,) ndarray
        Change of curvature lambda3 / (lambda1 + lambda2 + lambda3) (Pauly et al. 2002),
        0 for a perfect plane, 1/3 for isotropic scatter.
    planarity : (M,) ndarray
        (lambda2 - lambda3) / lambda1 (Demantke et al. 2011), in [0, 1].
    sigma_m : (M,) ndarray
        sqrt(lambda3): RMS off-plane scatter of the neighbourhood, metres.
    knn_idx : (M, k) int32 ndarray
        Neighbour indices, column 0 is the point itself.
    knn_dist_m : (M, k) float32 ndarray
        Neighbour distances, metres.
    """

    normals: np.ndarray
    curvature: np.ndarray
    planarity: np.ndarray
    sigma_m: np.ndarray
    knn_idx: np.ndarray
    knn_dist_m: np.ndarray


def local_geometry(xyz: np.ndarray, *, k: int, workers: int = -1) -> LocalGeometry:
    """PCA normals over the k nearest neighbours (vectorised, chunked).

    Parameters
    ----------
    xyz : (M, 3) float64 ndarray
        Coordinates, metres, relative to a local origin.
    k : int
        Neighbourhood size including the point itself (>= 3).
    workers : int
        Threads for the cKDTree query (-1: all).

    Returns
    -------
    LocalGeometry

    Notes
    -----
    For the neighbourhood N(p_i) the covariance C_i = 1/k sum (p_j - p_bar)(p_j - p_bar)^T
    is decomposed, lambda1 >= lambda2 >= lambda3; the normal is the eigenvector of
    lambda3 (Hoppe et al. 1992; Liu et al. 2026, Sec. 2.3.2), flipped upward.

    References
    ----------
    .. [1] Hoppe, H. et al. (1992). Surface reconstruction from unorganized points.
       SIGGRAPH '92, 71-78. :DOI:`10.1145/133994.134011`
    .. [2] Pauly, M., Gross, M., Kobbelt, L. (2002). Efficient simplification of point-
       sampled surfaces. IEEE Visualization 2002.
    """
    xyz = _check_xyz(xyz)
    if k < 3:
        raise ValueError(f"k must be >= 3, got {k}")
    m = len(xyz)
    k = int(min(k, m))
    normals = np.full((m, 3), np.nan)
    curv = np.full(m, np.nan)
    plan = np.full(m, np.nan)
    sig = np.full(m, np.nan)
    if m < 3:
        return LocalGeometry(
            normals, curv, plan, sig, np.zeros((m, k), np.int32), np.zeros((m, k), np.float32)
        )
    tree = cKDTree(xyz)
    dist, idx = tree.query(xyz, k=k, workers=workers)
    idx = idx.astype(np.int32, copy=False)
    dist = dist.astype(np.float32, copy=False)
    for s in range(0, m, _CHUNK):
        e = min(s + _CHUNK, m)
        p = xyz[idx[s:e]]
        p -= p.mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", p, p) / k
        w, v = np.linalg.eigh(cov)
        w = np.clip(w, 0.0, None)
        tot = w.sum(axis=1)
        ok = w[:, 2] > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            curv[s:e] = np.where(ok, w[:, 0] / tot, np.nan)
            plan[s:e] = np.where(ok, (w[:, 1] - w[:, 0]) / w[:, 2], np.nan)
        sig[s:e] = np.where(ok, np.sqrt(w[:, 0]), np.nan)
        # A neighbourhood that is a line or a point has no defined normal.
        good = ok & (w[:, 1] > 1e-6 * w[:, 2])
        nrm = v[:, :, 0]
        nrm[~good] = np.nan
        normals[s:e] = nrm
    fin = np.isfinite(normals[:, 0])
    normals[fin] = orient_upward(normals[fin])
    logger.info(
        "local geometry: %d points, k=%d, %d degenerate neighbourhoods", m, k, int((~fin).sum())
    )
    return LocalGeometry(normals, curv, plan, sig, idx, dist)


def shift_neighbourhoods(
    xyz: np.ndarray,
    geo: LocalGeometry,
    *,
    n_shift: int,
    tol_sigmas: float = 3.0,
    only: np.ndarray | None = None,
    max_curvature: float = np.inf,
) -> LocalGeometry:
    """Normals near edges from the least curved neighbourhood that still holds the point.

    A point within one neighbourhood radius of an edge has a neighbourhood that straddles
    the edge: its normal is tilted and its curvature high, so small exposures lose most of
    their points. Each point takes instead the normal, curvature and scatter of the
    neighbourhood of one of its ``n_shift`` nearest neighbours (itself included): the one
    with the lowest curvature among those at most ``max_curvature`` curved whose plane
    passes within ``tol_sigmas`` times their scatter of the point ("neighbourhood
    shifting": the neighbourhood of a nearby interior point is used, not one centred on
    the point).

    Parameters
    ----------
    xyz : (M, 3) ndarray
    geo : LocalGeometry
        From :func:`local_geometry` on ``xyz``.
    n_shift : int
        Candidate neighbourhoods per point (>= 1; 1 returns ``geo`` unchanged).
    only : (M,) bool ndarray, optional
        Points that may shift (e.g. the non-planar ones); the others keep their own.
    max_curvature : float
        Only neighbourhoods at most this curved are lent (the planar ones): a point of a
        narrow groove or step borrows no plane from a neighbourhood that straddles it.

    Returns
    -------
    LocalGeometry
        Same neighbour lists; normals, curvature, planarity and sigma replaced.
    """
    xyz = _check_xyz(xyz)
    m_sh = int(min(n_shift, geo.knn_idx.shape[1]))
    if m_sh <= 1 or len(xyz) == 0:
        return geo
    normals = geo.normals.copy()
    curv = geo.curvature.copy()
    plan = geo.planarity.copy()
    sig = geo.sigma_m.copy()
    c_all = np.where(np.isfinite(geo.curvature), geo.curvature, np.inf)
    c_lend = np.where(c_all <= max_curvature, c_all, np.inf)
    n_all = np.nan_to_num(geo.normals)
    pts = np.arange(len(xyz)) if only is None else np.flatnonzero(only)
    for s in range(0, len(pts), _CHUNK):
        ii = pts[s : s + _CHUNK]
        nb = geo.knn_idx[ii, :m_sh].astype(np.int64)
        off = np.abs(np.einsum("nkj,nkj->nk", n_all[nb], xyz[ii, None, :] - xyz[nb]))
        tol = tol_sigmas * np.nan_to_num(geo.sigma_m[nb], nan=0.0)
        c = np.where(off <= tol, c_lend[nb], np.inf)
        c[:, 0] = c_all[ii]  # the point's own neighbourhood always holds it
        best = nb[np.arange(len(ii)), np.argmin(c, axis=1)]
        normals[ii] = geo.normals[best]
        curv[ii] = geo.curvature[best]
        plan[ii] = geo.planarity[best]
        sig[ii] = geo.sigma_m[best]
    return LocalGeometry(normals, curv, plan, sig, geo.knn_idx, geo.knn_dist_m)
