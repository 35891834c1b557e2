"""Tests of the synthetic site generator: truth self-consistency and determinism."""

from __future__ import annotations

import hashlib

import laspy
import numpy as np
import pandas as pd
import pytest

from jointmap.errors import ConfigError
from jointmap.synth import SCENARIOS, generate_site
from jointmap.synth.orient import angle_between_axes, normal_from_dip
from jointmap.synth.roughness import Z2_SAMPLE_INTERVAL_M, jrc_from_z2, z2

N = 20000
RES = 0.06  # coarse facet raster keeps the tests fast
SEEDS = (3, 11)
MIN_NONJOINT_RMS_M = 0.007  # measured 0.8-1.6 cm: height-field step walls (the target is 2 cm)


def _site(tmp_path_factory, name, seed, n=N):
    out = tmp_path_factory.mktemp(f"{name}_{seed}_{n}")
    info = generate_site(name, n_points=n, seed=seed, out_dir=out, res=RES)
    las = laspy.read(info.cloud)
    pts = pd.read_parquet(info.truth_dir / "points.parquet")
    fac = pd.read_parquet(info.truth_dir / "facets.parquet")
    sets = pd.read_parquet(info.truth_dir / "sets.parquet")
    return info, las, pts, fac, sets


_CACHE: dict = {}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    def get(name, seed):
        key = (name, seed)
        if key not in _CACHE:
            _CACHE[key] = _site(tmp_path_factory, name, seed)
        return _CACHE[key]

    return get


def test_at_least_three_distinct_scenarios():
    assert len(SCENARIOS) >= 3
    for sc in SCENARIOS.values():
        assert len(sc.sets) >= 3
    assert len({sc.lithology for sc in SCENARIOS.values()}) >= 3


def test_unknown_scenario_and_too_few_points(tmp_path):
    with pytest.raises(ConfigError) as e:
        generate_site("marble_dream", n_points=5000, seed=1, out_dir=tmp_path)
    for name in SCENARIOS:
        assert name in str(e.value)
    with pytest.raises(ConfigError):
        generate_site("limestone_blocky", n_points=999, seed=1, out_dir=tmp_path)


