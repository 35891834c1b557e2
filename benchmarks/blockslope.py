"""An independent test generator: a blocky rock slope ray-cast from a terrestrial scanner.

It shares no code and no modelling choice with ``jointmap.synth`` (which rasters a height
field): here the rock mass is cut by three joint sets into convex blocks (every cell of
the arrangement of the joint planes), the excavation keeps the blocks whose centre lies
behind a design slope face (with a random overbreak), every kept block is meshed, and a
scanner in front of the toe casts rays at the mesh (Open3D ``RaycastingScene``). Every
visible surface is therefore a face of a joint, exactly planar, and a facet (one
connected exposure of one joint plane) can span several blocks. On top: Gaussian range
noise along the ray and a smooth roughness field (a few sinusoids, centimetre to metre
wavelengths) along the joint normal. Truth, in the column names ``evaluate_segmentation``
reads: per point the facet, per facet its joint's plane and its trace length (maximum
extension of its points on the plane), per set the mean orientation and a reference point
for the ISRM scanline spacing of the seen joints.

Frame: x = East, y = North, z = Up, metres.

Usage::

    python benchmarks/blockslope.py                   # 4 variants x 3 seeds, 300 k rays
    python benchmarks/blockslope.py --seeds 0 --n-rays 100000
    python benchmarks/blockslope.py --seeds 3 --write-site /tmp/bs3   # a site for the workflow

Tables are printed and written to ``benchmarks/results/blockslope.md``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

RESULTS = Path(__file__).resolve().parent / "results"


@dataclass
class BlockSlope:
    """Parameters of one site (defaults: a 24 m wide, 12 m high face dipping 65/180)."""

    seed: int = 0
    n_rays: int = 300_000
    face_dip: float = 65.0
    face_dip_direction: float = 180.0
    height_m: float = 12.0
    width_m: float = 24.0
    # (dip, dip direction, mean spacing m) of the three joint sets; None: drawn from seed
    sets: tuple | None = None
    fisher_k: float = 400.0  # scatter of the joint planes about their set
    overbreak_spacings: float = 0.45  # random offset of the excavation, in block sizes
    scanner_distance_m: float = 22.0
    scanner_height_m: float = 1.6
    range_noise_m: float = 0.003
    roughness_m: float = 0.002  # RMS of the smooth relief along the joint normal
    # scan stations along strike (n_rays shared among them), each registered to the
    # common frame with a rigid error: a translation N(0, registration_error_m) per axis
    # and a rotation N(0, registration_error_m / 10 m) rad about each axis
    n_stations: int = 1
    station_spread_m: float = 16.0
    registration_error_m: float = 0.0
    # ray pattern: uniform random in azimuth / elevation, or a regular angular grid like a
    # TLS scanner's (equal steps; rows of points that spread apart at grazing incidence)
    scan_grid: bool = False
    origin: tuple = (400_000.0, 5_000_000.0, 300.0)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _normal(dip, dd):
    """Upward unit normal of a plane of dip / dip direction (deg)."""
    a, b = np.radians(dip), np.radians(dd)
    return np.array([np.sin(a) * np.sin(b), np.sin(a) * np.cos(b), np.cos(a)])


def _dip_dd(n):
    n = np.where(n[..., 2:3] < 0, -n, n)
    dip = np.degrees(np.arccos(np.clip(n[..., 2], -1, 1)))
    dd = np.degrees(np.arctan2(n[..., 0], n[..., 1])) % 360.0
    return dip, dd


def _fisher(rng, mean, kappa, n):
    """n unit vectors from a Fisher distribution about ``mean`` (Wood 1994)."""
    u = rng.random(n)
    w = 1.0 + np.log(u + (1.0 - u) * np.exp(-2.0 * kappa)) / kappa
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(np.clip(1.0 - w**2, 0, None))
    a = _unit(
        np.cross(mean, [0.0, 0.0, 1.0]) if abs(mean[2]) < 0.9 else np.cross(mean, [1.0, 0, 0])
    )
    b = np.cross(mean, a)
    return _unit(
        w[:, None] * mean + s[:, None] * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    )


def _draw_sets(rng):
    """Three sets whose poles are at least 45 deg apart, spacings 0.9-2.0 m."""
    while True:
        dips = rng.uniform([20, 55, 55], [50, 88, 88])
        dds = rng.uniform(0, 360, 3)
        n = np.array([_normal(a, b) for a, b in zip(dips, dds, strict=True)])
        c = np.abs(n @ n.T)[np.triu_indices(3, 1)]
        if np.all(c < np.cos(np.radians(45))):
            sp = rng.uniform(0.9, 2.0, 3)
            return tuple(
                (float(a), float(b), float(s)) for a, b, s in zip(dips, dds, sp, strict=True)
            )


def make_site(cfg: BlockSlope):
    """Cloud and truth of one block slope.

    Returns
    -------
    xyz : (N, 3) float64, world
    facet : (N,) int64 truth facet per point (every point lies on one)
    facets : DataFrame (facet_id, set_id, joint_id, nx, ny, nz, d, dip, dip_direction,
        n_points, trace_length_m, joint_nx, joint_ny, joint_nz, joint_d)
    sets : DataFrame (set_id, dip, dip_direction, ref_x, ref_y, ref_z, spacing_mean_m)
    """
    import open3d as o3d
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import ConvexHull, cKDTree

    rng = np.random.default_rng(cfg.seed)
    sets = cfg.sets or _draw_sets(rng)
    # local frame: x along strike, y horizontal out of the face, z up; origin at the toe
    # centre. world = rot @ local
    ddr = np.radians(cfg.face_dip_direction)
    rot = np.column_stack(
        [[np.cos(ddr), -np.sin(ddr), 0.0], [np.sin(ddr), np.cos(ddr), 0.0], [0, 0, 1.0]]
    )
    fd = np.radians(cfg.face_dip)
    face_n = np.array([0.0, np.sin(fd), np.cos(fd)])
    half = 0.5 * cfg.width_m
    back = cfg.height_m / np.tan(fd)
    lo = np.array([-half - 4.0, -back - 6.0, -4.0])
    hi = np.array([half + 4.0, 8.0, cfg.height_m + 2.0])
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    planes = []  # per set: (normals (K, 3), offsets (K,), positions (K,)), n . x = c, local
    for dip, dd, sp in sets:
        m = rot.T @ _normal(dip, dd)
        proj = corners @ m
        pos = [proj.min() - sp * rng.uniform(0, 1)]
        while pos[-1] < proj.max() + sp:
            pos.append(pos[-1] + sp * rng.lognormal(-0.08, 0.4))
        pos = np.array(pos)
        # each plane passes through the point pos * m of the mean scanline; a joint's
        # normal is redrawn until it stays above the previous joint over the whole site
        # (the positions where the lines x + s m through the box corners x cross the
        # two planes keep their order), so that the cells between joints are blocks
        nrm = np.empty((len(pos), 3))
        for k in range(len(pos)):
            for _ in range(100):
                cand = _fisher(rng, m, cfg.fisher_k, 1)[0]
                if k == 0:
                    break
                s_prev = (nrm[k - 1] @ m * pos[k - 1] - corners @ nrm[k - 1]) / (nrm[k - 1] @ m)
                s_new = (cand @ m * pos[k] - corners @ cand) / (cand @ m)
                if np.all(s_new - s_prev >= 0.2 * (pos[k] - pos[k - 1])):
                    break
            else:
                cand = nrm[k - 1]
            nrm[k] = cand
        planes.append((nrm, np.einsum("kj,j->k", nrm, m) * pos, pos))
    # cells: index triples; centre from the three mid-planes
    ks = [np.arange(len(p[0]) - 1) for p in planes]
    grid = np.stack(np.meshgrid(*ks, indexing="ij"), -1).reshape(-1, 3)
    mats, rhs = [], []
    for i, (nrm, c, _) in enumerate(planes):
        k = grid[:, i]
        mats.append(0.5 * (nrm[k] + nrm[k + 1]))
        rhs.append(0.5 * (c[k] + c[k + 1]))
    centre = np.linalg.solve(np.stack(mats, 1), np.stack(rhs, 1)[..., None])[..., 0]
    size = np.mean([s for _, _, s in sets])
    behind = centre @ face_n + cfg.overbreak_spacings * size * rng.uniform(-1, 1, len(centre))
    inside = np.all((centre > lo) & (centre < hi), axis=1)
    keep = inside & (
        ((behind < 0) & (centre[:, 2] < cfg.height_m) & (np.abs(centre[:, 0]) < half))
        | (centre[:, 2] < -0.5 * size)  # the floor in front of the toe
    )
    keep &= behind > -4.0 * size  # the blocks deeper in are hidden
    cells = grid[keep]
    # mesh each kept block; remember per triangle its (set, plane index)
    verts, tris, tri_set, tri_plane = [], [], [], []
    n_v = 0
    for cell in cells:
        hs = []  # half-spaces n . x <= c as (n, c, set, plane)
        for i, (nrm, c, _) in enumerate(planes):
            k = cell[i]
            hs.append((-nrm[k], -c[k], i, k))
            hs.append((nrm[k + 1], c[k + 1], i, k + 1))
        vs = []
        for a in (0, 1):
            for b in (2, 3):
                for e in (4, 5):
                    A = np.array([hs[a][0], hs[b][0], hs[e][0]])
                    vs.append(np.linalg.solve(A, [hs[a][1], hs[b][1], hs[e][1]]))
        vs = np.array(vs)
        hull = ConvexHull(vs)
        for simplex in hull.simplices:
            tc = vs[simplex].mean(0)
            r = [abs(h[0] @ tc - h[1]) for h in hs]
            j = int(np.argmin(r))
            tri_set.append(hs[j][2])
            tri_plane.append(hs[j][3])
        verts.append(vs)
        tris.append(hull.simplices + n_v)
        n_v += len(vs)
    verts = np.concatenate(verts).astype(np.float32)
    tris = np.concatenate(tris).astype(np.uint32)
    tri_set, tri_plane = np.array(tri_set), np.array(tri_plane)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    # scanners in front of the toe, rays uniform in azimuth / elevation over the face
    tgt = np.array(
        [[-half, 0, 0], [half, 0, 0], [-half, -back, cfg.height_m], [half, -back, cfg.height_m]]
    )
    xs = (
        np.linspace(-0.5, 0.5, cfg.n_stations) * cfg.station_spread_m
        if cfg.n_stations > 1
        else np.zeros(1)
    )
    parts = []
    for k, x_st in enumerate(xs):
        eye = np.array([x_st, cfg.scanner_distance_m, cfg.scanner_height_m])
        dirs = _unit(tgt - eye)
        az = np.arctan2(dirs[:, 0], -dirs[:, 1])
        el = np.arcsin(dirs[:, 2])
        n_k = cfg.n_rays // len(xs) + (k < cfg.n_rays % len(xs))
        a_lo, a_hi, e_lo, e_hi = az.min() - 0.05, az.max() + 0.05, el.min() - 0.05, el.max() + 0.05
        if cfg.scan_grid:
            step = np.sqrt((a_hi - a_lo) * (e_hi - e_lo) / n_k)
            a, e = np.meshgrid(np.arange(a_lo, a_hi, step), np.arange(e_lo, e_hi, step))
            a, e = a.ravel(), e.ravel()
        else:
            a = rng.uniform(a_lo, a_hi, n_k)
            e = rng.uniform(e_lo, e_hi, n_k)
        d_k = np.column_stack([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
        rays = np.concatenate([np.broadcast_to(eye, d_k.shape), d_k], 1).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t_k = ans["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t_k) & (t_k < 80.0)
        tid_k = ans["primitive_ids"].numpy().astype(np.int64)[hit]
        parts.append((eye + t_k[hit, None] * d_k[hit], d_k[hit], tid_k, np.full(hit.sum(), k)))
    xyz = np.concatenate([q[0] for q in parts])
    d = np.concatenate([q[1] for q in parts])
    tid = np.concatenate([q[2] for q in parts])
    station = np.concatenate([q[3] for q in parts])
    s_i, p_k = tri_set[tid], tri_plane[tid]
    # roughness along the joint normal (smooth), range noise along the ray
    jn = (
        np.array([planes[i][0][k] for i, k in zip(s_i, p_k, strict=True)])
        if len(s_i)
        else np.zeros((0, 3))
    )
    rough = np.zeros(len(xyz))
    for lam in (0.15, 0.4, 1.2):
        kv = _unit(rng.normal(size=3)) * 2 * np.pi / lam
        rough += np.sin(xyz @ kv + rng.uniform(0, 2 * np.pi))
    rough *= cfg.roughness_m / np.sqrt(1.5)
    xyz = xyz + rough[:, None] * jn + rng.normal(0, cfg.range_noise_m, len(xyz))[:, None] * d
    if cfg.registration_error_m > 0:  # each station's rigid registration error
        from scipy.spatial.transform import Rotation

        for k in range(len(xs)):
            sel = station == k
            err = rng.normal(0, cfg.registration_error_m, 3)
            rv = Rotation.from_rotvec(rng.normal(0, cfg.registration_error_m / 10.0, 3))
            ctr = xyz[sel].mean(axis=0)
            xyz[sel] = rv.apply(xyz[sel] - ctr) + ctr + err
    # facets: connected exposures of one joint plane. Two points of one joint are joined
    # where they are k-NN neighbours among all points (nothing else lies between them)
    # and closer than 2.5 x their local spacing (mean distance to the 4 nearest), so that
    # the sampling density (range, incidence) does not cut an exposure into pieces
    joint = s_i * 10_000 + p_k
    tree = cKDTree(xyz)
    dist, nb = tree.query(xyz, k=9)
    loc = dist[:, 1:5].mean(axis=1)
    i = np.repeat(np.arange(len(xyz)), 8)
    j = nb[:, 1:].ravel()
    ok = (dist[:, 1:].ravel() <= 2.5 * np.maximum(loc[i], loc[j])) & (joint[i] == joint[j])
    g = coo_matrix((np.ones(int(ok.sum())), (i[ok], j[ok])), shape=(len(xyz), len(xyz)))
    _, comp = connected_components(g, directed=False)
    _, facet = np.unique(comp, return_inverse=True)
    facet = facet.ravel().astype(np.int64)
    rows = []
    for f in range(int(facet.max()) + 1):
        sel = np.flatnonzero(facet == f)
        si, pk = int(s_i[sel[0]]), int(p_k[sel[0]])
        n = planes[si][0][pk]
        c = planes[si][1][pk]
        if n[2] < 0:
            n, c = -n, -c
        q = xyz[sel]
        ax = _unit(np.cross(n, [0, 0, 1.0]) if abs(n[2]) < 0.99 else np.cross(n, [1.0, 0, 0]))
        uv = np.column_stack([q @ ax, q @ np.cross(n, ax)])
        if len(sel) >= 3:
            try:
                hv = uv[ConvexHull(uv).vertices]
            except Exception:  # noqa: BLE001 - collinear facets
                hv = uv
        else:
            hv = uv
        tl = float(np.max(np.linalg.norm(hv[:, None] - hv[None], axis=2))) if len(hv) > 1 else 0.0
        dip, ddir = _dip_dd(n)
        rows.append((f, si, si * 10_000 + pk, *n, -c, float(dip), float(ddir), len(sel), tl))
    facets = pd.DataFrame(
        rows,
        columns=[
            "facet_id",
            "set_id",
            "joint_id",
            "nx",
            "ny",
            "nz",
            "d",
            "dip",
            "dip_direction",
            "n_points",
            "trace_length_m",
        ],
    )
    facets["jrc"] = np.nan
    facets["aperture_mm"] = np.nan
    # to world: rotate (normals too; d is unchanged by a rotation), then shift
    org = np.asarray(cfg.origin, float)
    xyz = xyz @ rot.T + org
    nw = facets[["nx", "ny", "nz"]].to_numpy() @ rot.T
    facets[["nx", "ny", "nz"]] = nw
    facets["dip"], facets["dip_direction"] = _dip_dd(nw)
    facets["d"] = facets["d"] - nw @ org
    for a in ("nx", "ny", "nz", "d"):
        facets[f"joint_{a}"] = facets[a]
    ref = xyz.mean(axis=0)
    srows = []
    for si, (dip, dd_, sp_) in enumerate(sets):
        m = _normal(dip, dd_)
        mdip, mdd = _dip_dd(m)
        srows.append((si, float(mdip), float(mdd), *ref, sp_))
    sets_df = pd.DataFrame(
        srows,
        columns=["set_id", "dip", "dip_direction", "ref_x", "ref_y", "ref_z", "spacing_mean_m"],
    )
    return xyz, facet, facets, sets_df


# ---------------------------------------------------------------------------- benchmark
VARIANTS = {
    "default": {},
    "far, sparse": {"scanner_distance_m": 40.0},
    "noisy, rough": {"range_noise_m": 0.006, "roughness_m": 0.005},
    "two stations": {"n_stations": 2, "registration_error_m": 0.004},
}
COLS = [
    ("recall", "{:.3f}"),
    ("precision", "{:.3f}"),
    ("mean_iou", "{:.3f}"),
    ("dip_rmse_deg", "{:.2f}"),
    ("dip_direction_rmse_deg", "{:.2f}"),
    ("spacing_rel_error", "{:.1%}"),
    ("trace_length_rel_error", "{:.1%}"),
    ("sets_found", "{}"),
    ("wall_s", "{:.1f}"),
]


def run_method(method: str, xyz, facet, facets, sets, seed: int = 0, options=None) -> dict:
    """Segment with ``method`` (``jointmap.segment.baselines.segment_with``, with
    ``options`` for ours) after the ingest outlier flags, and score with
    ``evaluate_segmentation``."""
    from jointmap.evaluate.metrics import evaluate_segmentation, match_planes
    from jointmap.ingest import flag_outliers
    from jointmap.segment.baselines import segment_with

    keep = ~flag_outliers(xyz)
    t0 = time.perf_counter()
    opts = dict(options or {}) if method == "jointmap" else {}
    res = segment_with(method, xyz[keep], seed=seed, **opts)
    wall = time.perf_counter() - t0
    pid = np.full(len(xyz), -1, np.int64)
    pid[keep] = res.plane_id
    m = evaluate_segmentation(facet, pid, facets, res.planes, sets, res.sets)
    mt = match_planes(facet, pid)
    if len(mt.facet_id):
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from segmentation import per_match  # the same per-match record as the main benchmark

        m["matches"] = per_match(
            mt,
            facets.set_index("facet_id").loc[mt.facet_id],
            res.planes.set_index("plane_id").loc[mt.plane_id],
        )
    m["wall_s"] = wall
    m["sets_found"] = f"{m.get('n_matched_sets', 0)}/{len(sets)}"
    return m


def _row(label, m):
    cells = []
    for k, fmt in COLS:
        v = m.get(k)
        ok = isinstance(v, str) or (v is not None and np.isfinite(v))
        cells.append(fmt.format(v) if ok else "n/m")
    return "| " + label + " | " + " | ".join(cells) + " |"


def write_site(cfg: BlockSlope, out_dir: Path) -> Path:
    """Write one site as the workflow reads it: ``cloud.las`` (laspy, no jointmap code),
    ``truth/{points,facets,sets}.parquet`` and a one-row ``sites.tsv`` (slope 65/180, 30 deg
    friction). Returns the site table."""
    import laspy

    xyz, facet, facets, sets = make_site(cfg)
    out_dir = Path(out_dir)
    (out_dir / "truth").mkdir(parents=True, exist_ok=True)
    hdr = laspy.LasHeader(point_format=1, version="1.4")
    hdr.offsets = np.floor(xyz.min(axis=0))
    hdr.scales = np.array([0.0005, 0.0005, 0.0005])
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(out_dir / "cloud.las")
    pd.DataFrame({"point_index": np.arange(len(xyz)), "facet_id": facet}).to_parquet(
        out_dir / "truth" / "points.parquet"
    )
    facets.to_parquet(out_dir / "truth" / "facets.parquet")
    sets.to_parquet(out_dir / "truth" / "sets.parquet")
    name = f"blockslope_s{cfg.seed}"
    table = out_dir / "sites.tsv"
    table.write_text(
        "site\tcloud\timages\tposes\tlabels\ttruth\tslope_dip_direction\tslope_dip\t"
        f"friction_angle\n{name}\tcloud.las\t\t\t\ttruth\t{cfg.face_dip_direction:g}\t"
        f"{cfg.face_dip:g}\t30\n"
    )
    return table


def parse_params(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings -> BlockSlope overrides, each value converted to the type of
    the field's default (ValueError naming the item for an unknown field or a bad value)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _report import parse_overrides

    return parse_overrides(items, BlockSlope, flag="--param", exclude=("seed", "n_rays"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--n-rays", type=int, default=300_000)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--methods", nargs="+", default=["jointmap", "region_growing"])
    ap.add_argument("--out", type=Path, default=RESULTS / "blockslope.md")
    ap.add_argument("--segment", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="SegmentConfig overrides for our runs (an experiment)")  # fmt: skip
    ap.add_argument(
        "--write-site",
        type=Path,
        default=None,
        help="write the first seed's site (cloud.las, truth/, sites.tsv) here and stop",
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a BlockSlope field in every variant (repeatable), e.g. face_dip=80",
    )
    a = ap.parse_args(argv)
    try:
        over = parse_params(a.param)
        from segmentation import parse_segment_options  # the same --segment as there

        seg_opts = parse_segment_options(a.segment)
    except ValueError as e:
        ap.error(str(e))
    if a.write_site is not None:
        cfg = BlockSlope(seed=a.seeds[0], n_rays=a.n_rays, **{**VARIANTS[a.variants[0]], **over})
        print(write_site(cfg, a.write_site))
        return 0
    import logging

    logging.basicConfig(level=logging.WARNING)
    head = "| site | method | " + " | ".join(k for k, _ in COLS) + " |"
    sep = "|" + "---|" * (len(COLS) + 2)
    lines, per, rows = [head, sep], {}, []
    for var in a.variants:
        for seed in a.seeds:
            cfg = BlockSlope(seed=seed, n_rays=a.n_rays, **{**VARIANTS[var], **over})
            t0 = time.perf_counter()
            xyz, facet, facets, sets = make_site(cfg)
            gen_s = time.perf_counter() - t0
            n_f = int((facets["n_points"] >= 200).sum())
            for meth in a.methods:
                m = run_method(meth, xyz, facet, facets, sets, seed=seed, options=seg_opts)
                per.setdefault(meth, []).append(m)
                rows.append((f"{var} s{seed}", meth, m))
                label = f"{var} s{seed} ({len(xyz) // 1000} k pts, {n_f} facets) | {meth}"
                lines.append(_row(label, m))
                print(lines[-1], f"(generated in {gen_s:.0f} s)", file=sys.stderr, flush=True)
    mean_lines = [head, sep]
    for meth, ms in per.items():
        avg = {}
        for k, _ in COLS:
            v = [
                x.get(k) for x in ms if isinstance(x.get(k), int | float) and np.isfinite(x.get(k))
            ]
            avg[k] = float(np.mean(v)) if v else float("nan")
        avg["sets_found"] = f"{np.mean([x.get('n_matched_sets', 0) for x in ms]):.1f}/3"
        mean_lines.append(_row(f"mean of {len(ms)} | {meth}", avg))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from segmentation import head_to_head  # the same pooling as the main benchmark

    h2h = []
    for peer in a.methods[1:]:
        h2h += [f"### jointmap and {peer}", "", head_to_head(rows, peer), ""]
    text = "\n".join(
        [
            "# Block slope: a generator that is not ours",
            "",
            f"Command: `python benchmarks/blockslope.py {' '.join(argv or sys.argv[1:])}`  ",
            f"Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, "
            f"{len(__import__('os').sched_getaffinity(0))} CPUs visible (shared)  ",
            "Generator: `benchmarks/blockslope.py` (three Fisher-scattered joint sets cut a "
            "rock mass into convex blocks; excavation to a 65/180 face with overbreak; "
            "meshed blocks ray-cast from a scanner at the toe; range noise along the ray and "
            "smooth relief along the joint normal). Scored by `evaluate_segmentation` "
            "(facets and planes of >= 200 points, one-to-one at IoU >= 0.5). Defaults of "
            "every method, nothing tuned to this generator.",
            "",
            "Variants: default (22 m from the toe, 3 mm range noise, 2 mm relief); far, "
            "sparse (40 m); noisy, rough (6 mm noise, 5 mm relief).",
            "",
            "## Mean",
            "",
            *mean_lines,
            "",
            "## Head to head on the facets both methods match",
            "",
            "The mean table's orientation and trace columns are over each method's own "
            "matches; a method that finds only the large facets scores well there.",
            "",
            *h2h,
            "## Per site",
            "",
            *lines,
            "",
        ]
    )
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
