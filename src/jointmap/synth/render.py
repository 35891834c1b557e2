"""Ray-cast renderer of a :class:`~jointmap.synth.model.SlopeModel` seen by a UAV camera.

Geometry is float64 in world-local coordinates (world minus ``model.origin``). Primary rays
are cast exactly with :meth:`SlopeModel.cast` on an adaptive pixel lattice: every 8th pixel
first, then each block whose four corners do not lie on the same facet of the same plane
(same kind, plane and facet id, no depth twist above ``tol_m``) is split and its midpoints
cast, down to single pixels. Inside accepted blocks the inverse depth (linear in the image
for a plane) and the facet attributes are interpolated, so every facet / kind / plane
boundary, every rubble block, tuft and open-joint slot is cast per pixel, and the remaining
pixels lie on the same plane within the roughness amplitude (mm). ``exact=True`` casts every
pixel.

Shading: sun (directional, soft shadows) + sky (ambient occlusion) from a per-site light map
on the face raster (:class:`LightMap`: the exact face height from
:meth:`SlopeModel.surface_height` on a ``res`` grid, a shadow march toward the sun with a
penumbra, and horizon-based AO in 8 directions), procedural albedo from
:mod:`jointmap.synth.texture`, dark traces where the facet, plane or kind changes between
neighbouring pixels (discontinuity traces, step edges), dark open joints (slot walls and
bottom), sky above the crest. Joint and break planes are shaded flat with the model's plane
normal (the same in every view); lighting, traces, sky, vignetting and tone mapping run in
one numba pass over the image (:func:`_compose`). Optional photographic variation:
exposure, blur, sensor noise, vignetting (JPEG quality is chosen by the writer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from scipy import ndimage

from .cameras import CameraPose, Intrinsics
from .texture import (
    KIND_BREAK,
    KIND_COVER,
    KIND_GROUND,
    KIND_JOINT,
    KIND_NONE,
    KIND_SLOTBOT,
    KIND_VEG,
    KIND_WALL,
    lithology_params,
    shade_albedo,
)

BLOCK = 8
SMOOTH_KINDS = (KIND_JOINT, KIND_BREAK, KIND_GROUND, KIND_COVER)


# ----------------------------------------------------------------------------- light map
@njit(cache=True)
def _bil(H, u0, v0, res, u, v):
    nu, nv = H.shape
    x = (u - u0) / res
    y = (v - v0) / res
    if x < 0.0 or y < 0.0 or x > nu - 1 or y > nv - 1:
        return -1e30
    i = min(int(x), nu - 2)
    j = min(int(y), nv - 2)
    fx = x - i
    fy = y - j
    a = H[i, j]
    b = H[i + 1, j]
    c = H[i, j + 1]
    d = H[i + 1, j + 1]
    if a < -1e29 or b < -1e29 or c < -1e29 or d < -1e29:
        return max(max(a, b), max(c, d))
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


@njit(cache=True, parallel=True)
def _light_kernel(H, u0, v0, res, sun, hmax, penumbra, ao_radius, shadow, ao):
    nu, nv = H.shape
    suv = math.sqrt(sun[0] ** 2 + sun[1] ** 2)
    ds = res / max(suv, 0.05)
    nstep = int(60.0 / ds) + 1
    for i in prange(nu):
        for j in range(nv):
            h0 = H[i, j]
            if h0 < -1e29:
                shadow[i, j] = 1.0
                ao[i, j] = 1.0
                continue
            u = u0 + i * res
            v = v0 + j * res
            # --- shadow: max occlusion slope along the sun ray
            occ = -1.0
            if sun[2] <= 0.0:
                occ = 1.0
            else:
                for s in range(1, nstep):
                    d = s * ds
                    pu = u + d * sun[0]
                    pv = v + d * sun[1]
                    pw = h0 + 0.01 + d * sun[2]
                    if pw > hmax:
                        break
                    hq = _bil(H, u0, v0, res, pu, pv)
                    if hq < -1e29:
                        if (pu - u0) < 0 or (pv - v0) < 0 or pu > u0 + (nu - 1) * res:
                            break
                        if pv > v0 + (nv - 1) * res:
                            break
                        continue
                    o = (hq - pw) / d
                    if o > occ:
                        occ = o
                        if occ > penumbra:
                            break
            x = 0.5 - occ / penumbra
            shadow[i, j] = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x * x * (3 - 2 * x))
            # --- ambient occlusion: horizons in 8 directions
            acc = 0.0
            for k in range(8):
                a = k * 0.78539816 + 0.3
                cu = math.cos(a)
                cv = math.sin(a)
                best = 0.0
                r = res
                while r < ao_radius:
                    hq = _bil(H, u0, v0, res, u + r * cu, v + r * cv)
                    if hq > -1e29:
                        tn = (hq - h0) / r
                        if tn > best:
                            best = tn
                    r *= 1.25
                    r += 0.5 * res
                acc += best / math.sqrt(1.0 + best * best)
            ao[i, j] = 1.0 - acc / 8.0


@dataclass
class LightMap:
    """Sun shadow and sky-visibility maps on the face raster (face frame u, v)."""

    u0: float
    v0: float
    res: float
    shadow: np.ndarray
    ao: np.ndarray
    sun_world: np.ndarray

    @classmethod
    def build(cls, model, sun_world: np.ndarray, *, res: float = 0.06, penumbra_deg=4.0):
        sc = model.scenario
        u0, u1 = -sc.width_m / 2 - 3.0, sc.width_m / 2 + 3.0
        v0, v1 = -1.5, float(model.v_top) + 2.0
        uu = np.arange(u0, u1 + res, res)
        vv = np.arange(v0, v1 + res, res)
        U, V = np.meshgrid(uu, vv, indexing="ij")
        w, _p = model.surface_height(U.ravel(), V.ravel())
        w = np.asarray(w, float).reshape(U.shape)
        if getattr(model, "cover", None) is not None:  # the mantle casts shadows too
            w = np.fmax(w, model.cover_height(U, V))
        X = model.face_to_world(np.stack([U, V, w], axis=-1))
        w = np.where(np.isfinite(w) & (X[..., 2] <= sc.height_m) & (X[..., 2] >= -0.5), w, -1e30)
        sun_f = model.world_to_face(np.asarray(sun_world, float))
        shadow = np.empty_like(w)
        ao = np.empty_like(w)
        hmax = float(w[w > -1e29].max()) if (w > -1e29).any() else 0.0
        _light_kernel(
            np.ascontiguousarray(w), u0, v0, res, sun_f, hmax + 0.05,
            math.tan(math.radians(penumbra_deg)), 1.5, shadow, ao,
        )  # fmt: skip
        ao = ndimage.uniform_filter(ao, 3)
        return cls(u0, v0, res, shadow, ao, np.asarray(sun_world, float))

    def lookup(self, model, X_local: np.ndarray):
        """(shadow, ao) at world-local points (M, 3), bilinear; 1 outside the raster."""
        R = model.R
        X = X_local
        fu = X[:, 0] * R[0, 0] + X[:, 1] * R[0, 1] + X[:, 2] * R[0, 2]
        fv = X[:, 0] * R[1, 0] + X[:, 1] * R[1, 1] + X[:, 2] * R[1, 2]
        x = (fu - self.u0) / self.res
        y = (fv - self.v0) / self.res
        coords = np.stack([x, y])
        s = ndimage.map_coordinates(self.shadow, coords, order=1, mode="constant", cval=1.0)
        a = ndimage.map_coordinates(self.ao, coords, order=1, mode="constant", cval=1.0)
        return s, a


def sun_direction(model, rng: np.random.Generator) -> np.ndarray:
    """A plausible sun direction (world, unit, towards the sun) lighting the face obliquely."""
    dd = model.scenario.slope_dip_direction
    az = np.radians(dd + rng.uniform(-60.0, 60.0))
    el = np.radians(rng.uniform(25.0, 55.0))
    return np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])


# ----------------------------------------------------------------------------- casting
@njit(cache=True, parallel=True)
def _fill_blocks(BY, BX, s, IZ, KD, PL, FC, ST, NX, done):
    """Fill the interior of accepted blocks (corners computed) by interpolation."""
    nb = BY.shape[0]
    for b in prange(nb):
        y0 = BY[b]
        x0 = BX[b]
        y1 = y0 + s
        x1 = x0 + s
        for yy in range(y0, y1 + 1):
            fy = (yy - y0) / s
            for xx in range(x0, x1 + 1):
                if done[yy, xx]:
                    continue
                fx = (xx - x0) / s
                w00 = (1 - fx) * (1 - fy)
                w01 = fx * (1 - fy)
                w10 = (1 - fx) * fy
                w11 = fx * fy
                IZ[yy, xx] = (
                    w00 * IZ[y0, x0] + w01 * IZ[y0, x1] + w10 * IZ[y1, x0] + w11 * IZ[y1, x1]
                )
                KD[yy, xx] = KD[y0, x0]
                PL[yy, xx] = PL[y0, x0]
                FC[yy, xx] = FC[y0, x0]
                ST[yy, xx] = ST[y0, x0]
                nn = 0.0
                for c in range(3):
                    v = (
                        w00 * NX[y0, x0, c]
                        + w01 * NX[y0, x1, c]
                        + w10 * NX[y1, x0, c]
                        + w11 * NX[y1, x1, c]
                    )
                    NX[yy, xx, c] = v
                    nn += v * v
                nn = math.sqrt(nn) + 1e-30
                for c in range(3):
                    NX[yy, xx, c] /= nn
                done[yy, xx] = True


@njit(cache=True, parallel=True)
def _fill_nearest2(BY, BX, IZ, KD, PL, FC, ST, NX, done):
    """Fill the 5 missing pixels of 2-blocks from the nearest corner (the nearest to the
    camera among equidistant corners): boundaries between smooth surfaces to +-1 px."""
    nb = BY.shape[0]
    for b in prange(nb):
        y0 = BY[b]
        x0 = BX[b]
        for dy in range(3):
            for dx in range(3):
                yy = y0 + dy
                xx = x0 + dx
                if done[yy, xx]:
                    continue
                best = -1.0
                by = y0
                bx = x0
                for cy in (0, 2):
                    for cx in (0, 2):
                        if abs(cy - dy) > 1 or abs(cx - dx) > 1:
                            continue
                        v = IZ[y0 + cy, x0 + cx]
                        if v > best:
                            best = v
                            by = y0 + cy
                            bx = x0 + cx
                IZ[yy, xx] = IZ[by, bx]
                KD[yy, xx] = KD[by, bx]
                PL[yy, xx] = PL[by, bx]
                FC[yy, xx] = FC[by, bx]
                ST[yy, xx] = ST[by, bx]
                for c in range(3):
                    NX[yy, xx, c] = NX[by, bx, c]
                done[yy, xx] = True


@dataclass
class Geometry:
    """Per-pixel geometry of one view (arrays (H, W[, 3]); t along the unit ray)."""

    t: np.ndarray
    points: np.ndarray  # world-local hit points (NaN on a miss)
    normal: np.ndarray
    kind: np.ndarray
    plane: np.ndarray
    facet: np.ndarray
    set_id: np.ndarray
    dirs: np.ndarray  # unit world ray directions
    n_cast: int


def cast_view(
    model,
    pose: CameraPose,
    intr: Intrinsics,
    *,
    exact: bool = False,
    exact_edges: bool = False,
    tol_m: float = 0.01,
) -> Geometry:
    """Per-pixel ray casting of one view (see the module docstring).

    ``exact_edges=False`` (default, ~2x faster) stops at 2-pixel blocks on boundaries
    between two smooth surfaces (facet / plane / ground changes; rubble, vegetation, slots
    and sky are always cast per pixel) and gives their middle pixels the attributes of the
    nearest corner, so such boundaries are placed to +-1 px.
    """
    W, H = intr.width, intr.height
    bs = 1 if exact else BLOCK
    Wp = ((W - 1 + bs - 1) // bs) * bs + 1
    Hp = ((H - 1 + bs - 1) // bs) * bs + 1
    dc = intr.pixel_rays(np.arange(Hp), np.arange(Wp))  # (Hp, Wp, 3), z = 1
    dlen = np.linalg.norm(dc, axis=-1)
    dw = (dc / dlen[..., None]) @ pose.R  # world directions (unit)
    C = pose.centre
    IZ = np.zeros((Hp, Wp))
    KD = np.zeros((Hp, Wp), np.int8)
    PL = np.full((Hp, Wp), -1, np.int32)
    FC = np.full((Hp, Wp), -1, np.int32)
    ST = np.full((Hp, Wp), -1, np.int16)
    NX = np.zeros((Hp, Wp, 3))
    done = np.zeros((Hp, Wp), bool)
    n_cast = 0

    def cast(ys, xs):
        nonlocal n_cast
        sel = ~done[ys, xs]
        ys, xs = ys[sel], xs[sel]
        if len(ys) == 0:
            return
        h = model.cast(C[None, :], dw[ys, xs])
        n_cast += len(ys)
        z = h.t / dlen[ys, xs]
        IZ[ys, xs] = np.where(np.isfinite(z), 1.0 / np.where(np.isfinite(z), z, 1.0), 0.0)
        KD[ys, xs] = h.kind
        PL[ys, xs] = h.plane
        FC[ys, xs] = h.facet_id
        ST[ys, xs] = h.set_id
        NX[ys, xs] = np.nan_to_num(h.normal)
        done[ys, xs] = True

    gy, gx = np.meshgrid(np.arange(0, Hp, bs), np.arange(0, Wp, bs), indexing="ij")
    cast(gy.ravel(), gx.ravel())
    s = bs
    by, bx = np.meshgrid(np.arange(0, Hp - 1, bs), np.arange(0, Wp - 1, bs), indexing="ij")
    by, bx = by.ravel(), bx.ravel()
    smooth_k = np.array(SMOOTH_KINDS, np.int8)
    while s > 1 and len(by):
        y1, x1 = by + s, bx + s
        k = KD[by, bx]
        same = (
            (KD[by, x1] == k)
            & (KD[y1, bx] == k)
            & (KD[y1, x1] == k)
            & np.isin(k, smooth_k)
            & (IZ[by, bx] > 0)
        )
        for A in (PL, FC):
            a = A[by, bx]
            same &= (A[by, x1] == a) & (A[y1, bx] == a) & (A[y1, x1] == a)
        iz = [IZ[by, bx], IZ[by, x1], IZ[y1, bx], IZ[y1, x1]]
        zc = 1.0 / np.maximum(iz[0], 1e-9)
        twist = np.abs(iz[0] + iz[3] - iz[1] - iz[2]) * zc * zc
        same &= twist < tol_m
        # break faces without a plane (envelope fill / step walls): normals must agree
        nd = np.sum(NX[by, bx] * NX[y1, x1], axis=-1)
        same &= (PL[by, bx] >= 0) | (nd > 0.97)
        acc = np.flatnonzero(same)
        if len(acc):
            _fill_blocks(by[acc], bx[acc], s, IZ, KD, PL, FC, ST, NX, done)
        rej = np.flatnonzero(~same)
        by, bx = by[rej], bx[rej]
        if s == 2 and not exact_edges:
            y1, x1 = by + s, bx + s
            sm = np.ones(len(by), bool)
            for yy_, xx_ in ((by, bx), (by, x1), (y1, bx), (y1, x1)):
                sm &= np.isin(KD[yy_, xx_], smooth_k) & (IZ[yy_, xx_] > 0)
            f2 = np.flatnonzero(sm)
            if len(f2):
                _fill_nearest2(by[f2], bx[f2], IZ, KD, PL, FC, ST, NX, done)
            by, bx = by[~sm], bx[~sm]
        h = s // 2
        ys = np.concatenate([by + h, by, by + h, by + h, by + s])
        xs = np.concatenate([bx, bx + h, bx + h, bx + s, bx + h])
        key = np.unique(ys.astype(np.int64) * Wp + xs)
        cast(key // Wp, key % Wp)
        by = np.concatenate([by, by, by + h, by + h])
        bx = np.concatenate([bx, bx + h, bx, bx + h])
        s = h
    IZ, KD, PL, FC, ST, NX = (a[:H, :W] for a in (IZ, KD, PL, FC, ST, NX))
    dw, dlen = dw[:H, :W], dlen[:H, :W]
    with np.errstate(divide="ignore"):
        t = np.where(IZ > 0, dlen / np.where(IZ > 0, IZ, 1.0), np.inf)
    pts = C + np.where(np.isfinite(t), t, np.nan)[..., None] * dw
    return Geometry(t, pts, NX, KD, PL, FC, ST, dw, n_cast)


# ----------------------------------------------------------------------------- shading
@dataclass
class RenderOptions:
    """Photographic variation (per image, drawn by :func:`random_options` or given)."""

    exposure: float = 1.0
    blur_px: float = 0.0
    noise_dn: float = 1.5
    vignette: float = 0.25
    trace_dark: float = 0.45
    sky_turbidity: float = 0.5


def random_options(rng: np.random.Generator, variation: bool = True) -> RenderOptions:
    if not variation:
        return RenderOptions()
    return RenderOptions(
        exposure=float(rng.uniform(0.85, 1.15)),
        blur_px=float(rng.choice([0.0, 0.0, rng.uniform(0.3, 0.8)])),
        noise_dn=float(rng.uniform(0.8, 2.5)),
        vignette=float(rng.uniform(0.1, 0.35)),
        sky_turbidity=float(rng.uniform(0.2, 0.8)),
    )


def _plane_normals(geo: Geometry, model) -> np.ndarray:
    """Shading normals (world, unit, facing the camera): the model's plane normal for joint /
    break planes (flat, the same from every view), the exact normal elsewhere (spheres,
    slots, fill)."""
    N = np.ascontiguousarray(geo.normal, float)
    pn = plane_normals_world(model)
    _shading_normals(geo.plane, geo.kind, geo.dirs, pn, N)
    return N


def plane_normals_world(model) -> np.ndarray:
    """Unit normals (P, 3) of the model's planes in the world frame (cached on the model)."""
    pn = model.__dict__.get("_plane_normals_world")
    if pn is None:
        pn = model.face_to_world(np.asarray(model.arrays["PN"], float))
        pn = np.ascontiguousarray(pn / np.linalg.norm(pn, axis=1, keepdims=True))
        model.__dict__["_plane_normals_world"] = pn
    return pn


