"""Discontinuity sets: density peaks of axial normals on the unit sphere.

Frame: x = East, y = North, z = Up. Normals are axial; every search is done on the
doubled set {n, -n} so that sets of (sub)vertical planes, whose upward normals split
across the horizon, are found as one cluster.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from jointmap.params.orientation import dip_dipdir2normal, orient_upward

__all__ = [
    "SetModel",
    "SetMixture",
    "find_sets",
    "assign_sets",
    "refine_sets",
    "fit_set_mixture",
    "merge_set_mixture",
    "mixture_labels",
    "window_sets",
]

logger = logging.getLogger(__name__)


def _chord(deg: float) -> float:
    return 2.0 * np.sin(np.radians(deg) / 2.0)


def _fibonacci_hemisphere(step_deg: float) -> np.ndarray:
    n_full = int(np.ceil(4.0 * np.pi / np.radians(step_deg) ** 2))
    i = np.arange(n_full) + 0.5
    z = 1.0 - 2.0 * i / n_full
    r = np.sqrt(1.0 - z**2)
    phi = np.pi * (1.0 + 5**0.5) * i
    g = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return g[g[:, 2] >= 0]


def _axial_mean(u: np.ndarray) -> np.ndarray:
    t = u.T @ u
    return np.linalg.eigh(t)[1][:, -1]


@dataclass(frozen=True)
class SetModel:
    """Orientation sets found in a normal field.

    Attributes
    ----------
    means : (S, 3) ndarray
        Unit mean normals, upward, sorted by decreasing support.
    share : (S,) ndarray
        Fraction of the sampled normals within ``assign_max_deg`` of each mean.
    peak_density : (S,) ndarray
        Normals per cone of ``kde_cone_deg`` at the mode, as a fraction of the sample.
    """

    means: np.ndarray
    share: np.ndarray
    peak_density: np.ndarray


def find_sets(
    normals: np.ndarray,
    *,
    kde_cone_deg: float = 4.0,
    peak_separation_deg: float = 12.0,
    min_set_share: float = 0.02,
    assign_max_deg: float = 20.0,
    max_sets: int = 12,
    max_samples: int = 150_000,
    rng: np.random.Generator | int | None = 0,
    weights: np.ndarray | None = None,
    min_peak_share: float | None = None,
    min_set_count: float = 0.0,
) -> SetModel:
    """Find orientation sets as density peaks of axial normals (number found automatically).

    Parameters
    ----------
    normals : (M, 3) ndarray
        Unit normals of planar points (NaN rows are ignored).
    kde_cone_deg : float
        Half-angle of the counting cone (a flat kernel density estimate), degrees.
    peak_separation_deg : float
        A peak must be the densest node within this angle; modes closer than it after the
        mean shift are merged. Sets closer than this are not separated.
    min_set_share : float
        A peak needs at least this fraction of the normals in its cone, and a set at least
        this fraction within ``assign_max_deg`` (shares in [0, 1]).
    assign_max_deg : float
        Radius of the mean-shift window and of the share count, degrees.
    max_sets : int
        At most this many sets (the densest are kept).
    max_samples : int
        Random subsample used for the density (speed).
    rng : Generator or int, optional
        Seed of the subsample.
    weights : (M,) ndarray, optional
        Non-negative weight of each normal (e.g. of each plane's pole: sqrt of its point
        count); densities, shares and the mean shift are then weighted sums. With weights
        no subsample is drawn (meant for plane poles, a few thousand at most).
    min_peak_share : float, optional
        A density peak seeds a set if at least this fraction of the normals lies in its
        cone (default ``min_set_share``). A lower value lets a sparse set whose poles are
        spread wider than the cone (low Fisher K, few planes) seed a mode; whether it
        becomes a set is then decided by its share within ``assign_max_deg``.
    min_set_count : float
        A set also needs at least this (weighted) number of normals within
        ``assign_max_deg`` (e.g. 3 plane poles): a share alone cannot tell a set from one
        or two stray planes when few planes were found.

    Returns
    -------
    SetModel
        Possibly with zero sets.

    Notes
    -----
    As the Discontinuity Set Extractor (Riquelme et al. 2014) this finds poles' density
    peaks instead of running DBSCAN on millions of normals: the density at nodes of a
    Fibonacci grid (step kde_cone_deg / 2) is the count of normals within the cone; local
    maxima above ``min_set_share`` seed an axial mean shift (mean of the normals within
    ``assign_max_deg / 2`` of the mode, principal eigenvector of the orientation tensor),
    iterated to convergence.

    References
    ----------
    .. [1] Riquelme, A. J. et al. (2014). A new approach for semi-automatic rock mass
       joints recognition from 3D point clouds. Comput. Geosci. 68, 38-52.
       :DOI:`10.1016/j.cageo.2014.03.014`
    .. [2] Ester, M. et al. (1996). A density-based algorithm for discovering clusters.
       KDD-96, 226-231.
    """
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"normals must have shape (M, 3), got {n.shape}")
    if not 0 < min_set_share < 1:
        raise ValueError(f"min_set_share must be in (0, 1), got {min_set_share}")
    peak_share = min_set_share if min_peak_share is None else float(min_peak_share)
    if not 0 < peak_share < 1:
        raise ValueError(f"min_peak_share must be in (0, 1), got {min_peak_share}")
    wt = None
    if weights is not None:
        wt = np.asarray(weights, dtype=np.float64).ravel()
        if wt.shape[0] != n.shape[0]:
            raise ValueError(f"weights must have shape ({n.shape[0]},), got {wt.shape}")
    fin = np.isfinite(n).all(axis=1)
    if wt is not None:
        fin &= np.isfinite(wt) & (wt > 0)
        wt = wt[fin]
    n = n[fin]
    empty = SetModel(np.empty((0, 3)), np.empty(0), np.empty(0))
    min_n = 1 if wt is not None else 10
    if len(n) < min_n:
        logger.info("find_sets: %d valid normals, no sets", len(n))
        return empty
    rng = np.random.default_rng(rng)
    if wt is None and len(n) > max_samples:
        n = n[rng.choice(len(n), max_samples, replace=False)]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    m = len(n)
    wt = np.ones(m) if wt is None else wt / wt.sum() * m
    dbl = np.concatenate([n, -n])
    w2 = np.concatenate([wt, wt])
    tree = cKDTree(dbl)
    uniform = bool(np.all(wt == 1.0))

    def wcount(pts: np.ndarray, r: float) -> np.ndarray:
        if uniform:
            return np.asarray(tree.query_ball_point(pts, r, return_length=True), float)
        return np.array([w2[j].sum() for j in tree.query_ball_point(pts, r)])

    grid = _fibonacci_hemisphere(kde_cone_deg / 2.0)
    dens = wcount(grid, _chord(kde_cone_deg)) / m
    # Local maxima over the doubled grid (so the horizon does not cut a neighbourhood).
    gtree = cKDTree(np.concatenate([grid, -grid]))
    dens2 = np.concatenate([dens, dens])
    nb = gtree.query_ball_point(grid, _chord(peak_separation_deg))
    is_peak = np.array([dens[i] >= dens2[j].max() for i, j in enumerate(nb)])
    is_peak &= dens >= peak_share
    cand = np.flatnonzero(is_peak)
    cand = cand[np.argsort(-dens[cand])]
    modes: list[np.ndarray] = []
    ms_r = _chord(assign_max_deg / 2.0)
    for c in cand:
        mode = grid[c]
        for _ in range(30):
            j = tree.query_ball_point(mode, ms_r)
            if len(j) < 3:
                break
            sel = dbl[j] * np.sqrt(w2[j])[:, None]
            new = _axial_mean(sel)
            new = new if new @ mode >= 0 else -new
            moved = np.degrees(np.arccos(np.clip(new @ mode, -1, 1)))
            mode = new
            if moved < 0.01:
                break
        mode = orient_upward(mode)[0]
        if all(
            np.degrees(np.arccos(min(abs(mode @ q), 1.0))) >= peak_separation_deg for q in modes
        ):
            modes.append(mode)
    if not modes:
        logger.info("find_sets: no density peak above %.3f of %d normals", peak_share, m)
        return empty
    means = np.array(modes)
    cos_max = np.cos(np.radians(assign_max_deg))
    lab = _nearest(n, means, cos_max)
    share = np.bincount(lab[lab >= 0], weights=wt[lab >= 0], minlength=len(means)) / m
    pk = wcount(means, _chord(kde_cone_deg)) / m
    count = np.bincount(lab[lab >= 0], weights=wt[lab >= 0], minlength=len(means))
    if weights is not None:
        count = count * (float(np.asarray(weights, float)[fin].sum()) / m)
    # tolerance: joint weights (1 / planes per joint) do not sum exactly to integers
    keep = (share >= min_set_share - 1e-9) & (count >= min_set_count - 1e-9)
    means, share, pk = means[keep], share[keep], pk[keep]
    order = np.argsort(-share)[:max_sets]
    means, share, pk = means[order], share[order], pk[order]
    logger.info(
        "find_sets: %d normals sampled, %d peaks, %d sets (cone %.1f deg, min share %.3f)",
        m,
        len(cand),
        len(means),
        kde_cone_deg,
        min_set_share,
    )
    return SetModel(means, share, pk)


def _nearest(n: np.ndarray, means: np.ndarray, cos_max: float) -> np.ndarray:
    c = np.abs(n @ means.T)
    lab = np.argmax(c, axis=1)
    best = c[np.arange(len(n)), lab]
    return np.where(best >= cos_max, lab, -1).astype(np.int64)


def assign_sets(normals: np.ndarray, means: np.ndarray, *, assign_max_deg: float) -> np.ndarray:
    """Label each normal with its nearest set mean (axial angle), -1 beyond the limit.

    Parameters
    ----------
    normals : (M, 3) ndarray
        Unit normals; NaN rows get -1.
    means : (S, 3) ndarray
        Set mean normals.
    assign_max_deg : float
        Largest accepted angle between a normal and its set's mean, degrees.

    Returns
    -------
    (M,) int16 ndarray
    """
    n = np.asarray(normals, dtype=np.float64)
    out = np.full(len(n), -1, dtype=np.int16)
    if len(means) == 0 or len(n) == 0:
        return out
    fin = np.isfinite(n).all(axis=1)
    out[fin] = _nearest(n[fin], np.asarray(means, float), np.cos(np.radians(assign_max_deg)))
    return out


def refine_sets(
    normals: np.ndarray,
    means: np.ndarray,
    *,
    assign_max_deg: float,
    weights: np.ndarray | None = None,
    max_iter: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Assign normals to sets, moving each set mean to the weighted axial mean of its
    members and reassigning until the labels settle (spherical k-means started from the
    density modes, Dhillon & Modha 2001).

    A density mode sits where the poles are densest, which for a set of low Fisher K
    (or one cut by the horizon) can lie well off the set's mean, so that members on the
    far side fall outside ``assign_max_deg``; the set statistics are Fisher means of the
    members, so the assignment is made consistent with them.

    Parameters
    ----------
    normals : (M, 3) ndarray
        Unit normals; NaN rows get -1.
    means : (S, 3) ndarray
        Initial set means (e.g. :attr:`SetModel.means`).
    assign_max_deg : float
    weights : (M,) ndarray, optional
        Weight of each normal in the means.
    max_iter : int

    Returns
    -------
    labels : (M,) int16 ndarray
        Set per normal, -1 none.
    means : (S, 3) ndarray
        Refined unit means, upward (a set left without members keeps its mean).
    """
    n = np.asarray(normals, dtype=np.float64)
    means = np.array(means, dtype=np.float64, copy=True).reshape(-1, 3)
    lab = assign_sets(n, means, assign_max_deg=assign_max_deg)
    if len(means) == 0 or len(n) == 0:
        return lab, means
    wt = np.ones(len(n)) if weights is None else np.asarray(weights, dtype=np.float64)
    for _ in range(max_iter):
        for k in range(len(means)):
            sel = lab == k
            if not sel.any():
                continue
            new = _axial_mean(n[sel] * np.sqrt(wt[sel])[:, None])
            means[k] = orient_upward(new if new @ means[k] >= 0 else -new)[0]
        new_lab = assign_sets(n, means, assign_max_deg=assign_max_deg)
        if np.array_equal(new_lab, lab):
            break
        lab = new_lab
    return lab, means


