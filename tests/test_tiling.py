"""Tiled segmentation (jointmap.segment.tiling) against an untiled run and the truth."""

from __future__ import annotations

import numpy as np
import pytest
from _synth_planes import UTM, rectangle

from jointmap.evaluate.metrics import evaluate_segmentation, match_planes
from jointmap.params.orientation import axial_angle_deg, dip_dipdir2normal
from jointmap.segment import SegmentConfig, segment_cloud, tiling
from jointmap.segment.planes import moments_fit
from jointmap.segment.tiling import (
    auto_tile_size_m,
    border_merge_pairs,
    make_grid,
    segment_tiled,
)

SETS = ((40.0, 120.0), (75.0, 250.0), (10.0, 355.0))
PITCH = 2.2
TILE = 4.4  # 2 x 2 tiles; core borders at x = 0 and y = 0 (local)


def _site(seed=0):
    """16 rectangles on a 4 x 4 lattice (pitch 2.2 m, none on a border) and 5 raised ones
    centred on the tile borders x = 0 / y = 0 (one on both), three sets; plus clutter."""
    rng = np.random.default_rng(seed)
    cen = [(x, y, 0.0) for x in (-3.3, -1.1, 1.1, 3.3) for y in (-3.3, -1.1, 1.1, 3.3)]
    cen += [(0.0, 0.0, 3.0), (0.0, 2.2, 3.0), (0.0, -2.2, 3.0), (2.2, 0.0, 3.0), (-2.2, 0.0, 3.0)]
    pts, lab, on_border = [], [], []
    for i, c in enumerate(cen):
        dip, dd = SETS[i % 3]
        q, _ = rectangle(rng, dip, dd, c, size=(1.6, 1.4), spacing=0.02, noise=0.002)
        pts.append(q)
        lab.append(np.full(len(q), i))
        on_border.append(i >= 16)
    xyz = np.concatenate(pts)
    label = np.concatenate(lab)
    lo, hi = xyz.min(0), xyz.max(0)
    xyz = np.concatenate([xyz, rng.uniform(lo, hi, size=(2000, 3))])
    label = np.concatenate([label, np.full(2000, -1)])
    perm = rng.permutation(len(xyz))
    return xyz[perm] + UTM, label[perm], np.array(on_border)


@pytest.fixture(scope="module")
def runs():
    xyz, label, on_border = _site()
    cfg = SegmentConfig()
    untiled = segment_cloud(xyz, config=cfg)
    tiled = segment_tiled(xyz, config=cfg, tile_size_m=TILE)
    return xyz, label, on_border, untiled, tiled


def test_grid_cores_partition_the_cloud():
    rng = np.random.default_rng(1)
    xy = rng.uniform([0, 0], [10, 6], size=(20000, 2))
    g = make_grid(xy, 3.0, 0.5)
    assert (g.nx, g.ny) == (4, 2)
    own = g.tile_of(xy)
    for t in range(g.n_tiles):
        ext = g.extended_mask(xy, t)
        assert ext[own == t].all()  # the core is inside the extended region
        # and the margin is at most overlap_m wide beyond the core's points
        ix, iy = t % g.nx, t // g.nx
        cx0, cy0 = g.x0 + ix * 3.0, g.y0 + iy * 3.0
        dx = np.maximum(np.maximum(cx0 - xy[ext, 0], xy[ext, 0] - cx0 - 3.0), 0)
        dy = np.maximum(np.maximum(cy0 - xy[ext, 1], xy[ext, 1] - cy0 - 3.0), 0)
        assert dx.max() <= 0.5 + 1e-9 and dy.max() <= 0.5 + 1e-9
    # automatic size: about the target per core, never over 1.25 x
    size = auto_tile_size_m(xy, 5000)
    counts = np.bincount(make_grid(xy, size, 0).tile_of(xy))
    assert counts.max() <= 1.25 * 5000 and len(counts) >= 3


