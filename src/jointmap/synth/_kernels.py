"""Numba kernels of the surface model (face frame: u along strike, v up the face, w out).

The rock face is a height field ``w = h(u, v)``: the upper envelope (max) of block "cones",
each cone the lower envelope (min) of its bounding joint planes. Each plane is displaced
by waviness + curvature (a height change of the undisplaced plane point above (u, v), used
in the max/min) and by roughness (for the winning plane) along the plane's own normal: the
rough surface is ``n . x - d = dl + r(p1(x), p2(x))`` with the roughness field evaluated
at the in-plane coordinates of the surface point itself, so profiles in the plane have
the configured JRC whatever the plane's angle to the face. Plane ``p``: ``n . x = d``
(face frame), in-plane coordinates ``p1 = (x - q) . e1``, ``p2 = (x - q) . e2``.
Behind all blocks lies the "fill": irregular, blast-damaged rock (a rough non-planar
surface well behind the face envelope, exposed only where no block remains); the walls of
height-field steps (under overhanging block edges) are broken rock of irregular depth.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

NEG = -1.0e30
KIND_NONE, KIND_JOINT, KIND_BREAK, KIND_GROUND, KIND_RUBBLE, KIND_VEG, KIND_WALL, KIND_SLOTBOT = (
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
)
#: Soil / vegetation mantle of a scenario's ``cover`` block (8 is the scanner's outlier code).
KIND_COVER = 9


@njit(cache=True, inline="always")
def _inplane(p, u, v, w0, PQ, PE1, PE2):
    x0 = u - PQ[p, 0]
    x1 = v - PQ[p, 1]
    x2 = w0 - PQ[p, 2]
    p1 = x0 * PE1[p, 0] + x1 * PE1[p, 1] + x2 * PE1[p, 2]
    p2 = x0 * PE2[p, 0] + x1 * PE2[p, 1] + x2 * PE2[p, 2]
    return p1, p2


@njit(cache=True)
def plane_height(p, u, v, PN, PD, PQ, PE1, PE2, PWAV, PCUR):
    """Height w of displaced plane p above (u, v) (waviness + curvature, no roughness)."""
    nw = PN[p, 2]
    w0 = (PD[p] - PN[p, 0] * u - PN[p, 1] * v) / nw
    p1, p2 = _inplane(p, u, v, w0, PQ, PE1, PE2)
    dl = 0.0
    for i in range(PWAV.shape[1]):
        a = PWAV[p, i, 2]
        if a != 0.0:
            dl += a * math.cos(PWAV[p, i, 0] * p1 + PWAV[p, i, 1] * p2 + PWAV[p, i, 3])
    ac = PCUR[p, 2]
    if ac != 0.0:
        s = PCUR[p, 0] * p1 + PCUR[p, 1] * p2
        dl += ac * (1.0 - math.cos(s / PCUR[p, 3]))
    return w0 + dl / nw


@njit(cache=True)
def plane_rough(p, u, v, w, PN, PD, PQ, PE1, PE2, PROUGH):
    """Roughness of plane p at the point (u, v, w) as a w offset: the normal displacement
    r(p1, p2) at the point's own in-plane coordinates, divided by n . w."""
    nw = PN[p, 2]
    p1, p2 = _inplane(p, u, v, w, PQ, PE1, PE2)
    r = 0.0
    for i in range(PROUGH.shape[1]):
        r += PROUGH[p, i, 2] * math.cos(
            PROUGH[p, i, 0] * p1 + PROUGH[p, i, 1] * p2 + PROUGH[p, i, 3]
        )
    return r / nw


@njit(cache=True)
def plane_normal(p, u, v, w, PN, PD, PQ, PE1, PE2, PWAV, PCUR, PROUGH, out):
    """Unit normal of the displaced (wavy, curved, rough) plane p at (u, v, w) into ``out``."""
    nw = PN[p, 2]
    w0 = (PD[p] - PN[p, 0] * u - PN[p, 1] * v) / nw
    p1, p2 = _inplane(p, u, v, w0, PQ, PE1, PE2)
    r1, r2 = _inplane(p, u, v, w, PQ, PE1, PE2)
    g1 = 0.0
    g2 = 0.0
    for i in range(PWAV.shape[1]):
        a = PWAV[p, i, 2]
        if a != 0.0:
            s = -a * math.sin(PWAV[p, i, 0] * p1 + PWAV[p, i, 1] * p2 + PWAV[p, i, 3])
            g1 += s * PWAV[p, i, 0]
            g2 += s * PWAV[p, i, 1]
    for i in range(PROUGH.shape[1]):
        s = -PROUGH[p, i, 2] * math.sin(
            PROUGH[p, i, 0] * r1 + PROUGH[p, i, 1] * r2 + PROUGH[p, i, 3]
        )
        g1 += s * PROUGH[p, i, 0]
        g2 += s * PROUGH[p, i, 1]
    ac = PCUR[p, 2]
    if ac != 0.0:
        s = PCUR[p, 0] * p1 + PCUR[p, 1] * p2
        ds = ac * math.sin(s / PCUR[p, 3]) / PCUR[p, 3]
        g1 += ds * PCUR[p, 0]
        g2 += ds * PCUR[p, 1]
    nrm = 0.0
    for k in range(3):
        out[k] = PN[p, k] - g1 * PE1[p, k] - g2 * PE2[p, k]
        nrm += out[k] * out[k]
    nrm = math.sqrt(nrm)
    for k in range(3):
        out[k] /= nrm


