"""Per-plane and per-set parameters: trace, area, roughness/JRC, aperture, spacing, RQD."""

import numpy as np
import pytest
from _synth_planes import UTM, rectangle

from jointmap.params.aperture import pair_apertures_m, wall_aperture_m
from jointmap.params.orientation import dip_dipdir2normal
from jointmap.params.roughness import jrc_from_z2, local_rms_m, plane_z2, z2_from_jrc, z2_profile
from jointmap.params.spacing import rqd_priest_hudson, set_spacing_m
from jointmap.params.trace import (
    face_trace_length_m,
    footprint_area_m2,
    hull_area_m2,
    plane_frame,
    project_to_plane,
    trace_and_hull_area,
    trace_length_m,
)
from jointmap.segment import SegmentConfig, segment_cloud


def test_rqd_priest_hudson_values():
    # RQD = 100 e^(-0.1 lam) (0.1 lam + 1): 10/m -> 73.58 %, 5/m -> 90.98 %, 20/m -> 40.60 %
    assert np.allclose(
        rqd_priest_hudson([10, 5, 20, 0]), [73.576, 90.980, 40.601, 100.0], atol=1e-3
    )


def test_jrc_tse_cruden():
    # JRC = 32.2 + 32.47 log10(Z2) (Tse & Cruden 1979)
    assert jrc_from_z2(0.2)[0] == pytest.approx(32.2 + 32.47 * np.log10(0.2))
    assert jrc_from_z2(0.05)[0] == 0.0 and jrc_from_z2(1.0)[0] == 20.0
    assert np.isnan(jrc_from_z2(-1)[0])
    assert np.allclose(jrc_from_z2(z2_from_jrc([2, 8, 14])), [2, 8, 14])


@pytest.mark.parametrize("amp_m,lam_m,dx_m", [(0.002, 0.05, 0.001), (0.001, 0.02, 0.00127)])
def test_z2_sine_profile_analytic(amp_m, lam_m, dx_m):
    x = np.arange(0, 10 * lam_m, dx_m)
    z = amp_m * np.sin(2 * np.pi * x / lam_m)
    # finite-difference Z2 of a sine: sqrt(2) (2A / dx) sin(pi dx / lam) / 2
    ana = np.sqrt(2) * (2 * amp_m / dx_m) * np.sin(np.pi * dx_m / lam_m) / 2
    assert z2_profile(z, dx_m=dx_m) == pytest.approx(ana, rel=0.02)
    j = jrc_from_z2(z2_profile(z, dx_m=dx_m))[0]
    assert j == pytest.approx(32.2 + 32.47 * np.log10(ana), abs=0.3)


@pytest.mark.parametrize("noise_m", [0.0, 0.001, 0.002])
def test_plane_z2_noise_corrected(noise_m):
    rng = np.random.default_rng(0)
    amp, lam, dx = 0.002, 0.05, 0.008
    uv = rng.uniform(0, 1, (80000, 2))
    w = amp * np.sin(2 * np.pi * uv[:, 0] / lam) + rng.normal(0, noise_m, len(uv))
    # bin means of a sine are attenuated by sinc(dx / lam)
    ana = np.sqrt(2) * (2 * amp / dx) * np.sin(np.pi * dx / lam) / 2 * np.sinc(dx / lam)
    z2 = plane_z2(uv, w, dx_m=dx)
    assert z2 == pytest.approx(ana, rel=0.06)
    assert abs(jrc_from_z2(z2)[0] - jrc_from_z2(ana)[0]) < 1.0


