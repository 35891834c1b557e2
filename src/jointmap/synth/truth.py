"""Ground truth of a synthetic site: per facet and per set.

Definitions (all from the noise-free model, except where the scan is named):

* joint: one plane instance of a family (``joint_id``); its undisplaced plane
  (``joint_nx, joint_ny, joint_nz, joint_d``, world, ``n . x + d = 0``, upward) carries one
  Fisher-sampled orientation, waviness, curvature and roughness, so all its exposures are
  coplanar up to waviness and curvature (:mod:`jointmap.synth.model`);
* facet: one spatially connected exposure of one joint on the face (or one wall of an
  open joint). ``set_id`` >= 0 for the joint sets; ``set_id = -1`` for *random joints*:
  the planes of the generator's auxiliary "break" family, added where the sets alone
  cannot close blocks. They are real planar discontinuities (waviness 3-8 cm, JRC 16)
  that belong to no set, as random joints do in a field survey (ISRM 1978 counts
  "random" discontinuities apart from the sets). A plane detector that finds one has
  found a discontinuity, so they are facets: predicted planes matching them are not false
  positives, while recall and every set statistic (orientation, spacing) are over set
  facets only (:func:`jointmap.evaluate.metrics.evaluate_segmentation`). Non-planar rock
  (blast-damaged fill behind the blocks, step walls under overhangs, slot bottoms) stays
  kind ``slope_face_other`` with no facet;
* facet plane: total-least-squares plane of the noise-free surface (waviness, curvature and
  roughness included) sampled on the model raster over the facet's whole exposure
  (occluded parts included); normal upward, plane ``n . x + d = 0`` in world coordinates;
* scanned plane (``scanned_nx, scanned_ny, scanned_nz``, ``scanned_dip``,
  ``scanned_dip_direction``): the total-least-squares plane of the noise-free surface at
  the facet's *scanned* points (the cloud's points before range noise, outliers excluded),
  NaN under 3 points. On a planar facet it is the facet plane; on a curved or wavy one it
  is the part of the surface the scan saw, sampled as densely as the scan sampled it,
  while the facet plane also spans what the scan did not see (occluded parts) at uniform
  weight. The benchmarks score orientation against both;
* trace length (``trace_length_m``): the maximum extension of the facet's *scanned* points
  (the cloud, as the estimator sees it, outliers excluded) projected on the facet plane
  (Liu et al. 2026, Table 2: "maximum extension length after projecting the point cloud
  onto the fitting plane"), the quantity :func:`jointmap.params.trace.trace_length_m`
  computes on a predicted plane's points; from the model raster instead where the scan
  has fewer than 3 points of the facet. ``trace_length_model_m`` is the same over the
  whole (occluded included) exposure on the raster;
* JRC: Tse & Cruden (1979) from Z2 of five parallel 10 cm profiles along the facet's dip
  direction through the facet sample nearest its centroid, measured on the noise-free
  surface by casting rays along the plane normal, sampled at 1.27 mm, each detrended;
  open-joint walls: the same from five profiles of the joint plane's roughness field,
  which both walls of a pair share (so their JRC is equal and the aperture exact);
* set mean: axial Fisher (1953) mean of its facets' normals; ``fisher_k`` is the configured
  concentration, ``fisher_k_measured`` = (N - 1) / (N - R);
* spacing: ISRM (1978) "normal set spacing" (Priest & Hudson 1976): the mean of the gaps
  between consecutive joints of the set along a scanline parallel to the set mean normal
  m through the site's reference point x0. A joint plane (n, d) crosses the scanline at
  ``t = n . (p - x0) / (n . m) = -(d + n . x0) / (n . m)`` (p any point of the plane).
  ``spacing_mean_m``/``spacing_std_m``/``n_joints_seen`` count only the joints exposed in
  the scan: at least one facet with >= ``SEEN_MIN_POINTS`` cloud points (200, the
  benchmark's minimum plane size); ``spacing_all_m`` counts every instance of the family
  in the model (exposed or not; the realisation of the configured spacing distribution).
  Reference point convention (the same in :func:`jointmap.params.spacing.reference_point_m`):
  x0 = the centroid of the scanned points that lie on discontinuities (here: every point
  with a truth facet; for an estimate: the points of all its planes), stored as
  ``ref_x, ref_y, ref_z`` (world) in ``sets.parquet``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import ConvexHull, QhullError

from . import _kernels as K
from .model import SlopeModel
from .orient import dip_from_normal, fisher_mean, normal_from_dip, upward
from .roughness import PROFILE_LENGTH_M, Z2_SAMPLE_INTERVAL_M, jrc_from_z2, z2

MIN_AREA_M2 = 0.25
#: A joint is seen by the scan with a facet of at least this many cloud points (the
#: benchmark's minimum plane size, ``jointmap.evaluate.metrics`` ``min_points``).
SEEN_MIN_POINTS = 200


def _fit_plane(x: np.ndarray):
    c = x.mean(axis=0)
    _, _, vt = np.linalg.svd(x - c, full_matrices=False)
    return c, upward(vt[2])


def _trace_length(x: np.ndarray, n: np.ndarray) -> float:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    p = np.stack([x @ e1, x @ e2], axis=1)
    if len(p) >= 3:
        try:
            p = p[ConvexHull(p).vertices]
        except QhullError:
            pass
    if len(p) < 2:
        return 0.0
    d = p[:, None, :] - p[None, :, :]
    return float(np.sqrt((d**2).sum(-1)).max())


def _dip_vector(n: np.ndarray) -> np.ndarray:
    h = np.hypot(n[0], n[1])
    if h < 1e-9:
        return np.array([1.0, 0.0, 0.0])
    return np.array([n[0] * n[2] / h, n[1] * n[2] / h, -h])


def _profile_offsets():
    ns = int(round(PROFILE_LENGTH_M / Z2_SAMPLE_INTERVAL_M)) + 1
    s = (np.arange(ns) - (ns - 1) / 2) * Z2_SAMPLE_INTERVAL_M
    off = (np.arange(5) - 2) * 0.05
    return ns, s, off


def _score_profiles(z: np.ndarray):
    """(JRC, Z2, RMS mm) of five profiles (5, ns) (NaN: no surface of the facet there).

    Each profile is detrended by a least-squares line over its finite samples; Z2 pools
    the finite differences of consecutive finite samples only (gaps are never bridged).
    """
    ns = z.shape[1]
    rows = [r for r in z if np.isfinite(r).mean() > 0.9]
    if not rows:
        return np.nan, np.nan, np.nan
    x = np.arange(ns) - (ns - 1) / 2
    res = []
    for r in rows:
        ok = np.isfinite(r)
        a, b = np.polyfit(x[ok], r[ok], 1)
        res.append(r - (a * x + b))
    res = np.array(res)
    zz = z2(res, detrend=False)
    return float(jrc_from_z2(zz)), zz, float(np.sqrt(np.nanmean(res**2)) * 1000.0)


def facet_jrc_batch(model: SlopeModel, facets, centres, normals) -> list[tuple]:
    """(JRC, Z2, roughness RMS mm) of surface facets from noise-free profiles (one cast)."""
    ns, s, off = _profile_offsets()
    if not len(facets):
        return []
    O, Dr = [], []
    lift = 0.05
    for c, n in zip(centres, normals, strict=True):
        dvec = _dip_vector(n)
        across = np.cross(n, dvec)
        pts = c + s[None, :, None] * dvec + off[:, None, None] * across
        O.append((pts + lift * n).reshape(-1, 3))
        Dr.append(np.broadcast_to(-n, (len(off) * ns, 3)))
    # the bare rock: a soil / vegetation mantle over the facet is not part of its roughness
    h = model.cast(np.concatenate(O), np.concatenate(Dr), cover=False)
    k = len(off) * ns
    out = []
    for i, f in enumerate(facets):
        t = h.t[i * k : (i + 1) * k]
        z = lift - t
        z[h.facet_id[i * k : (i + 1) * k] != f] = np.nan
        out.append(_score_profiles(z.reshape(len(off), ns)))
    return out


def facet_jrc(model: SlopeModel, facet: int, centre: np.ndarray, n: np.ndarray):
    """(JRC, Z2, roughness RMS mm) of a surface facet from noise-free profiles."""
    return facet_jrc_batch(model, [facet], [centre], [n])[0]


def wall_jrc(model: SlopeModel, slot: int):
    """(JRC, Z2, RMS mm) of an open joint's walls: both walls share the roughness field of
    the joint plane (shifted by the aperture), profiled along its dip direction."""
    a = model.arrays
    p = int(model.slot_plane[slot])
    ns, s, off = _profile_offsets()
    q = a["SQ"][slot]
    e1, e2 = a["PE1"][p], a["PE2"][p]
    p1 = (q - a["PQ"][p]) @ e1 + s[None, :] + 0.0 * off[:, None]
    p2 = (q - a["PQ"][p]) @ e2 + off[:, None] + 0.0 * s[None, :]
    R = a["PROUGH"][p]
    z = np.zeros_like(p1)
    for k1, k2, amp, ph in R:
        z += amp * np.cos(k1 * p1 + k2 * p2 + ph)
    return _score_profiles(z)


def _joint_planes_world(model: SlopeModel, planes: np.ndarray):
    """World (upward unit normal (P, 3), d (P,)) of model planes, ``n . x + d = 0``."""
    a = model.arrays
    n = model.face_to_world(a["PN"][planes]).reshape(-1, 3)
    d = -a["PD"][planes] - n @ model.origin
    flip = n[:, 2] < 0
    n[flip] *= -1.0
    d[flip] *= -1.0
    return n, d


def facet_table(
    model: SlopeModel,
    point_facet: np.ndarray,
    xyz_local: np.ndarray | None = None,
    xyz_true_local: np.ndarray | None = None,
) -> pd.DataFrame:
    """Truth per facet (see the module docstring).

    ``point_facet``: the cloud's facet ids; ``xyz_local``: the cloud's points (world minus
    :attr:`SlopeModel.origin`, same order), for the trace length of the scanned points
    (without it every trace length comes from the raster); ``xyz_true_local``: the same
    points before range noise, for the scanned plane (without it the scanned plane is NaN).
    """
    scanned: dict[int, np.ndarray] = {}
    scanned_true: dict[int, np.ndarray] = {}
    if xyz_local is not None or xyz_true_local is not None:
        pf = np.asarray(point_facet)
        sel = np.flatnonzero(pf >= 0)
        order = sel[np.argsort(pf[sel], kind="stable")]
        ids, starts = np.unique(pf[order], return_index=True)
        ends = np.r_[starts[1:], len(order)]
        for f, a_, b_ in zip(ids, starts, ends, strict=True):
            if b_ - a_ >= 3:
                if xyz_local is not None:
                    scanned[int(f)] = np.asarray(xyz_local, float)[order[a_:b_]]
                if xyz_true_local is not None:
                    scanned_true[int(f)] = np.asarray(xyz_true_local, float)[order[a_:b_]]

    def trace(fid: int, n: np.ndarray, c: np.ndarray, model_value: float) -> float:
        x = scanned.get(int(fid))
        return model_value if x is None else _trace_length(x - c, n)

    r = model.raster
    FR = r["FR"]
    res = r["res"]
    counts = np.bincount(point_facet[point_facet >= 0], minlength=model.n_facets)
    idx = np.flatnonzero(FR.ravel() >= 0)
    fr = FR.ravel()[idx]
    order = np.argsort(fr, kind="stable")
    idx, fr = idx[order], fr[order]
    bounds = np.searchsorted(fr, np.arange(model.n_surface_facets + 1))
    iu, iv = np.unravel_index(idx, FR.shape)
    U = r["u0"] + (iu + 0.5) * res
    V = r["v0"] + (iv + 0.5) * res
    rows = []
    WA, PLA = model.surface_height(U, V)
    pend = []
    for f in range(model.n_surface_facets):
        a, b = bounds[f], bounds[f + 1]
        area_uv = (b - a) * res * res
        p = int(model.comp_plane[f])
        if b - a < 3 or (counts[f] == 0 and area_uv < MIN_AREA_M2):
            continue
        W, PL = WA[a:b], PLA[a:b]
        ok = (PL == p) & np.isfinite(W)
        if ok.sum() < 3:
            continue
        xf = np.stack([U[a:b][ok], V[a:b][ok], W[ok]], axis=1)
        xl = model.face_to_world(xf)
        c, n = _fit_plane(xl)
        nface = model.R @ n
        area = area_uv / max(abs(nface[2]), 1e-3)
        tlm = _trace_length(xl - c, n)
        tl = trace(f, n, c, tlm)
        ci = np.argmin(((xl - c) ** 2).sum(1))
        pend.append((f, xl[ci], n))
        jrc, rms = np.nan, np.nan
        rows.append(
            dict(
                facet_id=f,
                set_id=int(model.planes["set_id"][p]),
                plane=p,
                joint_id=int(model.planes["family"][p]) * 100000 + int(model.planes["k"][p]),
                n=n,
                c=c,
                n_points=int(counts[f]),
                area_m2=area,
                trace_length_m=tl,
                trace_length_model_m=tlm,
                jrc=jrc,
                roughness_rms_mm=rms,
                aperture_mm=np.nan,
                pair_facet_id=-1,
                waviness_amplitude_m=float(model.planes["waviness_amplitude_m"][p]),
                curvature_radius_m=float(model.planes["curvature_radius_m"][p]),
            )
        )
    scores = facet_jrc_batch(
        model, [x[0] for x in pend], [x[1] for x in pend], [x[2] for x in pend]
    )
    for row, (jrc, _z2, rms) in zip(rows, scores, strict=True):
        row["jrc"], row["roughness_rms_mm"] = jrc, rms
    a = model.arrays
    for s in range(len(a["SD"])):
        p = int(model.slot_plane[s])
        wjrc, _wz2, wrms = wall_jrc(model, s)
        for wall in (0, 1):
            nf = a["SN"][s] * (1.0 if wall == 0 else -1.0)
            dd = a["SD"][s] + (a["SA"][s] if wall == 1 else 0.0)
            q = a["SQ"][s]
            q = q - (a["SN"][s] @ q - dd) * a["SN"][s]  # onto the wall
            cf = q - 0.5 * a["SDEP"][s] * np.array([0.0, 0.0, 1.0])
            n = upward(model.face_to_world(nf))
            c = model.face_to_world(cf)
            fid = model.wall_base + 2 * s + wall
            rows.append(
                dict(
                    facet_id=fid,
                    set_id=int(model.planes["set_id"][p]),
                    plane=p,
                    joint_id=int(model.planes["family"][p]) * 100000 + int(model.planes["k"][p]),
                    n=n,
                    c=c,
                    n_points=int(counts[fid]),
                    area_m2=a["SL"][s] * a["SDEP"][s],
                    trace_length_m=trace(fid, n, c, float(a["SL"][s])),
                    trace_length_model_m=float(a["SL"][s]),
                    jrc=wjrc,
                    roughness_rms_mm=wrms,
                    aperture_mm=float(a["SA"][s] * 1000.0),
                    pair_facet_id=model.wall_base + 2 * s + (1 - wall),
                    waviness_amplitude_m=0.0,
                    curvature_radius_m=np.inf,
                )
            )
    o = model.origin
    # the plane of the part of each facet the scan saw (noise-free), NaN under 3 points
    NS = np.full((len(rows), 3), np.nan)
    for i, r_ in enumerate(rows):
        x = scanned_true.get(int(r_["facet_id"]))
        if x is not None:
            NS[i] = _fit_plane(x)[1]
    sdip, sdd = np.full(len(rows), np.nan), np.full(len(rows), np.nan)
    ok = np.isfinite(NS[:, 0])
    if ok.any():
        sdip[ok], sdd[ok] = dip_from_normal(NS[ok])
    N = np.array([r_["n"] for r_ in rows]).reshape(-1, 3)
    C = np.array([r_["c"] for r_ in rows]).reshape(-1, 3)
    Cw = C + o
    # d = -n . x_world, computed as -(n . x_local) - n . origin to keep precision
    d = -(N * C).sum(1) - N @ o
    dip, dd = dip_from_normal(N) if len(N) else (np.zeros(0), np.zeros(0))
    JN, JD = _joint_planes_world(model, np.array([r_["plane"] for r_ in rows], np.int64))
    df = pd.DataFrame(
        {
            "facet_id": np.array([r_["facet_id"] for r_ in rows], np.int32),
            "set_id": np.array([r_["set_id"] for r_ in rows], np.int16),
            "joint_id": np.array([r_["joint_id"] for r_ in rows], np.int32),
            "nx": N[:, 0],
            "ny": N[:, 1],
            "nz": N[:, 2],
            "d": d,
            "dip": dip,
            "dip_direction": dd,
            "centroid_x": Cw[:, 0],
            "centroid_y": Cw[:, 1],
            "centroid_z": Cw[:, 2],
            "n_points": np.array([r_["n_points"] for r_ in rows], np.int64),
            "area_m2": [r_["area_m2"] for r_ in rows],
            "trace_length_m": [r_["trace_length_m"] for r_ in rows],
            "trace_length_model_m": [r_["trace_length_model_m"] for r_ in rows],
            "jrc": [r_["jrc"] for r_ in rows],
            "roughness_rms_mm": [r_["roughness_rms_mm"] for r_ in rows],
            "aperture_mm": [r_["aperture_mm"] for r_ in rows],
            "pair_facet_id": np.array([r_["pair_facet_id"] for r_ in rows], np.int32),
            "waviness_amplitude_m": [r_["waviness_amplitude_m"] for r_ in rows],
            "curvature_radius_m": [r_["curvature_radius_m"] for r_ in rows],
            "joint_nx": JN[:, 0],
            "joint_ny": JN[:, 1],
            "joint_nz": JN[:, 2],
            "joint_d": JD,
            "scanned_nx": NS[:, 0],
            "scanned_ny": NS[:, 1],
            "scanned_nz": NS[:, 2],
            "scanned_dip": sdip,
            "scanned_dip_direction": sdd,
        }
    )
    return df.sort_values("facet_id").reset_index(drop=True)


def reference_point(xyz_world: np.ndarray, point_facet: np.ndarray) -> np.ndarray:
    """The site's reference point x0 (world): centroid of the scanned points on
    discontinuities (truth facet >= 0), see the module docstring."""
    sel = np.asarray(point_facet) >= 0
    x = np.asarray(xyz_world, float)
    return x[sel].mean(axis=0) if sel.any() else x.mean(axis=0)


def scanline_offsets(
    normals: np.ndarray, d: np.ndarray, set_normal: np.ndarray, ref_point: np.ndarray
) -> np.ndarray:
    """Sorted positions (m) where planes ``n . x + d = 0`` cross the scanline through
    ``ref_point`` along ``set_normal``: ``t = -(d + n . x0) / (n . m)``."""
    n = np.asarray(normals, float).reshape(-1, 3)
    m = np.asarray(set_normal, float)
    m = m / np.linalg.norm(m)
    nm = n @ m
    ok = np.abs(nm) > 1e-6
    t = -(np.asarray(d, float)[ok] + n[ok] @ np.asarray(ref_point, float)) / nm[ok]
    return np.sort(t)


def joint_scanline_spacing(
    facets: pd.DataFrame,
    set_id: int,
    mean_normal: np.ndarray,
    ref_point: np.ndarray,
    *,
    min_points: int = SEEN_MIN_POINTS,
) -> np.ndarray:
    """Gaps (m) between consecutive seen joints of one set along the scanline (ISRM 1978
    normal set spacing, see the module docstring): joints with a facet of at least
    ``min_points`` cloud points, each at its joint plane's crossing of the scanline."""
    f = facets[(facets["set_id"] == set_id) & (facets["n_points"] >= min_points)]
    j = f.drop_duplicates("joint_id")
    t = scanline_offsets(
        j[["joint_nx", "joint_ny", "joint_nz"]].to_numpy(float),
        j["joint_d"].to_numpy(float),
        mean_normal,
        ref_point,
    )
    return np.diff(t)