@njit(cache=True, parallel=True)
def _shading_normals(P, K, D, PNW, N):
    """In place: plane normals on joint / break planes, every normal turned to the camera."""
    H, W = P.shape
    for y in prange(H):
        for x in range(W):
            k = K[y, x]
            if k == KIND_NONE:
                continue
            p = P[y, x]
            if p >= 0 and (k == KIND_JOINT or k == KIND_BREAK):
                for c in range(3):
                    N[y, x, c] = PNW[p, c]
            dn = N[y, x, 0] * D[y, x, 0] + N[y, x, 1] * D[y, x, 1] + N[y, x, 2] * D[y, x, 2]
            if dn > 0.0:
                for c in range(3):
                    N[y, x, c] = -N[y, x, c]


@njit(cache=True, inline="always")
def _bil1(M, x, y):
    """Bilinear sample of M at continuous index (x, y); 1 outside (map_coordinates order 1,
    constant 1)."""
    nu, nv = M.shape
    if not (x >= 0.0 and y >= 0.0 and x <= nu - 1 and y <= nv - 1):
        return 1.0
    i = min(int(x), nu - 2)
    j = min(int(y), nv - 2)
    fx = x - i
    fy = y - j
    return (M[i, j] * (1 - fx) + M[i + 1, j] * fx) * (1 - fy) + (
        M[i, j + 1] * (1 - fx) + M[i + 1, j + 1] * fx
    ) * fy


