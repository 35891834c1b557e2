"""Plane primitives: least-squares and MSAC fits, connected exposures, growth, merging.

Frame: x = East, y = North, z = Up, metres (local origin). A plane is (n, d) with unit
upward normal n and n . x + d = 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from jointmap.arrays import unique_inverse_counts
from jointmap.params.orientation import orient_upward
from jointmap.params.roughness import local_rms_m
from jointmap.segment import groups
from jointmap.segment.groups import group_cov
from jointmap.segment.normals import voxel_downsample

__all__ = [
    "PlaneFit",
    "same_label_scatter_m",
    "fit_plane_lsq",
    "fit_plane_msac",
    "connected_exposures",
    "grow_labels",
    "contact_edges",
    "touching_pairs",
    "moments_fit",
    "relief_ratio",
    "relief_terms",
    "relief_from_terms",
    "ReliefTerms",
    "cloud_noise_m",
    "split_at_barriers",
    "grow_beyond",
    "drop_stray_parts",
    "split_disconnected",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlaneFit:
    """A fitted plane n . x + d = 0.

    Attributes
    ----------
    normal : (3,) ndarray
        Unit normal, upward.
    d : float
        Offset, metres.
    centroid_m : (3,) ndarray
        Centroid of the fitted points.
    rms_m : float
        RMS point-to-plane residual of the fitted points.
    inliers : (N,) bool ndarray
        Points used in the final fit.
    """

    normal: np.ndarray
    d: float
    centroid_m: np.ndarray
    rms_m: float
    inliers: np.ndarray


def fit_plane_lsq(xyz_m: np.ndarray) -> PlaneFit | None:
    """Total-least-squares plane (orthogonal regression).

    Parameters
    ----------
    xyz_m : (N, 3) float64 ndarray

    Returns
    -------
    PlaneFit or None
        None when fewer than 3 points or the points are collinear / coincident.

    Notes
    -----
    The normal is the eigenvector of the smallest eigenvalue of the covariance of the
    centred points; rms = sqrt(lambda3) (Pearson 1901).
    """
    xyz_m = np.asarray(xyz_m, dtype=np.float64)
    if len(xyz_m) < 3:
        return None
    c = xyz_m.mean(axis=0)
    q = xyz_m - c
    w, v = np.linalg.eigh(q.T @ q / len(q))
    if not w[1] > 1e-12 * max(w[2], 1e-300):
        return None
    n = orient_upward(v[:, 0])[0]
    return PlaneFit(n, float(-n @ c), c, float(np.sqrt(max(w[0], 0.0))), np.ones(len(q), bool))


def fit_plane_msac(
    xyz_m: np.ndarray,
    *,
    threshold_m: float,
    n_trials: int = 200,
    max_score_points: int = 4000,
    rng: np.random.Generator | int | None = 0,
) -> PlaneFit | None:
    """MSAC plane hypothesis, then least-squares refinement on its inliers.

    Parameters
    ----------
    xyz_m : (N, 3) float64 ndarray
    threshold_m : float
        Inlier distance, metres (> 0).
    n_trials : int
        Random minimal samples (3 points). With inlier ratio e, N >= log(1 - p) /
        log(1 - e^3): 200 trials give p > 0.999 for e >= 0.33.
    max_score_points : int
        Hypotheses are scored on a random subset of this size (speed).
    rng : Generator or int, optional

    Returns
    -------
    PlaneFit or None
        None if no non-degenerate hypothesis or fewer than 3 inliers.

    Notes
    -----
    MSAC cost: sum_i min(r_i^2, t^2) (Torr & Zisserman 2000), evaluated for all
    hypotheses at once as an (H, n) matrix.

    References
    ----------
    .. [1] Torr, P. H. S., Zisserman, A. (2000). MLESAC: a new robust estimator.
       CVIU 78(1), 138-156. :DOI:`10.1006/cviu.1999.0832`
    .. [2] Fischler, M. A., Bolles, R. C. (1981). Random sample consensus.
       Commun. ACM 24(6), 381-395. :DOI:`10.1145/358669.358692`
    """
    if not threshold_m > 0:
        raise ValueError(f"threshold_m must be > 0, got {threshold_m}")
    xyz_m = np.asarray(xyz_m, dtype=np.float64)
    n_pts = len(xyz_m)
    if n_pts < 3:
        return None
    rng = np.random.default_rng(rng)
    score_pts = xyz_m
    if n_pts > max_score_points:
        score_pts = xyz_m[rng.choice(n_pts, max_score_points, replace=False)]
    s = rng.integers(0, n_pts, size=(n_trials, 3))
    a, b, c = xyz_m[s[:, 0]], xyz_m[s[:, 1]], xyz_m[s[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-12
    if not ok.any():
        return None
    nrm = nrm[ok] / ln[ok, None]
    d = -np.sum(nrm * a[ok], axis=1)
    r = np.abs(score_pts @ nrm.T + d)
    cost = np.minimum(r * r, threshold_m**2).sum(axis=0)
    best = int(np.argmin(cost))
    inl = np.abs(xyz_m @ nrm[best] + d[best]) <= threshold_m
    if inl.sum() < 3:
        return None
    fit = fit_plane_lsq(xyz_m[inl])
    if fit is None:
        return None
    inl = np.abs(xyz_m @ fit.normal + fit.d) <= threshold_m
    fit2 = fit_plane_lsq(xyz_m[inl]) if inl.sum() >= 3 else None
    fit = fit2 or fit
    return PlaneFit(fit.normal, fit.d, fit.centroid_m, fit.rms_m, inl)


def connected_exposures(
    xyz_m: np.ndarray,
    normals: np.ndarray,
    label: np.ndarray,
    knn_idx: np.ndarray,
    knn_dist_m: np.ndarray,
    *,
    radius_m: float,
    max_angle_deg: float,
    max_offset_m: float,
) -> np.ndarray:
    """Split labelled points into spatially connected, locally coplanar exposures.

    Parameters
    ----------
    xyz_m : (M, 3) ndarray
    normals : (M, 3) ndarray
        Unit local normals.
    label : (M,) int ndarray
        Candidate group per point (e.g. set id); < -1 means "not eligible"; -1 is a group
        of its own (planar points of no set).
    knn_idx, knn_dist_m : (M, k) ndarrays
        Neighbour graph (column 0 = self).
    radius_m : float
        Longest edge, metres.
    max_angle_deg : float
        Largest angle between the two local normals of an edge.
    max_offset_m : float
        Largest distance of a neighbour from the point's local tangent plane (cuts edges
        across steps between parallel planes).

    Returns
    -------
    (M,) int64 ndarray
        Component id per point, -1 for ineligible points; components numbered 0..C-1.
    """
    m = len(xyz_m)
    out = np.full(m, -1, dtype=np.int64)
    elig = label >= -1
    if m == 0 or not elig.any():
        return out
    cos_max = np.cos(np.radians(max_angle_deg))
    rows, cols = [], []
    chunk = 262144
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        i = np.repeat(np.arange(s, e), knn_idx.shape[1] - 1)
        j = knn_idx[s:e, 1:].ravel().astype(np.int64)
        dd = knn_dist_m[s:e, 1:].ravel()
        ok = elig[i] & elig[j] & (label[i] == label[j]) & (dd <= radius_m)
        i, j = i[ok], j[ok]
        ni, nj = normals[i], normals[j]
        ok = np.abs(np.sum(ni * nj, axis=1)) >= cos_max
        off = np.abs(np.sum(ni * (xyz_m[j] - xyz_m[i]), axis=1))
        ok &= off <= max_offset_m
        rows.append(i[ok])
        cols.append(j[ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(m, m)).tocsr()
    _, comp = connected_components(g, directed=False)
    # Renumber over eligible points only.
    _, out_e = np.unique(comp[elig], return_inverse=True)
    out[elig] = out_e.ravel()
    return out


def grow_labels(
    xyz_m: np.ndarray,
    plane_of: np.ndarray,
    plane_n: np.ndarray,
    plane_d: np.ndarray,
    band_m: np.ndarray,
    knn_idx: np.ndarray,
    knn_dist_m: np.ndarray,
    *,
    radius_m: float,
    n_iter: int,
    normals: np.ndarray | None = None,
    max_angle_deg: float = 90.0,
) -> np.ndarray:
    """Region-grow plane labels into unlabelled neighbours within each plane's band.

    Parameters
    ----------
    xyz_m : (M, 3) ndarray
    plane_of : (M,) int ndarray
        Plane per point, -1 unlabelled (only these change).
    plane_n, plane_d, band_m : (P, 3), (P,), (P,) ndarrays
        Plane equations and accepted point-to-plane distance, metres.
    knn_idx, knn_dist_m : (M, k) ndarrays
    radius_m : float
        Longest growth step, metres.
    n_iter : int
        Growth rounds (each reaches one neighbour ring further).
    normals : (M, 3) ndarray, optional
        With ``max_angle_deg`` < 90, points whose local normal differs more from the plane
        are not taken (their neighbourhood lies on another surface); rows that are NaN
        (non-planar, edge points) skip this test.

    Returns
    -------
    (M,) int64 ndarray
        Updated labels; a point joins the nearest candidate plane.
    """
    lab = np.asarray(plane_of, dtype=np.int64).copy()
    if len(plane_n) == 0:
        return lab
    cos_max = np.cos(np.radians(max_angle_deg))
    for it in range(n_iter):
        u = np.flatnonzero(lab < 0)
        if len(u) == 0:
            break
        cand = lab[knn_idx[u, 1:]]
        valid = (cand >= 0) & (knn_dist_m[u, 1:] <= radius_m)
        rows = np.flatnonzero(valid.any(axis=1))
        if len(rows) == 0:
            break
        u, cand, valid = u[rows], cand[rows], valid[rows]
        cs = np.where(valid, cand, 0)
        dist = np.abs(np.einsum("nkj,nj->nk", plane_n[cs], xyz_m[u]) + plane_d[cs])
        valid &= dist <= band_m[cs]
        if normals is not None and max_angle_deg < 90:
            nu_ = normals[u]
            ca = np.abs(np.einsum("nkj,nj->nk", plane_n[cs], np.nan_to_num(nu_)))
            # NaN normal (edge / non-planar point): no angle test.
            valid &= (ca >= cos_max) | ~np.isfinite(nu_[:, :1])
        dist = np.where(valid, dist, np.inf)
        best = np.argmin(dist, axis=1)
        ok = np.isfinite(dist[np.arange(len(u)), best])
        if not ok.any():
            break
        lab[u[ok]] = cs[np.arange(len(u)), best][ok]
        logger.debug("grow round %d: %d points joined", it, int(ok.sum()))
    return lab


def _pca_normals(xyz_m: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """Unit normals (smallest-eigenvalue eigenvectors) of the neighbourhoods ``nb`` (M, k)."""
    q = xyz_m[nb]
    q = q - q.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", q, q)
    return np.linalg.eigh(cov)[1][:, :, 0]


def grow_beyond(
    seed_xyz_m: np.ndarray,
    seed_plane: np.ndarray,
    cand_xyz_m: np.ndarray,
    plane_n: np.ndarray,
    plane_d: np.ndarray,
    band_m: np.ndarray,
    *,
    voxel_m: float,
    radius_m: float,
    max_angle_deg: float,
    k: int = 16,
    max_rounds: int = 2000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Grow planes from labelled seed points into a second point set (the points outside
    the ROIs of a guided run).

    A detection box cuts an exposure where the photograph's view, the box or the z-buffer
    ends, not where the joint ends. The candidates are thinned to ``voxel_m`` voxels and
    taken breadth-first from the seeds: a voxel joins a plane when a labelled seed or voxel
    lies within ``radius_m``, its centroid lies within the plane's band and its local PCA
    normal (``k`` nearest candidate voxels, computed only for voxels the front reaches) is
    within ``max_angle_deg`` of the plane normal. A candidate point then takes its voxel's
    plane when it lies within that plane's band itself.

    Parameters
    ----------
    seed_xyz_m, seed_plane : (S, 3), (S,) ndarrays
        Labelled points (plane index, -1 none; unlabelled seeds are ignored).
    cand_xyz_m : (C, 3) ndarray
        Points that may join a plane.
    plane_n, plane_d, band_m : (P, 3), (P,), (P,) ndarrays
        Plane equations (n . x + d = 0) and accepted distances, metres.

    Returns
    -------
    plane : (C,) int64 ndarray
        Plane per candidate point, -1 none.
    normals : (C, 3) float ndarray
        The voxel normal of each point that joined a plane (oriented like the plane), NaN
        elsewhere.
    pairs, n_contacts : (K, 2), (K,) int ndarrays
        Planes (a < b) whose grown voxels met, and how many voxel contacts each pair has
        (two pieces of one exposure that two ROIs cut apart meet here).
    """
    n_c = len(cand_xyz_m)
    out = np.full(n_c, -1, np.int64)
    nrm_out = np.full((n_c, 3), np.nan)
    lab_s = np.asarray(seed_plane)
    sel = lab_s >= 0
    if n_c == 0 or not sel.any() or len(plane_n) == 0:
        return out, nrm_out, np.empty((0, 2), np.int64), np.empty(0, np.int64)
    cw, cinv, _ = voxel_downsample(np.asarray(cand_xyz_m, np.float64), voxel_m)
    lab_v = np.full(len(cw), -1, np.int64)
    nrm_v = np.full((len(cw), 3), np.nan)
    cos_max = np.cos(np.radians(max_angle_deg))
    tree_c = cKDTree(cw)
    kk = int(min(k, len(cw)))

    def accept(j: np.ndarray, lab: np.ndarray) -> np.ndarray:
        """Band and normal test of voxels ``j`` against planes ``lab``."""
        dist = np.abs(np.einsum("nj,nj->n", plane_n[lab], cw[j]) + plane_d[lab])
        ok = dist <= band_m[lab]
        if kk >= 3 and ok.any():
            jj = j[ok]
            need = ~np.isfinite(nrm_v[jj, 0])
            if need.any():
                nb = np.atleast_2d(tree_c.query(cw[jj[need]], k=kk, workers=-1)[1])
                nrm_v[jj[need]] = _pca_normals(cw, nb)
            ok[ok] = np.abs(np.einsum("nj,nj->n", nrm_v[jj], plane_n[lab[ok]])) >= cos_max
        return ok

    # first ring: candidate voxels next to a labelled seed
    ss = np.asarray(seed_xyz_m)[sel]
    dist0, near = cKDTree(ss).query(cw, k=1, distance_upper_bound=radius_m, workers=-1)
    j = np.flatnonzero(np.isfinite(dist0))
    lab0 = lab_s[sel][near[j]]
    ok = accept(j, lab0)
    lab_v[j[ok]] = lab0[ok]
    front = j[ok]
    rounds = 0
    contacts: list[np.ndarray] = []
    while len(front) and rounds < max_rounds:
        rounds += 1
        nbl = tree_c.query_ball_point(cw[front], radius_m, workers=-1, return_sorted=False)
        lens = np.fromiter((len(x) for x in nbl), np.int64, len(nbl))
        if lens.sum() == 0:
            break
        src = np.repeat(front, lens)
        dst = np.fromiter((i for x in nbl for i in x), np.int64, int(lens.sum()))
        other = (lab_v[dst] >= 0) & (lab_v[dst] != lab_v[src])
        if other.any():
            contacts.append(np.sort(np.c_[lab_v[src[other]], lab_v[dst[other]]], axis=1))
        new = lab_v[dst] < 0
        src, dst = src[new], dst[new]
        if len(dst) == 0:
            break
        lab = lab_v[src]
        # one candidate plane per voxel: the nearest to its centroid
        dd = np.abs(np.einsum("nj,nj->n", plane_n[lab], cw[dst]) + plane_d[lab])
        o = np.lexsort((dd, dst))
        dst, lab = dst[o], lab[o]
        first = np.r_[True, dst[1:] != dst[:-1]]
        dst, lab = dst[first], lab[first]
        ok = accept(dst, lab)
        lab_v[dst[ok]] = lab[ok]
        front = dst[ok]
    pl = lab_v[cinv]
    ps = np.maximum(pl, 0)
    res = np.abs(np.einsum("nj,nj->n", plane_n[ps], cand_xyz_m) + plane_d[ps])
    has = (pl >= 0) & (res <= band_m[ps])
    out[has] = pl[has]
    nv = nrm_v[cinv[has]]
    sgn = np.sign(np.einsum("nj,nj->n", nv, plane_n[pl[has]]))
    nrm_out[has] = nv * np.where(sgn == 0, 1.0, sgn)[:, None]
    logger.info(
        "grow beyond: %d of %d candidate voxels joined %d planes in %d rounds",
        int((lab_v >= 0).sum()),
        len(cw),
        len(np.unique(lab_v[lab_v >= 0])),
        rounds,
    )
    if contacts:
        pairs, n_contact = np.unique(np.concatenate(contacts), axis=0, return_counts=True)
    else:
        pairs, n_contact = np.empty((0, 2), np.int64), np.empty(0, np.int64)
    return out, nrm_out, pairs, n_contact