def _all_instance_gaps(model: SlopeModel, fi: int, mean_world: np.ndarray, ref_world):
    """Gaps along the scanline between all instances of family ``fi`` (exposed or not)."""
    n = model.face_to_world(model._inst_n[fi]).reshape(-1, 3)
    d = -np.asarray(model._inst_d[fi]) - n @ model.origin
    return np.diff(scanline_offsets(n, d, mean_world, ref_world))


def set_table(
    model: SlopeModel, facets: pd.DataFrame, ref_point: np.ndarray | None = None
) -> pd.DataFrame:
    """Truth per joint set; ``ref_point``: the site's reference point x0 (world, see
    :func:`reference_point`), by default the centroid of the facet centroids."""
    if ref_point is None:
        c = facets[["centroid_x", "centroid_y", "centroid_z"]].to_numpy(float)
        ref_point = c.mean(axis=0) if len(c) else model.origin.copy()
    ref_point = np.asarray(ref_point, float)
    rows = []
    for sid, sp in enumerate(model.scenario.sets):
        f = facets[facets["set_id"] == sid]
        ref = normal_from_dip(sp.dip, sp.dip_direction)
        if len(f):
            mean, _, kap = fisher_mean(f[["nx", "ny", "nz"]].to_numpy(), ref)
            dip, dd = dip_from_normal(mean)
            sp_ = joint_scanline_spacing(facets, sid, mean, ref_point)
        else:
            mean = ref
            dip, dd, kap, sp_ = np.nan, np.nan, np.nan, np.zeros(0)
        fi = [i for i, fam in enumerate(model.families) if fam.set_id == sid][0]
        all_ = _all_instance_gaps(model, fi, mean, ref_point)
        seen = f[f["n_points"] >= SEEN_MIN_POINTS]
        rows.append(
            dict(
                set_id=sid,
                name=sp.name,
                dip_direction=float(dd),
                dip=float(dip),
                fisher_k=sp.fisher_k,
                fisher_k_measured=float(kap),
                spacing_mean_m=float(sp_.mean()) if len(sp_) else np.nan,
                spacing_std_m=float(sp_.std(ddof=1)) if len(sp_) > 1 else np.nan,
                spacing_all_m=float(all_.mean()) if len(all_) else np.nan,
                spacing_config_m=sp.spacing_mean_m,
                n_facets=int(len(f)),
                n_joints=int(f["joint_id"].nunique()),
                n_joints_seen=int(seen["joint_id"].nunique()),
                persistence=sp.persistence,
                ref_x=float(ref_point[0]),
                ref_y=float(ref_point[1]),
                ref_z=float(ref_point[2]),
            )
        )
    df = pd.DataFrame(rows)
    df["set_id"] = df["set_id"].astype(np.int16)
    return df


