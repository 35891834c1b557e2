"""Projection, z-buffer visibility and box back-projection on hand-built scenes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from jointmap.roi import Camera, project_points, quat2rotmat, rois_from_boxes, visible_mask
from jointmap.roi.project import project_rows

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


def test_project_rows_is_project_points_of_the_rows():
    cam = Camera(**{**_camera([0, 0, 20]).__dict__, "k1": -0.05, "k2": 0.01})
    pts = _grid(-15, 15, -15, 15, 0.0, 0.7)
    pts = np.r_[pts, [UTM + [0, 0, 20.0]]]  # a point at the camera centre: depth 0
    rows = np.arange(len(pts))[::3]
    uv_r, d_r = project_rows(cam, pts, rows)
    uv_p, d_p = project_points(cam, pts[rows])
    np.testing.assert_array_equal(d_r, d_p)
    np.testing.assert_array_equal(uv_r, uv_p)  # NaN where behind or beyond the fold
    uv0, d0 = project_points(cam, pts[-1:])
    assert d0[0] == 0.0 and np.isnan(uv0).all()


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


def _tilted(centre, tilt_deg, k1=0.0):
    """A camera at ``centre`` looking down, tilted about the x axis by ``tilt_deg``."""
    a = np.radians(tilt_deg)
    rx = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    cam = _camera(centre, rotation=rx @ DOWN)
    return Camera(**{**cam.__dict__, "k1": k1})


def _scene(rng):
    """Ground, a raised block, a wall and a few far outliers (UTM-sized coordinates)."""
    ground = _grid(-12, 12, -12, 12, 0.0, 0.08)
    block = _grid(-2, 1, 1, 4, 1.5, 0.05)
    wall = _grid(-6, 6, 0, 3, 0.0, 0.06)[:, [0, 2, 1]]  # x, z -> a wall in the x-z plane
    wall = wall - wall.mean(axis=0) + UTM + [0.0, 6.0, 1.5]
    far = UTM + rng.uniform(-200, 200, (20, 3))
    return np.vstack([ground, block, wall, far])


def _boxes(rng, names, n=12):
    x1 = rng.uniform(0, 900, n * len(names))
    y1 = rng.uniform(0, 900, n * len(names))
    wh = rng.uniform(30, 300, (n * len(names), 2))
    return pd.DataFrame(
        {"image": np.repeat(names, n), "x1": x1, "y1": y1, "x2": x1 + wh[:, 0],
         "y2": y1 + wh[:, 1], "score": 1.0, "class": 0}
    )  # fmt: skip


def test_frustum_cull_gives_the_same_rois():
    """Culled and full projection give the same ROIs and members (oblique cameras, barrel and
    pincushion distortion, outliers far outside the blocks of the bulk)."""
    from jointmap.roi.project import BlockGrid

    rng = np.random.default_rng(5)
    xyz = _scene(rng)
    cams = {
        "a.jpg": _camera([0, 0, 20]),
        "b.jpg": _tilted([3, -6, 12], 25.0),
        "c.jpg": _tilted([-5, -8, 8], 40.0, k1=-0.08),
        "d.jpg": _tilted([6, 2, 10], -15.0, k1=0.05),
    }
    det = _boxes(rng, sorted(cams))
    a = rois_from_boxes(xyz, cams, det, spacing_m=0.08, cull=True)
    b = rois_from_boxes(xyz, cams, det, spacing_m=0.08, cull=False)
    assert len(a.rois) >= 10
    pd.testing.assert_frame_equal(a.rois, b.rois)
    pd.testing.assert_frame_equal(a.members, b.members)
    assert a.warnings == b.warnings
    # the cull does drop points (or the test would not test it)
    grid = BlockGrid(xyz)
    assert min(len(grid.candidates(c)) for c in cams.values()) < 0.6 * len(xyz)


def test_block_grid_keeps_every_point_in_view():
    from jointmap.roi.project import BlockGrid

    rng = np.random.default_rng(6)
    xyz = _scene(rng)
    grid = BlockGrid(xyz)
    for _ in range(20):
        cam = _tilted(rng.uniform(-10, 10, 3) + [0, 0, 12], rng.uniform(-50, 50),
                      k1=rng.choice([0.0, -0.1, 0.1]))  # fmt: skip
        uv, depth = project_points(cam, xyz)
        inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        kept = np.zeros(len(xyz), bool)
        kept[grid.candidates(cam)] = True
        assert not (inside & ~kept).any()


def test_barrel_distortion_does_not_fold_far_points_into_view():
    """k1 < 0: r (1 + k1 r^2) turns back beyond r^2 = 1 / (3 |k1|); a point far off axis
    (here r = 4.5, which the polynomial maps to r = 0.06) is not in the image."""
    cam = Camera(**{**_camera([0, 0, 20]).__dict__, "k1": -0.05})
    pts = UTM + np.array([[0.0, 0.0, 0.0], [4.5 * 20.0, 0.0, 0.0], [0.5 * 20.0, 0.0, 0.0]])
    uv, depth = project_points(cam, pts)
    assert np.isfinite(uv[0]).all() and np.isfinite(uv[2]).all()
    assert uv[2, 0] == pytest.approx(500 + 1000 * 0.5 * (1 - 0.05 * 0.25))
    assert np.isnan(uv[1]).all() and depth[1] > 0


def test_view_vote_keeps_the_points_most_views_box():
    """Three downward cameras box overlapping strips of a flat grid: a 2 m strip in a,
    its right half in c, and a strip shifted 1 m right in b. Every camera sees the whole
    strip x in [0, 3), so the union keeps it all, a majority vote (min_view_share 0.5)
    keeps only x in [1, 2), boxed by all three, and a fourth camera with no box does not
    vote (hand-computed pixels: u = 500 + 50 (x - x_cam), v = 500 - 50 y)."""
    ground = _grid(-4.975, 5, -4.975, 5, 0.0, 0.05)  # half-step offset: no point on a box edge
    cams = {n: _camera([x, 0, 20]) for n, x in (("a.jpg", 0.0), ("b.jpg", 0.5), ("c.jpg", -0.5))}
    det = pd.DataFrame(
        {
            "image": ["a.jpg", "b.jpg", "c.jpg"],
            "x1": [500.0, 525.0, 575.0],  # a: x 0-2, b: x 1-3, c: x 1-2
            "x2": [600.0, 625.0, 625.0],
            "y1": 400.0,  # y 0-2
            "y2": 500.0,
            "score": 1.0,
            "class": 0,
        }
    )
    g = ground - UTM
    in_y = (g[:, 1] > 0) & (g[:, 1] < 2)
    union = rois_from_boxes(ground, cams, det, spacing_m=0.05, margin_frac=0.0)
    got = np.sort(union.members["point_id"].unique().astype(np.int64))
    np.testing.assert_array_equal(got, np.flatnonzero(in_y & (g[:, 0] > 0) & (g[:, 0] < 3)))
    core = np.flatnonzero(in_y & (g[:, 0] > 1) & (g[:, 0] < 2))
    cams_d = {**cams, "d.jpg": _camera([0.0, 1.0, 20])}  # sees the strip, has no box
    for cm in (cams, cams_d):
        vote = rois_from_boxes(ground, cm, det, spacing_m=0.05, margin_frac=0.0, min_view_share=0.5)
        assert len(vote.rois) == 1 and vote.rois["n_boxes"].iloc[0] == 3
        np.testing.assert_array_equal(np.sort(vote.members["point_id"].astype(np.int64)), core)
    # share 1/3: a point boxed by one of its three views stays
    third = rois_from_boxes(ground, cams, det, spacing_m=0.05, margin_frac=0.0, min_view_share=0.3)
    np.testing.assert_array_equal(np.sort(third.members["point_id"].unique().astype(np.int64)), got)
    with pytest.raises(ValueError, match="min_view_share"):
        rois_from_boxes(ground, cams, det, spacing_m=0.05, min_view_share=1.5)


def test_points_no_camera_sees_form_one_more_roi():
    """Camera a (boxes) at x = 8 sees x >= -2 of a flat grid x in (-5, 5) (u = 500 + 50 (x -
    8) >= 0); with ``unseen_roi`` the points x < -2 are one more ROI, last id, no box. A
    camera b without boxes at x = -13 sees x < -3 (u < 1000): the unseen ROI shrinks to
    -3 <= x < -2. Without the option, or with fewer unseen points than ``min_points``, there
    is no such ROI (the latter with a warning)."""
    from jointmap.roi.backproject import UNSEEN_SOURCE

    ground = _grid(-4.975, 5, -0.975, 1, 0.0, 0.05)  # half-step offset: no point on an edge
    g = ground - UTM
    det = pd.DataFrame(
        {
            "image": ["a.jpg"],
            "x1": [100.0],
            "x2": [300.0],
            "y1": [440.0],
            "y2": [560.0],
            "score": 1.0,
            "class": 0,
        }  # fmt: skip
    )  # x 0-4, y -1.2-1.2: 80 x 40 points
    cams = {"a.jpg": _camera([8.0, 0, 20])}
    boxed = np.flatnonzero((g[:, 0] > 0) & (g[:, 0] < 4))
    for with_b, unseen in ((False, g[:, 0] < -2), (True, (g[:, 0] >= -3) & (g[:, 0] < -2))):
        cm = {**cams, "b.jpg": _camera([-13.0, 0, 20])} if with_b else cams
        res = rois_from_boxes(ground, cm, det, spacing_m=0.05, margin_frac=0.0, unseen_roi=True)
        assert res.rois["roi_id"].tolist() == [0, 1]
        last = res.rois.iloc[1]
        assert last["n_boxes"] == 0 and last["source_boxes"] == UNSEEN_SOURCE
        assert last["n_points"] == unseen.sum() and last["x_max"] < -2 + UTM[0]
        m = res.members
        np.testing.assert_array_equal(m.loc[m.roi_id == 0, "point_id"].astype(np.int64), boxed)
        got = m.loc[m.roi_id == 1, "point_id"].astype(np.int64)
        np.testing.assert_array_equal(got, np.flatnonzero(unseen))
        cov = res.coverage  # 8000 points, 3200 boxed; seen: all but the unseen ones
        assert cov["n_points"] == 8000 and cov["n_boxed"] == 3200
        assert cov["n_seen"] == 8000 - unseen.sum()
        assert cov["boxed_share_of_seen"] == pytest.approx(3200 / (8000 - unseen.sum()))
    strict = rois_from_boxes(ground, cams, det, spacing_m=0.05, margin_frac=0.0)
    assert len(strict.rois) == 1
    assert strict.coverage["boxed_share"] == pytest.approx(0.4)
    assert "seen_share" not in strict.coverage  # cameras without boxes were not projected
    few = rois_from_boxes(
        ground, cams, det, spacing_m=0.05, margin_frac=0.0, unseen_roi=True, min_points=3000
    )  # the box's 3200 points stay, the 60 x 40 unseen do not
    assert len(few.rois) == 1 and few.rois["n_boxes"].iloc[0] == 1
    assert any("seen by no camera" in w for w in few.warnings)


def test_guided_segmentation_maps_the_part_no_photograph_saw():
    """Two joints 8 m apart; the one camera (x = 10, 20 m up: it sees x >= 0) sees and boxes
    only joint A. Boxes only: one plane, A's orientation. With the unseen points as an
    ROI: both joints, each at its own orientation (synthetic truth)."""
    from _synth_planes import rectangle

    from jointmap.segment import SegmentConfig, segment_cloud

    rng = np.random.default_rng(3)
    a, _ = rectangle(rng, 35.0, 120.0, UTM + [4.0, 0, 0], size=(2.0, 2.0), spacing=0.03)
    b, _ = rectangle(rng, 60.0, 250.0, UTM + [-4.0, 0, 0], size=(2.0, 2.0), spacing=0.03)
    xyz = np.concatenate([a, b])
    cams = {"a.jpg": _camera([10.0, 0, 20])}
    det = pd.DataFrame(
        {
            "image": ["a.jpg"],
            "x1": [100.0],
            "x2": [300.0],
            "y1": [400.0],
            "y2": [600.0],
            "score": 1.0,
            "class": 0,
        }  # fmt: skip
    )  # x 2-6, y -2-2
    found = {}
    for unseen in (False, True):
        res = rois_from_boxes(xyz, cams, det, spacing_m=0.03, unseen_roi=unseen)
        m = res.members
        rois = [m.loc[m.roi_id == r, "point_id"].to_numpy(np.int64) for r in res.rois["roi_id"]]
        seg = segment_cloud(xyz, rois=rois, config=SegmentConfig())
        found[unseen] = sorted(
            (round(float(r.dip)), round(float(r.dip_direction))) for r in seg.planes.itertuples()
        )
    assert found[False] == [(35, 120)]
    assert found[True] == [(35, 120), (60, 250)]


def test_boxes_that_miss_most_of_the_view_fall_back_to_unguided(tmp_path, caplog):
    """The roi stage on the flat grid of ``test_points_no_camera_sees_form_one_more_roi``
    (camera a sees the 5600 points x >= -2): one box over x 0-1 holds 20 x 40 = 800 of them
    (14 %), under ``min_boxed_share`` 0.3, so no ROI is written and the site is flagged for
    unguided segmentation, the coverage kept in the provenance; at 0.1 the box's ROI and the
    unseen one are written; a share outside 0-1 is a one-line InputError."""
    import logging

    from jointmap.errors import InputError
    from jointmap.io import read_provenance, read_table, write_cloud, write_table
    from jointmap.roi.stage import roi_stage

    ground = _grid(-4.975, 5, -0.975, 1, 0.0, 0.05)
    write_cloud(tmp_path / "cloud.laz", ground)
    write_table(
        pd.DataFrame({"median_spacing_m": [0.05]}), tmp_path / "stats.parquet", stage="ingest"
    )
    cam = _camera([8.0, 0, 20])
    q = 0.0, 1.0, 0.0, 0.0  # 180 deg about x: DOWN
    assert np.allclose(quat2rotmat(*q), DOWN)
    cams = pd.DataFrame({"image": ["a.jpg"], "x": [UTM[0] + 8.0], "y": [UTM[1]],
                         "z": [UTM[2] + 20.0], "qw": [q[0]], "qx": [q[1]], "qy": [q[2]],
                         "qz": [q[3]], "fx": [cam.fx], "fy": [cam.fy], "cx": [cam.cx],
                         "cy": [cam.cy], "width": [cam.width], "height": [cam.height],
                         "registered": [True]})  # fmt: skip
    write_table(cams, tmp_path / "cams.parquet", stage="register")
    det = pd.DataFrame({"image": ["a.jpg"], "x1": [100.0], "y1": [440.0], "x2": [150.0],
                        "y2": [560.0], "score": [1.0], "class": [0]})  # x 0-1  # fmt: skip
    write_table(det, tmp_path / "det.parquet", stage="detect")
    names = ("cloud.laz", "det.parquet", "cams.parquet", "stats.parquet", "rois.parquet",
             "members.parquet")  # fmt: skip
    args = [tmp_path / n for n in names]
    cfg = {"margin_frac": 0.0}
    with caplog.at_level(logging.WARNING):
        res = roi_stage(*args, config=cfg)
    assert res.rois.empty and read_table(tmp_path / "members.parquet").empty
    prov = read_provenance(tmp_path / "members.parquet")
    assert prov["fallback"] == "unguided" and "14.3 % of the points" in prov["degraded_reason"]
    assert prov["coverage"]["n_seen"] == 5600 and prov["coverage"]["n_boxed"] == 800
    assert "DEGRADED" in caplog.text
    res = roi_stage(*args, config={**cfg, "min_boxed_share": 0.1})
    assert res.rois["n_points"].tolist() == [800, 2400]
    assert read_provenance(tmp_path / "rois.parquet")["fallback"] == ""
    with pytest.raises(InputError, match="min_boxed_share"):
        roi_stage(*args, config={**cfg, "min_boxed_share": 1.5})
