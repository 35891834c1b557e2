"""Trimmed, scaled point-to-plane ICP of a sparse SfM cloud to the TLS cloud.

Each iteration pairs every moving point with its nearest TLS point (cKDTree), drops pairs
farther than the current correspondence distance and residuals beyond 3 robust sigmas
(trimming SfM outliers), and solves the linearised point-to-plane problem for 7 parameters
(scale about the inlier centroid, small rotation, translation) by Huber-weighted least
squares. Coarse-to-fine: the TLS cloud is voxel-thinned (normals over a matching radius) for
the first levels, so metre-scale GNSS errors fall inside the basin of convergence.
Convergence: the change of the mean absolute point-to-plane residual between successive
iterations is below ``tol`` (the paper's 0.5 mm).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from jointmap.arrays import unique_inverse_counts
from jointmap.register.similarity import Similarity

__all__ = [
    "IcpResult",
    "IcpSchedule",
    "TargetSurface",
    "adaptive_schedule",
    "final_inliers",
    "point_to_plane",
    "scaled_icp",
]

logger = logging.getLogger(__name__)


@dataclass
class TargetSurface:
    """A reference surface: points (local frame), their k-d tree and unit normals.

    Normals (PCA over the ``k`` nearest neighbours) are computed on demand, for the points
    that are some query's nearest neighbour (:meth:`normals_at`), and cached: an ICP of a
    sparse SfM cloud touches a small share of a 12.8 M-point scan, so the full-resolution
    level costs one k-d tree, not a neighbourhood analysis of every TLS point.
    """

    xyz: np.ndarray
    tree: cKDTree = field(repr=False)
    k: int = 16
    _normals: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def build(cls, xyz: np.ndarray, *, voxel: float | None = None, k: int = 16):
        """Surface of ``xyz`` (after voxel thinning to cell centroids where given)."""
        xyz = np.asarray(xyz, float)
        if voxel and len(xyz):
            q = np.floor(xyz / voxel).astype(np.int64)
            q -= q.min(axis=0)
            dims = q.max(axis=0) + 1
            key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
            _, inv, cnt = unique_inverse_counts(key)  # coarse voxels: hashing beats a sort
            sums = np.column_stack([np.bincount(inv, xyz[:, c], len(cnt)) for c in range(3)])
            xyz = sums / cnt[:, None]
        return cls(xyz, cKDTree(xyz), int(min(k, len(xyz))))

    @property
    def normals(self) -> np.ndarray:
        """Normals of every point ((M, 3); computes the missing ones)."""
        return self.normals_at(np.arange(len(self.xyz)))

    def normals_at(self, idx: np.ndarray) -> np.ndarray:
        """Unit normals (len(idx), 3) of the points ``idx`` (sign arbitrary)."""
        if self._normals is None:
            self._normals = np.full((len(self.xyz), 3), np.nan)
        idx = np.asarray(idx, np.int64)
        todo = np.unique(idx[np.isnan(self._normals[idx, 0])])
        for s in range(0, len(todo), 500_000):  # bounded memory on large scans
            j = todo[s : s + 500_000]
            _, nb = self.tree.query(self.xyz[j], k=self.k, workers=-1)
            nb = nb.reshape(len(j), -1)
            P = self.xyz[nb] - self.xyz[nb].mean(axis=1, keepdims=True)
            _, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", P, P))
            self._normals[j] = vec[:, :, 0]
        return self._normals[idx]


def point_to_plane(surface: TargetSurface, pts: np.ndarray, max_dist: float = np.inf):
    """(signed point-to-plane residual, NN distance, NN index); NaN / inf beyond
    ``max_dist``."""
    d, idx = surface.tree.query(pts, distance_upper_bound=max_dist, workers=-1)
    ok = np.isfinite(d)
    r = np.full(len(pts), np.nan)
    j = idx[ok]
    r[ok] = np.einsum("ij,ij->i", pts[ok] - surface.xyz[j], surface.normals_at(j))
    return r, d, idx


@dataclass(frozen=True)
class IcpSchedule:
    """Data-derived ICP distances (m): coarse-to-fine voxels, correspondence distances."""

    voxels: tuple  # coarse -> fine, the last is None (full resolution)
    max_dist: float  # initial correspondence distance
    min_dist: float  # floor of the correspondence distance at full resolution
    start_trans_m: float  # multi-start shift
    tol_m: float  # convergence on the change of the mean |residual|
    extent_m: float  # robust size of the moving cloud in the target frame
    init_residual_m: float


def adaptive_schedule(
    target_spacing: float,
    moving_xyz: np.ndarray,
    init_residual: float,
    *,
    levels: int = 3,
    coarse_voxel_residuals: float = 0.5,
    fine_voxel_spacings: float = 3.0,
    max_dist_residuals: float = 3.0,
    min_dist_spacings: float = 5.0,
    tol_m: float = 5e-4,
    point_accuracy_m: float = 0.0,
    max_level_ratio: float = 4.0,
) -> IcpSchedule:
    """ICP distances from the data instead of absolute metres.

    ``target_spacing``: the TLS median point spacing s; ``moving_xyz``: the SfM points after
    the initial alignment (target frame), whose robust in-plane spread L bounds every
    distance (a voxel never exceeds L/10, a correspondence distance L/2);
    ``init_residual``: the initial alignment's error r (GNSS fit RMSE, or the global
    registration's correspondence distance).

    coarsest voxel = clip(coarse_voxel_residuals * r, fine_voxel_spacings * s, L / 10),
    then geometric steps down to fine_voxel_spacings * s over ``levels - 1`` thinned levels,
    then the full-resolution level; initial correspondence distance
    = clip(max_dist_residuals * r, 2 x coarsest voxel, L / 2); floor min_dist_spacings * s;
    tolerance min(tol_m, s / 20) (the paper's 0.5 mm on TLS-like spacings, finer for finer
    clouds).

    ``point_accuracy_m``: the moving points' own scale (for SfM points the ground sampling
    distance, depth / focal length): where it exceeds the TLS spacing, s = point_accuracy_m
    in the formulas above, since a correspondence distance or voxel finer than the SfM
    points' error cannot be resolved (a 12.8 M-point scan has s ~ 7 mm, 1024 px photographs
    a GSD of ~25 mm). Thinned levels are added so that successive voxels differ by at most
    ``max_level_ratio``.
    """
    s = float(target_spacing)
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"target spacing must be positive, got {target_spacing}")
    if np.isfinite(point_accuracy_m) and point_accuracy_m > s:
        s = float(point_accuracy_m)
    P = np.asarray(moving_xyz, float)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) >= 3:
        c = P - np.median(P, axis=0)
        lo, hi = np.quantile(c, 0.02, axis=0), np.quantile(c, 0.98, axis=0)
        c = c[np.all((c >= lo) & (c <= hi), axis=1)]
        ev = np.sort(np.linalg.eigvalsh(np.cov(c.T)))[::-1] if len(c) >= 3 else np.zeros(3)
        L = float(np.sqrt(max(ev[0] + ev[1], 0.0))) * 2.0  # ~ +-1 sigma in-plane width
    else:
        L = 0.0
    L = max(L, 50.0 * s)
    r = max(float(init_residual) if np.isfinite(init_residual) else L / 10, s)
    fine = fine_voxel_spacings * s
    v0 = float(np.clip(coarse_voxel_residuals * r, fine, max(fine, L / 10)))
    n_coarse = max(1, int(levels) - 1)
    if v0 > 1.5 * fine:
        need = 1 + int(np.ceil(np.log(v0 / fine) / np.log(max(1.5, max_level_ratio)) - 1e-9))
        n_coarse = max(n_coarse, need)
    if n_coarse == 1 or v0 <= 1.5 * fine:
        vox = [v0]
    else:
        vox = list(v0 * (fine / v0) ** (np.arange(n_coarse) / (n_coarse - 1)))
    max_dist = float(np.clip(max_dist_residuals * r, 2.0 * v0, max(2.0 * v0, L / 2)))
    return IcpSchedule(
        voxels=tuple(float(v) for v in vox) + (None,),
        max_dist=max_dist,
        min_dist=min_dist_spacings * s,
        start_trans_m=float(np.clip(r, s, L / 10)),
        tol_m=float(min(tol_m, s / 20)),
        extent_m=L,
        init_residual_m=r,
    )


@dataclass
class IcpResult:
    transform: Similarity  # src -> target frame
    residual_m: np.ndarray  # signed point-to-plane, per source point (NaN: no partner)
    distance_m: np.ndarray  # NN distance (inf: none within the last max distance)
    inlier: np.ndarray  # bool, the final inlier correspondences (final_inliers)
    iterations: int
    converged: bool
    history: list = field(default_factory=list)
    max_dist_m: float = float("nan")  # final correspondence distance
    sigma_m: float = float("nan")  # robust sigma (1.4826 MAD) of the final residuals

    @property
    def rmse(self) -> float:
        """Point-to-plane RMSE over the inlier correspondences (see :func:`final_inliers`)."""
        r = self.residual_m[self.inlier]
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    @property
    def inlier_rmse_p2p(self) -> float:
        """Open3D's ``inlier_rmse``: RMSE of the nearest-neighbour (point-to-point)
        distances over the inlier correspondences."""
        d = self.distance_m[self.inlier]
        return float(np.sqrt(np.mean(d**2))) if len(d) else float("nan")


def _robust_sigma(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if len(r) else 0.0


def _icp_level(src, surf, T: Similarity, *, max_dist, min_dist, max_iter, tol, trim,
               with_scale, k_sigma=3.0, history=None):  # fmt: skip
    prev = None
    converged = False
    dmax = float(max_dist)
    it = 0
    inl = np.zeros(len(src), bool)
    for it in range(1, max_iter + 1):  # noqa: B007 - `it` is returned
        P = T.apply(src)
        r, d, idx = point_to_plane(surf, P, dmax)
        ok = np.isfinite(d)
        if ok.sum() < 10:
            logger.warning("icp: only %d correspondences within %.3g m", int(ok.sum()), dmax)
            break
        sig = max(_robust_sigma(r[ok]), 1e-6)
        inl = ok & (np.abs(np.nan_to_num(r, nan=np.inf)) <= max(k_sigma * sig, min_dist / 3))
        if trim < 1.0 and inl.sum() > 20:
            cut = np.quantile(d[inl], trim)
            inl &= d <= cut
        if inl.sum() < 10:
            break
        mean_abs = float(np.mean(np.abs(r[inl])))
        if history is not None:
            history.append({"max_dist": dmax, "n_inliers": int(inl.sum()), "mean_abs": mean_abs,
                            "sigma": sig, "scale": T.s})  # fmt: skip
        if prev is not None and abs(prev - mean_abs) < tol:
            converged = True
            break
        prev = mean_abs
        p, q_n = P[inl], surf.normals_at(idx[inl])
        c = p.mean(axis=0)
        pc = p - c
        rr = r[inl]
        w = np.minimum(1.0, 1.5 * sig / np.maximum(np.abs(rr), 1e-12))  # Huber
        A = np.column_stack([np.einsum("ij,ij->i", q_n, pc), np.cross(pc, q_n), q_n])
        if not with_scale:
            A[:, 0] = 0.0
        sw = np.sqrt(w)[:, None]
        x, *_ = np.linalg.lstsq(A * sw, -rr * sw[:, 0], rcond=None)
        sig_s, omega, dt = float(x[0]), x[1:4], x[4:7]
        dR = Rotation.from_rotvec(omega).as_matrix()
        step = Similarity(1.0 + sig_s, dR, c + dt - (1.0 + sig_s) * dR @ c)
        T = step.compose(T)
        # shrink the correspondence distance towards the residual level
        dmax = max(min_dist, min(dmax, 6.0 * sig + 0.5 * np.linalg.norm(dt)))
    return T, inl, it, converged, dmax


def scaled_icp(
    src: np.ndarray,
    target_xyz: np.ndarray,
    init: Similarity | None = None,
    *,
    voxels: Sequence[float | None] = (1.0, 0.3, None),
    max_dist: float = 3.0,
    min_dist: float | None = None,
    max_iter: int = 60,
    tol: float = 5e-4,
    trim: float = 0.95,
    with_scale: bool = True,
    scale_from_level: int = -1,
    n_starts: int = 1,
    start_rot_deg: float = 10.0,
    start_trans_m: float = 2.0,
    seed: int = 0,
    surfaces: Sequence[TargetSurface] | None = None,
    scale_search: float = 0.0,
    scale_steps: int = 17,
    extra_starts: Sequence[Similarity] = (),
) -> IcpResult:
    """Register ``src`` (N, 3) to the surface sampled by ``target_xyz`` (M, 3).

    Parameters
    ----------
    init : Similarity
        Initial src -> target transform (e.g. from GNSS camera centres).
    voxels : sequence
        Coarse-to-fine target thinning per level (m); ``None`` = full resolution.
    max_dist : float
        Initial correspondence distance (m), ~ 2-3 x the initial misalignment.
    min_dist : float
        Floor of the correspondence distance (default: 5 x the target median spacing).
    tol : float
        Convergence on the change of the mean |point-to-plane residual| (m).
    trim : float
        Keep this quantile of the NN distances among the residual inliers.
    with_scale, scale_from_level : bool, int
        Estimate the scale, from this level on (default: the last level only; coarse levels
        are rigid, as a free scale there can shrink the model into a local minimum).
    n_starts, start_rot_deg, start_trans_m, seed : int, float, float, int
        Multi-start for a poor initial guess (consumer GNSS): the coarse levels are run from
        ``init`` and from ``n_starts - 1`` random perturbations (rotation up to
        ``start_rot_deg`` about the model centroid, shift up to ``start_trans_m``); the start
        with the smallest robust residual (points without a partner count as the
        correspondence distance) goes on to the finer levels; the search stops at the first
        start whose median residual is under a quarter of ``min_dist``.
    extra_starts : sequence of Similarity
        More starts of that search, tried after ``init`` and before the random ones (e.g.
        turns about an axis the initial guess leaves undetermined).
    scale_search, scale_steps : float, int
        With ``with_scale``: before the free-scale refinement, try ``scale_steps`` scales
        spread over ``1 +- scale_search`` times the coarse result (about the model centroid),
        each with a short rigid ICP at full resolution, and keep the one with the smallest
        robust residual. A near-planar face hardly constrains the scale (a scaling about a
        point of a plane maps the plane onto itself); only its relief does, and only at full
        resolution, so a GNSS scale a few per cent off is otherwise kept by the ICP.
    """
    src = np.asarray(src, float)
    T = init if init is not None else Similarity.identity()
    if surfaces is None:
        surfaces = [TargetSurface.build(target_xyz, voxel=v) for v in voxels]
    full = surfaces[-1]
    if min_dist is None:
        dd, _ = full.tree.query(full.xyz[:: max(1, len(full.xyz) // 20000)], k=2)
        min_dist = 5.0 * float(np.median(dd[:, 1]))
    n_lv = len(surfaces)
    first_scaled = scale_from_level % n_lv
    floors = [min_dist if lvl == n_lv - 1 else max(min_dist, 2.0 * (voxels[lvl] or 0))
              for lvl in range(n_lv)]  # fmt: skip

    def run_levels(T, levels, history, max_iter_lv, free_scale=True):
        dmax, total, converged, inl = max_dist, 0, False, np.zeros(len(src), bool)
        for lvl in levels:
            T, inl, it, converged, dmax = _icp_level(
                src, surfaces[lvl], T, max_dist=max(dmax, floors[lvl]), min_dist=floors[lvl],
                max_iter=max_iter_lv, tol=tol, trim=trim,
                with_scale=with_scale and free_scale and lvl >= first_scaled, history=history,
            )  # fmt: skip
            total += it
            logger.debug("icp level %d: %d it, scale %.5f, %d inliers, converged %s",
                         lvl, it, T.s, int(inl.sum()), converged)  # fmt: skip
        return T, inl, total, converged, dmax

    def search_scale(T):
        """The scale of ``1 +- scale_search`` x T's with the best full-resolution fit."""
        if not (scale_search > 0 and with_scale and scale_steps > 1):
            return T, 0
        c0 = T.apply(src).mean(axis=0)
        cap = floors[-1]
        best_score, best_T, n_it = np.inf, T, 0
        for m in np.linspace(1.0 - scale_search, 1.0 + scale_search, scale_steps):
            S = Similarity(float(m), np.eye(3), (1.0 - m) * c0).compose(T)
            S, _, it, _, _ = run_levels(S, [n_lv - 1], None, max(10, max_iter // 4), False)
            n_it += it
            r, _, _ = point_to_plane(full, S.apply(src), cap)
            score = float(np.median(np.where(np.isfinite(r), np.abs(r), cap)))
            if score < best_score:
                best_score, best_T = score, S
        logger.info("icp: scale search +-%.0f %% in %d steps: scale %.5f -> %.5f, median "
                    "residual %.4f m", 100 * scale_search, scale_steps, T.s, best_T.s,
                    best_score)  # fmt: skip
        return best_T, n_it

    history: list = []
    coarse = list(range(n_lv - 1))
    total = 0
    if (n_starts > 1 or extra_starts) and coarse:
        rng = np.random.default_rng(seed)
        c0 = T.apply(src).mean(axis=0)
        starts = [T, *extra_starts]
        for _ in range(n_starts - 1):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            dR = Rotation.from_rotvec(np.radians(start_rot_deg) * rng.uniform() * axis).as_matrix()
            dt = rng.uniform(-1, 1, 3) * start_trans_m
            starts.append(Similarity(1.0, dR, c0 + dt - dR @ c0).compose(T))
        best = (np.inf, T)
        cap = max(floors[coarse[-1]], 1.0)
        for S in starts:
            Ts, _, it, _, _ = run_levels(S, coarse, None, max(10, max_iter // 3))
            total += it
            r, d, _ = point_to_plane(surfaces[coarse[-1]], Ts.apply(src), cap)
            score = float(np.median(np.where(np.isfinite(r), np.abs(r), cap)))
            if score < best[0]:
                best = (score, Ts)
            if best[0] < 0.25 * min_dist:  # clearly inside the basin: stop searching
                break
        T = best[1]
        logger.info("icp: best of %d starts, coarse median residual %.3f m", len(starts),
                    best[0])  # fmt: skip
        T, it = search_scale(T)
        total += it
        T, inl, it, converged, dmax = run_levels(T, coarse + [n_lv - 1], history, max_iter)
    else:
        if scale_search > 0 and with_scale and coarse:
            T, _, it, _, _ = run_levels(T, coarse, None, max(10, max_iter // 3))
            total += it
            T, it = search_scale(T)
            total += it
        T, inl, it, converged, dmax = run_levels(T, list(range(n_lv)), history, max_iter)
    total += it
    logger.info("icp: %d iterations, scale %.5f, %d inliers, converged %s",
                total, T.s, int(inl.sum()), converged)  # fmt: skip
    P = T.apply(src)
    r, d, _ = point_to_plane(full, P, dmax)
    inlier, sig = final_inliers(r)
    r_all, d_all, _ = point_to_plane(full, P)  # residual of every point, no distance cap
    return IcpResult(T, r_all, d_all, inlier, total, converged, history, dmax, sig)


def final_inliers(r: np.ndarray, k_sigma: float = 3.0) -> tuple[np.ndarray, float]:
    """The ICP inlier correspondences of the final transform.

    ``r``: signed point-to-plane residuals (m) of the points whose nearest target point lies
    within the final correspondence distance (NaN elsewhere). Inliers: those with
    ``|r| <= k_sigma * sigma``, sigma = 1.4826 x the MAD of the finite residuals (a
    Gaussian's 3-sigma gate, data-derived; Open3D's inlier set is the correspondences within
    ``max_correspondence_distance``, here additionally trimmed of the SfM outliers on
    occluding edges and vegetation that a correspondence distance alone keeps).
    Returns (inlier mask, sigma).
    """
    ok = np.isfinite(r)
    if not ok.any():
        return ok, float("nan")
    sig = max(_robust_sigma(r[ok]), 1e-9)
    return ok & (np.abs(np.nan_to_num(r, nan=np.inf)) <= k_sigma * sig), sig