KIND_STRINGS = {
    K.KIND_JOINT: "facet",
    K.KIND_WALL: "facet",
    K.KIND_BREAK: "slope_face_other",
    K.KIND_SLOTBOT: "slope_face_other",
    K.KIND_GROUND: "ground",
    K.KIND_RUBBLE: "rubble",
    K.KIND_VEG: "vegetation",
    8: "outlier",
    K.KIND_NONE: "none",
    K.KIND_COVER: "cover",
}


def point_kinds(kind: np.ndarray, facet: np.ndarray, *, cover: bool = False) -> pd.Categorical:
    """Per-point kind strings; joint hits with no resolvable facet are 'facet_sliver'.

    ``cover=True`` (a scenario with a ``cover`` block) adds the category ``cover`` (soil /
    vegetation mantle, not a discontinuity); without it the categories are unchanged.
    """
    names = np.array([KIND_STRINGS.get(k, "none") for k in range(10)], dtype=object)
    s = names[kind.astype(np.int64)]
    s[(kind == K.KIND_JOINT) & (facet < 0)] = "facet_sliver"
    cats = [
        "facet",
        "facet_sliver",
        "slope_face_other",
        "ground",
        "rubble",
        "vegetation",
        "outlier",
        "none",
    ]
    if cover:
        cats.append("cover")
    return pd.Categorical(s, categories=cats)
