"""Broken rock that is smooth between neighbours and planar on the whole, but bumpy at the
scale of a few working spacings, is no plane (``SegmentConfig.plane_max_local_relief_ratio``,
``jointmap.segment.planes.local_relief_m``)."""

import numpy as np
import pytest
from test_rough_planes import UTM, _largest_share, _patch

from jointmap.segment.pipeline import SegmentConfig, segment_cloud
from jointmap.segment.planes import local_relief_m


def _bumps(rng, origin, v, *, a, lam, sigma=0.002, n=100, sp=0.03):
    """A 3 x 3 m patch with ``sigma`` noise and two crossing sine bumps of amplitude ``a``
    and wavelength ``lam`` (and 1.13 ``lam``) along its in-plane axes."""
    p = _patch(rng, origin, v, sigma=sigma, n=n, sp=sp)
    u = np.array([1.0, 0.0, 0.0])
    v = np.asarray(v, float) / np.linalg.norm(v)
    q = p - np.asarray(origin, float)
    s, t = q @ u, q @ v
    h = a * (np.sin(2 * np.pi * s / lam) + np.sin(2 * np.pi * t / (1.13 * lam) + 1.0))
    return p + h[:, None] * np.cross(u, v)


def test_local_relief_of_noise_bumps_and_waviness():
    rng = np.random.default_rng(4)
    sigma = 0.002
    flat = _patch(rng, [0, 0, 0], [0, 1, 0], sigma=sigma, n=120)
    # one sine of wavelength 0.2 m along x, amplitude 1 cm: windows of 0.4 m hold two whole
    # periods, their local planes remove ~nothing, so the RMS is a / sqrt(2) (+ noise)
    x = flat[:, 0]
    bumpy = flat + np.outer(0.01 * np.sin(2 * np.pi * x / 0.2), [0, 0, 1.0])
    # waviness: 3 cm amplitude over 8 m: within 0.4 m a window's plane follows it
    wavy = flat + np.outer(0.03 * np.sin(2 * np.pi * x / 8.0), [0, 0, 1.0])
    xyz = np.concatenate([flat, bumpy + [5, 0, 0], wavy + [10, 0, 0], flat[:5] + [15, 0, 0]])
    lab = np.repeat([0, 1, 2, 3], [len(flat), len(flat), len(flat), 5])
    lr = local_relief_m(xyz, lab, np.array([0, 1, 2, 3]), window_m=0.4)
    assert lr[0] == pytest.approx(sigma, rel=0.05)  # unbiased: residual dof N - 3 windows
    assert lr[1] == pytest.approx(np.hypot(0.01 / np.sqrt(2), sigma), rel=0.05)
    assert lr[2] == pytest.approx(sigma, rel=0.1)
    assert np.isnan(lr[3])  # fewer than 6 points
    # labels not asked for are NaN; n_labels covers labels that hold no point (any more)
    one = local_relief_m(xyz, lab, np.array([1]), window_m=0.4, n_labels=6)
    assert one.shape == (6,) and np.isnan(one[[0, 2, 3, 4, 5]]).all()
    assert one[1] == pytest.approx(lr[1])


def test_bumpy_rock_patch_is_dropped_and_joints_kept():
    # three joints (2 mm noise) and a patch of bumps of 8 mm over 0.3 m, gentle enough for
    # its local normals to agree with its plane: one plane without the test
    rng = np.random.default_rng(5)
    specs = [([0, 0, 0], [0, 0.94, 0.34]), ([4, 0, 0], [0, 0.5, 0.866]), ([8, 0, 0], [0, 0.8, 0.6])]
    pts = [_patch(rng, o, v, sigma=0.002) for o, v in specs]
    pts.append(_bumps(rng, [12, 0, 0], [0, 0.7, 0.71], a=0.008, lam=0.3))
    truth = np.repeat(np.arange(4), [len(p) for p in pts])
    xyz = np.concatenate(pts) + UTM
    off = segment_cloud(xyz, config=SegmentConfig(plane_max_local_relief_ratio=0))
    assert _largest_share(off.plane_id, truth, 3) > 0.95
    r = segment_cloud(xyz)
    for i in (0, 1, 2):
        assert _largest_share(r.plane_id, truth, i) > 0.95
    assert (r.plane_id[truth == 3] == -1).all()
    assert r.flags["n_bumpy_planes"] == 1
    # the reference is the joints' local relief: their noise
    assert r.flags["plane_local_relief_m"] == pytest.approx(0.002, rel=0.1)


def test_local_relief_config_is_validated():
    with pytest.raises(Exception, match="plane_max_local_relief_ratio"):
        SegmentConfig(plane_max_local_relief_ratio=-1)
    with pytest.raises(Exception, match="local_relief_window_spacings"):
        SegmentConfig(local_relief_window_spacings=0)
