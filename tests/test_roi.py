"""Projection, z-buffer visibility and box back-projection on hand-built scenes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from jointmap.roi import Camera, project_points, quat2rotmat, rois_from_boxes, visible_mask

UTM = np.array([500_000.0, 4_000_000.0, 100.0])
DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # camera looking straight down


def _grid(x0, x1, y0, y1, z, step):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)]) + UTM


def _camera(centre, rotation=DOWN):
    c = np.asarray(centre, float) + UTM
    return Camera(
        rotation=rotation,
        translation=-rotation @ c,
        fx=1000.0,
        fy=1000.0,
        cx=500.0,
        cy=500.0,
        width=1000,
        height=1000,
    )


def test_quaternion_identity_and_90deg():
    np.testing.assert_allclose(quat2rotmat(1, 0, 0, 0), np.eye(3))
    r = quat2rotmat(np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4))  # 90 deg about z
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_projection_hand_values():
    cam = _camera([0, 0, 20])
    pts = UTM + np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 2.0, 0], [0, 0, 30.0]])
    uv, depth = project_points(cam, pts)
    np.testing.assert_allclose(depth[:3], 20.0)
    # 2 m at 20 m depth with f = 1000 px -> 100 px; world +y is image up (v decreases)
    np.testing.assert_allclose(uv[:3], [[500, 500], [600, 500], [500, 400]])
    assert np.isnan(uv[3]).all() and depth[3] < 0  # behind the camera


def test_visibility_hides_points_under_an_overhang():
    ground = _grid(-5, 5, -5, 5, 0.0, 0.05)
    roof = _grid(-1, 1, -1, 1, 2.0, 0.05)
    xyz = np.vstack([ground, roof])
    vis = visible_mask(_camera([0, 0, 20]), xyz, spacing_m=0.05)
    g = ground - UTM
    under = (np.abs(g[:, 0]) < 0.8) & (np.abs(g[:, 1]) < 0.8)
    clear = (np.abs(g[:, 0]) > 1.5) | (np.abs(g[:, 1]) > 1.5)
    assert vis[len(ground) :].all()  # the roof is seen
    assert not vis[: len(ground)][under].any()  # the ground below it is not
    assert vis[: len(ground)][clear].mean() > 0.99


def test_boxes_become_merged_rois():
    ground = _grid(-5, 5, -5, 5, 0.0, 0.05)
    cams = {"a.jpg": _camera([0, 0, 20]), "b.jpg": _camera([0.5, 0, 20])}
    # a 2 m x 2 m patch centred at (2, 2) seen in both images, and one at (-3, -3) in one
    det = pd.DataFrame(
        {
            "image": ["a.jpg", "b.jpg", "a.jpg", "c.jpg"],
            "x1": [550.0, 525.0, 300.0, 0.0],
            "y1": [350.0, 350.0, 600.0, 0.0],
            "x2": [650.0, 625.0, 400.0, 10.0],
            "y2": [450.0, 450.0, 700.0, 10.0],
            "score": 1.0,
            "class": 0,
        }
    )
    res = rois_from_boxes(ground, cams, det, spacing_m=0.05, margin_frac=0.0)
    assert len(res.rois) == 2
    assert res.rois["n_boxes"].tolist() == [2, 1]
    assert any("c.jpg" in w for w in res.warnings)
    m = res.members
    p0 = ground[m.loc[m.roi_id == 0, "point_id"].to_numpy(np.int64)] - UTM
    assert p0[:, 0].min() == pytest.approx(1.0, abs=0.06) and p0[:, 0].max() < 3.0 + 0.06
    assert p0[:, 1].min() == pytest.approx(1.0, abs=0.06)
    assert len(p0) == pytest.approx(40 * 40, rel=0.05)


def test_box_without_points_is_dropped_with_warning():
    ground = _grid(-1, 1, -1, 1, 0.0, 0.05)
    det = pd.DataFrame({"image": ["a.jpg"], "x1": [0.0], "y1": [0.0], "x2": [50.0], "y2": [50.0]})
    res = rois_from_boxes(ground, {"a.jpg": _camera([0, 0, 20])}, det, spacing_m=0.05)
    assert res.rois.empty and res.members.empty
    assert any("dropped" in w for w in res.warnings)
