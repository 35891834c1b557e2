"""Terrestrial laser scanner simulation on a :class:`~jointmap.synth.model.SlopeModel`.

Each station scans an azimuth x elevation grid (azimuth outer, elevation inner: scanner
order) covering the face; occlusion and range-dependent density follow from ray casting.
The angular step is chosen so the station returns at least its share of the points, which
are then subsampled deterministically (keeping scan order) to exactly that share.
Range noise: sigma = sigma0 (1 + a R) / cos(incidence), clipped to sigma_max. A share of
the points become outliers (mixed pixels at depth edges, spurious returns in front).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .model import SlopeModel
from .orient import normal_from_dip

log = logging.getLogger(__name__)

KIND_OUTLIER = 8


@dataclass
class Scan:
    """Simulated returns (world-local coordinates, scan order)."""

    xyz: np.ndarray  # (N, 3) noisy points, world-local
    xyz_true: np.ndarray  # (N, 3) noise-free surface points, world-local
    rng_m: np.ndarray  # measured range (m)
    noise_m: np.ndarray  # signed range error (m)
    incidence_deg: np.ndarray
    facet_id: np.ndarray
    set_id: np.ndarray
    kind: np.ndarray  # int8 kind codes (KIND_* of the model, 8 = outlier)
    station: np.ndarray  # uint16 station index (1-based)
    intensity: np.ndarray  # uint16
    stations: list  # station positions, world-local


def station_positions(model: SlopeModel) -> list[np.ndarray]:
    """World-local positions of the scenario's stations (in front of the toe centre)."""
    sc = model.scenario
    out_h = normal_from_dip(90.0, sc.slope_dip_direction)  # horizontal, out of the face
    strike = model.R[0]
    return [
        s.distance_m * out_h + s.lateral_m * strike + np.array([0.0, 0.0, s.height_m])
        for s in sc.scanners
    ]


def _angles(model: SlopeModel, pos: np.ndarray):
    """Azimuth / elevation window (rad) of the face seen from ``pos``."""
    sc = model.scenario
    W = sc.width_m
    vt = model.v_top
    pts = []
    for u in np.linspace(-W / 2, W / 2, 9):
        for v in (-0.3, vt * 0.5, vt):
            for w in (0.0, 1.0):
                pts.append([u, v, w])
    xyz = model.face_to_world(np.array(pts)) - pos
    az = np.arctan2(xyz[:, 0], xyz[:, 1])
    az0 = np.arctan2(*(model.face_to_world(np.array([0.0, vt / 2, 0.0])) - pos)[:2])
    daz = (az - az0 + np.pi) % (2 * np.pi) - np.pi
    el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
    return az0 + daz.min(), az0 + daz.max(), el.min(), el.max()


def _grid_dirs(az0, az1, el0, el1, naz, nel, cols=None):
    az = np.linspace(az0, az1, naz)
    el = np.linspace(el0, el1, nel)
    if cols is not None:
        az = az[cols]
    A, E = np.meshgrid(az, el, indexing="ij")
    A, E = A.ravel(), E.ravel()
    return np.stack([np.cos(E) * np.sin(A), np.cos(E) * np.cos(A), np.sin(E)], axis=1)