def test_border_merge_pairs_rules():
    n = np.array([[0, 0, 1.0], [0, 0, 1.0], [1.0, 0, 0], [0, 0, 1.0]])
    # points of tile 0's margin owned by tile 1: tile 0 says plane 0, the owner says 1
    # on 40 of them (same normal: merge), plane 2 (perpendicular) on 30: no merge; plane 3
    # shares 5 points out of 100 of its own: no merge
    tl = np.r_[np.zeros(40), np.zeros(30), np.zeros(5), np.full(95, -1)].astype(int)
    ol = np.r_[np.ones(40), np.full(30, 2), np.full(5, 3), np.full(95, 3)].astype(int)
    ot = np.ones(len(tl), int)
    pairs = border_merge_pairs(tl, ol, ot, n, max_angle_deg=8.0)
    assert pairs.tolist() == [[0, 1]]


def test_tiled_run_covers_four_tiles_and_merges_border_planes(runs):
    *_, tiled = runs
    assert tiled.flags["tiled"] and tiled.flags["n_tiles"] == 4
    assert tiled.flags["status"] == "ok"
    assert tiled.flags["n_border_merges"] >= 5
    assert len(tiled.plane_id) == len(runs[0])


def test_same_sets_as_untiled(runs):
    *_, untiled, tiled = runs
    assert len(tiled.sets) == len(untiled.sets) == 3
    a = dip_dipdir2normal(untiled.sets["dip"].to_numpy(), untiled.sets["dip_direction"].to_numpy())
    b = dip_dipdir2normal(tiled.sets["dip"].to_numpy(), tiled.sets["dip_direction"].to_numpy())
    for i in range(len(a)):
        assert axial_angle_deg(a[i : i + 1], b).min() < 1.0


def test_planes_match_untiled_one_to_one(runs):
    *_, untiled, tiled = runs
    m = match_planes(untiled.plane_id, tiled.plane_id, min_iou=0.9)
    assert len(m.facet_id) >= 0.95 * len(untiled.planes)
    assert len(tiled.planes) <= len(untiled.planes) + 1
    # matched planes carry the same set (set ids are global: compare orientation of sets)
    us = untiled.planes.set_index("plane_id").loc[m.facet_id, "set_id"].to_numpy()
    ts = tiled.planes.set_index("plane_id").loc[m.plane_id, "set_id"].to_numpy()
    pairs = {(int(u), int(t)) for u, t in zip(us, ts, strict=True)}
    assert len({u for u, _ in pairs}) == len(pairs)  # one tiled set per untiled set


def test_no_plane_split_at_a_tile_border(runs):
    xyz, label, on_border, untiled, tiled = runs
    g = make_grid(xyz[:, :2], TILE, 0.0)
    own = g.tile_of(xyz[:, :2])
    n_cross = 0
    for pid in range(len(untiled.planes)):
        m = untiled.plane_id == pid
        if len(np.unique(own[m])) < 2:
            continue
        n_cross += 1
        t = tiled.plane_id[m]
        t = t[t >= 0]
        assert np.bincount(t).max() >= 0.95 * m.sum(), pid
    assert n_cross >= 5
    # every truth plane centred on a border is one tiled plane
    mt = match_planes(label, tiled.plane_id, min_iou=0.9)
    assert set(np.flatnonzero(on_border)) <= set(mt.facet_id.tolist())


def test_truth_metrics_close_to_untiled(runs):
    xyz, label, _, untiled, tiled = runs
    out = {}
    for name, r in (("untiled", untiled), ("tiled", tiled)):
        m = match_planes(label, r.plane_id, min_iou=0.5)
        pl = r.planes.set_index("plane_id").loc[m.plane_id]
        nt = dip_dipdir2normal(*np.array([SETS[i % 3] for i in m.facet_id]).T)
        ang = axial_angle_deg(pl[["nx", "ny", "nz"]].to_numpy(), nt)
        out[name] = (len(m.facet_id) / 21, float(np.mean(m.iou)), float(np.sqrt(np.mean(ang**2))))
    assert out["tiled"][0] >= out["untiled"][0] - 0.05 and out["tiled"][0] >= 0.95
    assert out["tiled"][1] >= out["untiled"][1] - 0.02
    assert out["tiled"][2] <= out["untiled"][2] + 0.2


