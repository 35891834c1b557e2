"""Normal agreement that adapts to a plane's own normal scatter
(``SegmentConfig.plane_normal_scatter_factor``, ``jointmap.segment.pipeline._extract_plane``).

The working normals of one plane, (tx, ty, 1) normalised with slopes tx, ty Gaussian of
standard deviation s (radians), make angles a with the plane normal whose tangent follows a
Rayleigh law: P(a < A) = 1 - exp(-tan(A)^2 / (2 s^2)), median atan(s sqrt(2 ln 2)). These
tests check the share of a plane's points that its fit keeps against that law."""

from __future__ import annotations

import numpy as np
import pytest

from jointmap.segment.pipeline import SegmentConfig, _extract_plane


def _noisy_plane(tilt_sigma_deg: float, n: int = 4000, seed: int = 0):
    """Points on z = 0 (1 mm noise) whose normals are tilted by the given Gaussian."""
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.normal(0, 0.001, n)])
    t = np.radians(tilt_sigma_deg) * rng.normal(size=(n, 2))
    nrm = np.column_stack([t, np.ones(n)])
    return xyz, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _kept_share(xyz, nrm, cfg):
    got = _extract_plane(
        xyz,
        nrm,
        np.arange(len(xyz)),
        thr=0.004,
        band_max=0.02,
        cos_agree=np.cos(np.radians(cfg.plane_normal_max_deg)),
        cfg=cfg,
        rng=np.random.default_rng(1),
    )
    assert got is not None
    return len(got[3]) / len(xyz)


def _rayleigh_cdf(angle_deg, sigma_deg):
    return 1.0 - np.exp(-(np.tan(np.radians(angle_deg)) ** 2) / (2.0 * np.radians(sigma_deg) ** 2))


def _median_deg(sigma_deg):
    return float(np.degrees(np.arctan(np.radians(sigma_deg) * np.sqrt(2.0 * np.log(2.0)))))


def test_scattered_normals_widen_the_agreement():
    # s = 7 deg: median angle 8.2 deg; a fixed 10 deg keeps 64 % of the plane, the widened
    # 2.6 x 8.2 = 21.4 deg keeps 99 %
    xyz, nrm = _noisy_plane(7.0)
    fixed = _kept_share(xyz, nrm, SegmentConfig(plane_normal_scatter_factor=0.0))
    assert fixed == pytest.approx(_rayleigh_cdf(10.0, 7.0), abs=0.03)
    wide = _kept_share(xyz, nrm, SegmentConfig())
    assert wide == pytest.approx(_rayleigh_cdf(2.6 * _median_deg(7.0), 7.0), abs=0.02)
    assert wide > 0.97


def test_the_cap_bounds_the_widening():
    # s = 15 deg: 2.6 x median (17.1 deg) = 45 deg, capped at 25 deg
    xyz, nrm = _noisy_plane(15.0)
    share = _kept_share(xyz, nrm, SegmentConfig())
    assert share == pytest.approx(_rayleigh_cdf(25.0, 15.0), abs=0.03)


def test_a_clean_plane_keeps_the_fixed_angle():
    # s = 2 deg: 2.6 x 2.35 = 6.1 deg < 10 deg, so the fit is the one of the fixed angle
    assert 2.6 * _median_deg(2.0) < 10.0
    xyz, nrm = _noisy_plane(2.0)
    a = _kept_share(xyz, nrm, SegmentConfig(plane_normal_scatter_factor=0.0))
    b = _kept_share(xyz, nrm, SegmentConfig())
    assert a == b == pytest.approx(1.0, abs=1e-3)


def test_a_second_surface_in_the_band_is_not_taken_for_scatter():
    # half the normals sharp (0.3 deg), half leaning 11 deg to either side (a groove's two
    # flanks): median ~11 deg, but quartile ratio ~0.03, not a Rayleigh scatter; the fixed
    # 10 deg stays and keeps only the sharp half
    xyz, nrm = _noisy_plane(0.3)
    half = np.arange(len(xyz)) % 2 == 1
    side = np.where(np.arange(len(xyz)) % 4 == 1, 1.0, -1.0)
    t = np.tan(np.radians(11.0)) * side[half]
    nrm[half] = np.column_stack([t, np.zeros(half.sum()), np.ones(half.sum())])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    share = _kept_share(xyz, nrm, SegmentConfig())
    assert share == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"plane_normal_scatter_factor": -1.0}, "plane_normal_scatter_factor"),
        ({"plane_normal_adaptive_max_deg": 0.0}, "plane_normal_adaptive_max_deg"),
        ({"plane_normal_adaptive_max_deg": 95.0}, "plane_normal_adaptive_max_deg"),
    ],
)
def test_bad_values_are_rejected(kw, field):
    with pytest.raises(ValueError, match=field):
        SegmentConfig(**kw)