FILL = -5  # plane code of the fill (irregular rock behind the blocks)
N_ENV = 6  # ENV: amplitude, ku, kv, phase, cap height, fill depth, then fill waves (4 each)
OVERHANG = -6  # plane code of a step wall under an overhang (height-field jump)
JUMP_TOL = 5e-3


@njit(cache=True, inline="always")
def env_height(u, v, ENV):
    """Face envelope w = A cos(ku u + kv v + phase) (m)."""
    return ENV[0] * math.cos(ENV[1] * u + ENV[2] * v + ENV[3])


@njit(cache=True, inline="always")
def fill_height(u, v, ENV):
    """Fill surface w: envelope - depth + irregular (blast-damaged) relief."""
    h = env_height(u, v, ENV) - ENV[5]
    for i in range(N_ENV, ENV.shape[0], 4):
        h += ENV[i + 2] * math.cos(ENV[i] * u + ENV[i + 1] * v + ENV[i + 3])
    return h


@njit(cache=True)
def fill_grad(u, v, ENV):
    """(dw/du, dw/dv) of the fill surface."""
    s = -ENV[0] * math.sin(ENV[1] * u + ENV[2] * v + ENV[3])
    gu = s * ENV[1]
    gv = s * ENV[2]
    for i in range(N_ENV, ENV.shape[0], 4):
        s = -ENV[i + 2] * math.sin(ENV[i] * u + ENV[i + 1] * v + ENV[i + 3])
        gu += s * ENV[i]
        gv += s * ENV[i + 1]
    return gu, gv


@njit(cache=True)
def cone_height(c, u, v, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR):
    """(height, plane) of block c at (u, v): min of its top planes where the column meets
    the block (top >= max of its bottom planes), else (NEG, -1)."""
    top = 1.0e30
    bot = NEG
    arg = -1
    for j in range(CP.shape[1]):
        p = CP[c, j]
        if p < 0:
            break
        h = plane_height(p, u, v, PN, PD, PQ, PE1, PE2, PWAV, PCUR)
        if CR[c, j] == 1:
            if h < top:
                top = h
                arg = p
        elif h > bot:
            bot = h
    cap = env_height(u, v, ENV) + ENV[4]
    if cap < top:
        top = cap
        arg = FILL
    if top >= bot:
        return top, arg
    return NEG, -1


@njit(cache=True)
def cone_height_above(c, u, v, best, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR):
    """:func:`cone_height` where it exceeds ``best``, else (NEG, -1): the top planes first,
    stopping as soon as their minimum falls to ``best`` (the block cannot win), the bottom
    planes only for a block that still can. Same winner as comparing full heights."""
    cap = env_height(u, v, ENV) + ENV[4]
    if cap <= best:
        return NEG, -1
    top = cap
    arg = FILL
    for j in range(CP.shape[1]):
        p = CP[c, j]
        if p < 0:
            break
        if CR[c, j] != 1:
            continue
        h = plane_height(p, u, v, PN, PD, PQ, PE1, PE2, PWAV, PCUR)
        if h < top or (h == top and arg == FILL):
            top = h
            arg = p
            if top <= best:
                return NEG, -1
    for j in range(CP.shape[1]):
        p = CP[c, j]
        if p < 0:
            break
        if CR[c, j] == 1:
            continue
        if plane_height(p, u, v, PN, PD, PQ, PE1, PE2, PWAV, PCUR) > top:
            return NEG, -1
    return top, arg


@njit(cache=True)
def eval_cands(u, v, cands, ncand, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR):
    """Upper envelope over the fill and candidate blocks: (height, plane, block).

    The blocks are compared first against a lower bound of the fill height (envelope -
    depth - sum of the relief amplitudes); the fill itself is evaluated only where no
    block rises above its upper bound, so the result equals comparing with the fill first.
    """
    e = env_height(u, v, ENV) - ENV[5]
    amp = 0.0
    for i in range(N_ENV, ENV.shape[0], 4):
        amp += abs(ENV[i + 2])
    amp += 1e-9 + 1e-12 * abs(e)
    best = e - amp
    bp = FILL
    bc = -1
    for i in range(ncand):
        c = cands[i]
        h, p = cone_height_above(c, u, v, best, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR)
        if h > best:
            best = h
            bp = p
            bc = c
    if bc >= 0 and best > e + amp:
        return best, bp, bc
    fill = fill_height(u, v, ENV)
    if bc >= 0 and best > fill:
        return best, bp, bc
    return fill, FILL, -1


@njit(cache=True)
def eval_sorted(u, v, cands, ubs, ncand, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR):
    """:func:`eval_cands` over candidates sorted by decreasing upper bound ``ubs``: stops
    once no remaining block can beat the best height."""
    best = fill_height(u, v, ENV)
    bp = FILL
    bc = -1
    for i in range(ncand):
        if ubs[i] <= best:
            break
        c = cands[i]
        h, p = cone_height(c, u, v, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR)
        if h > best:
            best = h
            bp = p
            bc = c
    return best, bp, bc


