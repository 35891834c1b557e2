"""benchmarks/guided.py: the facets in the photographs' field of view (recall_in_view)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_benchmark

from jointmap.roi.project import Camera


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("guided", "bench_guided")


def test_facets_in_view_counts_points_inside_any_frame(bench):
    # camera at the origin looking along +z: pixel = 100 x / z + (50, 40), frame 100 x 80
    cam = Camera(np.eye(3), np.zeros(3), 100.0, 100.0, 50.0, 40.0, 100, 80)
    # a second camera 10 m along +x (centre -R^T t = (10, 0, 0))
    cam2 = Camera(np.eye(3), np.array([-10.0, 0.0, 0.0]), 100.0, 100.0, 50.0, 40.0, 100, 80)
    inside = [0.0, 0.0, 5.0]  # pixel (50, 40)
    outside = [20.0, 0.0, 5.0]  # pixel (450, 40) in cam, (250, 40) in cam2
    in_cam2 = [10.0, 0.0, 5.0]  # pixel (250, 40) in cam, (50, 40) in cam2
    behind = [0.0, 0.0, -5.0]
    low = [0.0, 2.5, 5.0]  # pixel row 90 > 80: below the frame
    pts = {
        0: [inside] * 4,  # all in view
        1: [behind] * 4,  # behind the camera: not in view
        2: [inside] * 2 + [outside] * 2,  # half: in view at min_share 0.5
        3: [inside] * 1 + [outside] * 3,  # a quarter: not in view
        4: [low] * 4,  # below the frame
        5: [in_cam2] * 4,  # only the second camera sees it
    }
    fid = np.concatenate([[f] * len(p) for f, p in pts.items()] + [[-1]])
    xyz = np.array([q for p in pts.values() for q in p] + [inside], float)
    got = bench.facets_in_view(fid, xyz, {"a": cam})
    assert got.tolist() == [0, 2]
    got = bench.facets_in_view(fid, xyz, {"a": cam, "b": cam2})
    assert got.tolist() == [0, 2, 5]
    assert bench.facets_in_view(fid, xyz, {"a": cam}, min_share=0.2).tolist() == [0, 2, 3]


def test_projection_offset_is_the_pixel_shift_of_a_moved_camera(bench):
    """A camera at the origin looking along +z (f 100 px) and the same camera moved 0.1 m
    along x: points at depth 5 m shift by 100 x 0.1 / 5 = 2 px, by hand; the points behind
    the camera or outside the true frame do not count; no cameras give NaN."""
    cam = Camera(np.eye(3), np.zeros(3), 100.0, 100.0, 50.0, 40.0, 100, 80)
    moved = Camera(np.eye(3), np.array([-0.1, 0.0, 0.0]), 100.0, 100.0, 50.0, 40.0, 100, 80)
    xyz = np.array([[0.0, 0.0, 5.0], [0.5, 0.5, 5.0], [-0.5, 0.2, 5.0], [0.0, 0.0, -5.0],
                    [40.0, 0.0, 5.0]])  # fmt: skip
    got = bench.projection_offset_px(xyz, {"a": moved}, {"a": cam})
    assert got == pytest.approx(2.0)
    assert bench.projection_offset_px(xyz, {"a": cam}, {"a": cam}) == pytest.approx(0.0)
    assert np.isnan(bench.projection_offset_px(xyz, {}, {"a": cam}))
