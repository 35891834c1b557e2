"""Procedural rock textures fixed to the surface (numba value noise / fBm).

Every colour here is a function of the *3D surface point* (world-local metres) and of the
facet it lies on, never of the image position, so the same rock looks the same from every
camera (essential for SfM feature matching). Octaves finer than the pixel footprint are
faded to their mean (band-limited texturing), so distant views do not alias.

Surfaces:

* rock (joint facets, break faces, slot walls, rubble): a lithology palette (limestone,
  sandstone, granite, ... see :data:`LITHOLOGIES`) mixed by fBm mottling, bedding bands
  along the bedding normal, mineral speckle, per-facet tint, iron/manganese weathering stains
  elongated down the dip (stronger on old joint surfaces than on fresh break faces);
* ground: soil and gravel; vegetation: foliage greens; cover (the soil / vegetation mantle
  of a scenario's ``cover`` block): brown soil mottled with patches of grass and moss.

Colours are linear RGB albedos in [0, 1].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# kinds (same codes as jointmap.synth._kernels)
KIND_NONE, KIND_JOINT, KIND_BREAK, KIND_GROUND, KIND_RUBBLE, KIND_VEG, KIND_WALL, KIND_SLOTBOT = (
    range(8)
)
KIND_COVER = 9

# palette rows: base, dark, stain (iron), streak (manganese/algae), speckle light, speckle dark
# then scalars: mottle, bedding strength, bedding period (m), speckle strength, stain strength
LITHOLOGIES = {
    "limestone": (
        ((0.60, 0.58, 0.53), (0.40, 0.39, 0.36), (0.56, 0.43, 0.29), (0.17, 0.17, 0.16)),
        ((0.75, 0.74, 0.70), (0.30, 0.30, 0.29)),
        (0.55, 0.20, 0.35, 0.15, 0.55),
    ),
    "sandstone": (
        ((0.66, 0.51, 0.35), (0.47, 0.34, 0.22), (0.46, 0.27, 0.15), (0.20, 0.16, 0.13)),
        ((0.78, 0.68, 0.52), (0.35, 0.26, 0.18)),
        (0.45, 0.45, 0.12, 0.20, 0.45),
    ),
    "granite": (
        ((0.57, 0.53, 0.51), (0.36, 0.35, 0.35), (0.52, 0.40, 0.30), (0.16, 0.16, 0.16)),
        ((0.82, 0.76, 0.72), (0.10, 0.10, 0.11)),
        (0.40, 0.00, 1.00, 0.60, 0.35),
    ),
    "basalt": (
        ((0.25, 0.25, 0.25), (0.14, 0.14, 0.15), (0.38, 0.28, 0.20), (0.08, 0.08, 0.08)),
        ((0.40, 0.40, 0.40), (0.06, 0.06, 0.06)),
        (0.45, 0.05, 0.50, 0.25, 0.40),
    ),
    "shale": (
        ((0.40, 0.39, 0.38), (0.25, 0.25, 0.25), (0.45, 0.33, 0.22), (0.12, 0.12, 0.12)),
        ((0.55, 0.54, 0.52), (0.15, 0.15, 0.15)),
        (0.40, 0.60, 0.05, 0.10, 0.45),
    ),
}
LITHOLOGIES["default"] = LITHOLOGIES["limestone"]


def lithology_params(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(colours (6, 3), scalars (5,)) of a lithology (case-insensitive, prefix match)."""
    key = str(name).strip().lower()
    hit = next((k for k in LITHOLOGIES if key.startswith(k) or k in key), "default")
    cols, spk, sc = LITHOLOGIES[hit]
    return np.array(list(cols) + list(spk), float), np.array(sc, float)


@njit(cache=True, inline="always")
def _hash(ix, iy, iz, seed):
    h = (ix * 374761393 + iy * 668265263 + iz * 1274126177 + seed * 144664297) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=True, inline="always")
def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@njit(cache=True)
def vnoise(x, y, z, seed):
    """3D value noise in [0, 1] (quintic interpolation of lattice hashes)."""
    fx = math.floor(x)
    fy = math.floor(y)
    fz = math.floor(z)
    ix = np.int64(fx)
    iy = np.int64(fy)
    iz = np.int64(fz)
    tx = _fade(x - fx)
    ty = _fade(y - fy)
    tz = _fade(z - fz)
    c000 = _hash(ix, iy, iz, seed)
    c100 = _hash(ix + 1, iy, iz, seed)
    c010 = _hash(ix, iy + 1, iz, seed)
    c110 = _hash(ix + 1, iy + 1, iz, seed)
    c001 = _hash(ix, iy, iz + 1, seed)
    c101 = _hash(ix + 1, iy, iz + 1, seed)
    c011 = _hash(ix, iy + 1, iz + 1, seed)
    c111 = _hash(ix + 1, iy + 1, iz + 1, seed)
    a = c000 + tx * (c100 - c000)
    b = c010 + tx * (c110 - c010)
    c = c001 + tx * (c101 - c001)
    d = c011 + tx * (c111 - c011)
    e = a + ty * (b - a)
    f = c + ty * (d - c)
    return e + tz * (f - e)