def test_plane_z2_noise_dominated_is_not_measured():
    """Roughness far below the scanner noise at the profile step: NaN, not a number made of
    noise (the old clipped estimate), unless the test is switched off."""
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 1, (80000, 2))
    # 0.05 mm sine under 2 mm noise: the noise correction is ~all of the differences
    w = 5e-5 * np.sin(2 * np.pi * uv[:, 0] / 0.05) + rng.normal(0, 0.002, len(uv))
    assert np.isnan(plane_z2(uv, w, dx_m=0.008))
    assert np.isfinite(plane_z2(uv, w, dx_m=0.008, min_snr=0.0))
    # the same noise over a 2 mm sine is measured (see test_plane_z2_noise_corrected)
    w2 = 0.002 * np.sin(2 * np.pi * uv[:, 0] / 0.05) + rng.normal(0, 0.002, len(uv))
    assert np.isfinite(plane_z2(uv, w2, dx_m=0.008))


def test_roughness_min_snr_bounds():
    with pytest.raises(ValueError, match="roughness_min_snr"):
        SegmentConfig(roughness_min_snr=-1.0)


def test_local_rms_removes_waviness():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 2, (40000, 2))
    w = 0.02 * np.sin(2 * np.pi * uv[:, 0] / 2.0) + rng.normal(0, 0.001, len(uv))
    assert local_rms_m(uv, w, window_m=0.1) == pytest.approx(0.001, rel=0.1)


def test_trace_and_area_of_rectangle():
    rng = np.random.default_rng(0)
    pts, n = rectangle(rng, 55, 10, [3, 4, 5], size=(2.0, 0.5), spacing=0.01, noise=0.0)
    uv, w = project_to_plane(pts, n, pts.mean(0))
    assert np.abs(w).max() < 1e-9
    assert trace_length_m(uv) == pytest.approx(np.hypot(2.0, 0.5), rel=0.01)
    assert footprint_area_m2(uv, cell_m=0.025) == pytest.approx(1.0, rel=0.05)
    assert hull_area_m2(uv) == pytest.approx(1.0, rel=0.03)
    e_dip, e_str = plane_frame(n)
    assert e_dip[2] < 0 and abs(e_str[2]) < 1e-12 and abs(e_dip @ n) < 1e-12
    # vertical slope face striking E-W (dip direction 10 +- 0): intersection ~ strike line
    face = dip_dipdir2normal(80.0, 190.0)[0]
    ft = face_trace_length_m(pts, n, face)
    assert 0.4 < ft < 2.1
    assert np.isnan(face_trace_length_m(pts, n, n))
    assert np.isnan(trace_length_m(uv[:1]))


def test_spacing_function():
    n = dip_dipdir2normal(30, 200)[0]
    e_dip, e_str = plane_frame(n)
    t = np.array([0.0, 0.31, 0.6, 0.6002, 0.95])  # 0.6 / 0.6002: fragments of one joint
    lat = np.array([0, 3, -2, 5, 1.0])
    c = t[:, None] * n + lat[:, None] * e_str
    m, s, k = set_spacing_m(c, n, min_gap_m=0.01)
    assert k == 3 and m == pytest.approx(np.mean([0.31, 0.2901, 0.3499]), abs=1e-4)
    assert s == pytest.approx(np.std([0.31, 0.2901, 0.3499], ddof=1), abs=1e-4)
    assert np.isnan(set_spacing_m(c[:1], n)[0])


def test_aperture_two_walls():
    rng = np.random.default_rng(5)
    a, n = rectangle(rng, 70, 140, [0, 0, 0], size=(1, 1), spacing=0.01, noise=0.0005)
    b, _ = rectangle(rng, 70, 140, 0.004 * n, size=(0.8, 0.8), spacing=0.01, noise=0.0005)
    assert wall_aperture_m(a, b, n) == pytest.approx(0.004, abs=2e-4)
    far, _ = rectangle(rng, 70, 140, 0.5 * n, size=(1, 1), spacing=0.01)
    side, _ = rectangle(rng, 70, 140, [3, 3, 0], size=(1, 1), spacing=0.01)
    ap = pair_apertures_m([a, b, far, side], np.tile(n, (4, 1)), np.zeros(4, int))
    assert ap[0] == pytest.approx(0.004, abs=3e-4) and ap[1] == pytest.approx(ap[0])
    assert np.isnan(ap[2]) and np.isnan(ap[3])


