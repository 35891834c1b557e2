"""Joints for the normal set spacing: exposures of one wavy joint count once."""

import numpy as np
import pytest

from jointmap.params.spacing import JOINT_WAVINESS_DEG, joint_groups, normal_set_spacing


def _tilted_pair(half_angle_deg: float):
    """Two exposures of one bent horizontal joint, 12 m apart: centroids (-6, 0, 0) and
    (6, 0, 0), normals tilted by -/+ ``half_angle_deg`` about y (the tangents of a surface
    bending down on both sides), so the chord lies in their bisector plane (offset 0)."""
    a = np.radians(half_angle_deg)
    c = np.array([[-6.0, 0, 0], [6.0, 0, 0]])
    n = np.array([[-np.sin(a), 0, np.cos(a)], [np.sin(a), 0, np.cos(a)]])
    return c, n


# fit RMS 5 mm over 10 m: tilt uncertainty s = sqrt(12) 0.005 / 10 = 0.00173 rad, so the
# fits alone allow 3 sqrt(2) s = 0.42 deg between two exposures
RMS, EXT = 0.005, 10.0


def test_joint_groups_waviness_allowance():
    assert JOINT_WAVINESS_DEG == 5.0
    r, e = np.full(2, RMS), np.full(2, EXT)
    # 2 deg apart (coplanar: offset 0): one joint with the 5 deg allowance, two without
    c, n = _tilted_pair(1.0)
    assert len(set(joint_groups(c, n, r, e, min_angle_deg=5.0).tolist())) == 1
    assert len(set(joint_groups(c, n, r, e).tolist())) == 2  # default: fits only
    # 4 deg apart: one joint; 6 deg apart: two (beyond the allowance)
    c, n = _tilted_pair(2.0)
    assert len(set(joint_groups(c, n, r, e, min_angle_deg=5.0).tolist())) == 1
    c, n = _tilted_pair(3.0)
    assert len(set(joint_groups(c, n, r, e, min_angle_deg=5.0).tolist())) == 2
    # the cap max_angle_deg still bounds the allowance: 4 deg apart, cap 3 deg -> two
    c, n = _tilted_pair(2.0)
    lab = joint_groups(c, n, r, e, min_angle_deg=5.0, max_angle_deg=3.0)
    assert len(set(lab.tolist())) == 2
    # the allowance does not link parallel joints 0.3 m apart (coplanarity still holds)
    c2 = np.array([[-6.0, 0, 0], [6.0, 0, 0.3]])
    n2 = np.array([[0, 0, 1.0]] * 2)
    assert len(set(joint_groups(c2, n2, r, e, min_angle_deg=5.0).tolist())) == 2


def test_normal_set_spacing_counts_a_bent_joint_once():
    # joint 1: the 2-deg pair; both planes cross the z axis (scanline through x0 = 0 along
    # m = +z) at t = 6 sin 1 / cos 1 = 6 tan 1 deg = 0.104731 m, so its position is that
    # whatever the weights. Joints 2 and 3: horizontal planes at z = 1.5 and 3.9.
    # Positions 6 tan 1, 1.5, 3.9 -> gaps 1.5 - 6 tan 1 = 1.395269 and 2.4:
    # mean (3.9 - 6 tan 1) / 2 = 1.897635, std |2.4 - 1.395269| / sqrt(2)
    c, n = _tilted_pair(1.0)
    c = np.vstack([c, [[0, 0, 1.5], [0, 0, 3.9]]])
    n = np.vstack([n, [[0, 0, 1.0], [0, 0, 1.0]]])
    r, e = np.full(4, RMS), np.full(4, EXT)
    t1 = 6 * np.tan(np.radians(1.0))
    res = normal_set_spacing(c, n, r, e, np.array([0, 0, 1.0]), np.zeros(3))
    assert res.n_joints == 3 and res.n_gaps == 2
    np.testing.assert_allclose(res.positions_m, [t1, 1.5, 3.9], rtol=1e-12)
    assert res.mean_m == pytest.approx((3.9 - t1) / 2, rel=1e-12)
    assert res.std_m == pytest.approx(abs(2.4 - (1.5 - t1)) / np.sqrt(2), rel=1e-9)
    assert res.frequency_per_m == pytest.approx(2 / (3.9 - t1), rel=1e-12)
    # without the allowance the two exposures are two joints at the same position: a
    # zero gap, 3 gaps over the same range, mean (3.9 - t1) / 3 (the double count)
    res0 = normal_set_spacing(c, n, r, e, np.array([0, 0, 1.0]), np.zeros(3), min_angle_deg=0)
    assert res0.n_joints == 4
    assert res0.mean_m == pytest.approx((3.9 - t1) / 3, rel=1e-12)


def test_joint_groups_small_exposures_do_not_chain_two_joints():
    # two parallel horizontal joints 0.37 m apart along the normal, 10 m apart along y,
    # each seen as two large exposures (rms 6.5 mm over 6 m: tilt error sqrt(12) 0.0065 / 6
    # = 0.00375 rad) at x = 0 and -3 and one small one (7 mm over 1.3 m: 0.0187 rad) at
    # x = 3. Across the joints only the two small exposures pass the pair test (offset
    # tolerance 3 sqrt(2 0.007^2 + 10^2 2 0.0187^2 / 4) = 0.398 m > 0.37; large-small pairs
    # 0.29-0.33 m, large-large 0.08-0.09 m): single linkage would make one joint of all
    # six, average linkage (1 of 9 cross pairs) keeps two.
    x = np.array([0.0, -3.0, 3.0])
    c = np.vstack(
        [
            np.column_stack([x, np.zeros(3), np.zeros(3)]),
            np.column_stack([x, np.full(3, 10.0), np.full(3, 0.37)]),
        ]
    )
    n = np.array([[0, 0, 1.0]] * 6)
    r = np.array([0.0065, 0.0065, 0.007] * 2)
    e = np.array([6.0, 6.0, 1.3] * 2)
    lab = joint_groups(c, n, r, e, min_angle_deg=5.0)
    assert len(set(lab[:3].tolist())) == 1 and len(set(lab[3:].tolist())) == 1
    assert lab[0] != lab[3]
    # the small pair alone passes: one joint
    assert len(set(joint_groups(c[[2, 5]], n[[2, 5]], r[[2, 5]], e[[2, 5]]).tolist())) == 1
    # and a large pair alone does not
    assert len(set(joint_groups(c[[0, 3]], n[[0, 3]], r[[0, 3]], e[[0, 3]]).tolist())) == 2