@njit(cache=True)
def fbm(x, y, z, base_freq, octaves, footprint, seed):
    """Band-limited fBm in about [0, 1]: octaves above the pixel footprint fade to 0.5."""
    s = 0.0
    amp = 0.5
    norm = 0.0
    f = base_freq
    for o in range(octaves):
        wgt = (0.5 - f * footprint) / 0.3
        if wgt > 1.0:
            wgt = 1.0
        if wgt <= 0.0:
            s += amp * 0.5
        else:
            # rotate / offset each octave so lattices do not line up
            xo = x * f + 0.37 * o
            yo = y * f + 0.61 * o
            zo = z * f + 0.13 * o
            xr = 0.80 * xo - 0.60 * yo
            yr = 0.60 * xo + 0.80 * yo
            n = vnoise(xr, yr + 0.5 * zo, zo - 0.3 * xr, seed + o)
            s += amp * (0.5 + wgt * (n - 0.5))
        norm += amp
        amp *= 0.55
        f *= 2.03
    return s / norm


@njit(cache=True, inline="always")
def _smooth(a, b, x):
    t = (x - a) / (b - a)
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    return t * t * (3.0 - 2.0 * t)


@njit(cache=True, parallel=True)
def shade_albedo(X, kind, facet, plane, footprint, pal, sc, bed_n, down, seed, out):
    """Linear RGB albedo (M, 3) into ``out`` for surface points X (M, 3), world-local.

    ``bed_n`` is the bedding normal, ``down`` the down-dip direction of the face (stains run
    along it); ``pal`` (6, 3) and ``sc`` (5,) from :func:`lithology_params`.
    """
    m = X.shape[0]
    for i in prange(m):
        k = kind[i]
        x = X[i, 0]
        y = X[i, 1]
        z = X[i, 2]
        fp = footprint[i]
        if k == KIND_NONE:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            continue
        if k == KIND_VEG:
            n1 = fbm(x, y, z, 2.0, 8, fp, seed + 101)
            n2 = fbm(x, y, z, 9.0, 5, fp, seed + 131)
            g = 0.35 + 0.9 * n1
            dk = _smooth(0.35, 0.6, n2)
            out[i, 0] = (0.05 + 0.05 * n2) * g * (0.4 + 0.6 * dk)
            out[i, 1] = (0.12 + 0.08 * n1) * g * (0.4 + 0.6 * dk)
            out[i, 2] = 0.03 * g * (0.4 + 0.6 * dk)
            continue
        if k == KIND_COVER:
            n1 = fbm(x, y, z, 0.7, 10, fp, seed + 301)
            n2 = fbm(x, y, z, 5.0, 7, fp, seed + 311)
            n3 = fbm(x, y, z, 18.0, 4, fp, seed + 321)
            grass = _smooth(0.42, 0.58, n1)  # 0 = bare soil, 1 = grass / moss
            b = 0.7 + 0.6 * (n2 - 0.5) * 2.0 * 0.5 + 0.3 * (n3 - 0.5)
            out[i, 0] = (0.30 * (1.0 - grass) + 0.09 * grass) * b
            out[i, 1] = (0.24 * (1.0 - grass) + 0.16 * grass) * b
            out[i, 2] = (0.17 * (1.0 - grass) + 0.05 * grass) * b
            continue
        if k == KIND_GROUND:
            n1 = fbm(x, y, z, 0.6, 11, fp, seed + 201)
            n2 = fbm(x, y, z, 6.0, 7, fp, seed + 211)
            peb = _smooth(0.55, 0.62, n2)
            b = 0.75 + 0.5 * (n1 - 0.5) * 2.0
            r_ = (0.38 * (1.0 - peb) + pal[0, 0] * peb) * b
            g_ = (0.33 * (1.0 - peb) + pal[0, 1] * peb) * b
            b_ = (0.27 * (1.0 - peb) + pal[0, 2] * peb) * b
            out[i, 0] = r_
            out[i, 1] = g_
            out[i, 2] = b_
            continue
        # ---- rock
        fid = facet[i] if facet[i] >= 0 else 100000 + plane[i]
        h1 = _hash(np.int64(fid), 17, 3, seed)
        h2 = _hash(np.int64(fid), 5, 11, seed)
        h3 = _hash(np.int64(fid), 23, 29, seed)
        mott = fbm(x, y, z, 0.45, 10, fp, seed + 1)
        fine = fbm(x, y, z, 7.0, 6, fp, seed + 2)
        t = _smooth(0.3, 0.7, mott + 2.0 * sc[0] * (fine - 0.5))
        r_ = pal[0, 0] * (1.0 - t) + pal[1, 0] * t
        g_ = pal[0, 1] * (1.0 - t) + pal[1, 1] * t
        b_ = pal[0, 2] * (1.0 - t) + pal[1, 2] * t
        # bedding bands along the bedding normal (wavy)
        if sc[1] > 0.0:
            sb = x * bed_n[0] + y * bed_n[1] + z * bed_n[2]
            ph = sb / sc[2] + 1.5 * fbm(x, y, z, 0.3, 3, fp, seed + 3)
            fb = 1.0 / sc[2]
            amp = (0.5 - fb * fp) / 0.3
            if amp > 1.0:
                amp = 1.0
            if amp > 0.0:
                band = math.sin(6.2831853 * ph) * 0.6 + 0.4 * math.sin(6.2831853 * 2.7 * ph + 1.0)
                sbd = 1.0 + sc[1] * 0.25 * amp * band
                r_ *= sbd
                g_ *= sbd
                b_ *= sbd
        # mineral speckle (grain scale: fades with the footprint)
        if sc[3] > 0.0:
            sp = fbm(x, y, z, 60.0, 3, fp, seed + 4)
            lt = _smooth(0.62, 0.7, sp) * sc[3]
            dk2 = _smooth(0.38, 0.3, sp) * sc[3]
            r_ = r_ * (1.0 - lt - dk2) + pal[4, 0] * lt + pal[5, 0] * dk2
            g_ = g_ * (1.0 - lt - dk2) + pal[4, 1] * lt + pal[5, 1] * dk2
            b_ = b_ * (1.0 - lt - dk2) + pal[4, 2] * lt + pal[5, 2] * dk2
        # per-facet tint
        tint = 0.82 + 0.36 * h1
        r_ *= tint * (0.96 + 0.08 * h2)
        g_ *= tint
        b_ *= tint * (0.96 + 0.08 * h3)
        # weathering stains elongated down the dip
        weath = sc[4] * (0.25 + 0.75 * h2)
        if k == KIND_BREAK:
            weath *= 0.45
        elif k == KIND_WALL or k == KIND_SLOTBOT:
            weath *= 1.5
        sd = x * down[0] + y * down[1] + z * down[2]
        xs = x - sd * down[0]
        ys = y - sd * down[1]
        zs = z - sd * down[2]
        st = fbm(
            xs * 3.0 + sd * 0.25,
            ys * 3.0 + sd * 0.25,
            zs * 3.0 + sd * 0.25,
            1.0,
            7,
            fp * 3.0,
            seed + 5,
        )
        st2 = fbm(x, y, z, 1.3, 7, fp, seed + 6)
        ms = _smooth(0.5, 0.7, st * 0.6 + st2 * 0.4) * weath
        r_ = r_ * (1.0 - ms) + pal[2, 0] * tint * ms
        g_ = g_ * (1.0 - ms) + pal[2, 1] * tint * ms
        b_ = b_ * (1.0 - ms) + pal[2, 2] * tint * ms
        st3 = fbm(
            xs * 5.0 + sd * 0.15,
            ys * 5.0 + sd * 0.15,
            zs * 5.0 + sd * 0.15,
            1.0,
            6,
            fp * 5.0,
            seed + 7,
        )
        mb = _smooth(0.64, 0.78, st3) * weath * 0.8
        r_ = r_ * (1.0 - mb) + pal[3, 0] * mb
        g_ = g_ * (1.0 - mb) + pal[3, 1] * mb
        b_ = b_ * (1.0 - mb) + pal[3, 2] * mb
        # small-scale cavities / pits: darken (like micro-shadowing)
        pit = fbm(x, y, z, 3.0, 8, fp, seed + 8)
        cav = 0.45 + 1.1 * pit
        if k == KIND_RUBBLE:
            cav *= 0.9
        out[i, 0] = r_ * cav
        out[i, 1] = g_ * cav
        out[i, 2] = b_ * cav