@pytest.mark.xfail(
    reason="known limitation: walls closer than ~2 voxel edges share working voxels whose "
    "centroids fall between the walls, so segment_cloud merges them or loses the overlap; "
    "pair_apertures_m itself is tested above",
    strict=False,
)
def test_aperture_in_segmentation():
    # two opposing walls 12 mm apart (beyond the merge band at 1 mm noise) and one lone plane
    rng = np.random.default_rng(7)
    a, n = rectangle(rng, 60, 45, [0, 0, 0], size=(1.2, 1.2), spacing=0.015, noise=0.001)
    e_dip, _ = plane_frame(n)  # wall b shifted 0.6 m down-dip in its plane, 12 mm along n
    b, _ = rectangle(
        rng, 60, 45, 0.012 * n + 0.6 * e_dip, size=(1.2, 1.2), spacing=0.015, noise=0.001
    )
    c, _ = rectangle(rng, 20, 250, [4, 0, 0], size=(1.2, 1.2), spacing=0.015, noise=0.001)
    xyz = np.concatenate([a, b, c]) + UTM
    r = segment_cloud(xyz, config=SegmentConfig(min_set_share=0.05))
    pl = r.planes.sort_values("dip")
    assert len(pl) == 3
    ap = pl["aperture_mm"].to_numpy()
    assert np.isnan(ap[0])  # the dip-20 plane has no opposing wall
    assert np.allclose(ap[1:], 12.0, atol=1.0)


def test_rough_plane_jrc_in_segmentation():
    # down-dip sine roughness A = 1.5 mm, lambda = 6 cm on a 2 m x 1 m plane, 5 mm spacing
    rng = np.random.default_rng(3)
    pts, n = rectangle(
        rng, 45, 300, [0, 0, 0], size=(2.0, 1.0), spacing=0.006, noise=0.0005, wavy=(0.0015, 0.06)
    )
    r = segment_cloud(pts + UTM)
    assert len(r.planes) == 1
    sp = r.flags["spacing_m"]
    dx = 2 * sp
    ana = np.sqrt(2) * (2 * 0.0015 / dx) * np.sin(np.pi * dx / 0.06) / 2 * np.sinc(dx / 0.06)
    assert r.planes["z2"].iloc[0] == pytest.approx(ana, rel=0.15)
    # a 12 mm profile step cannot see JRC-scale asperities: JRC is not reported by default
    assert dx > SegmentConfig().roughness_max_step_m
    assert np.isnan(r.planes["jrc"].iloc[0])
    assert r.planes["roughness_rms_mm"].iloc[0] == pytest.approx(1.5 / np.sqrt(2), rel=0.2)
    # allowed coarser steps: Z2 is scaled to the 1.27 mm interval, (dx / 1.27 mm)^(1 - H)
    r2 = segment_cloud(pts + UTM, config=SegmentConfig(roughness_max_step_m=0.05))
    want = jrc_from_z2(ana * (dx / 1.27e-3) ** 0.3)[0]
    assert abs(r2.planes["jrc"].iloc[0] - want) < 2.0