def test_segment_stage_tiles_large_clouds_with_rois(tmp_path):
    """The stage routes clouds above ``tile_max_points`` to the tiled path; ROI-guided."""
    import pandas as pd

    from jointmap.ingest import ingest_cloud
    from jointmap.io import read_cloud, read_provenance, write_cloud, write_table
    from jointmap.segment.stage import segment_stage

    xyz, label, _ = _site(seed=3)
    raw = write_cloud(tmp_path / "raw.las", xyz)
    ingest_cloud(raw, tmp_path / "cloud.laz", tmp_path / "stats.parquet")
    # ROI 0: truth planes 0-3 (inside tiles), ROI 1: plane 16 (centred on both borders)
    rois = [np.flatnonzero((label >= 0) & (label < 4)), np.flatnonzero(label == 16)]
    members = pd.DataFrame(
        {
            "roi_id": np.concatenate([np.full(len(r), i, np.int32) for i, r in enumerate(rois)]),
            "point_id": np.concatenate(rois),
        }
    )
    write_table(members, tmp_path / "members.parquet", stage="roi")
    res = segment_stage(
        tmp_path / "cloud.laz",
        tmp_path / "labels.laz",
        tmp_path / "planes.parquet",
        members_path=tmp_path / "members.parquet",
        config={"tile_max_points": 1000, "tile_size_m": TILE},
    )
    prov = read_provenance(tmp_path / "planes.parquet")
    assert prov["flags"]["tiled"] is True and prov["flags"]["n_tiles"] == 4
    planes = pd.read_parquet(tmp_path / "planes.parquet")
    assert len(planes) == 5 == len(res.planes)
    lab = read_cloud(tmp_path / "labels.laz")
    # DESIGN.md: every input point, in input order; plane_id int32, set_id int16, roi_id int32
    assert len(lab.xyz) == len(xyz)
    np.testing.assert_allclose(lab.xyz, xyz, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(lab.dims["point_id"]), np.arange(len(xyz)))
    for dim, dt in (("plane_id", np.int32), ("set_id", np.int16), ("roi_id", np.int32)):
        assert np.asarray(lab.dims[dim]).dtype == dt, dim
    pid = np.asarray(lab.dims["plane_id"])
    # each labelled point lies on the plane its label names (labels are not shuffled)
    pl = planes.set_index("plane_id").loc[pid[pid >= 0]]
    nrm = pl[["nx", "ny", "nz"]].to_numpy()
    dist = np.abs(np.einsum("ij,ij->i", lab.xyz[pid >= 0], nrm) + pl["d"].to_numpy())
    assert np.quantile(dist, 0.99) < 0.02
    assert (pid[np.isin(label, [0, 1, 2, 3, 16], invert=True)] == -1).all()
    for t, roi in ((0, 0), (1, 0), (2, 0), (3, 0), (16, 1)):
        got = pid[label == t]
        best = np.bincount(got[got >= 0]).argmax()
        assert np.mean(got == best) > 0.95
        assert planes.set_index("plane_id").loc[best, "roi_id"] == roi


def test_border_merge_one_to_one():
    """Plane 0 of tile A covers two coplanar planes (1, 2) of tile B in the overlap: only the
    one sharing most points merges (no chaining of distinct planes through one)."""
    n = np.array([[0, 0, 1.0]] * 3)
    tl = np.zeros(100, int)
    ol = np.r_[np.ones(60), np.full(40, 2)].astype(int)
    ot = np.ones(100, int)
    assert border_merge_pairs(tl, ol, ot, n, max_angle_deg=8.0).tolist() == [[0, 1]]
    both = border_merge_pairs(tl, ol, ot, n, max_angle_deg=8.0, one_to_one=False)
    assert both.tolist() == [[0, 1], [0, 2]]


def test_chunked_moments_and_plane_gather_match_reference(monkeypatch):
    rng = np.random.default_rng(4)
    xyz = rng.normal(size=(5003, 3)) * [5.0, 3.0, 0.2] + UTM
    lab = rng.integers(-1, 7, len(xyz)).astype(np.int32)
    origin = xyz.mean(axis=0)
    real = tiling._chunks
    monkeypatch.setattr(tiling, "_chunks", lambda n, chunk=None: real(n, 331))
    got = tiling._moments(xyz, lab, 7, origin)
    ref = moments_fit(xyz - origin, lab.astype(np.int64), 7)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-9, atol=1e-9)
    cnt = np.bincount(lab[lab >= 0], minlength=7)
    roi = rng.integers(-1, 3, len(xyz)).astype(np.int32)
    seen = list(tiling._points_by_plane(xyz, lab, roi.__getitem__, origin, cnt, budget=900))
    assert len(seen) == 7
    for i, (q, r) in enumerate(seen):
        rows = np.flatnonzero(lab == i)  # input order
        np.testing.assert_array_equal(q, xyz[rows] - origin)
        np.testing.assert_array_equal(r, roi[rows])