@njit(cache=True, parallel=True)
def _compose(
    K, FC, PL, T, PTS, N, D, ALB, Rf, lu0, lv0, lres, SH, AO, sun, turb, trace_dark,
    exposure, vignette, cx, cy, out,
):  # fmt: skip
    """Lit, traced, vignetted, tone-mapped sRGB (0-255 float) image into ``out`` (H, W, 3).

    ALB: linear albedo per pixel (0 off the rock); N: shading normals facing the camera;
    SH / AO: the light map (face raster, origin lu0, lv0, step lres); Rf: world -> face.
    """
    H, W = K.shape
    zen0, zen1, zen2 = 0.20, 0.36, 0.72
    hs = 0.9 + 0.2 * turb
    hor0, hor1, hor2 = 0.72 * hs, 0.78 * hs, 0.86 * hs
    for y in prange(H):
        for x in range(W):
            k = K[y, x]
            if k == KIND_NONE:
                # sky
                d0 = D[y, x, 0]
                d1 = D[y, x, 1]
                d2 = D[y, x, 2]
                el = min(max(d2, 0.0), 1.0)
                a = math.sqrt(el)
                cs = min(max(d0 * sun[0] + d1 * sun[1] + d2 * sun[2], -1.0), 1.0)
                g = 0.5 * math.exp((cs - 1.0) * 20.0)
                c0 = (hor0 * (1 - a) + zen0 * a + g * 1.0) * 1.6
                c1 = (hor1 * (1 - a) + zen1 * a + g * 0.95) * 1.6
                c2 = (hor2 * (1 - a) + zen2 * a + g * 0.85) * 1.6
            else:
                px = PTS[y, x, 0]
                py = PTS[y, x, 1]
                pz = PTS[y, x, 2]
                fu = px * Rf[0, 0] + py * Rf[0, 1] + pz * Rf[0, 2]
                fv = px * Rf[1, 0] + py * Rf[1, 1] + pz * Rf[1, 2]
                lx = (fu - lu0) / lres
                ly = (fv - lv0) / lres
                sh = _bil1(SH, lx, ly)
                ao = _bil1(AO, lx, ly)
                if k == KIND_GROUND:
                    sh = 1.0
                if k == KIND_WALL or k == KIND_SLOTBOT:
                    ao *= 0.15
                n0 = N[y, x, 0]
                n1 = N[y, x, 1]
                n2 = N[y, x, 2]
                ndl = min(max(n0 * sun[0] + n1 * sun[1] + n2 * sun[2], 0.0), 1.0)
                sky = (0.55 + 0.45 * min(max(n2, -1.0), 1.0)) * ao
                e = 0.95 * ndl * sh + 0.30 * sky + 0.02
                # dark traces where facet / plane / kind change (discontinuity traces,
                # step edges) and at depth jumps
                dk = 1.0
                if k != KIND_VEG:
                    f = FC[y, x]
                    lab = (f if f >= 0 else -10 - PL[y, x]) * 8 + k
                    edge = False
                    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                        yy = y + dy
                        xx = x + dx
                        if yy < 0 or yy >= H or xx < 0 or xx >= W:
                            continue
                        f2 = FC[yy, xx]
                        lab2 = (f2 if f2 >= 0 else -10 - PL[yy, xx]) * 8 + K[yy, xx]
                        if lab2 != lab:
                            edge = True
                            break
                    t0 = T[y, x] if T[y, x] < 1e300 else 1e6
                    jump = False
                    if x > 0:
                        tl = T[y, x - 1] if T[y, x - 1] < 1e300 else 1e6
                        jump = abs(t0 - tl) > 0.01 * t0
                    if not jump and y > 0:
                        tu = T[y - 1, x] if T[y - 1, x] < 1e300 else 1e6
                        jump = abs(t0 - tu) > 0.01 * t0
                    if edge:
                        dk = trace_dark
                    if jump:
                        dk *= 0.7
                e *= dk
                c0 = ALB[y, x, 0] * e
                c1 = ALB[y, x, 1] * e
                c2 = ALB[y, x, 2] * e
            rx = (x + 0.5 - cx) / (0.5 * W)
            ry = (y + 0.5 - cy) / (0.5 * W)
            v = exposure * (1.0 - vignette * 0.5 * (rx * rx + ry * ry))
            for c in range(3):
                q = (c0 if c == 0 else (c1 if c == 1 else c2)) * v
                if q < 0.0:
                    q = 0.0
                q = q / (1.0 + 0.15 * q)  # gentle highlight roll-off
                if q <= 0.0031308:
                    q = 12.92 * q
                else:
                    q = 1.055 * q ** (1.0 / 2.4) - 0.055
                out[y, x, c] = q * 255.0