# ------------------------------------------------------------------ Fisher mixture


@dataclass(frozen=True)
class SetMixture:
    """Mixture of axial Fisher distributions (one per set) and a uniform background.

    Attributes
    ----------
    means : (S, 3) ndarray
        Unit mean normals, upward.
    kappa : (S,) ndarray
        Fisher concentration of each set (its own, estimated from its members).
    weight : (S,) ndarray
        Mixing proportion of each set.
    background : float
        Mixing proportion of the uniform background (random joints).
    loglik : float
        Weighted log-likelihood of the normals.
    n_eff : float
        Sum of the normals' weights (sample size of the information criterion).
    """

    means: np.ndarray
    kappa: np.ndarray
    weight: np.ndarray
    background: float
    loglik: float
    n_eff: float

    @property
    def bic(self) -> float:
        """Bayesian information criterion, -2 log L + p ln n; p = 4 per set (direction 2,
        kappa, proportion), the background proportion included."""
        return -2.0 * self.loglik + 4.0 * len(self.means) * np.log(max(self.n_eff, 2.0))


_LOG_UNIFORM = -np.log(2.0 * np.pi)  # uniform axial density on the hemisphere


def _log_axial_fisher(c: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Log density (per steradian of the hemisphere) of the axial Fisher distribution at
    |cos| = c from the mean: K / (4 pi sinh K) (exp(K c) + exp(-K c)), in a stable form."""
    k = np.asarray(k, float)
    return (
        np.log(k)
        + _LOG_UNIFORM
        - np.log1p(-np.exp(-2.0 * k))
        + k * (c - 1.0)
        + np.log1p(np.exp(-2.0 * k * c))
    )


def _kappa_from_rbar(rbar: float, kappa_min: float, kappa_max: float) -> float:
    """Maximum-likelihood Fisher kappa from the mean resultant length R: the root of
    coth K - 1 / K = R (Banerjee et al. 2005 start, Newton steps), clipped."""
    rbar = min(max(rbar, 0.0), 1.0 - 1e-12)
    k = rbar * (3.0 - rbar**2) / (1.0 - rbar**2)
    for _ in range(4):
        if not 1e-3 < k < 50.0:
            break
        f = 1.0 / np.tanh(k) - 1.0 / k - rbar
        k = max(k - f / (1.0 / k**2 - 1.0 / np.sinh(k) ** 2), 1e-3)
    return float(np.clip(k, kappa_min, kappa_max))


def _mixture_logp(n, means, kappa, weight, background):
    c = np.abs(n @ means.T)
    with np.errstate(divide="ignore"):
        lp = _log_axial_fisher(c, kappa[None, :]) + np.log(weight)[None, :]
        lb = np.full((len(n), 1), _LOG_UNIFORM + np.log(background))
    return np.concatenate([lp, lb], axis=1)


def fit_set_mixture(
    normals: np.ndarray,
    means: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    kappa_min: float = 2.0,
    kappa_max: float = 400.0,
    background_min: float = 0.01,
    background_max: float = 1.0,
    max_iter: int = 300,
    tol: float = 1e-9,
) -> SetMixture:
    """Expectation-maximisation of a mixture of axial Fisher distributions, each set with
    its own mean and concentration, plus a uniform background of random joints.

    Parameters
    ----------
    normals : (M, 3) ndarray
        Unit normals (no NaN).
    means : (S, 3) ndarray
        Initial set means (e.g. density modes).
    weights : (M,) ndarray, optional
        Weight of each normal (e.g. 1 / planes of its joint); the log-likelihood and the
        sample size ``n_eff`` are weighted sums.
    kappa_min, kappa_max : float
        Bounds of each set's kappa; ``kappa_max`` is the concentration of the planes'
        orientation error (a set cannot be known tighter than its poles are measured),
        and keeps a set of two or three near-identical poles from a degenerate likelihood.
    background_min, background_max : float
        Bounds of the background proportion: the floor gives random joints far from every
        set somewhere to go; the cap keeps the background from swallowing a sparse, broad
        set (random joints are a minority of the discontinuities).

    Returns
    -------
    SetMixture
    """
    n = np.asarray(normals, float)
    means = np.array(means, float, copy=True).reshape(-1, 3)
    w = np.ones(len(n)) if weights is None else np.asarray(weights, float)
    n_eff = float(w.sum())
    s = len(means)
    kappa = np.full(s, 20.0)
    weight = np.full(s, (1.0 - 0.05) / max(s, 1))
    bg = 0.05 if s else 1.0
    ll_old = -np.inf
    for _ in range(max_iter):
        lp = _mixture_logp(n, means, kappa, weight, bg)
        mx = lp.max(axis=1, keepdims=True)
        lse = mx[:, 0] + np.log(np.exp(lp - mx).sum(axis=1))
        ll = float((w * lse).sum())
        r = np.exp(lp - lse[:, None]) * w[:, None]
        tot = r.sum(axis=0)
        for k in range(s):
            if tot[k] <= 1e-9:
                continue
            new = _axial_mean(n * np.sqrt(r[:, k])[:, None])
            sgn = np.sign(n @ new)
            sgn[sgn == 0] = 1.0
            res = (r[:, k, None] * sgn[:, None] * n).sum(axis=0)
            rl = float(np.linalg.norm(res))
            means[k] = orient_upward(res / rl if rl > 0 else new)[0]
            kappa[k] = _kappa_from_rbar(rl / tot[k], kappa_min, kappa_max)
        prop = tot / max(n_eff, 1e-12)
        bg = min(max(float(prop[-1]), background_min), background_max)
        weight = np.maximum(prop[:-1], 1e-12)
        weight = weight / weight.sum() * (1.0 - bg) if s else weight
        if ll - ll_old < tol * max(abs(ll), 1.0):
            break
        ll_old = ll
    lp = _mixture_logp(n, means, kappa, weight, bg)
    mx = lp.max(axis=1, keepdims=True)
    ll = float((w * (mx[:, 0] + np.log(np.exp(lp - mx).sum(axis=1)))).sum())
    return SetMixture(means, kappa, weight, bg, ll, n_eff)


def merge_set_mixture(
    normals: np.ndarray,
    means: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    **fit_kw,
) -> SetMixture:
    """Fit the mixture (:func:`fit_set_mixture`) from candidate set means and merge, one
    pair at a time, the two sets whose union one Fisher distribution explains best, while
    that lowers the Bayesian information criterion (Schwarz 1978).

    Density modes over-split a set of low kappa (its poles are spread wider than the
    counting cone and form several peaks); each set has its own kappa, so the spread of a
    broad set is judged against its own members, not against a tight set elsewhere on
    the sphere.
    """
    n = np.asarray(normals, float)
    mix = fit_set_mixture(n, means, weights=weights, **fit_kw)
    while len(mix.means) > 1:
        best = None
        m = mix.means
        for a in range(len(m)):
            for b in range(a + 1, len(m)):
                wa, wb = mix.weight[a], mix.weight[b]
                ma = m[a] if m[a] @ m[b] >= 0 else -m[a]
                mm = wa * ma + wb * m[b]
                mm = orient_upward(mm / np.linalg.norm(mm))[0]
                init = np.concatenate([np.delete(m, [a, b], axis=0), mm[None]])
                cand = fit_set_mixture(n, init, weights=weights, **fit_kw)
                if best is None or cand.bic < best.bic:
                    best = cand
        if best is None or best.bic >= mix.bic:
            break
        mix = best
    return mix


def mixture_labels(
    normals: np.ndarray, mix: SetMixture, *, min_radius_deg: float = 0.0
) -> np.ndarray:
    """Most probable set of each normal under the mixture, -1 where the background (a
    random joint) is more probable than every set, unless the normal lies within
    ``min_radius_deg`` of that set's mean; NaN rows get -1.

    Returns
    -------
    (M,) int16 ndarray
    """
    n = np.asarray(normals, float)
    out = np.full(len(n), -1, np.int16)
    fin = np.isfinite(n).all(axis=1)
    if len(mix.means) == 0 or not fin.any():
        return out
    lp = _mixture_logp(n[fin], mix.means, mix.kappa, mix.weight, mix.background)
    s = len(mix.means)
    best = np.argmax(lp[:, :s], axis=1)
    near = np.abs(n[fin] @ mix.means.T)[np.arange(len(best)), best] >= np.cos(
        np.radians(min_radius_deg)
    )
    keep = (lp[np.arange(len(best)), best] >= lp[:, s]) | near
    out[fin] = np.where(keep, best, -1)
    return out


def window_sets(normals: np.ndarray, windows) -> np.ndarray:
    """Sets from user-drawn windows, as on a field stereonet (Dips' set windows): each
    plane joins the window whose centre lies nearest its pole (axial angle), where that
    angle is within the window's cone; planes in no window are unset.

    Parameters
    ----------
    normals : (P, 3) ndarray
        Plane normals (any sign; NaN rows are unset).
    windows : sequence of (dip_deg, dip_direction_deg, cone_deg)
        Window centres as plane orientations, and their half-angles; set ``i`` is window
        ``i``.

    Returns
    -------
    (P,) int64 ndarray
        Window index per plane, -1 none.
    """
    n = np.asarray(normals, float).reshape(-1, 3)
    out = np.full(len(n), -1, np.int64)
    w = np.asarray(windows, float).reshape(-1, 3)
    if not len(w) or not len(n):
        return out
    centres = dip_dipdir2normal(w[:, 0], w[:, 1]).reshape(-1, 3)
    fin = np.isfinite(n).all(axis=1)
    u = n[fin] / np.linalg.norm(n[fin], axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.abs(u @ centres.T), 0.0, 1.0)))
    best = np.argmin(ang, axis=1)
    inside = ang[np.arange(len(best)), best] <= w[best, 2]
    out[fin] = np.where(inside, best, -1)
    return out