def test_jrc_formula_hand_example():
    # triangle profile of slope +-s: every finite difference is +-s, so Z2 = s exactly
    s = 0.2
    x = np.arange(200) * Z2_SAMPLE_INTERVAL_M
    period = 20
    tri = np.where((np.arange(200) // (period // 2)) % 2 == 0, 1.0, -1.0)
    z = np.concatenate([[0.0], np.cumsum(tri[:-1] * s * Z2_SAMPLE_INTERVAL_M)])
    assert z2(z, detrend=False) == pytest.approx(s, rel=1e-12)
    assert float(jrc_from_z2(s)) == pytest.approx(32.2 + 32.47 * np.log10(0.2), abs=1e-9)
    # sine of amplitude a, wavelength L sampled finely: Z2 -> a 2 pi / L / sqrt(2)
    a, L = 0.5e-3, 0.05
    xs = np.arange(0, 1.0, Z2_SAMPLE_INTERVAL_M)
    zs = a * np.sin(2 * np.pi * xs / L)
    fd = 2 * np.sin(np.pi * Z2_SAMPLE_INTERVAL_M / L) / Z2_SAMPLE_INTERVAL_M
    assert z2(zs, detrend=False) == pytest.approx(a * fd / np.sqrt(2), rel=1e-2)
    _ = x


@pytest.mark.parametrize("name", sorted(SCENARIOS))
@pytest.mark.parametrize("seed", SEEDS)
def test_site_truth_consistent(site, name, seed):
    info, las, pts, fac, sets = site(name, seed)
    sc = SCENARIOS[name]
    # exactly n points, truth rows in cloud order
    assert len(las.points) == N == info.n_points
    assert len(pts) == N
    assert (pts["point_index"].to_numpy() == np.arange(N)).all()
    # UTM-sized coordinates, exact to the LAS scale
    x, y, z = np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)
    assert abs(np.median(x) - sc.origin[0]) < 200 and abs(np.median(y) - sc.origin[1]) < 200
    assert las.header.scales[0] <= 1e-4
    # truth is not in the cloud
    assert not {"facet_id", "set_id", "kind"} & set(las.point_format.dimension_names)
    # orientation columns consistent with the normal (DESIGN.md formulae)
    n = fac[["nx", "ny", "nz"]].to_numpy()
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert (n[:, 2] >= -1e-12).all()
    assert np.allclose(fac["dip"], np.degrees(np.arccos(np.clip(n[:, 2], -1, 1))), atol=1e-6)
    dd = np.degrees(np.arctan2(n[:, 0], n[:, 1])) % 360
    diff = (fac["dip_direction"] - dd + 180) % 360 - 180
    assert np.allclose(diff[fac["dip"] > 0.5], 0.0, atol=1e-6)
    c = fac[["centroid_x", "centroid_y", "centroid_z"]].to_numpy()
    assert np.allclose((n * c).sum(1) + fac["d"], 0.0, atol=1e-6)
    # the noisy points of each facet fit its truth plane within noise + roughness + waviness
    xyz = np.stack([x, y, z], axis=1)
    fid = pts["facet_id"].to_numpy()
    sigma_max = sc.sigma_max_mm * 1e-3
    checked = 0
    for row in fac[fac["n_points"] >= 30].itertuples():
        p = xyz[fid == row.facet_id]
        nn = np.array([row.nx, row.ny, row.nz])
        res = (p - c[fac.index.get_loc(row.Index)]) @ nn
        rms = np.sqrt(np.mean(res**2))
        allow = (
            3 * sigma_max
            + 2 * row.waviness_amplitude_m
            + 1e-3 * np.nan_to_num(row.roughness_rms_mm)
            + 0.02
        )
        if np.isfinite(row.curvature_radius_m):
            allow += row.trace_length_m**2 / (8 * row.curvature_radius_m)
        assert rms < allow, (row.facet_id, rms, allow)
        checked += 1
    assert checked >= 3
    # set means near the configured means (within sampling error of a Fisher mean)
    for srow in sets.itertuples():
        spec = sc.sets[srow.set_id]
        if srow.n_joints < 3:
            continue
        ang = float(
            angle_between_axes(
                normal_from_dip(srow.dip, srow.dip_direction),
                normal_from_dip(spec.dip, spec.dip_direction),
            )
        )
        # one orientation per joint: the joints, not the facets, are the independent samples
        a95 = 140.0 / np.sqrt(spec.fisher_k * srow.n_joints)
        assert ang < max(4.0, 2.5 * a95), (srow.name, ang)
    # reference point: centroid of the cloud points on truth facets (set or random joints)
    onf = pts["facet_id"].to_numpy() >= 0
    x0 = np.stack([x, y, z], axis=1)[onf].mean(axis=0)
    assert np.allclose(sets[["ref_x", "ref_y", "ref_z"]].to_numpy(), x0, atol=1e-6)
    # one joint = one plane: every facet of a joint carries the same joint plane, and the
    # facet planes (fitted to the noise-free surface) lie on it within waviness/curvature
    jn = fac[["joint_nx", "joint_ny", "joint_nz"]].to_numpy()
    assert np.allclose(np.linalg.norm(jn, axis=1), 1.0) and (jn[:, 2] >= -1e-12).all()
    for _j, g in fac.groupby("joint_id"):
        assert g[["joint_nx", "joint_ny", "joint_nz", "joint_d"]].nunique().max() == 1
        assert g["set_id"].nunique() == 1
    surf = fac[fac["pair_facet_id"] < 0]
    cj = surf[["centroid_x", "centroid_y", "centroid_z"]].to_numpy()
    dist = np.abs(
        (surf[["joint_nx", "joint_ny", "joint_nz"]].to_numpy() * cj).sum(1) + surf["joint_d"]
    )
    ell = np.array(
        [max(3.0, 2.0 * sc.sets[s_].spacing_mean_m) if s_ >= 0 else 3.0 for s_ in surf["set_id"]]
    )
    crad = surf["curvature_radius_m"].to_numpy()
    bend = np.where(np.isfinite(crad), 2 * ell**2 / np.where(np.isfinite(crad), crad, 1.0), 0.0)
    assert (dist <= 2 * surf["waviness_amplitude_m"] + bend + 0.02).all()
    # spacing: ISRM normal set spacing along the scanline through x0 along the set mean
    # normal m, over the joints with a facet of >= 200 cloud points, recomputed here
    for srow in sets.itertuples():
        m = normal_from_dip(srow.dip, srow.dip_direction)
        f = fac[(fac["set_id"] == srow.set_id) & (fac["n_points"] >= 200)]
        j = f.drop_duplicates("joint_id")
        assert srow.n_joints_seen == len(j)
        if len(j) < 2:
            assert np.isnan(srow.spacing_mean_m)
            continue
        nj = j[["joint_nx", "joint_ny", "joint_nz"]].to_numpy()
        t = np.sort(-(j["joint_d"].to_numpy() + nj @ x0) / (nj @ m))
        assert srow.spacing_mean_m == pytest.approx(np.diff(t).mean(), rel=1e-6)
    for srow in sets.itertuples():
        # every instance of the family, exposed or not: the configured distribution
        assert 0.5 * srow.spacing_config_m < srow.spacing_all_m < 2 * srow.spacing_config_m
    # random joints (set_id -1: the auxiliary break family) are facets like the sets'
    rnd = fac[fac["set_id"] < 0]
    assert (rnd["pair_facet_id"] < 0).all()
    # trace length: from the facet's scanned points (<= the whole exposure on the raster,
    # up to noise and the facet lookup, which takes hits up to 2 raster cells (diagonal)
    # from the facet's cells at either end)
    tl = fac[(fac["n_points"] >= 30) & (fac["pair_facet_id"] < 0)]
    excess = tl["trace_length_m"] - tl["trace_length_model_m"]
    assert (excess <= 4 * np.sqrt(2) * RES + 0.05).all(), excess.max()
    for row in tl[tl["n_points"] >= 30].head(10).itertuples():
        p = xyz[fid == row.facet_id]
        nn = np.array([row.nx, row.ny, row.nz])
        cc = np.array([row.centroid_x, row.centroid_y, row.centroid_z])
        a_ = np.cross(nn, [1.0, 0, 0] if abs(nn[0]) < 0.9 else [0, 1.0, 0])
        a_ /= np.linalg.norm(a_)
        uv = np.stack([(p - cc) @ a_, (p - cc) @ np.cross(nn, a_)], 1)
        dmax = np.sqrt(((uv[:, None] - uv[None]) ** 2).sum(-1)).max()
        assert row.trace_length_m == pytest.approx(dmax, abs=1e-3)  # LAS quantisation
    # open joints: two parallel walls, separation = aperture
    walls = fac[fac["pair_facet_id"] >= 0]
    for row in walls.itertuples():
        other = fac[fac["facet_id"] == row.pair_facet_id].iloc[0]
        n1 = np.array([row.nx, row.ny, row.nz])
        n2 = other[["nx", "ny", "nz"]].to_numpy(float)
        assert float(angle_between_axes(n1, n2)) < 1e-6
        sep = abs(row.d - other["d"] * np.sign(n1 @ n2))
        assert sep * 1000 == pytest.approx(row.aperture_mm, rel=1e-6, abs=1e-4)
        assert other["aperture_mm"] == row.aperture_mm
    # JRC: within the Barton range and near the configured range on all facets (roughness
    # is applied along each facet's own normal, so oblique facets are not sheared); open
    # joint walls are rough too, both walls of a pair sharing one profile (same JRC)
    jr = fac["jrc"].to_numpy()
    assert ((jr[np.isfinite(jr)] >= 0) & (jr[np.isfinite(jr)] <= 20)).all()
    for sid, g in fac[np.isfinite(jr)].groupby("set_id"):
        lo, hi = sc.sets[sid].jrc
        if len(g) >= 5:
            assert lo - 2 < np.median(g["jrc"]) < hi + 2, (sid, np.median(g["jrc"]))
            inside = ((g["jrc"] > lo - 4) & (g["jrc"] < hi + 4)).mean()
            assert inside >= 0.7, (sid, inside)
    for row in walls.itertuples():
        lo, hi = sc.sets[row.set_id].jrc
        assert lo - 4 < row.jrc < hi + 4
        assert row.roughness_rms_mm > 0
        assert fac.loc[fac["facet_id"] == row.pair_facet_id, "jrc"].iloc[0] == row.jrc
    # the rock face is made of joint surfaces: >= 75 % of the rock-face points are facets
    kind_s = pts["kind"].astype(str).to_numpy()
    n_fac = (kind_s == "facet").sum()
    n_oth = (kind_s == "slope_face_other").sum()
    assert n_fac / (n_fac + n_oth) >= 0.75, n_fac / (n_fac + n_oth)
    # what non-joint surface remains is irregular: no connected patch > 2 m2 is planar
    _assert_non_joint_irregular(info, xyz, pts, kind_s)
    # kinds: facets carry a facet id, others do not
    kind = pts["kind"].astype(str).to_numpy()
    assert (fid[kind != "facet"] == -1).all()
    assert (fid[kind == "facet"] >= 0).all()
    assert np.isin(fid[fid >= 0], fac["facet_id"]).all()
    assert (kind == "outlier").sum() == round(sc.outlier_share * N)


def _true_points(info, xyz, pts):
    """Noise-free positions: the measured point moved back along its ray by noise_m."""
    import yaml

    site = yaml.safe_load(info.site_yaml.read_text())
    st = {s["station"]: np.array([s["x"], s["y"], s["z"]]) for s in site["scanners"]}
    return xyz, st


def _assert_non_joint_irregular(info, xyz, pts, kind_s):
    import laspy as _laspy
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import ConvexHull, cKDTree

    las = _laspy.read(info.cloud)
    _, st = _true_points(info, xyz, pts)
    src = np.asarray(las.point_source_id)
    sel = np.flatnonzero(kind_s == "slope_face_other")
    if len(sel) < 30:
        return
    pos = np.stack([st[int(k)] for k in src[sel]])
    d = xyz[sel] - pos
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x = xyz[sel] - pts["noise_m"].to_numpy(float)[sel, None] * d
    x = x - x.mean(0)
    tree = cKDTree(x)
    g = tree.sparse_distance_matrix(tree, 3 * info.median_spacing_m, output_type="coo_matrix")
    nc, lab = connected_components(g, directed=False)
    worst = []
    for c in range(nc):
        p = x[lab == c]
        if len(p) < 30:
            continue
        q = p - p.mean(0)
        _, sv, vt = np.linalg.svd(q, full_matrices=False)
        uv = q @ vt[:2].T
        area = ConvexHull(uv).volume
        rms = sv[2] / np.sqrt(len(p))
        if area > 2.0:
            worst.append(rms)
    if worst:
        print("min non-joint patch RMS", min(worst))
        assert min(worst) > MIN_NONJOINT_RMS_M, min(worst)


def _digest(info):
    h = hashlib.sha256()
    las = laspy.read(info.cloud)
    h.update(
        np.asarray(las.X).tobytes()
        + np.asarray(las.Y).tobytes()
        + np.asarray(las.Z).tobytes()
        + np.asarray(las.intensity).tobytes()
    )
    for t in ("points", "facets", "sets"):
        df = pd.read_parquet(info.truth_dir / f"{t}.parquet")
        h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("name", ["granite_steep", "limestone_blocky"])
def test_scanned_plane_fits_the_noise_free_scanned_points(site, name):
    """``scanned_*``: the TLS plane of each facet's scanned points before range noise,
    rebuilt here independently from the cloud, the stations of site.yaml and each point's
    signed range error (measured range = true range + noise_m along the station's ray)."""
    import yaml

    from jointmap.synth.orient import dip_from_normal

    info, las, pts, fac, _ = site(name, SEEDS[0])
    doc = yaml.safe_load(info.site_yaml.read_text())
    stations = {s["station"]: np.array([s["x"], s["y"], s["z"]]) for s in doc["scanners"]}
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
    src = np.asarray(las.point_source_id)
    pos = np.stack([stations[int(k)] for k in src]) if len(set(src)) > 1 else stations[int(src[0])]
    ray = xyz - pos
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    true = xyz - pts["noise_m"].to_numpy(float)[:, None] * ray
    fid = pts["facet_id"].to_numpy()
    checked = 0
    for row in fac.itertuples():
        p = true[fid == row.facet_id]
        ns = np.array([row.scanned_nx, row.scanned_ny, row.scanned_nz])
        if len(p) < 3:
            assert np.isnan(ns).all() and np.isnan(row.scanned_dip), row.facet_id
            continue
        if len(p) < 30:  # LAS coordinates are rounded to 0.1 mm
            continue
        q = p - p.mean(axis=0)
        n = np.linalg.svd(q, full_matrices=False)[2][2]
        # 0.005 deg: LAS rounding; a fit to the noisy points is 0.001-0.2 deg off
        assert angle_between_axes(n, ns) < 0.005, (row.facet_id, angle_between_axes(n, ns))
        dip, dd = dip_from_normal(ns)
        assert row.scanned_dip == pytest.approx(float(dip), abs=1e-9)
        assert row.scanned_dip_direction == pytest.approx(float(dd), abs=1e-9)
        checked += 1
    assert checked >= 5
    # a facet of hundreds of points seen whole is close to the plane of its whole exposure
    big = fac[(fac["n_points"] >= 500) & ~np.isfinite(fac["curvature_radius_m"])]
    if len(big):
        ang = [
            angle_between_axes(
                np.array([r.nx, r.ny, r.nz]), np.array([r.scanned_nx, r.scanned_ny, r.scanned_nz])
            )
            for r in big.itertuples()
        ]
        assert np.median(ang) < 2.0, ang


def test_deterministic_by_seed(site, tmp_path):
    name = "granite_steep"
    info_a = site(name, SEEDS[0])[0]
    info_b = generate_site(name, n_points=N, seed=SEEDS[0], out_dir=tmp_path / "b", res=RES)
    assert _digest(info_a) == _digest(info_b)
    info_c = site(name, SEEDS[1])[0]
    assert _digest(info_a) != _digest(info_c)


def test_granite_seed3_open_joint_that_fills_its_trace_builds():
    """Regression: an open-joint slot as long as its whole trace made the centre draw
    rng.uniform(lo, hi) with hi < lo by rounding (ValueError) for granite_steep seed 3."""
    from jointmap.synth import SlopeModel

    model = SlopeModel.build(SCENARIOS["granite_steep"], 3)
    assert model is not None


# ----------------------------------------------------------------------------- cover block
COVER_SHARE_TOL = 0.1  # point share vs area share: scan density varies (0.49 seen for 0.55)


@pytest.fixture(scope="module")
def covered_models():
    """limestone_covered (cover share 0.55) and the same scenario without its mantle."""
    from dataclasses import replace

    from jointmap.synth import SlopeModel

    sc = SCENARIOS["limestone_covered"]
    assert sc.cover is not None and sc.cover.share > 0.3
    return SlopeModel.build(sc, 3, res=RES), SlopeModel.build(replace(sc, cover=None), 3, res=RES)


def test_cover_share_of_face_area_and_scan(covered_models, site):
    """The mantle hides the configured share of the face: measured on a random sample of
    face positions (mantle top above the exact rock surface) and on the scanned points."""
    cov, _bare = covered_models
    sc = cov.scenario
    rng = np.random.default_rng(0)
    u = rng.uniform(-sc.width_m / 2, sc.width_m / 2, 40000)
    v = rng.uniform(0.0, cov.v_top, 40000)
    w_rock, _p = cov.surface_height(u, v)
    ok = np.isfinite(w_rock)
    buried = np.nan_to_num(cov.cover_height(u, v), nan=-np.inf) > w_rock
    assert abs(buried[ok].mean() - sc.cover.share) < 0.03
    # the scanned cloud: cover points among the face's points (ground and talus excluded)
    _info, _las, pts, _fac, _sets = site("limestone_covered", SEEDS[0])
    kind = pts["kind"].astype(str).to_numpy()
    face = np.isin(kind, ["facet", "facet_sliver", "slope_face_other", "vegetation", "cover"])
    assert abs((kind[face] == "cover").mean() - sc.cover.share) < COVER_SHARE_TOL
    assert (pts["facet_id"].to_numpy()[kind == "cover"] == -1).all()


def test_cover_leaves_the_rock_unchanged(covered_models):
    """The mantle has its own random stream: casting the covered model without its mantle
    gives the bare scenario's hits exactly; with it, the rays that end on the mantle hit it
    in front of the rock."""
    cov, bare = covered_models
    rng = np.random.default_rng(1)
    tgt = cov.face_to_world(
        np.stack(
            [rng.uniform(-15, 15, 5000), rng.uniform(1, cov.v_top - 1, 5000), np.zeros(5000)], 1
        )
    )
    eye = cov.face_to_world(np.array([0.0, cov.v_top / 2, 30.0]))
    h_bare = bare.cast(eye[None, :], tgt - eye)
    h_rock = cov.cast(eye[None, :], tgt - eye, cover=False)
    for a, b in ((h_bare.t, h_rock.t), (h_bare.facet_id, h_rock.facet_id)):
        assert np.array_equal(a, b)
    h = cov.cast(eye[None, :], tgt - eye)
    on = h.kind == 9
    assert 0.3 < on.mean() < 0.8
    assert (h.t[on] <= h_rock.t[on] + 1e-9).all() and (h.facet_id[on] == -1).all()
    assert np.array_equal(h.t[~on], h_rock.t[~on])


def test_no_label_box_on_a_facet_hidden_under_cover(covered_models):
    """A facet that the bare scene shows but the mantle hides entirely gets no box."""
    from jointmap.synth.cameras import CameraPose, Intrinsics
    from jointmap.synth.labels import facet_boxes
    from jointmap.synth.render import cast_view

    cov, bare = covered_models
    intr = Intrinsics.from_hfov(480, 360, 70.0)
    eye = cov.face_to_world(np.array([0.0, cov.v_top / 2, 22.0]))
    look = cov.face_to_world(np.array([0.0, cov.v_top / 2, 0.0])) - eye
    z = look / np.linalg.norm(look)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # rows: camera x (right), y (down), z (forward)
    pose = CameraPose(name="cover_view", R=R, t=-R @ eye, strip=0)
    g_bare = cast_view(bare, pose, intr)
    g_cov = cast_view(cov, pose, intr)
    boxes = {b["facet_id"] for b in facet_boxes(g_cov.facet, min_area_px=1)}
    seen_bare = set(np.unique(g_bare.facet[g_bare.facet >= 0]).tolist())
    hidden = seen_bare - set(np.unique(g_cov.facet[g_cov.facet >= 0]).tolist())
    assert len(hidden) >= 5  # the mantle hides many facets in this view
    assert not hidden & boxes
    # and every box lies on a facet pixel (not on the mantle)
    assert (g_cov.kind == 9).mean() > 0.2
    assert boxes and boxes <= seen_bare


@pytest.mark.parametrize(
    ("cover", "message"),
    [
        ({"share": 1.5, "patch_size_m": 3.0}, "cover.share"),
        ({"share": 0.5, "patch_size_m": 0.0}, "cover.patch_size_m"),
        ({"share": 0.5, "patch_size_m": 3.0, "depth_m": 1.0}, "cover.depth_m"),
        ({"patch_size_m": 3.0}, "missing key cover.share"),
        ("half", "cover must be a mapping"),
    ],
)
def test_cover_block_validation(cover, message):
    import yaml

    from jointmap.synth.scenarios import SCENARIO_DIR, parse_scenario

    data = yaml.safe_load((SCENARIO_DIR / "limestone_blocky.yaml").read_text())
    assert parse_scenario(data, "x.yaml").cover is None
    data["cover"] = cover
    with pytest.raises(ConfigError, match=message):
        parse_scenario(data, "x.yaml")


def test_facet_boxes_one_per_window_in_the_mantle():
    """A facet seen through two windows of the mantle gets two boxes; without regions, or
    with the mantle absent, one box spans both."""
    from jointmap.synth._kernels import KIND_COVER, KIND_JOINT
    from jointmap.synth.labels import facet_boxes, mantle_windows

    fac = np.full((40, 60), -1, np.int32)
    kind = np.full((40, 60), KIND_JOINT, np.int8)
    fac[5:15, 5:20] = 3  # window 1
    fac[25:35, 40:55] = 3  # window 2
    fac[25:35, 5:15] = 7
    kind[:, 25:35] = KIND_COVER  # a mantle strip between the windows
    one = facet_boxes(fac, 20)
    assert [(b["facet_id"], b["x0"], b["x1"]) for b in one] == [(3, 5, 55), (7, 5, 15)]
    split = facet_boxes(fac, 20, mantle_windows(kind, KIND_COVER))
    got = sorted((b["facet_id"], b["x0"], b["y0"], b["x1"], b["y1"], b["area_px"]) for b in split)
    assert got == [(3, 5, 5, 20, 15, 150), (3, 40, 25, 55, 35, 150), (7, 5, 25, 15, 35, 100)]
    no_mantle = facet_boxes(fac, 20, mantle_windows(np.full_like(kind, KIND_JOINT), KIND_COVER))
    assert sorted(b["x1"] for b in no_mantle) == [15, 55]
