"""Touching pieces of one curved joint beyond the coplanar merge gate (curved_merge_max_deg).

A cylindrical sheet bent by more than about 2 x merge_angle_deg is extracted as pieces
whose normals differ by more than merge_angle_deg; they are merged when the contact bends
smoothly and the union passes the relief test. Two planar joints meeting at an edge (a
kink), or at an edge rounded over a short width, stay apart.
"""

import numpy as np
import pytest
from _synth_planes import UTM, match_planes
from scipy.spatial import cKDTree

from jointmap.params.orientation import dip_dipdir2normal
from jointmap.params.trace import plane_frame
from jointmap.segment import SegmentConfig, segment_cloud
from jointmap.segment.pipeline import _quadric_residual_var, _UnionFind, _WavyContinuation
from jointmap.segment.planes import moments_fit, relief_ratio


def _sheet(rng, profile, across_m, along_m, spacing=0.03, noise=0.003):
    """Jittered grid of ``across_m`` (u, the bend direction) x ``along_m`` (v, the axis) on
    a 60/120 plane, displaced along its normal by ``profile(u)`` (u centred on 0) plus
    Gaussian noise. Returns (xyz, u) with xyz in the local frame."""
    n = dip_dipdir2normal(60, 120)[0]
    e1, e2 = plane_frame(n)
    s, v = np.meshgrid(np.arange(0, across_m, spacing), np.arange(0, along_m, spacing))
    s = s.ravel() - across_m / 2 + rng.uniform(-0.3, 0.3, s.size) * spacing
    v = v.ravel() - along_m / 2 + rng.uniform(-0.3, 0.3, v.size) * spacing
    u, h = profile(s)
    h = h + rng.normal(0, noise, s.size)
    return u[:, None] * e1 + v[:, None] * e2 + h[:, None] * n, u


def _cylinder(radius_m):
    """Arc length s -> in-plane position and height of a circular arc of ``radius_m``."""
    return lambda s: (radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m)))


def _kink(theta_deg, width_m=0.0):
    """Two planar faces whose slope differs by ``theta_deg`` about u = 0: a sharp edge, or
    one rounded over about ``width_m`` (integral of a logistic)."""
    t = np.tan(np.radians(theta_deg))
    if width_m > 0:
        return lambda s: (s, t * width_m * np.logaddexp(0, 4 * s / width_m) / 4)
    return lambda s: (s, t * np.maximum(s, 0))


@pytest.fixture(scope="module")
def cylinder_runs():
    # radius 25 m, an 8 m arc (18.3 deg) by 12 m along the axis, 3 cm spacing, 3 mm noise:
    # sagitta 8^2 / (8 x 25) = 0.32 m, union relief / extent ~0.014 (below 0.015)
    p, _ = _sheet(np.random.default_rng(0), _cylinder(25.0), 8.0, 12.0)
    off = segment_cloud(p + UTM, config=SegmentConfig(curved_merge_max_deg=0))
    on = segment_cloud(p + UTM)
    return p, off, on


def test_curved_sheet_is_one_plane(cylinder_runs):
    p, off, on = cylinder_runs
    # without the curved merge the sheet is two touching planes beyond the 8 deg gate
    assert len(off.planes) == 2 and off.flags["n_merged_curved"] == 0
    n = off.planes[["nx", "ny", "nz"]].to_numpy()
    ang = np.degrees(np.arccos(min(abs(float(n[0] @ n[1])), 1.0)))
    assert SegmentConfig().merge_angle_deg < ang < SegmentConfig().curved_merge_max_deg
    # with it: one plane holding the whole sheet, dipping as the arc's mean tangent
    assert len(on.planes) == 1 and on.flags["n_merged_curved"] == 1
    assert np.mean(on.plane_id == 0) > 0.99
    assert on.planes["dip"].iloc[0] == pytest.approx(60.0, abs=0.5)
    assert on.flags["n_nonplanar_planes"] == 0


def test_curved_sheet_too_bent_for_one_plane_keeps_its_pieces():
    # arcs of 22.9 and 40 deg (10 and 17.5 m) of the same radius: about its plane the
    # union's relief / extent (~0.021 and more) would fail the relief test, about its
    # quadratic surface it is the noise, so pieces merge while their normals stay within
    # curved_merge_max_deg (20) of each other; the rest stay pieces. The merged plane's
    # carry-back follows its quadric: its ends, up to 0.3-0.5 m off its plane (beyond the
    # 10-spacing band), stay on it, and no point is lost
    cap = SegmentConfig().curved_merge_max_deg
    for arc, spacing in ((10.0, 0.03), (17.5, 0.05)):
        p, _ = _sheet(np.random.default_rng(1), _cylinder(25.0), arc, 12.0, spacing=spacing)
        r = segment_cloud(p + UTM)
        assert r.flags["n_merged_curved"] >= 1
        assert len(r.planes) >= 2 if np.degrees(arc / 25.0) > cap else len(r.planes) >= 1
        assert r.flags["n_nonplanar_planes"] == 0 and np.mean(r.plane_id >= 0) > 0.99
        # the planes spread no more than the arc; the largest holds most of the sheet
        n = r.planes[["nx", "ny", "nz"]].to_numpy()
        assert np.degrees(np.arccos(np.clip(np.abs(n @ n.T).min(), 0, 1))) <= arc / 25.0 * 57.3
        big = r.planes.sort_values("n_points").iloc[-1]
        assert big["n_points"] > 0.7 * len(p)