def drop_stray_parts(
    xyz_m: np.ndarray,
    plane_of: np.ndarray,
    n_planes: int,
    *,
    cell_m: float,
    max_share: float = 0.02,
    max_points: int = 200,
    cell_scale: np.ndarray | None = None,
) -> np.ndarray:
    """Unassign the small pieces of a plane that are not connected to the rest of it.

    One plane is one connected exposure. A few points can still carry a plane's label far
    from it (a full-resolution point in a shared voxel, a band that reaches another
    surface); one such point can double the plane's trace length (its diameter). The
    points of each plane are binned into cubic cells of ``cell_m``; cells that share a
    face, edge or corner are connected. Components holding fewer than ``max_share`` of
    the plane's points and fewer than ``max_points`` points become unassigned.

    Parameters
    ----------
    xyz_m : (N, 3) ndarray
    plane_of : (N,) int ndarray
        Plane per point, -1 none.
    n_planes : int
    cell_m : float
        Cell edge, metres (the pipeline uses the working graph's connection radius).
    cell_scale : (N,) ndarray, optional
        Local sparsity of each point (>= 1, ``jointmap.segment.pipeline.density_scale``):
        a plane's cells are ``cell_m`` x the 99th percentile of its points' sparsity, so
        that the sparse part of an exposure (far from the scanner, steeply viewed) stays
        connected.

    Returns
    -------
    (N,) int64 ndarray
        The labels with the stray pieces set to -1.
    """
    lab = np.asarray(plane_of, dtype=np.int64).copy()
    on = np.flatnonzero(lab >= 0)
    if len(on) == 0 or not cell_m > 0:
        return lab
    cell = np.full(len(on), float(cell_m))
    if cell_scale is not None:
        sc = np.maximum(np.nan_to_num(np.asarray(cell_scale, float)[on], nan=1.0), 1.0)
        q = np.nan_to_num(groups.group_kth(sc, lab[on], n_planes, 0.99), nan=1.0)
        cell = cell_m * q[lab[on]]
    grid = groups.CellGrid(xyz_m, cell, on)
    dims = grid.dims + 2  # padding of one cell on every side
    if float(n_planes) * float(np.prod(dims.astype(float))) >= 2.0**62:
        logger.warning("drop_stray_parts: grid too large for int64 keys; skipped")
        return lab
    key = grid.keys(lab[on], pad=1)
    cells, inv, cnt = unique_inverse_counts(key)
    rows, cols = [], []
    # the 13 "forward" neighbours of the 26 (the linear offset is positive); padding of
    # one cell on every side keeps neighbours inside the plane's own block of keys
    for di, dj, dk in np.ndindex(3, 3, 3):
        off = ((di - 1) * dims[1] + (dj - 1)) * dims[2] + (dk - 1)
        if off <= 0:
            continue
        pos = np.minimum(np.searchsorted(cells, cells + off), len(cells) - 1)
        hit = np.flatnonzero(cells[pos] == cells + off)
        rows.append(hit)
        cols.append(pos[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    n_comp, comp = connected_components(
        coo_matrix((np.ones(len(r)), (r, c)), shape=(len(cells),) * 2), directed=False
    )
    comp_pts = np.bincount(comp, weights=cnt, minlength=n_comp)
    plane_of_cell = cells // (dims[0] * dims[1] * dims[2])
    comp_plane = np.zeros(n_comp, np.int64)
    comp_plane[comp] = plane_of_cell
    plane_pts = np.bincount(lab[on], minlength=n_planes).astype(float)
    stray = (comp_pts < max_share * plane_pts[comp_plane]) & (comp_pts < max_points)
    drop = stray[comp[inv]]
    lab[on[drop]] = -1
    if drop.any():
        logger.info(
            "%d stray points in %d pieces unassigned from %d planes",
            int(drop.sum()),
            int(stray.sum()),
            len(np.unique(comp_plane[stray])),
        )
    return lab


def split_disconnected(
    xyz_m: np.ndarray,
    plane_of: np.ndarray,
    n_planes: int,
    *,
    radius_m: float,
    cell_m: float,
    min_size: int,
    scale: np.ndarray | None = None,
    k: int = 12,
    connector: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Split each plane into its spatially connected exposures (DESIGN: one ``plane_id``
    is one connected exposure).

    Coplanar exposures that do not touch can still share a label: their working voxels
    were linked through a band of foreign points (broken rock in the plane's band) or a
    point carried back to a neighbouring voxel's plane. The plane's points are thinned to
    one per (plane, cell of ``cell_m``); two cells of one plane are connected when their
    points lie within ``radius_m`` x the smaller local sparsity of the two (``scale``, as
    :func:`jointmap.segment.pipeline.density_scale`; 1 where not given), among each
    point's ``k`` nearest thinned points: a sparse exposure (far, grazing) stays whole,
    while a gap next to a dense exposure is measured in that exposure's spacing. Parts
    other than the largest that hold at least ``min_size`` points become new planes
    (numbered from ``n_planes``); smaller parts keep their label
    (:func:`drop_stray_parts` handles stray ones).

    ``connector`` (N,) bool, optional, marks the points whose local normal agrees with
    their plane's. A cell with none (the edge strip of a crossing facet inside the band,
    broken rock) links only to cells that have one: a row of such cells within an
    exposure still joins its two sides, while a chain of two or more no longer carries
    the plane across a gap to a coplanar exposure.

    Returns
    -------
    (plane_of, parent) : the relabelled (N,) int64 ndarray and, per new plane
    ``n_planes + i``, the plane it was split from (int64).
    """
    lab = np.asarray(plane_of, np.int64).copy()
    on = np.flatnonzero(lab >= 0)
    none = np.zeros(0, np.int64)
    if len(on) == 0 or n_planes == 0 or not (radius_m > 0 and cell_m > 0):
        return lab, none
    grid = groups.CellGrid(xyz_m, cell_m, on)
    if float(n_planes) * float(np.prod(grid.dims.astype(float))) >= 2.0**62:
        logger.warning("split_disconnected: grid too large for int64 keys; skipped")
        return lab, none
    key = grid.keys(lab[on])
    ukey, inv, _ = unique_inverse_counts(key)
    first = groups.group_first(inv, len(ukey))
    rep = xyz_m[on[first]]
    rep_lab = lab[on][first]
    sc = np.ones(len(rep))
    if scale is not None:
        s = np.maximum(np.nan_to_num(np.asarray(scale, float)[on], nan=1.0), 1.0)
        sc = groups.group_max(s, inv, sc)
    kk = min(k + 1, len(rep))
    if kk < 2:
        return lab, none
    dist, nb = cKDTree(rep).query(rep, k=kk, workers=-1)
    i = np.repeat(np.arange(len(rep)), kk - 1)
    j = nb[:, 1:].ravel()
    d = dist[:, 1:].ravel()
    ok = np.isfinite(d) & (j < len(rep))
    i, j, d = i[ok], j[ok], d[ok]
    ok = (rep_lab[i] == rep_lab[j]) & (d <= radius_m * np.minimum(sc[i], sc[j]))
    if connector is not None:
        cc = np.bincount(inv, weights=np.asarray(connector, bool)[on], minlength=len(rep)) > 0
        ok &= cc[i] | cc[j]
    g = coo_matrix((np.ones(int(ok.sum()), np.int8), (i[ok], j[ok])), shape=(len(rep),) * 2)
    n_comp, comp = connected_components(g, directed=False)
    comp_pts = np.bincount(comp[inv], minlength=n_comp)
    comp_plane = np.zeros(n_comp, np.int64)
    comp_plane[comp] = rep_lab
    new, parent = _new_part_ids(comp_plane, comp_pts, n_planes, min_size)
    if len(parent) == 0:
        return lab, none
    pt_new = new[comp[inv]]
    moved = pt_new >= 0
    lab[on[moved]] = pt_new[moved]
    logger.info("split %d disconnected exposures off their planes", len(parent))
    return lab, parent


def _new_part_ids(
    part_plane: np.ndarray, part_size: np.ndarray, n_planes: int, min_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """New plane ids of the parts of planes: the largest part of each plane keeps its
    plane's id (-1 here); every other part of at least ``min_size`` points becomes plane
    ``n_planes + i``. Returns (new id per part, parent plane per new plane)."""
    part_plane = np.asarray(part_plane, np.int64)
    new = np.full(len(part_plane), -1, np.int64)
    if len(part_plane) == 0:
        return new, np.zeros(0, np.int64)
    o = np.lexsort((-np.asarray(part_size), part_plane))
    first = np.r_[True, part_plane[o][1:] != part_plane[o][:-1]]
    cand = o[~first & (np.asarray(part_size)[o] >= min_size)]
    new[cand] = n_planes + np.arange(len(cand))
    return new, part_plane[cand]


def contact_edges(
    label: np.ndarray,
    knn_idx: np.ndarray,
    knn_dist_m: np.ndarray,
    *,
    radius_m: float,
    chunk: int = 200_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour edges (i, j) within ``radius_m`` between points of two different labels
    (-1 ignored), in row-major k-NN order; computed in chunks of ``chunk`` points.

    Returns
    -------
    (ei, ej) : two (E,) int64 ndarrays of point indices
    """
    ei, ej = [], []
    for c in range(0, len(label), chunk):
        nb = knn_idx[c : c + chunk, 1:]
        la = label[c : c + chunk, None]
        lb = label[nb]
        ok = (la >= 0) & (lb >= 0) & (la != lb) & (knn_dist_m[c : c + chunk, 1:] <= radius_m)
        r, k = np.nonzero(ok)
        ei.append(r + c)
        ej.append(nb[r, k])
    if not ei:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(ei).astype(np.int64), np.concatenate(ej).astype(np.int64)


def touching_pairs(label: np.ndarray, ei: np.ndarray, ej: np.ndarray) -> np.ndarray:
    """Unique label pairs (a, b), a < b, of the contact edges ``(ei, ej)``
    (:func:`contact_edges`); (E, 2) int64 ndarray."""
    if len(ei) == 0:
        return np.empty((0, 2), np.int64)
    a, b = label[ei], label[ej]
    p = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1).astype(np.int64)
    return np.unique(p, axis=0)


def same_label_scatter_m(
    xyz_m: np.ndarray, knn_idx: np.ndarray, label: np.ndarray, *, min_neighbours: int = 6
) -> np.ndarray:
    """Off-plane scatter of each point's neighbourhood within its own plane.

    sqrt(lambda3) of the covariance of those of the point's k nearest neighbours
    (``knn_idx``, column 0 the point itself) that carry its label (Pauly et al. 2002:
    lambda3 the smallest eigenvalue), so that the scatter is measured on the plane's own
    surface, not across its edge. On a planar surface it is the range noise (times
    ~sqrt((k - 3) / k)); on broken rock it adds the relief between neighbours.

    Parameters
    ----------
    xyz_m : (M, 3) ndarray
        Points (local origin), metres.
    knn_idx : (M, k) int ndarray
    label : (M,) int ndarray
        Plane per point, -1 none.
    min_neighbours : int
        Fewer same-label neighbours (the point included) give NaN.

    Returns
    -------
    (M,) float64 ndarray
        Metres; NaN for unlabelled points and too few neighbours.
    """
    xyz_m = np.asarray(xyz_m, np.float64)
    label = np.asarray(label, np.int64)
    out = np.full(len(xyz_m), np.nan)
    chunk = 50_000
    for s0 in range(0, len(xyz_m), chunk):
        sl = slice(s0, min(s0 + chunk, len(xyz_m)))
        nb = knn_idx[sl]
        own = label[sl, None]
        m = ((label[nb] == own) & (own >= 0)).astype(np.float64)
        cnt = m.sum(axis=1)
        q = xyz_m[nb]
        mu = np.einsum("nk,nki->ni", m, q) / np.maximum(cnt, 1.0)[:, None]
        d = (q - mu[:, None, :]) * m[..., None]
        cov = np.einsum("nki,nkj->nij", d, d) / np.maximum(cnt, 1.0)[:, None, None]
        lam3 = np.linalg.eigvalsh(cov)[:, 0]
        out[sl] = np.where(cnt >= min_neighbours, np.sqrt(np.clip(lam3, 0.0, None)), np.nan)
    return out


def group_median(values: np.ndarray, label: np.ndarray, n_labels: int) -> np.ndarray:
    """Median of ``values`` per label 0 .. n_labels - 1 (-1 ignored; NaN for empty labels;
    non-finite values sort last, as ``np.sort`` places NaN)."""
    sel = label >= 0
    lab, v = label[sel], values[sel]
    if np.isfinite(v).all():
        return groups.group_median(v, lab, n_labels)
    order = np.lexsort((v, lab))
    vs = v[order]
    cnt = np.bincount(lab, minlength=n_labels)
    start = np.cumsum(cnt) - cnt
    out = np.full(n_labels, np.nan)
    ok = cnt > 0
    lo = start[ok] + (cnt[ok] - 1) // 2
    hi = start[ok] + cnt[ok] // 2
    out[ok] = 0.5 * (vs[lo] + vs[hi])
    return out


def relief_ratio(
    xyz_m: np.ndarray,
    label: np.ndarray,
    n_labels: int,
    *,
    cell_m: float,
    max_noise_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Planarity of labelled point groups: noise-corrected off-plane relief / extent.

    relief = sqrt(max(rms^2 - sigma_n^2, 0)), with rms the RMS residual of the group's
    least-squares plane and sigma_n its measurement noise: 1.4826 x the median absolute
    deviation of each point's residual from the mean residual of its in-plane cell (square
    cells of ``cell_m`` on the plane), times sqrt(m / (m - 1)) for the cell's m points (a
    cell of a few point spacings holds noise and sub-cell roughness, no waviness; cells of
    one point are skipped; relief steep enough to vary inside a cell partly counts as
    noise, a conservative bias). extent = 2 x the standard deviation along the major
    in-plane axis (a uniform strip of length L: L / sqrt(3)). A joint with waves of
    amplitude a seen over several wavelengths has ratio ~1.22 a / L; the waviness of a
    discontinuity (ISRM 1978) is small against its extent, broken non-joint rock is not.

    Parameters
    ----------
    xyz_m : (N, 3) ndarray
    label : (N,) int ndarray
        Group per point, -1 ignored.
    n_labels : int
    cell_m : float
        In-plane cell edge of the noise estimate (a few point spacings), metres.
    max_noise_m : float, optional
        Upper bound of sigma_n, e.g. the cloud's noise (:func:`cloud_noise_m`): the cell
        scatter of broken rock also holds its small-scale relief, which is non-planarity,
        not noise.

    Returns
    -------
    ratio, relief_m, noise_m, extent_m : (P,) ndarrays
        NaN for groups with fewer than 3 points (ratio also where the extent is 0).
    """
    return relief_from_terms(relief_terms(xyz_m, label, n_labels, cell_m=cell_m), max_noise_m)


@dataclass(frozen=True)
class ReliefTerms:
    """Per-group terms of :func:`relief_ratio`: point count, squared RMS residual of the
    least-squares plane, in-cell noise estimate and extent (metres)."""

    count: np.ndarray
    rms2_m2: np.ndarray
    noise_m: np.ndarray
    extent_m: np.ndarray


def relief_terms(xyz_m: np.ndarray, label: np.ndarray, n_labels: int, *, cell_m: float):
    """The expensive part of :func:`relief_ratio` (one pass over the points), so that the
    ratio can be formed for several noise bounds (:func:`relief_from_terms`)."""
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    label = np.asarray(label, np.int64)
    cnt, cen, cov = group_cov(xyz_m, label, n_labels)
    w, vec = np.linalg.eigh(cov)
    idx = np.flatnonzero(label >= 0)
    lab = label[idx]
    q = xyz_m[idx] - cen[lab]
    res = np.einsum("ij,ij->i", q, vec[lab, :, 0])
    iu = np.floor(np.einsum("ij,ij->i", q, vec[lab, :, 2]) / cell_m).astype(np.int64)
    iv = np.floor(np.einsum("ij,ij->i", q, vec[lab, :, 1]) / cell_m).astype(np.int64)
    if len(idx):
        iu -= iu.min()
        iv -= iv.min()
    nu, nv = (int(iu.max()) + 1, int(iv.max()) + 1) if len(idx) else (1, 1)
    _, cell, m = unique_inverse_counts((lab * nu + iu) * nv + iv)
    mean = np.bincount(cell, res) / m
    mc = m[cell].astype(np.float64)
    ok = mc >= 2
    off = np.abs(res - mean[cell])[ok] * np.sqrt(mc[ok] / (mc[ok] - 1.0))
    noise = np.nan_to_num(1.4826 * group_median(off, lab[ok], n_labels), nan=0.0)
    rms2 = np.clip(w[:, 0], 0.0, None)
    extent = 2.0 * np.sqrt(np.clip(w[:, 2], 0.0, None))
    return ReliefTerms(cnt, rms2, noise, extent)


def relief_from_terms(t: ReliefTerms, max_noise_m: float | None = None):
    """(ratio, relief_m, noise_m, extent_m) of :func:`relief_ratio` from its terms."""
    noise = t.noise_m.copy()
    if max_noise_m is not None:
        noise = np.minimum(noise, max_noise_m)
    rms2, extent, cnt = t.rms2_m2, t.extent_m.copy(), t.count
    relief = np.sqrt(np.clip(rms2 - noise**2, 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(extent > 0, relief / extent, np.nan)
    bad = cnt < 3
    for a in (ratio, relief, extent, noise):
        a[bad] = np.nan
    return ratio, relief, noise, extent


def cloud_noise_m(noise_m: np.ndarray, counts: np.ndarray) -> float:
    """The cloud's noise: point-weighted median of per-plane noise estimates
    (:func:`relief_ratio`), robust to the few rough non-planar patches among the planes."""
    ok = np.isfinite(noise_m) & (np.asarray(counts) > 0)
    if not ok.any():
        return float("nan")
    v, wt = np.asarray(noise_m, float)[ok], np.asarray(counts, float)[ok]
    o = np.argsort(v)
    c = np.cumsum(wt[o])
    return float(v[o][np.searchsorted(c, 0.5 * c[-1])])


def local_relief_m(
    xyz_m: np.ndarray,
    label: np.ndarray,
    planes: np.ndarray,
    *,
    window_m: float,
    n_labels: int | None = None,
    max_points: int = 100_000,
) -> np.ndarray:
    """RMS residual of each plane's points about local least-squares planes in square
    in-plane windows of edge ``window_m`` (:func:`jointmap.params.roughness.local_rms_m`),
    for the labels ``planes`` (NaN elsewhere, and where no window holds 6 points); one
    value per label 0 .. ``n_labels`` - 1 (None: the largest label in ``label`` or
    ``planes`` + 1).

    A joint bends over its waviness wavelength, so in windows shorter than that its local
    planes leave only noise and roughness; blast-damaged rock is rough at every scale. Planes
    above ``max_points`` points are measured on an even subsample of them.
    """
    label = np.asarray(label)
    top = int(max(label.max(initial=-1), np.max(planes, initial=-1))) + 1
    n_labels = top if n_labels is None else max(int(n_labels), top)
    out = np.full(n_labels, np.nan)
    order, starts = groups.label_order(label, n_labels)
    for i in np.asarray(planes, np.int64):
        idx = order[starts[i] : starts[i + 1]]
        if len(idx) < 6:
            continue
        q = xyz_m[idx[:: max(1, len(idx) // max_points)]]
        q = q - q.mean(axis=0)
        _, vec = np.linalg.eigh(q.T @ q)
        out[i] = local_rms_m(q @ vec[:, 1:], q @ vec[:, 0], window_m=window_m)
    return out


def moments_fit(
    xyz_m: np.ndarray, label: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes of many labelled groups at once from first/second moments.

    Parameters
    ----------
    xyz_m : (N, 3) ndarray
    label : (N,) int ndarray
        Group per point, -1 ignored.
    n_labels : int

    Returns
    -------
    normals : (P, 3) ndarray
        Upward unit normals (NaN for groups with < 3 points or degenerate).
    d : (P,) ndarray
    centroid : (P, 3) ndarray
    rms_m : (P,) ndarray
        sqrt(lambda3), the RMS residual.
    count : (P,) ndarray
    """
    cnt, cen, cov = group_cov(xyz_m, label, n_labels)
    w, vec = np.linalg.eigh(cov)
    nrm = vec[:, :, 0]
    bad = (cnt < 3) | ~(w[:, 1] > 1e-12 * np.maximum(w[:, 2], 1e-300))
    nrm = orient_upward(nrm)
    nrm[bad] = np.nan
    d = -np.sum(nrm * cen, axis=1)
    rms = np.sqrt(np.clip(w[:, 0], 0, None))
    rms[bad] = np.nan
    return nrm, d, cen, rms, cnt


def split_at_barriers(
    xyz_m: np.ndarray,
    plane_of: np.ndarray,
    n_planes: int,
    knn_idx: np.ndarray,
    knn_dist_m: np.ndarray,
    barrier: np.ndarray,
    *,
    radius_m: float,
    min_size: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Split planes into the exposures that points of other surfaces separate.

    A joint plane shows on the face as separate exposures where another surface (the
    trace strip of a crossing joint, a step) crosses it. An edge between two points of one
    plane (k-NN, at most ``radius_m``) is cut when a ``barrier`` point (another plane's, or
    one that is not locally planar) not of that plane lies inside its Gabriel ball (closer
    to the edge's midpoint than half its length; Gabriel & Sokal 1969), so a plane's
    connected parts are the exposures that a continuous line of foreign points separates.
    A scan hole (no points) cuts nothing; a foreign patch that does not cross the plane
    leaves it connected. Parts of at least ``min_size`` points other than the largest
    become new planes (numbered from ``n_planes``); smaller parts stay.

    Returns
    -------
    (plane_of, parent) : the relabelled (M,) int64 ndarray and, per new plane
    ``n_planes + i``, the plane it was split from (int64).
    """
    lab = np.asarray(plane_of, np.int64).copy()
    m = len(lab)
    if m == 0 or n_planes == 0:
        return lab, np.zeros(0, np.int64)
    bidx = np.flatnonzero(barrier)
    if len(bidx) == 0:
        return lab, np.zeros(0, np.int64)
    tree = cKDTree(xyz_m[bidx])
    is_barrier = np.zeros(m, bool)
    is_barrier[bidx] = True
    rows, cols = [], []
    kk = knn_idx.shape[1]
    chunk = 262144
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        nb = knn_idx[s:e, 1:kk]
        # a foreign point in the Gabriel ball of (i, j) lies within |i - j| <= radius of
        # i: only points with a foreign neighbour that close (or whose k-NN list ends
        # before the radius) can have a cut edge, so the others skip the ball query
        near_foreign = (
            is_barrier[nb] & (lab[nb] != lab[s:e, None]) & (knn_dist_m[s:e, 1:kk] <= radius_m)
        )
        border = near_foreign.any(axis=1) | (knn_dist_m[s:e, kk - 1] < radius_m)
        i = np.repeat(np.arange(s, e), kk - 1)
        j = nb.ravel().astype(np.int64)
        dd = knn_dist_m[s:e, 1:kk].ravel()
        ok = (lab[i] >= 0) & (lab[i] == lab[j]) & (dd <= radius_m)
        test = ok & np.repeat(border, kk - 1)
        rows.append(i[ok & ~test])
        cols.append(j[ok & ~test])
        i, j = i[test], j[test]
        # the ball is geometric: the true edge length (``knn_dist_m`` may be scaled to
        # the local point spacing, see ``jointmap.segment.pipeline``)
        dd = np.linalg.norm(xyz_m[j] - xyz_m[i], axis=1)
        mid = 0.5 * (xyz_m[i] + xyz_m[j])
        ub = 0.5 * float(dd.max()) if len(dd) else 0.5 * radius_m
        dq, iq = tree.query(mid, k=4, distance_upper_bound=max(ub, 0.5 * radius_m), workers=-1)
        hit = np.isfinite(dq) & (dq < 0.5 * dd[:, None] * (1.0 - 1e-6))
        iq = np.where(hit, iq, 0)
        foreign = hit & (lab[bidx[iq]] != lab[i][:, None])
        keep = ~foreign.any(axis=1)
        rows.append(i[keep])
        cols.append(j[keep])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(m, m))
    _, comp = connected_components(g, directed=False)
    sel = np.flatnonzero(lab >= 0)
    # parts per plane: (plane, component) pairs, sizes
    key = lab[sel] * (comp.max() + 1) + comp[sel]
    uk, inv, cnt = unique_inverse_counts(key)
    pl = uk // (comp.max() + 1)
    new, parent = _new_part_ids(pl, cnt, n_planes, min_size)
    moved = new[inv] >= 0
    lab[sel[moved]] = new[inv][moved]
    if len(parent):
        logger.info("split %d plane exposures at crossing surfaces", len(parent))
    return lab, parent
