"""Joint roughness: Z2, JRC (Tse & Cruden 1979) and self-affine spectral roughness fields.

Tse, R. & Cruden, D. M. (1979). Estimating joint roughness coefficients. Int. J. Rock
Mech. Min. Sci. 16, 303-307: JRC = 32.2 + 32.47 log10(Z2), with Z2 the root mean square
of the first derivative of a profile digitised at 1.27 mm (0.05 in) intervals.
"""

from __future__ import annotations

import numpy as np

#: Sampling interval (m) of the profiles Tse & Cruden (1979) calibrated their formula on.
Z2_SAMPLE_INTERVAL_M = 1.27e-3
#: Profile length (m): Barton's standard profiles are 10 cm long.
PROFILE_LENGTH_M = 0.10
#: Number of roughness sinusoids per joint plane and their wavelength band (m).
N_ROUGH = 10
ROUGH_WAVELENGTH_M = (2.5e-3, 40e-3)
HURST = 0.7


def z2(z: np.ndarray, dx: float = Z2_SAMPLE_INTERVAL_M, *, detrend: bool = True) -> float:
    """Z2 = sqrt(mean(((z[i+1] - z[i]) / dx)^2)) of profile(s) ``z`` sampled at ``dx`` (m).

    ``z`` may be 1-D or 2-D (one profile per row; Z2 pools all rows). With ``detrend`` a
    least-squares line is removed from each profile first (so a tilted profile of a
    rough plane is scored for its roughness, not its inclination).
    """
    z = np.atleast_2d(np.asarray(z, dtype=float))
    if detrend and z.shape[1] >= 2:
        x = np.arange(z.shape[1], dtype=float)
        x -= x.mean()
        slope = (z * x).sum(axis=1, keepdims=True) / (x * x).sum()
        z = z - slope * x - z.mean(axis=1, keepdims=True)
    dz = np.diff(z, axis=1) / dx
    dz = dz[np.isfinite(dz)]
    return float(np.sqrt(np.mean(dz * dz))) if dz.size else float("nan")


def jrc_from_z2(z2_value) -> np.ndarray:
    """JRC = 32.2 + 32.47 log10(Z2) (Tse & Cruden 1979), clipped to [0, 20]."""
    z = np.asarray(z2_value, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        j = 32.2 + 32.47 * np.log10(z)
    return np.clip(j, 0.0, 20.0)


def z2_from_jrc(jrc) -> np.ndarray:
    """Inverse of :func:`jrc_from_z2`: Z2 = 10 ** ((JRC - 32.2) / 32.47)."""
    return 10.0 ** ((np.asarray(jrc, dtype=float) - 32.2) / 32.47)


def spectral_roughness(
    rng: np.random.Generator, target_z2: float, profile_dir: np.ndarray
) -> np.ndarray:
    """Self-affine roughness of a joint wall as ``N_ROUGH`` plane waves.

    Returns ``(N_ROUGH, 4)`` rows ``(k1, k2, amplitude_m, phase)``: the normal
    displacement is ``sum(a * cos(k1 p1 + k2 p2 + phase))`` for in-plane coordinates
    ``(p1, p2)`` (m). Amplitudes follow a ~lambda^H power law (H = 0.7) and are scaled so the
    expected finite-difference Z2 along unit in-plane direction ``profile_dir`` (2,)
    (the dip direction), at the Tse & Cruden interval, equals ``target_z2``.
    """
    lam = np.geomspace(*ROUGH_WAVELENGTH_M, N_ROUGH) * np.exp(rng.uniform(-0.15, 0.15, N_ROUGH))
    theta = rng.uniform(0.0, np.pi, N_ROUGH)
    k = 2.0 * np.pi / lam
    k1, k2 = k * np.cos(theta), k * np.sin(theta)
    amp = lam**HURST * rng.uniform(0.6, 1.4, N_ROUGH)
    phase = rng.uniform(0.0, 2.0 * np.pi, N_ROUGH)
    kap = k1 * profile_dir[0] + k2 * profile_dir[1]
    dx = Z2_SAMPLE_INTERVAL_M
    fd = 2.0 * np.abs(np.sin(kap * dx / 2.0)) / dx  # finite-difference gain of each wave
    z2_now = np.sqrt(np.sum((amp * fd) ** 2) / 2.0)
    amp *= target_z2 / max(z2_now, 1e-12)
    return np.stack([k1, k2, amp, phase], axis=1)