def _scan_station(model, pos, n_target, chunk=1 << 20):
    az0, az1, el0, el1 = _angles(model, pos)
    # coarse pass to estimate the hit fraction
    nc = 160
    d = _grid_dirs(az0, az1, el0, el1, nc, nc)
    h = model.cast(pos[None, :], d)
    frac = max(np.isfinite(h.t).mean(), 1e-3)
    aspect = (az1 - az0) / max(el1 - el0, 1e-6)
    for attempt in range(4):
        n_rays = n_target * 1.04 / frac * (1.0 + 0.1 * attempt)
        nel = max(int(np.ceil(np.sqrt(n_rays / aspect))), 2)
        naz = max(int(np.ceil(nel * aspect)), 2)
        parts = []
        cols_per = max(1, chunk // nel)
        for c0 in range(0, naz, cols_per):
            cols = np.arange(c0, min(naz, c0 + cols_per))
            dd = _grid_dirs(az0, az1, el0, el1, naz, nel, cols)
            hh = model.cast(pos[None, :], dd)
            ok = np.isfinite(hh.t)
            parts.append(
                (dd[ok], hh.t[ok], hh.facet_id[ok], hh.set_id[ok], hh.kind[ok], hh.normal[ok])
            )
        n_hit = sum(len(p[1]) for p in parts)
        if n_hit >= n_target:
            break
        frac = max(n_hit / (naz * nel), 1e-3)
    else:
        raise RuntimeError(f"scanner reached only {n_hit} of {n_target} points")
    cat = [np.concatenate([p[i] for p in parts]) for i in range(6)]
    log.debug("station grid %d x %d, %d hits for %d points", naz, nel, n_hit, n_target)
    return cat, (naz, nel)


def scan(model: SlopeModel, n_points: int, seed: int) -> Scan:
    """Simulate the scenario's stations returning exactly ``n_points`` points."""
    sc = model.scenario
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(n_points), 0x5CA7]))
    stations = station_positions(model)
    w = np.array([s.weight for s in sc.scanners], float)
    share = np.floor(n_points * w / w.sum()).astype(np.int64)
    share[: n_points - share.sum()] += 1
    cols = {k: [] for k in ("d", "t", "f", "s", "k", "n", "st", "pos")}
    for si, (pos, ns) in enumerate(zip(stations, share, strict=True)):
        if ns == 0:
            continue
        (d, t, f, s, k, nrm), _ = _scan_station(model, pos, int(ns))
        keep = np.sort(rng.choice(len(t), size=int(ns), replace=False))
        for key, val in (
            ("d", d[keep]),
            ("t", t[keep]),
            ("f", f[keep]),
            ("s", s[keep]),
            ("k", k[keep]),
            ("n", nrm[keep]),
        ):
            cols[key].append(val)
        cols["st"].append(np.full(int(ns), si + 1, np.uint16))
        cols["pos"].append(np.broadcast_to(pos, (int(ns), 3)))
    d = np.concatenate(cols["d"])
    t = np.concatenate(cols["t"])
    fac = np.concatenate(cols["f"]).astype(np.int32)
    sid = np.concatenate(cols["s"]).astype(np.int16)
    kind = np.concatenate(cols["k"]).astype(np.int8)
    nrm = np.concatenate(cols["n"])
    st = np.concatenate(cols["st"])
    pos = np.concatenate(cols["pos"])
    n = len(t)
    cosi = np.clip(np.abs(np.einsum("ij,ij->i", nrm, d)), 0.0, 1.0)
    cosi = np.where(np.isfinite(cosi), cosi, 1.0)
    sigma = sc.sigma0_mm * 1e-3 * (1.0 + sc.range_coeff_per_m * t) / np.maximum(cosi, 1e-3)
    sigma = np.minimum(sigma, sc.sigma_max_mm * 1e-3)
    noise = rng.standard_normal(n) * sigma
    xyz_true = pos + t[:, None] * d
    r_meas = t + noise
    # outliers: half mixed pixels at depth edges (range between two neighbours), half in front
    n_out = int(round(sc.outlier_share * n))
    if n_out:
        jump = np.zeros(n, bool)
        jump[:-1] = (np.abs(np.diff(t)) > 0.15) & (st[:-1] == st[1:])
        edge = np.flatnonzero(jump)
        n_edge = min(len(edge), n_out // 2)
        pick_e = rng.choice(edge, n_edge, replace=False) if n_edge else np.zeros(0, np.int64)
        rest = np.setdiff1d(np.arange(n), pick_e)
        pick_f = rng.choice(rest, n_out - n_edge, replace=False)
        if n_edge:
            a = rng.uniform(0.2, 0.8, n_edge)
            r_meas[pick_e] = a * t[pick_e] + (1 - a) * t[pick_e + 1]
        r_meas[pick_f] = t[pick_f] * rng.uniform(0.3, 0.97, len(pick_f))
        out = np.r_[pick_e, pick_f]
        kind[out] = KIND_OUTLIER
        fac[out] = -1
        sid[out] = -1
        noise[out] = r_meas[out] - t[out]
    xyz = pos + r_meas[:, None] * d
    refl = {"limestone": 0.75, "sandstone": 0.6, "granite": 0.65}.get(sc.lithology, 0.6)
    rho = np.full(n, refl)
    rho[kind == K.KIND_VEG] = 0.35
    rho[kind == K.KIND_COVER] = 0.4
    rho[kind == K.KIND_GROUND] = 0.5
    rho[kind == K.KIND_RUBBLE] = refl * 0.9
    rho[kind == KIND_OUTLIER] = 0.15
    inten = 60000.0 * rho * (0.25 + 0.75 * cosi) / (1.0 + (t / 120.0) ** 2)
    inten = np.clip(inten * rng.lognormal(0.0, 0.08, n), 0, 65535).astype(np.uint16)
    inc = np.degrees(np.arccos(cosi))
    return Scan(
        xyz=xyz,
        xyz_true=xyz_true,
        rng_m=r_meas,
        noise_m=noise,
        incidence_deg=inc,
        facet_id=fac,
        set_id=sid,
        kind=kind,
        station=st,
        intensity=inten,
        stations=stations,
    )