def test_normal_set_spacing_hand_example():
    from jointmap.params.spacing import (
        joint_groups,
        normal_set_spacing,
        reference_point_m,
        scanline_positions_m,
    )

    # four parallel horizontal joints at z = 0, 0.8, 2.0, 2.6; the one at z = 2.0 has no
    # exposure; the one at z = 0.8 is exposed twice, 5 m apart (0.8 and 0.81: waviness).
    # Scanline through x0 = 0 along +z: joints at 0, 0.8 (weights equal), 2.6 ->
    # gaps 0.805, 1.795: mean 1.3, std 0.7000357..., frequency 1 / 1.3
    n = np.array([[0, 0, 1.0]] * 4)
    c = np.array([[0, 0, 0.0], [0, 0, 0.8], [5, 0, 0.81], [0, 0, 2.6]])
    rms = np.full(4, 0.005)
    ext = np.full(4, 2.0)
    lab = joint_groups(c, n, rms, ext)
    assert lab[1] == lab[2] and len(set(lab.tolist())) == 3
    # equal distance to x0 would give equal weights; here piece 2 is 5 m out, so its
    # weight is 1 / (r^2 + 25 s^2) with s = sqrt(12) r / L
    r, s_ = 0.005, np.sqrt(12) * 0.005 / 2.0
    w1 = 1 / (r**2 + 0.64 * s_**2)
    w2 = 1 / (r**2 + (25 + 0.81**2) * s_**2)
    mid = (w1 * 0.8 + w2 * 0.81) / (w1 + w2)
    res = normal_set_spacing(c, n, rms, ext, np.array([0, 0, 1.0]), np.zeros(3))
    assert res.n_joints == 3 and res.n_gaps == 2
    assert res.mean_m == pytest.approx(1.3, abs=1e-12)
    assert res.std_m == pytest.approx(np.std([mid, 2.6 - mid], ddof=1), rel=1e-9)
    assert res.frequency_per_m == pytest.approx(1 / 1.3)
    np.testing.assert_allclose(res.positions_m, [0.0, mid, 2.6])
    # a tilted joint crosses the scanline where its plane does: normal (0, sin 10, cos 10)
    # through (0, 5, 1) meets the z axis at z = 1 + 5 tan 10 deg
    nt = np.array([[0, np.sin(np.radians(10)), np.cos(np.radians(10))]])
    t = scanline_positions_m(np.array([[0, 5, 1.0]]), nt, [0, 0, 1.0], np.zeros(3))
    assert t[0] == pytest.approx(1 + 5 * np.tan(np.radians(10)), rel=1e-12)
    # a joint 0.3 m off with the same normal is another joint
    assert len(set(joint_groups(c[:2] + [[0, 0, 0], [0, 0, -0.5]], n[:2], rms[:2], ext[:2]))) == 2
    # reference point: point-weighted centroid of all planes
    x0 = reference_point_m(np.array([[0, 0, 0], [4, 0, 0.0]]), [100, 300])
    np.testing.assert_allclose(x0, [3.0, 0, 0])
    one = normal_set_spacing(c[:1], n[:1], rms[:1], ext[:1], n[0], np.zeros(3))
    assert np.isnan(one.mean_m) and one.n_joints == 1


def test_joint_pole_weights_count_each_joint_once():
    from jointmap.segment.pipeline import joint_pole_weights

    # two exposures of one horizontal joint (z = 0 and 0.005, 4 m apart) and one joint
    # 1 m above: the first two share one unit of pole weight
    n = np.array([[0, 0, 1.0]] * 3)
    c = np.array([[0, 0, 0.0], [4, 0, 0.005], [0, 0, 1.0]])
    w = joint_pole_weights(n, c, np.full(3, 0.005), np.full(3, 2.0), max_angle_deg=8.0)
    np.testing.assert_allclose(w, [0.5, 0.5, 1.0])


def test_footprint_cells_raster_and_sparse_paths_and_shared_hull():
    # 3 occupied 0.1 m cells (the compact raster path) ...
    uv = np.array([[0.01, 0.01], [0.05, 0.02], [0.15, 0.01], [0.31, 0.12]])
    assert footprint_area_m2(uv, cell_m=0.1) == pytest.approx(3 * 0.01)
    # ... and 2 cells 1 km apart in 1 mm cells (10^12 raster cells: the sort path)
    far = np.array([[0.0, 0.0], [1000.0, 1000.0]])
    assert footprint_area_m2(far, cell_m=0.001) == pytest.approx(2e-6)
    sq = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0], [1.0, 0.5]])
    trace, area = trace_and_hull_area(sq)
    assert trace == pytest.approx(np.sqrt(5.0)) and area == pytest.approx(2.0)
    assert (trace, area) == (trace_length_m(sq), hull_area_m2(sq))
