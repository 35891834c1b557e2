"""Roughness: RMS residual, Z2 of profiles in the dip direction, JRC (Tse & Cruden 1979).

Profiles run down-dip in the plane (u axis of :func:`jointmap.params.trace.plane_frame`);
heights are signed residuals along the plane normal, metres.
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["z2_profile", "jrc_from_z2", "z2_from_jrc", "plane_z2", "local_rms_m"]

logger = logging.getLogger(__name__)


def z2_profile(z_m: np.ndarray, *, dx_m: float) -> float:
    """Root-mean-square first derivative Z2 of a regularly sampled profile.

    Parameters
    ----------
    z_m : (L,) ndarray
        Heights at spacing ``dx_m``, metres (NaN gaps break the profile).
    dx_m : float
        Sampling interval, metres.

    Returns
    -------
    float
        Z2 = sqrt( 1/(L-1) sum_i ((z_{i+1} - z_i) / dx)^2 )   (Myers 1962, eq. 1),
        dimensionless; NaN when fewer than two valid consecutive samples.

    Notes
    -----
    For z = A sin(2 pi x / lambda) sampled over whole periods, Z2 = sqrt(2) (2A / dx)
    sin(pi dx / lambda) / 2 -> 2 pi A / (lambda sqrt 2) as dx -> 0.
    """
    if not dx_m > 0:
        raise ValueError(f"dx_m must be > 0, got {dx_m}")
    dz = np.diff(np.asarray(z_m, dtype=np.float64)) / dx_m
    dz = dz[np.isfinite(dz)]
    return float(np.sqrt(np.mean(dz**2))) if len(dz) else float("nan")


def jrc_from_z2(z2: np.ndarray) -> np.ndarray:
    """JRC from Z2 by Tse & Cruden (1979): JRC = 32.2 + 32.47 log10(Z2).

    Parameters
    ----------
    z2 : float or array_like
        Z2 (dimensionless), >= 0.

    Returns
    -------
    ndarray
        JRC, clipped to Barton's range [0, 20]; NaN for Z2 < 0 or NaN.

    References
    ----------
    .. [1] Tse, R., Cruden, D. M. (1979). Estimating joint roughness coefficients.
       Int. J. Rock Mech. Min. Sci. 16, 303-307. :DOI:`10.1016/0148-9062(79)90241-9`
    """
    z = np.atleast_1d(np.asarray(z2, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        j = 32.2 + 32.47 * np.log10(z)
    j = np.where(z >= 0, np.clip(j, 0.0, 20.0), np.nan)  # Z2 = 0 (smooth) -> JRC 0
    return j


def z2_from_jrc(jrc: np.ndarray) -> np.ndarray:
    """Inverse of :func:`jrc_from_z2` (no clipping): Z2 = 10^((JRC - 32.2) / 32.47)."""
    return 10.0 ** ((np.asarray(jrc, dtype=np.float64) - 32.2) / 32.47)


def plane_z2(
    uv_m: np.ndarray,
    w_m: np.ndarray,
    *,
    dx_m: float,
    window_m: float = 0.1,
    strip_m: float | None = None,
    min_per_bin: int = 1,
    min_snr: float = 1.5,
) -> float:
    """Z2 of a plane's surface from down-dip profiles, noise corrected.

    Parameters
    ----------
    uv_m : (N, 2) ndarray
        In-plane coordinates, u down-dip, metres.
    w_m : (N,) ndarray
        Signed residuals to the plane, metres.
    dx_m : float
        Profile sampling interval (bin length along u), metres.
    window_m : float
        Profiles are cut into windows of this length (Barton's 100 mm profiles); each
        window's linear trend is removed, so waviness longer than the window does not
        count as roughness.
    strip_m : float, optional
        Width of each profile strip across strike; default ``dx_m``.
    min_per_bin : int
        Bins with fewer points are gaps.
    min_snr : float
        Roughness must be resolved above the noise: where the squared height differences,
        pooled over all windows, are less than ``min_snr`` x the noise correction
        subtracted from them, the profile step sees mostly scanner noise (or too few points
        per bin) and the result is NaN, not a noise-dominated Z2 (0 disables the test).

    Returns
    -------
    float
        Median over windows of the noise-corrected Z2; NaN if no window has >= 5 samples
        or the signal fails the ``min_snr`` test.

    Notes
    -----
    Heights are bin means; the variance of a bin mean, s_b^2 / n_b (within-bin variance
    over the count), biases E[dz^2] by s_b,i^2/n_i + s_b,i+1^2/n_{i+1}, which is
    subtracted before the square root: Z2^2 = mean(dz^2 - var_i - var_{i+1}) / dx^2.
    """
    uv = np.asarray(uv_m, dtype=np.float64)
    w = np.asarray(w_m, dtype=np.float64)
    strip = dx_m if strip_m is None else strip_m
    if len(uv) < 10:
        return float("nan")
    nb_win = max(int(round(window_m / dx_m)), 5)
    iu = np.floor((uv[:, 0] - uv[:, 0].min()) / dx_m).astype(np.int64)
    iv = np.floor((uv[:, 1] - uv[:, 1].min()) / strip).astype(np.int64)
    nu = int(iu.max()) + 1
    nv = int(iv.max()) + 1
    key = iv * nu + iu
    size = nu * nv
    if size > 50_000_000:
        logger.warning("plane_z2: %d bins, too many; roughness not computed", size)
        return float("nan")
    cnt = np.bincount(key, minlength=size).astype(np.float64)
    s1 = np.bincount(key, w, minlength=size)
    s2 = np.bincount(key, w * w, minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt
        var = np.where(cnt > 1, (s2 - cnt * mean**2) / (cnt - 1), np.nan)
        var_mean = var / cnt
    valid = cnt >= max(min_per_bin, 1)
    # Bins with one point: borrow the median within-bin variance.
    vm_med = np.nanmedian(var[cnt > 1]) if np.any(cnt > 1) else 0.0
    var_mean = np.where(np.isfinite(var_mean), var_mean, vm_med / np.maximum(cnt, 1))
    mean = np.where(valid, mean, np.nan).reshape(nv, nu)
    var_mean = var_mean.reshape(nv, nu)
    nwin = nu // nb_win
    if nwin == 0:
        return float("nan")
    zz = mean[:, : nwin * nb_win].reshape(nv, nwin, nb_win)
    vv = var_mean[:, : nwin * nb_win].reshape(nv, nwin, nb_win)
    x = np.arange(nb_win, dtype=np.float64)
    ok = np.isfinite(zz)
    nok = ok.sum(axis=2)
    good = nok >= max(4, int(np.ceil(0.6 * nb_win)))
    if not good.any():
        return float("nan")
    z = zz[good]
    v = vv[good]
    o = ok[good]
    # linear detrend per window (least squares over valid samples)
    xm = np.where(o, x, 0.0)
    zm = np.where(o, z, 0.0)
    n = o.sum(axis=1)
    sx, sz = xm.sum(1), zm.sum(1)
    sxx, sxz = (xm * xm).sum(1), (xm * zm).sum(1)
    den = n * sxx - sx**2
    slope = np.where(den > 0, (n * sxz - sx * sz) / np.where(den > 0, den, 1), 0.0)
    icpt = (sz - slope * sx) / n
    r = z - (icpt[:, None] + slope[:, None] * x[None, :])
    dz = np.diff(r, axis=1)
    dv = v[:, 1:] + v[:, :-1]
    dok = np.isfinite(dz)
    sig = np.where(dok, dz**2, 0.0).sum(1)  # squared differences per window
    cor = np.where(dok, dv, 0.0).sum(1)  # their noise correction
    cntd = dok.sum(1)
    keep = cntd >= 3
    if not keep.any():
        return float("nan")
    raw, noise = sig[keep].sum(), cor[keep].sum()
    if not raw > min_snr * noise:
        logger.debug("plane_z2: signal %.3g below %.1f x noise %.3g: NaN", raw, min_snr, noise)
        return float("nan")
    z2sq = np.clip((sig - cor)[keep] / cntd[keep], 0.0, None) / dx_m**2
    return float(np.sqrt(np.median(z2sq)))


def local_rms_m(uv_m: np.ndarray, w_m: np.ndarray, *, window_m: float = 0.1) -> float:
    """RMS residual about local planes fitted in square windows (waviness removed).

    Parameters
    ----------
    uv_m : (N, 2) ndarray
        In-plane coordinates, metres.
    w_m : (N,) ndarray
        Residuals to the plane, metres.
    window_m : float
        Window edge; undulations longer than this are waviness, not roughness.

    Returns
    -------
    float
        sqrt(sum r^2 / (N_used - 3 C)) over windows with >= 6 points, where r are residuals
        to each window's least-squares plane w = a + b u + c v and C the window count;
        NaN if no window qualifies.
    """
    uv = np.asarray(uv_m, dtype=np.float64)
    w = np.asarray(w_m, dtype=np.float64)
    if len(uv) < 6:
        return float("nan")
    ij = np.floor((uv - uv.min(axis=0)) / window_m).astype(np.int64)
    _, cell, cnt = np.unique(
        ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1], return_inverse=True, return_counts=True
    )
    cell = cell.ravel()
    c = len(cnt)
    lu = uv - np.stack([np.bincount(cell, uv[:, a], c) / cnt for a in range(2)], 1)[cell]
    a = np.stack([np.ones(len(w)), lu[:, 0], lu[:, 1]], axis=1)
    ata = np.zeros((c, 3, 3))
    atb = np.zeros((c, 3))
    for i in range(3):
        atb[:, i] = np.bincount(cell, a[:, i] * w, c)
        for j in range(3):
            ata[:, i, j] = np.bincount(cell, a[:, i] * a[:, j], c)
    good = cnt >= 6
    if not good.any():
        return float("nan")
    ata[~good] = np.eye(3)
    atb[~good] = 0.0
    coef = np.linalg.solve(ata + 1e-12 * np.eye(3), atb[:, :, None])[:, :, 0]
    r = w - np.sum(a * coef[cell], axis=1)
    use = good[cell]
    dof = use.sum() - 3 * good.sum()
    if dof <= 0:
        return float("nan")
    return float(np.sqrt(np.sum(r[use] ** 2) / dof))