# ----------------------------------------------------------------------------- index
@njit(cache=True)
def cone_upper(c, u0, v0, u1, v1, CP, CR, PN, PD, PM):
    """Conservative upper bound of block c's top over the box [u0,u1] x [v0,v1]."""
    up = 1.0e30
    for j in range(CP.shape[1]):
        p = CP[c, j]
        if p < 0:
            break
        if CR[c, j] != 1:
            continue
        nw = PN[p, 2]
        mx = NEG
        for cu in (u0, u1):
            for cv in (v0, v1):
                h = (PD[p] - PN[p, 0] * cu - PN[p, 1] * cv) / nw
                if h > mx:
                    mx = h
        if mx + PM[p] < up:
            up = mx + PM[p]
    return up


@njit(cache=True)
def build_index(bbox, L, gu0, gv0, gs, CP, CR, PN, PD, PM):
    """CSR (start, cones, upper bounds) of the cones that may be the envelope in each index
    cell, sorted by decreasing upper bound within a cell."""
    nu, nv = L.shape
    ncone = CP.shape[0]
    counts = np.zeros(nu * nv + 1, np.int64)
    cap = 1024
    pc = np.empty(cap, np.int32)
    pk = np.empty(cap, np.int64)
    pu = np.empty(cap, np.float64)
    n = 0
    for c in range(ncone):
        i0 = max(0, int(math.floor((bbox[c, 0] - gu0) / gs)))
        i1 = min(nu - 1, int(math.floor((bbox[c, 1] - gu0) / gs)))
        j0 = max(0, int(math.floor((bbox[c, 2] - gv0) / gs)))
        j1 = min(nv - 1, int(math.floor((bbox[c, 3] - gv0) / gs)))
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                up = cone_upper(
                    c,
                    gu0 + i * gs,
                    gv0 + j * gs,
                    gu0 + (i + 1) * gs,
                    gv0 + (j + 1) * gs,
                    CP,
                    CR,
                    PN,
                    PD,
                    PM,
                )
                if up >= L[i, j]:
                    if n == cap:
                        cap *= 2
                        pc2 = np.empty(cap, np.int32)
                        pk2 = np.empty(cap, np.int64)
                        pu2 = np.empty(cap, np.float64)
                        pc2[:n] = pc[:n]
                        pk2[:n] = pk[:n]
                        pu2[:n] = pu[:n]
                        pc = pc2
                        pk = pk2
                        pu = pu2
                    pc[n] = c
                    pk[n] = i * nv + j
                    pu[n] = up
                    n += 1
                    counts[i * nv + j + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    cones = np.empty(n, np.int32)
    ubs = np.empty(n, np.float64)
    order = np.argsort(-pu[:n])
    for kk in range(n):
        k = order[kk]
        cones[fill[pk[k]]] = pc[k]
        ubs[fill[pk[k]]] = pu[k]
        fill[pk[k]] += 1
    return start, cones, ubs


@njit(cache=True, parallel=True)
def build_raster(
    ru0,
    rv0,
    res,
    nu,
    nv,
    v_lo,
    v_hi,
    gu0,
    gv0,
    gs,
    gnu,
    gnv,
    gstart,
    gcones,
    gubs,
    CP,
    CR,
    ENV,
    PN,
    PD,
    PQ,
    PE1,
    PE2,
    PWAV,
    PCUR,
):
    """Raster of the surface (no roughness) at cell centres: height, cone, plane."""
    H = np.full((nu, nv), np.float32(NEG), dtype=np.float32)
    AC = np.full((nu, nv), -1, np.int32)
    AP = np.full((nu, nv), -1, np.int32)
    for i in prange(nu):
        u = ru0 + (i + 0.5) * res
        gi = int(math.floor((u - gu0) / gs))
        if gi < 0 or gi >= gnu:
            continue
        for j in range(nv):
            v = rv0 + (j + 0.5) * res
            if v < v_lo or v > v_hi:
                continue
            gj = int(math.floor((v - gv0) / gs))
            if gj < 0 or gj >= gnv:
                continue
            k = gi * gnv + gj
            a = gstart[k]
            b = gstart[k + 1]
            h, p, c = eval_sorted(
                u, v, gcones[a:b], gubs[a:b], b - a, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR
            )
            H[i, j] = h
            AC[i, j] = c
            AP[i, j] = p
    return H, AC, AP


# ----------------------------------------------------------------------------- casting
@njit(cache=True)
def _bilinear(H, ru0, rv0, res, u, v):
    nu, nv = H.shape
    x = (u - ru0) / res - 0.5
    y = (v - rv0) / res - 0.5
    i = int(math.floor(x))
    j = int(math.floor(y))
    if i < 0 or j < 0 or i >= nu - 1 or j >= nv - 1:
        ii = min(max(int(math.floor(x + 0.5)), 0), nu - 1)
        jj = min(max(int(math.floor(y + 0.5)), 0), nv - 1)
        if x < -0.5 or y < -0.5 or x > nu - 0.5 or y > nv - 0.5:
            return NEG
        return H[ii, jj]
    h00 = H[i, j]
    h10 = H[i + 1, j]
    h01 = H[i, j + 1]
    h11 = H[i + 1, j + 1]
    if h00 < -1e29 or h10 < -1e29 or h01 < -1e29 or h11 < -1e29:
        return H[min(i + int(x - i >= 0.5), nu - 1), min(j + int(y - j >= 0.5), nv - 1)]
    fx = x - i
    fy = y - j
    return (h00 * (1 - fx) + h10 * fx) * (1 - fy) + (h01 * (1 - fx) + h11 * fx) * fy


@njit(cache=True)
def _gather(AC, ru0, rv0, res, u, v, cands, rad):
    nu, nv = AC.shape
    i0 = int(math.floor((u - ru0) / res))
    j0 = int(math.floor((v - rv0) / res))
    n = 0
    # the block of the centre cell first: it usually wins, and the others then stop early
    if 0 <= i0 < nu and 0 <= j0 < nv and AC[i0, j0] >= 0:
        cands[0] = AC[i0, j0]
        n = 1
    for i in range(i0 - rad, i0 + rad + 1):
        if i < 0 or i >= nu:
            continue
        for j in range(j0 - rad, j0 + rad + 1):
            if j < 0 or j >= nv:
                continue
            c = AC[i, j]
            if c < 0:
                continue
            dup = False
            for k in range(n):
                if cands[k] == c:
                    dup = True
                    break
            if not dup and n < cands.shape[0]:
                cands[n] = c
                n += 1
    return n


@njit(cache=True)
def _f_exact(t, o, r, cands, nc, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR, PROUGH):
    u = o[0] + t * r[0]
    v = o[1] + t * r[1]
    w = o[2] + t * r[2]
    h, p, c = eval_cands(u, v, cands, nc, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR)
    if p >= 0:
        h += plane_rough(p, u, v, w, PN, PD, PQ, PE1, PE2, PROUGH)
    return w - h, p, c


@njit(cache=True)
def _step_wall(t, o, r, H, ru0, rv0, res, ENV):
    """Broken rock at a height-field step (the wall under an overhanging block edge): the
    hit moves into the step by an irregular depth (0 - ~0.3 m, the fill's relief sampled
    on a skewed (u, v, w) coordinate), never below the lower surface at the step's foot
    (as deep as that allows where the full depth would pass it)."""
    u = o[0] + t * r[0]
    v = o[1] + t * r[1]
    w = o[2] + t * r[2]
    rel = 0.0
    for i in range(N_ENV, ENV.shape[0], 4):
        rel += ENV[i + 2] * math.cos(
            ENV[i] * (u + 0.8 * w) + ENV[i + 1] * (v - 0.6 * w) + ENV[i + 3]
        )
    d = 0.12 + 1.5 * rel
    if d <= 0.0:
        return t
    ruv = math.sqrt(r[0] * r[0] + r[1] * r[1])
    dt = d / max(ruv, 0.2)
    # the lower surface at the foot of the step, on the ray's side (the raster under the
    # overhang holds the upper block, so the carved point is compared with this height)
    tp = t - 2.0 * res / max(ruv, 1e-9)
    hlow = _bilinear(H, ru0, rv0, res, o[0] + tp * r[0], o[1] + tp * r[1])
    if o[2] + (t + dt) * r[2] >= hlow or r[2] >= 0.0:
        return t + dt
    # as deep as the lower surface allows
    return max(t, t + min(dt, 0.999 * (hlow - (o[2] + t * r[2])) / r[2]))


@njit(cache=True, parallel=True)
def cast_face(
    O,
    D,
    H,
    AC,
    ru0,
    rv0,
    res,
    wlo,
    whi,
    tmax,
    gz,
    zmax,
    CP,
    CR,
    ENV,
    PN,
    PD,
    PQ,
    PE1,
    PE2,
    PWAV,
    PCUR,
    PROUGH,
):
    """Cast rays (face frame) against the rock face and the ground plane.

    Returns ``t`` (inf on a miss), plane (-1 none), cone, kind (KIND_*), normal (face
    frame). ``gz`` is the up axis in the face frame: ground is gz . x = 0 and points with
    gz . x > zmax (above the crest) are not rock.
    """
    m = O.shape[0]
    T = np.full(m, np.inf)
    P = np.full(m, -1, np.int32)
    C = np.full(m, -1, np.int32)
    K = np.zeros(m, np.int8)
    N = np.full((m, 3), np.nan)
    nu, nv = H.shape
    ru1 = ru0 + nu * res
    rv1 = rv0 + nv * res
    for i in prange(m):
        o = O[i]
        r = D[i]
        cands = np.empty(32, np.int32)
        nrm = np.empty(3)
        # --- ray interval inside the face slab and raster box
        t0 = 0.0
        t1 = tmax
        ok = True
        for ax in range(3):
            if ax == 0:
                lo, hi = ru0, ru1
            elif ax == 1:
                lo, hi = rv0, rv1
            else:
                lo, hi = wlo, whi
            if abs(r[ax]) < 1e-12:
                if o[ax] < lo or o[ax] > hi:
                    ok = False
            else:
                ta = (lo - o[ax]) / r[ax]
                tb = (hi - o[ax]) / r[ax]
                if ta > tb:
                    ta, tb = tb, ta
                t0 = max(t0, ta)
                t1 = min(t1, tb)
        tf = np.inf
        pf = -1
        cf = -1
        if ok and t1 > t0:
            ruv = math.sqrt(r[0] * r[0] + r[1] * r[1])
            dt = min(0.5 * res / max(ruv, 1e-9), 0.25)
            t = t0
            tprev = t0
            nstep = int((t1 - t0) / dt) + 2
            for s in range(nstep):
                t = min(t0 + s * dt, t1)
                u = o[0] + t * r[0]
                v = o[1] + t * r[1]
                w = o[2] + t * r[2]
                hr = _bilinear(H, ru0, rv0, res, u, v)
                f = w - hr
                if f <= 0.0 and s > 0:
                    # exact refinement in [tprev, t]
                    tm = 0.5 * (tprev + t)
                    nc = _gather(AC, ru0, rv0, res, o[0] + tm * r[0], o[1] + tm * r[1], cands, 2)
                    if True:
                        ta = tprev
                        tb = t
                        fa, pa, ca = _f_exact(
                            ta,
                            o,
                            r,
                            cands,
                            nc,
                            CP,
                            CR,
                            ENV,
                            PN,
                            PD,
                            PQ,
                            PE1,
                            PE2,
                            PWAV,
                            PCUR,
                            PROUGH,
                        )
                        fb, pb, cb = _f_exact(
                            tb,
                            o,
                            r,
                            cands,
                            nc,
                            CP,
                            CR,
                            ENV,
                            PN,
                            PD,
                            PQ,
                            PE1,
                            PE2,
                            PWAV,
                            PCUR,
                            PROUGH,
                        )
                        fbt = fb  # f(tb) (fb is halved by the Illinois steps), and its plane
                        back = 0
                        while fa <= 0.0 and back < 3:
                            tb = ta
                            fb = fa
                            fbt = fa
                            pb = pa
                            cb = ca
                            ta = ta - dt
                            fa, pa, ca = _f_exact(
                                ta,
                                o,
                                r,
                                cands,
                                nc,
                                CP,
                                CR,
                                ENV,
                                PN,
                                PD,
                                PQ,
                                PE1,
                                PE2,
                                PWAV,
                                PCUR,
                                PROUGH,
                            )
                            back += 1
                        if fa > 0.0 and fb <= 0.0:
                            side = 0
                            for _it in range(60):
                                tc = (ta * fb - tb * fa) / (fb - fa)
                                if not (tc > ta and tc < tb):
                                    tc = 0.5 * (ta + tb)
                                fc, pc, cc = _f_exact(
                                    tc,
                                    o,
                                    r,
                                    cands,
                                    nc,
                                    CP,
                                    CR,
                                    ENV,
                                    PN,
                                    PD,
                                    PQ,
                                    PE1,
                                    PE2,
                                    PWAV,
                                    PCUR,
                                    PROUGH,
                                )
                                if fc > 0.0:
                                    ta = tc
                                    fa = fc
                                    if side == 1:
                                        fb *= 0.5
                                    side = 1
                                else:
                                    tb = tc
                                    fb = fc
                                    fbt = fc
                                    pb = pc
                                    cb = cc
                                    if side == -1:
                                        fa *= 0.5
                                    side = -1
                                if tb - ta < 1e-8 or abs(fc) < 1e-9:
                                    break
                            tf = tb
                            fe, pf, cf = fbt, pb, cb  # f at tb, as evaluated
                            if abs(fe) > JUMP_TOL:
                                pf = OVERHANG  # the ray met a step wall under an overhang
                                tf = _step_wall(tf, o, r, H, ru0, rv0, res, ENV)
                            break
                    # spurious raster crossing: keep marching
                tprev = t
                if t >= t1:
                    break
        # --- crest clip and ground
        gr = gz[0] * r[0] + gz[1] * r[1] + gz[2] * r[2]
        go = gz[0] * o[0] + gz[1] * o[1] + gz[2] * o[2]
        if tf < np.inf and go + tf * gr > zmax:
            tf = np.inf
            pf = -1
        tg = np.inf
        if gr < -1e-12:
            tg = -go / gr
            if tg < 0:
                tg = np.inf
        if tg < tf and tg < tmax:
            T[i] = tg
            K[i] = KIND_GROUND
            for k in range(3):
                N[i, k] = gz[k]
        elif tf < np.inf:
            T[i] = tf
            u = o[0] + tf * r[0]
            v = o[1] + tf * r[1]
            w = o[2] + tf * r[2]
            if pf >= 0:
                P[i] = pf
                C[i] = cf
                K[i] = KIND_JOINT
                plane_normal(pf, u, v, w, PN, PD, PQ, PE1, PE2, PWAV, PCUR, PROUGH, nrm)
            elif pf == FILL:
                K[i] = KIND_BREAK
                gu_, gv_ = fill_grad(u, v, ENV)
                nrm[0] = -gu_
                nrm[1] = -gv_
                nrm[2] = 1.0
                q_ = math.sqrt(nrm[0] * nrm[0] + nrm[1] * nrm[1] + 1.0)
                for k in range(3):
                    nrm[k] /= q_
            else:
                # overhang step wall: vertical in w, facing the ray
                K[i] = KIND_BREAK
                q_ = math.sqrt(r[0] * r[0] + r[1] * r[1]) + 1e-12
                nrm[0] = -r[0] / q_
                nrm[1] = -r[1] / q_
                nrm[2] = 0.0
            for k in range(3):
                N[i, k] = nrm[k]
    return T, P, C, K, N


@njit(cache=True, inline="always")
def _slot_rough(sp, x0, x1, x2, PQ, PE1, PE2, PROUGH):
    """Normal roughness r of the slot's joint plane at point x and its in-plane gradient."""
    p1, p2 = _inplane(sp, x0, x1, x2, PQ, PE1, PE2)
    r = 0.0
    g1 = 0.0
    g2 = 0.0
    for k in range(PROUGH.shape[1]):
        ph = PROUGH[sp, k, 0] * p1 + PROUGH[sp, k, 1] * p2 + PROUGH[sp, k, 3]
        r += PROUGH[sp, k, 2] * math.cos(ph)
        q = -PROUGH[sp, k, 2] * math.sin(ph)
        g1 += q * PROUGH[sp, k, 0]
        g2 += q * PROUGH[sp, k, 1]
    return r, g1, g2


@njit(cache=True, parallel=True)
def cast_slots(O, D, T, K, N, P, SN, SD, SA, SQ, ST, SL, SDEP, SP, PQ, PE1, PE2, PROUGH):
    """Open joints: slabs r < n.x - d < a + r (|(x-q).t| < L/2, depth SDEP) cut into the face.

    The walls are matching rough surfaces: wall A is ``n . x - d = r(p1, p2)`` and wall B
    ``n . x - d = a + r(p1, p2)`` with ``r`` the roughness field of the slot's joint plane
    ``SP`` (in-plane coordinates of the point), so the aperture (measured along n) is
    exactly ``a`` everywhere. A ray whose face hit falls in a slot continues to a wall
    (kind WALL, P = -2 - 2*slot for wall A, -3 - 2*slot for wall B) or the slot bottom.
    Updates T, K, N, P in place.
    """
    m = O.shape[0]
    ns = SN.shape[0]
    for i in prange(m):
        if K[i] != KIND_JOINT:
            continue
        t = T[i]
        x0 = O[i, 0] + t * D[i, 0]
        x1 = O[i, 1] + t * D[i, 1]
        x2 = O[i, 2] + t * D[i, 2]
        for s in range(ns):
            sp = SP[s]
            sv = SN[s, 0] * x0 + SN[s, 1] * x1 + SN[s, 2] * x2 - SD[s]
            if sv <= -0.02 or sv >= SA[s] + 0.02:
                continue
            tau = (
                (x0 - SQ[s, 0]) * ST[s, 0] + (x1 - SQ[s, 1]) * ST[s, 1] + (x2 - SQ[s, 2]) * ST[s, 2]
            )
            if abs(tau) > 0.5 * SL[s]:
                continue
            r0, _g1, _g2 = _slot_rough(sp, x0, x1, x2, PQ, PE1, PE2, PROUGH)
            if sv <= r0 or sv >= SA[s] + r0:
                continue
            nr = SN[s, 0] * D[i, 0] + SN[s, 1] * D[i, 1] + SN[s, 2] * D[i, 2]
            rw = -D[i, 2]
            tb = t + SDEP[s] / rw if rw > 1e-9 else np.inf
            tw = np.inf
            wall = 0
            if abs(nr) > 1e-9:
                wall = 0 if nr < 0 else 1
                off = 0.0 if wall == 0 else SA[s]
                # phi = n.x - d - off - r(x): > 0 (wall A) / < 0 (wall B) inside the slot
                rho = 0.0
                for k in range(PROUGH.shape[1]):
                    rho += abs(PROUGH[sp, k, 2])
                tfar = t + (abs(sv - off) + rho + 1e-6) / abs(nr)
                # march (~1 mm steps across the roughness) to the first sign change
                dtm = max(1e-3, (tfar - t) / 400.0)
                ta = t
                fa = sv - off - r0
                tz = np.inf
                tc = t
                while tc < tfar + dtm:
                    tc = min(tc + dtm, tfar)
                    y0 = O[i, 0] + tc * D[i, 0]
                    y1 = O[i, 1] + tc * D[i, 1]
                    y2 = O[i, 2] + tc * D[i, 2]
                    rr, _g1, _g2 = _slot_rough(sp, y0, y1, y2, PQ, PE1, PE2, PROUGH)
                    fc = SN[s, 0] * y0 + SN[s, 1] * y1 + SN[s, 2] * y2 - SD[s] - off - rr
                    if fc == 0.0 or (fc > 0.0) != (fa > 0.0):
                        tb_ = tc
                        fb = fc
                        for _it in range(60):
                            tm = 0.5 * (ta + tb_)
                            y0 = O[i, 0] + tm * D[i, 0]
                            y1 = O[i, 1] + tm * D[i, 1]
                            y2 = O[i, 2] + tm * D[i, 2]
                            rr, _g1, _g2 = _slot_rough(sp, y0, y1, y2, PQ, PE1, PE2, PROUGH)
                            fm = SN[s, 0] * y0 + SN[s, 1] * y1 + SN[s, 2] * y2 - SD[s] - off - rr
                            if (fm > 0.0) == (fa > 0.0):
                                ta = tm
                                fa = fm
                            else:
                                tb_ = tm
                                fb = fm
                            if tb_ - ta < 1e-9:
                                break
                        tz = tb_
                        _ = fb
                        break
                    ta = tc
                    fa = fc
                    if tc >= tfar:
                        break
                tw = tz
            if tw <= tb:
                T[i] = tw
                K[i] = KIND_WALL
                P[i] = -2 - 2 * s - wall
                y0 = O[i, 0] + tw * D[i, 0]
                y1 = O[i, 1] + tw * D[i, 1]
                y2 = O[i, 2] + tw * D[i, 2]
                rr, g1, g2 = _slot_rough(sp, y0, y1, y2, PQ, PE1, PE2, PROUGH)
                sg = 1.0 if wall == 0 else -1.0
                nn = 0.0
                for k in range(3):
                    N[i, k] = sg * (SN[s, k] - g1 * PE1[sp, k] - g2 * PE2[sp, k])
                    nn += N[i, k] * N[i, k]
                nn = math.sqrt(nn)
                for k in range(3):
                    N[i, k] /= nn
            else:
                T[i] = tb
                K[i] = KIND_SLOTBOT
                P[i] = -1
                N[i, 0] = 0.0
                N[i, 1] = 0.0
                N[i, 2] = 1.0
            break


@njit(cache=True)
def _slab_range(o, r, wlo, whi, tcur):
    """Ray parameters ``(ta, tb)`` inside the slab ``wlo <= w <= whi`` (face frame), from 0
    (the origin) to at most the current hit ``tcur``; empty when ``tb < ta``."""
    ta = (whi - o[2]) / r[2]
    tb = (wlo - o[2]) / r[2]
    if ta > tb:
        ta, tb = tb, ta
    return max(ta, 0.0), min(tb, tcur)


@njit(cache=True, parallel=True)
def cast_spheres(O, D, T, K, N, P, SC, SR, SK, bu0, bv0, bs, bnu, bnv, bstart, bidx, swlo, swhi):
    """Rubble blobs and vegetation tufts (unions of spheres, binned on (u, v)).

    Updates T, K, N, P in place where a sphere is hit before the current hit; P becomes
    -1 and K the sphere's kind.
    """
    m = O.shape[0]
    for i in prange(m):
        o = O[i]
        r = D[i]
        tcur = T[i]
        if abs(r[2]) < 1e-12:
            continue
        ta, tb = _slab_range(o, r, swlo, swhi, tcur)  # t range inside the sphere slab
        if tb < ta:
            continue
        ua = o[0] + ta * r[0]
        ub = o[0] + tb * r[0]
        va = o[1] + ta * r[1]
        vb = o[1] + tb * r[1]
        i0 = max(0, int(math.floor((min(ua, ub) - bu0) / bs)))
        i1 = min(bnu - 1, int(math.floor((max(ua, ub) - bu0) / bs)))
        j0 = max(0, int(math.floor((min(va, vb) - bv0) / bs)))
        j1 = min(bnv - 1, int(math.floor((max(va, vb) - bv0) / bs)))
        best = tcur
        bsph = -1
        for bi in range(i0, i1 + 1):
            for bj in range(j0, j1 + 1):
                k = bi * bnv + bj
                for q in range(bstart[k], bstart[k + 1]):
                    sidx = bidx[q]
                    c0 = o[0] - SC[sidx, 0]
                    c1 = o[1] - SC[sidx, 1]
                    c2 = o[2] - SC[sidx, 2]
                    bq = c0 * r[0] + c1 * r[1] + c2 * r[2]
                    cq = c0 * c0 + c1 * c1 + c2 * c2 - SR[sidx] * SR[sidx]
                    disc = bq * bq - cq
                    if disc < 0.0:
                        continue
                    th = -bq - math.sqrt(disc)
                    if th > 0.0 and th < best:
                        best = th
                        bsph = sidx
        if bsph >= 0:
            T[i] = best
            K[i] = SK[bsph]
            P[i] = -1
            for k in range(3):
                N[i, k] = (o[k] + best * r[k] - SC[bsph, k]) / SR[bsph]


@njit(cache=True, parallel=True)
def cast_cover(O, D, T, K, N, P, WC, cu0, cv0, cres, wlo, whi):
    """Soil / vegetation mantle: the solid between the rock and the height field ``WC``
    (face frame, cell-centred raster, ``NEG`` where there is no mantle).

    A ray is inside the mantle where it lies below ``WC`` before it reaches the rock (the
    current hit ``T``). The ray is marched through the slab ``wlo <= w <= whi`` in steps of
    at most half a cell along (u, v) and 10 cm in w up to just before the rock (a ray
    inside the mantle there has entered it), and the first entry is refined by
    bisection. Updates T, K, N, P in place (P = -1, K = KIND_COVER, N from the gradient of
    ``WC``, or the ray's reverse where it enters through a patch edge).
    """
    m = O.shape[0]
    for i in prange(m):
        o = O[i]
        r = D[i]
        tcur = T[i]
        if abs(r[2]) < 1e-12:
            continue
        ta, tb = _slab_range(o, r, wlo, whi, tcur)
        if tb <= ta:
            continue
        ruv = math.sqrt(r[0] * r[0] + r[1] * r[1])
        dt = min(0.5 * cres / max(ruv, 1e-9), 0.1 / abs(r[2]))
        t0 = ta
        g0 = o[2] + t0 * r[2] - _bilinear(WC, cu0, cv0, cres, o[0] + t0 * r[0], o[1] + t0 * r[1])
        hit = -1.0
        if g0 <= 0.0:
            hit = t0
        else:
            tend = tb - 1e-6  # just before the rock: a ray still in the mantle there entered it
            t1 = t0
            while t1 < tend:
                t1 = min(t0 + dt, tend)
                g1 = (
                    o[2]
                    + t1 * r[2]
                    - _bilinear(WC, cu0, cv0, cres, o[0] + t1 * r[0], o[1] + t1 * r[1])
                )
                if g1 <= 0.0:
                    lo = t0
                    hi = t1
                    for _it in range(40):
                        tm = 0.5 * (lo + hi)
                        gm = (
                            o[2]
                            + tm * r[2]
                            - _bilinear(WC, cu0, cv0, cres, o[0] + tm * r[0], o[1] + tm * r[1])
                        )
                        if gm <= 0.0:
                            hi = tm
                        else:
                            lo = tm
                        if hi - lo < 1e-5:
                            break
                    hit = hi
                    break
                t0 = t1
        if hit < 0.0 or hit >= tcur:
            continue
        u = o[0] + hit * r[0]
        v = o[1] + hit * r[1]
        e = 0.5 * cres
        wu0 = _bilinear(WC, cu0, cv0, cres, u - e, v)
        wu1 = _bilinear(WC, cu0, cv0, cres, u + e, v)
        wv0 = _bilinear(WC, cu0, cv0, cres, u, v - e)
        wv1 = _bilinear(WC, cu0, cv0, cres, u, v + e)
        T[i] = hit
        K[i] = KIND_COVER
        P[i] = -1
        if wu0 < -1e29 or wu1 < -1e29 or wv0 < -1e29 or wv1 < -1e29:
            for k in range(3):
                N[i, k] = -r[k]
        else:
            n0 = -(wu1 - wu0) / (2.0 * e)
            n1 = -(wv1 - wv0) / (2.0 * e)
            nn = math.sqrt(n0 * n0 + n1 * n1 + 1.0)
            N[i, 0] = n0 / nn
            N[i, 1] = n1 / nn
            N[i, 2] = 1.0 / nn


@njit(cache=True, parallel=True)
def assign_facets(U, V, P, FR, ru0, rv0, res, comp_plane, rad):
    """Facet (connected exposure) of hits on plane P at (U, V) from the component raster."""
    m = U.shape[0]
    out = np.full(m, -1, np.int32)
    nu, nv = FR.shape
    for i in prange(m):
        p = P[i]
        if p < 0:
            continue
        i0 = int(math.floor((U[i] - ru0) / res))
        j0 = int(math.floor((V[i] - rv0) / res))
        best = -1
        bd = 1 << 30
        for di in range(-rad, rad + 1):
            ii = i0 + di
            if ii < 0 or ii >= nu:
                continue
            for dj in range(-rad, rad + 1):
                jj = j0 + dj
                if jj < 0 or jj >= nv:
                    continue
                f = FR[ii, jj]
                if f >= 0 and comp_plane[f] == p:
                    dd = di * di + dj * dj
                    if dd < bd:
                        bd = dd
                        best = f
        out[i] = best
    return out


@njit(cache=True, parallel=True)
def surface_points(U, V, AC, ru0, rv0, res, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR, PROUGH):
    """Exact surface height (with roughness) and plane at (U, V) (local candidate cones)."""
    m = U.shape[0]
    W = np.full(m, np.nan)
    PL = np.full(m, -1, np.int32)
    for i in prange(m):
        cands = np.empty(32, np.int32)
        nc = _gather(AC, ru0, rv0, res, U[i], V[i], cands, 2)
        h, p, c = eval_cands(U[i], V[i], cands, nc, CP, CR, ENV, PN, PD, PQ, PE1, PE2, PWAV, PCUR)
        if p >= 0:
            # rough surface w = h + r(p(u, v, w)) / nw: a few fixed-point steps
            w = h
            for _it in range(3):
                w = h + plane_rough(p, U[i], V[i], w, PN, PD, PQ, PE1, PE2, PROUGH)
            W[i] = w
            PL[i] = p
    return W, PL