@pytest.fixture(scope="module")
def synth_runs(tmp_path_factory):
    """A small generated site (the project's generator, with truth), segmented untiled and
    in forced tiles (13 tiles), with a working-set cap small enough that the untiled run
    coarsens its voxel, as on a 12.8 M cloud with the default cap."""
    import pandas as pd

    from jointmap.io import read_cloud
    from jointmap.synth import generate_site

    d = tmp_path_factory.mktemp("synth_tiled")
    generate_site("limestone_blocky", n_points=150_000, seed=1, out_dir=d, res=0.1)
    xyz = read_cloud(d / "cloud.las").xyz
    truth = {
        "facet": pd.read_parquet(d / "truth" / "points.parquet")["facet_id"].to_numpy(),
        "facets": pd.read_parquet(d / "truth" / "facets.parquet"),
        "sets": pd.read_parquet(d / "truth" / "sets.parquet"),
    }
    cfg = SegmentConfig(max_working_points=24_000, tile_points=40_000)
    untiled = segment_cloud(xyz, config=cfg)
    real = tiling._chunks
    with pytest.MonkeyPatch.context() as mp:  # many chunks: exercise the chunk boundaries
        mp.setattr(tiling, "_chunks", lambda n, chunk=None: real(n, 9_973))
        tiled = segment_tiled(xyz, config=cfg)
    score = {
        name: evaluate_segmentation(
            truth["facet"], r.plane_id, truth["facets"], r.planes, truth["sets"], r.sets
        )
        for name, r in (("untiled", untiled), ("tiled", tiled))
    }
    return untiled, tiled, score


def test_tiles_work_at_the_untiled_resolution(synth_runs):
    untiled, tiled, _ = synth_runs
    assert tiled.flags["tiled"] and tiled.flags["n_tiles"] >= 4
    assert untiled.flags["voxel_m"] > 2.5 * untiled.flags["spacing_m"]  # the cap coarsened it
    assert tiled.flags["voxel_m"] == pytest.approx(untiled.flags["voxel_m"], rel=0.05)


def test_tiled_scores_like_untiled_against_truth(synth_runs):
    *_, score = synth_runs
    u, t = score["untiled"], score["tiled"]
    assert u["recall"] > 0.6  # the untiled reference itself works on this site
    assert t["recall"] >= u["recall"] - 0.05
    # at most two planes' worth of precision (~38 planes of >= 200 points here: one plane
    # is 0.026; the tiled run holds one unmatched plane more, and one match fewer)
    assert t["precision"] >= u["precision"] - 2.0 / u["n_pred_planes_counted"] - 1e-9
    assert t["mean_iou"] >= u["mean_iou"] - 0.03
    assert t["dip_rmse_deg"] <= u["dip_rmse_deg"] + 0.3
    assert t["dip_direction_rmse_deg"] <= u["dip_direction_rmse_deg"] + 0.5


def test_tiled_result_arrays_are_compact_and_complete(synth_runs):
    untiled, tiled, _ = synth_runs
    n = len(untiled.plane_id)
    for r in (untiled, tiled):
        assert r.plane_id.dtype == np.int32 and r.plane_id.shape == (n,)
        assert r.set_id.dtype == np.int16 and r.roi_id.dtype == np.int32
        assert r.normals.dtype == np.float32 and r.normals.shape == (n, 3)
    # labels name existing planes; set ids agree with the plane table
    pid = tiled.plane_id
    assert pid.max() == len(tiled.planes) - 1 and pid.min() >= -1
    np.testing.assert_array_equal(
        tiled.set_id[pid >= 0], tiled.planes["set_id"].to_numpy()[pid[pid >= 0]]
    )
    assert (tiled.set_id[pid < 0] == -1).all()
    np.testing.assert_array_equal(np.bincount(pid[pid >= 0]), tiled.planes["n_points"])