def test_quadric_relief_of_a_cylinder_is_its_noise():
    # an 8 m arc of radius 25 m, 3 mm noise: about its plane the relief RMS is about
    # L^2 / (27 R) = 64 / 675 = 0.095 m (a parabola's RMS about its mean: sagitta
    # L^2 / (8 R) x sqrt(4 / 45)); about its quadratic surface, the noise
    p, _ = _sheet(np.random.default_rng(4), _cylinder(25.0), 8.0, 6.0, spacing=0.05)
    r2, e2 = _quadric_residual_var(p)
    assert np.sqrt(r2) == pytest.approx(0.003, rel=0.1)
    assert 2 * np.sqrt(e2) == pytest.approx(8.0 / np.sqrt(3), rel=0.05)  # the arc's extent
    plane_rms = np.sqrt(np.linalg.eigvalsh(np.cov(p.T))[0])
    assert plane_rms == pytest.approx(64 / 675, rel=0.05)


@pytest.mark.parametrize("theta", [9.0, 12.0])
def test_planar_faces_meeting_at_an_edge_stay_two_planes(theta):
    # two joints meeting at a kink, beyond the coplanar gate and within the curved cap;
    # 8 m across by 16 m along the edge, so that their union passes the relief test: only
    # the kink test keeps them apart
    p, u = _sheet(np.random.default_rng(2), _kink(theta), 8.0, 16.0, spacing=0.05)
    ratio = relief_ratio(p, np.zeros(len(p), int), 1, cell_m=0.1)[0][0]
    assert ratio < SegmentConfig().plane_max_relief_ratio
    r = segment_cloud(p + UTM)
    assert len(r.planes) == 2 and r.flags["n_merged_curved"] == 0
    iou, _ = match_planes((u >= 0).astype(int), r.plane_id)
    assert np.all(iou > 0.95)


def test_rounded_edge_between_faces_keeps_the_faces_apart():
    # 12 deg turn over ~0.6 m between two 4 m faces (elongated: the union passes the
    # relief test): the rounded strip may become a plane of its own, the faces stay apart
    p, u = _sheet(np.random.default_rng(3), _kink(12.0, 0.6), 8.0, 16.0, spacing=0.05)
    r = segment_cloud(p + UTM)
    assert r.flags["n_merged_curved"] == 0
    iou, ids = match_planes((u >= 0).astype(int), r.plane_id)
    assert ids[0] != ids[1] and np.all(iou > 0.9)


def _contact_test(profile, across_m=8.0, along_m=4.0, spacing=0.05):
    """The two halves (u < 0, u >= 0) of a sheet as the working points of two touching
    pieces: (angle of their planes, angle of the contact planes, accepted as a wavy
    continuation, accepted as a curved one). The relief test is off (max_ratio 1)."""
    w, u = _sheet(np.random.default_rng(0), profile, across_m, along_m, spacing=spacing)
    wl = (u >= 0).astype(np.int64)
    r_conn = 2.5 * spacing
    pr = cKDTree(w).query_pairs(r_conn, output_type="ndarray")
    pr = pr[wl[pr[:, 0]] != wl[pr[:, 1]]]
    pn = moments_fit(w, wl, 2)[0]
    wc = _WavyContinuation(w, wl, 2, (pr[:, 0], pr[:, 1]), r_conn, 0.003, max_ratio=1.0)
    fits, _, _ = wc._contact_fits(pr.ravel(), 0, 1)
    glob = np.degrees(np.arccos(min(abs(float(pn[0] @ pn[1])), 1.0)))
    loc = np.degrees(np.arccos(min(abs(float(fits[0] @ fits[1])), 1.0)))
    acc = [wc.accept(0, 1, pn[0], pn[1], 0.02, _UnionFind(2), curved=c) for c in (False, True)]
    return glob, loc, *acc


def test_curved_kink_test_compares_the_bend_with_one_curvature():
    # a cylinder's halves: the contact planes keep a small share of the pieces' angle
    glob, loc, wavy, curved = _contact_test(_cylinder(25.0))
    assert glob > 8.0 and loc < 0.2 * glob and wavy and curved
    # a sharp 12 deg edge: the contact planes keep all of it
    glob, loc, wavy, curved = _contact_test(_kink(12.0))
    assert loc == pytest.approx(glob, abs=0.5) and not wavy and not curved
    # the 12 deg turn concentrated on 1.5 m between two flat 4 m faces: less than half of
    # it at the contact (the wavy test passes), but more than one curvature predicts
    # (sqrt(d / D) ~ 0.35): two joints with a rounded edge, not a curved sheet
    glob, loc, wavy, curved = _contact_test(_kink(12.0, 1.5))
    assert 0.35 * glob < loc < 0.5 * glob and wavy and not curved
    # the cylinder's halves 5 cm apart at the contact (a step between two parallel curved
    # joints): smooth, but not continuous
    cyl = _cylinder(25.0)
    glob, loc, wavy, curved = _contact_test(lambda s: (cyl(s)[0], cyl(s)[1] + 0.05 * (s >= 0)))
    assert loc < 0.2 * glob and not wavy and not curved


def test_curved_merge_max_deg_validated():
    with pytest.raises(ValueError, match="curved_merge_max_deg"):
        SegmentConfig(curved_merge_max_deg=-1.0)
    assert SegmentConfig(curved_merge_max_deg=0).curved_merge_max_deg == 0
