"""Ground truth of a synthetic site: per facet and per set.

Definitions (all from the noise-free model, never from the noisy cloud):

* facet plane: total-least-squares plane of the noise-free surface (waviness, curvature and
  roughness included) sampled on the model raster over the facet's whole exposure
  (occluded parts included); normal upward, plane ``n . x + d = 0`` in world coordinates;
* trace length: the maximum distance between any two of those samples projected onto the
  facet plane (the paper's "maximum extension" definition);
* JRC: Tse & Cruden (1979) from Z2 of five parallel 10 cm profiles along the facet's dip
  direction through the facet sample nearest its centroid, measured on the noise-free
  surface by casting rays along the plane normal, sampled at 1.27 mm, each detrended;
  open-joint walls: the same from five profiles of the joint plane's roughness field,
  which both walls of a pair share (so their JRC is equal and the aperture exact);
* set mean: axial Fisher (1953) mean of its facets' normals; ``fisher_k`` is the configured
  concentration, ``fisher_k_measured`` = (N - 1) / (N - R);
* spacing: a joint is one plane instance of the set (facets with the same ``joint_id``,
  separated by other blocks or persistence gaps, belong to it); its offset is the
  area-weighted mean of ``m . centroid`` over its facets (m: the set's truth mean normal);
  spacing = differences of the sorted offsets of all exposed joints of the set (every
  listed facet counts, seen by the scanner or not).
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
    h = model.cast(np.concatenate(O), np.concatenate(Dr))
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


def facet_table(model: SlopeModel, point_facet: np.ndarray) -> pd.DataFrame:
    """Truth per facet (see the module docstring); ``point_facet``: the cloud's facet ids."""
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
        tl = _trace_length(xl - c, n)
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
                    trace_length_m=float(a["SL"][s]),
                    jrc=wjrc,
                    roughness_rms_mm=wrms,
                    aperture_mm=float(a["SA"][s] * 1000.0),
                    pair_facet_id=model.wall_base + 2 * s + (1 - wall),
                    waviness_amplitude_m=0.0,
                    curvature_radius_m=np.inf,
                )
            )
    o = model.origin
    N = np.array([r_["n"] for r_ in rows]).reshape(-1, 3)
    C = np.array([r_["c"] for r_ in rows]).reshape(-1, 3)
    Cw = C + o
    # d = -n . x_world, computed as -(n . x_local) - n . origin to keep precision
    d = -(N * C).sum(1) - N @ o
    dip, dd = dip_from_normal(N) if len(N) else (np.zeros(0), np.zeros(0))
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
            "jrc": [r_["jrc"] for r_ in rows],
            "roughness_rms_mm": [r_["roughness_rms_mm"] for r_ in rows],
            "aperture_mm": [r_["aperture_mm"] for r_ in rows],
            "pair_facet_id": np.array([r_["pair_facet_id"] for r_ in rows], np.int32),
            "waviness_amplitude_m": [r_["waviness_amplitude_m"] for r_ in rows],
            "curvature_radius_m": [r_["curvature_radius_m"] for r_ in rows],
        }
    )
    return df.sort_values("facet_id").reset_index(drop=True)


def set_spacing(facets: pd.DataFrame, mean_normal: np.ndarray) -> np.ndarray:
    """Spacings (m) between adjacent exposed joints of one set's facets (see module doc)."""
    c = facets[["centroid_x", "centroid_y", "centroid_z"]].to_numpy()
    ref = c.mean(axis=0) if len(c) else np.zeros(3)
    off = (c - ref) @ mean_normal
    w = facets["area_m2"].to_numpy()
    g = pd.DataFrame({"j": facets["joint_id"].to_numpy(), "ow": off * w, "w": w})
    agg = g.groupby("j").sum()
    offs = np.sort((agg["ow"] / agg["w"]).to_numpy())
    return np.diff(offs)


def set_table(model: SlopeModel, facets: pd.DataFrame) -> pd.DataFrame:
    """Truth per joint set."""
    rows = []
    for sid, sp in enumerate(model.scenario.sets):
        f = facets[facets["set_id"] == sid]
        ref = normal_from_dip(sp.dip, sp.dip_direction)
        if len(f):
            mean, _, kap = fisher_mean(f[["nx", "ny", "nz"]].to_numpy(), ref)
            dip, dd = dip_from_normal(mean)
            sp_ = set_spacing(f, mean)
        else:
            dip, dd, kap, sp_ = np.nan, np.nan, np.nan, np.zeros(0)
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
                spacing_config_m=sp.spacing_mean_m,
                n_facets=int(len(f)),
                n_joints=int(f["joint_id"].nunique()),
                persistence=sp.persistence,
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
}


def point_kinds(kind: np.ndarray, facet: np.ndarray) -> pd.Categorical:
    """Per-point kind strings; joint hits with no resolvable facet are 'facet_sliver'."""
    names = np.array([KIND_STRINGS.get(k, "none") for k in range(9)], dtype=object)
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
    return pd.Categorical(s, categories=cats)