def shade(
    model,
    geo: Geometry,
    intr: Intrinsics,
    light: LightMap,
    *,
    opts: RenderOptions | None = None,
    seed: int = 0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """sRGB uint8 image (H, W, 3) of a cast view."""
    opts = opts or RenderOptions()
    rng = rng or np.random.default_rng(seed)
    H, W = geo.kind.shape
    hit = geo.kind != KIND_NONE
    pal, sc = lithology_params(model.scenario.lithology)
    # bedding normal: the set named like bedding, else the flattest set
    sets = model.scenario.sets
    ib = next((i for i, s in enumerate(sets) if "bed" in s.name.lower()), None)
    if ib is None:
        ib = int(np.argmin([s.dip for s in sets]))
    from .orient import normal_from_dip

    bed_n = normal_from_dip(sets[ib].dip, sets[ib].dip_direction)
    down = -model.R[1]
    N = _plane_normals(geo, model)
    X = geo.points[hit]
    cos_i = np.abs(np.sum(N[hit] * geo.dirs[hit], axis=-1))
    fp = geo.t[hit] / intr.fx / np.maximum(cos_i, 0.2)
    alb = np.zeros((len(X), 3))
    shade_albedo(
        np.ascontiguousarray(X), geo.kind[hit], geo.facet[hit], geo.plane[hit], fp,
        pal, sc, bed_n, down, int(model.seed) * 7919 + 13, alb,
    )  # fmt: skip
    ALB = np.zeros((H, W, 3))
    ALB[hit] = alb
    srgb = np.empty((H, W, 3))
    _compose(
        geo.kind, geo.facet, geo.plane, geo.t, geo.points, N, geo.dirs, ALB,
        np.ascontiguousarray(model.R), light.u0, light.v0, light.res, light.shadow, light.ao,
        np.asarray(light.sun_world, float), float(opts.sky_turbidity), float(opts.trace_dark),
        float(opts.exposure), float(opts.vignette), float(intr.cx), float(intr.cy), srgb,
    )  # fmt: skip
    if opts.blur_px > 0:
        srgb = ndimage.gaussian_filter(srgb, (opts.blur_px, opts.blur_px, 0))
    if opts.noise_dn > 0:
        srgb = srgb + rng.normal(0.0, opts.noise_dn, srgb.shape)
    return np.clip(srgb + 0.5, 0, 255).astype(np.uint8)


def render_view(
    model,
    pose: CameraPose,
    intr: Intrinsics,
    light: LightMap,
    *,
    opts: RenderOptions | None = None,
    seed: int = 0,
    exact: bool = False,
):
    """(rgb uint8 (H, W, 3), Geometry) of one view."""
    geo = cast_view(model, pose, intr, exact=exact)
    rgb = shade(model, geo, intr, light, opts=opts, seed=seed)
    return rgb, geo
