"""The surface model of a synthetic rock slope (:class:`SlopeModel`), exactly ray-castable.

Geometry (face frame, see :func:`jointmap.synth.orient.face_frame`): ``u`` along strike,
``v`` up the face, ``w`` out of the face; the origin is the toe centre (world-local
coordinates are world minus :attr:`SlopeModel.origin`).

The rock face is a stepped surface built from the joint sets like a real blocky face:

* each set (and, where the sets cannot close a block on their own, an auxiliary "break"
  family of random joints, ``set_id = -1``) has joint instances spaced along the set mean
  normal with the configured spacing distribution. A joint instance (family fi, index k)
  is *one plane*: one Fisher (1953) sampled normal, waviness, curvature and roughness,
  through the point at the instance offset on the line through the reference point
  ``_xc`` (the face centre) along the family mean normal. The joint is present at a
  location with probability ``persistence`` (patches of ``max(3, 4 spacings)``): the
  patches only decide presence, so all exposures of a joint are coplanar up to waviness
  and curvature and continuous across patch borders. Joints of one set with different
  orientations that meet terminate against each other (the cell of a point is bounded by
  the nearest present joints ahead of and behind it along the mean normal, each with its
  own plane);
* the blocks are cells of this arrangement; a block's top is the min of its bounding
  planes (a "cone" in the height-field ``w = h(u, v)``) and the face is the upper envelope
  (max) of the kept cones, so facets of different sets meet in steps and re-entrant
  corners. Which blocks remain is decided like an excavation: a column walk from the
  gently undulating face envelope at dense seed points takes the block there; a block
  with any vertex more than ``PROTRUDE_SPACINGS`` median spacings out of the envelope has
  been excavated, so the walk continues below it (exposing the block behind) until it
  meets a kept block. The face is therefore made of joint surfaces; behind all blocks
  lies an irregular, rough "fill" of blast-damaged rock (kind ``slope_face_other``,
  rarely exposed), and the walls of height-field steps under overhanging block edges are
  broken rock of irregular depth (same kind);
* every plane is displaced by metre-scale waviness (two plane waves) and optional gentle
  curvature (cylindrical bending about its trace), and along its own normal by mm-scale
  self-affine roughness of a target JRC (Tse & Cruden 1979), evaluated at the in-plane
  coordinates of the surface point, so the JRC does not depend on the facet's angle;
* open joints are slots of known aperture cut along a plane's trace: two opposing matching
  rough walls (the joint plane's roughness, shifted by the aperture along the normal, so
  the aperture is exact everywhere) and a bottom; rubble blobs at the toe and vegetation
  tufts are unions of spheres; the ground in front of the toe is a horizontal plane and
  nothing above the crest level is rock;
* an optional contiguous soil / vegetation mantle (the scenario's ``cover`` block, kind
  ``cover``, :meth:`SlopeModel._build_cover`): a thresholded smooth random field of
  metre-scale patches lying over the rock as a height field, so the rock below is neither
  scanned nor photographed (it has its own random stream: the rock is the same with or
  without it).

A facet (``facet_id``) is one spatially connected exposure of one joint (found on a
raster of the face at :attr:`SlopeModel.res` resolution) or one wall of an open joint;
a joint (one model plane) may have several facets.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from . import _kernels as K
from .orient import face_frame, normal_from_dip, sample_fisher
from .roughness import spectral_roughness, z2_from_jrc
from .scenarios import Scenario

log = logging.getLogger(__name__)

KIND_NAMES = {
    K.KIND_NONE: "none",
    K.KIND_JOINT: "facet",
    K.KIND_BREAK: "slope_face_other",
    K.KIND_GROUND: "ground",
    K.KIND_RUBBLE: "rubble",
    K.KIND_VEG: "vegetation",
    K.KIND_WALL: "facet",
    K.KIND_SLOTBOT: "slope_face_other",
    K.KIND_COVER: "cover",
}
N_WAVES = 2
MIN_NW = 0.05  # |n . w| below which a plane cannot be a height field over the face
SLOT_DEPTH_M = 0.6
#: A block is excavated (removed, exposing the rock behind it) where any of its vertices
#: stands more than this many median spacings out of the face envelope.
PROTRUDE_SPACINGS = 0.75
#: Safety cap of block tops above the envelope (never reached by kept blocks).
CAP_SPACINGS = 3.0
#: The fill (irregular rock behind all blocks) lies this many max spacings behind the
#: envelope; a column walk stops there.
FILL_SPACINGS = 3.0
MAX_WALK = 12
#: Cover (soil / vegetation mantle) raster: cell size (m, rounded to a multiple of the
#: model raster), envelope smoothing (m) and the edge ramp of the thresholded field (in
#: field standard deviations over which the mantle thickens from its edge to its core).
COVER_RES_M = 0.09
COVER_ENVELOPE_M = 0.6
COVER_RAMP_SD = 0.6
COVER_SEED = 0xC0E5
#: Blast-damaged fill relief: waves of wavelength 0.25-3 m, total RMS (m).
FILL_WAVES = 12
FILL_RMS_M = 0.06


def _splitmix(x: np.ndarray) -> np.ndarray:
    """Deterministic 64-bit hash (splitmix64) -> uniform floats in [0, 1)."""
    x = (np.asarray(x, dtype=np.uint64) + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(2**64 - 1)
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.float64) / float(2**53)


@dataclass
class Family:
    """A family of parallel-ish planes: a joint set (set_id >= 0) or a break family (-1)."""

    set_id: int
    mean_face: np.ndarray  # mean normal, face frame, w-component > 0
    spacing_mean: float
    spacing_cv: float
    spacing_dist: str
    fisher_k: float
    persistence: float
    spec: object | None = None


@dataclass
class RayHits:
    """Result of :meth:`SlopeModel.cast` (arrays of length M, world-local frame)."""

    t: np.ndarray  # range along the (unit) direction, inf on a miss
    facet_id: np.ndarray  # int32, -1 none
    normal: np.ndarray  # (M, 3) unit surface normal facing the ray's side
    kind: np.ndarray  # int8 KIND_* codes (see KIND_NAMES)
    plane: np.ndarray  # int32 joint plane index (-1 none, <= -2 slot walls)
    set_id: np.ndarray  # int16, -1 none


@dataclass
class SlopeModel:
    """Analytic, ray-castable model of one synthetic slope. Build with :meth:`build`."""

    scenario: Scenario
    seed: int
    origin: np.ndarray  # world coordinates of the toe centre (E, N, elevation)
    R: np.ndarray  # rows: face axes u, v, w in world
    res: float
    planes: dict = field(repr=False, default_factory=dict)
    arrays: dict = field(repr=False, default_factory=dict)
    families: list = field(repr=False, default_factory=list)
    cover: dict | None = field(repr=False, default=None)

    # ------------------------------------------------------------------ frames
    def world_to_face(self, x_local: np.ndarray) -> np.ndarray:
        """World-local (world - origin) points (..., 3) -> face frame."""
        return np.asarray(x_local, float) @ self.R.T

    def face_to_world(self, x_face: np.ndarray) -> np.ndarray:
        """Face frame (..., 3) -> world-local (world - origin)."""
        return np.asarray(x_face, float) @ self.R

    @property
    def v_top(self) -> float:
        return self.scenario.height_m / np.sin(np.radians(self.scenario.slope_dip))

    # ------------------------------------------------------------------ build
    @classmethod
    def build(cls, scenario: Scenario, seed: int, *, res: float = 0.03) -> SlopeModel:
        """Build the model of ``scenario`` deterministically from ``seed``."""
        ss = np.random.SeedSequence([int(seed), 0x5EED])
        rng = np.random.default_rng(ss)
        m = cls(
            scenario=scenario,
            seed=int(seed),
            origin=np.array(scenario.origin, dtype=float),
            R=face_frame(scenario.slope_dip, scenario.slope_dip_direction),
            res=float(res),
        )
        m._build_families()
        m._build_planes(rng)
        m._build_cones(rng)
        m._build_index_and_raster()
        m._build_components()
        m._build_slots(rng)
        m._build_spheres(rng)
        m._build_cover()
        log.info(
            "model %s seed %d: %d planes, %d cones, %d facets, %d slots, %d spheres",
            scenario.name,
            seed,
            len(m.arrays["PD"]),
            len(m.arrays["CP"]),
            m.n_surface_facets,
            len(m.arrays["SD"]),
            len(m.arrays["SR"]),
        )
        return m

    def _build_families(self) -> None:
        sc = self.scenario
        fams = []
        for i, s in enumerate(sc.sets):
            mf = self.R @ normal_from_dip(s.dip, s.dip_direction)
            if mf[2] < 0:
                mf = -mf
            fams.append(
                Family(
                    i,
                    mf,
                    s.spacing_mean_m,
                    s.spacing_cv,
                    s.spacing_dist,
                    s.fisher_k,
                    s.persistence,
                    s,
                )
            )
        mats = np.array([f.mean_face for f in fams])
        if abs(np.linalg.det(mats[:3])) < 0.15:
            # the first three sets cannot close a block: add a family of break surfaces
            n = np.cross(mats[0], mats[1])
            n = n + mats[2] if np.linalg.norm(n) < 1e-6 else n
            n = n / np.linalg.norm(n)
            n = n if n[2] > 0 else -n
            spac = float(np.median([s.spacing_mean_m for s in sc.sets]))
            fams.append(Family(-1, n, 1.5 * spac, 0.4, "lognormal", 20.0, 1.0))
        self.families = fams

    def _domain(self):
        sc = self.scenario
        u0, u1 = -sc.width_m / 2 - 3.0, sc.width_m / 2 + 3.0
        v0 = -1.5
        v1 = (sc.height_m + 2.0) / np.sin(np.radians(sc.slope_dip))
        return u0, u1, v0, v1

    def envelope(self, u, v):  # noqa: D102
        """Face envelope height w (m): a gentle large-scale undulation of the face plane."""
        e = self.arrays["ENV"]
        return e[0] * np.cos(e[1] * np.asarray(u) + e[2] * np.asarray(v) + e[3])

    def _build_planes(self, rng: np.random.Generator) -> None:
        """Mean-orientation instance offsets of every family (the joints' positions)."""
        u0, u1, v0, v1 = self._domain()
        sc = self.scenario
        ph, ang = rng.uniform(0, 2 * np.pi), rng.uniform(0, np.pi)
        kk_ = 2 * np.pi / sc.envelope_wavelength_m
        med = float(np.median([s.spacing_mean_m for s in sc.sets]))
        smax = max(f.spacing_mean for f in self.families)
        self.protrude_m = PROTRUDE_SPACINGS * med
        self.fill_depth_m = FILL_SPACINGS * smax + self.protrude_m
        # irregular fill relief (self-affine-ish: amplitude ~ wavelength^0.8)
        lam = np.geomspace(0.25, 3.0, FILL_WAVES) * np.exp(rng.uniform(-0.2, 0.2, FILL_WAVES))
        th = rng.uniform(0, np.pi, FILL_WAVES)
        amp = lam**0.8 * rng.uniform(0.6, 1.4, FILL_WAVES)
        amp *= FILL_RMS_M / np.sqrt(np.sum(amp**2) / 2)
        kf = 2 * np.pi / lam
        waves = np.stack(
            [kf * np.cos(th), kf * np.sin(th), amp, rng.uniform(0, 2 * np.pi, FILL_WAVES)], 1
        )
        self.arrays["ENV"] = np.concatenate(
            [
                [
                    sc.envelope_amplitude_m,
                    kk_ * np.cos(ang),
                    kk_ * np.sin(ang),
                    ph,
                    CAP_SPACINGS * med,
                    self.fill_depth_m,
                ],
                waves.ravel(),
            ]
        ).astype(float)
        corners = np.array(
            [[a, b, c] for a in (u0, u1) for b in (v0, v1) for c in (-4.0, 4.0)], dtype=float
        )
        self._xc = np.array([0.0, 0.5 * (v0 + v1), 0.0])
        self._offsets = []
        self._fbasis = []
        for f in self.families:
            proj = corners @ f.mean_face
            lo, hi = proj.min() - 2 * f.spacing_mean, proj.max() + 2 * f.spacing_mean
            n_est = int((hi - lo) / f.spacing_mean * 3) + 10
            if f.spacing_dist == "exponential":
                gaps = rng.exponential(f.spacing_mean, n_est)
            else:
                sig = np.sqrt(np.log1p(f.spacing_cv**2))
                gaps = rng.lognormal(np.log(f.spacing_mean) - sig**2 / 2, sig, n_est)
            gaps = np.maximum(gaps, 0.05 * f.spacing_mean)
            offs = lo - rng.uniform(0, f.spacing_mean) + np.cumsum(gaps)
            self._offsets.append(offs[offs < hi])
            e1, e2 = self._inplane_basis(f.mean_face)
            self._fbasis.append((e1, e2, max(3.0, 4.0 * f.spacing_mean)))
        self._plane_rows = []
        self._plane_key = {}
        self._build_instances()

    def _inplane_basis(self, n: np.ndarray):
        """e1 = in-plane down-dip direction (world sense), e2 = n x e1 (face frame)."""
        zf = self.R @ np.array([0.0, 0.0, 1.0])
        dvec = -(zf - (zf @ n) * n)
        if np.linalg.norm(dvec) < 1e-6:
            dvec = np.cross(n, [1.0, 0.0, 0.0])
        e1 = dvec / np.linalg.norm(dvec)
        return e1, np.cross(n, e1)

    def _instance_rng(self, fi: int, k: int) -> tuple[np.random.Generator, np.ndarray]:
        """Generator of joint instance (fi, k) after drawing its Fisher normal (upward in
        the face frame, ``|n . w| >= MIN_NW``): (rng, normal)."""
        f = self.families[fi]
        rng = np.random.default_rng([self.seed, 7, fi, k])
        for _ in range(200):
            n = sample_fisher(rng, f.mean_face, f.fisher_k, 1)[0]
            if abs(n[2]) >= MIN_NW:
                break
        if n[2] < 0:
            n = -n
        return rng, n

    def _instance_centre(self, fi: int, k: int) -> np.ndarray:
        """Point of joint instance (fi, k): at the instance offset on the line through the
        reference point ``_xc`` along the family mean normal (face frame)."""
        m = self.families[fi].mean_face
        return self._xc + (self._offsets[fi][k] - self._xc @ m) * m

    def _build_instances(self) -> None:
        """Undisplaced plane (normal, d) of every joint instance of every family, used by
        :meth:`_locate` (which cell of the arrangement a point is in)."""
        self._inst_n, self._inst_d = [], []
        for fi in range(len(self.families)):
            nk = len(self._offsets[fi])
            N = np.zeros((nk, 3))
            D = np.zeros(nk)
            for k in range(nk):
                _, n = self._instance_rng(fi, k)
                N[k] = n
                D[k] = n @ self._instance_centre(fi, k)
            self._inst_n.append(N)
            self._inst_d.append(D)

    def _plane(self, fi: int, k: int) -> int:
        """Index of the plane of joint instance k of family fi.

        One joint = one plane: a Fisher-sampled normal, waviness, curvature and roughness
        per instance, through :meth:`_instance_centre`; the persistence patches only decide
        where the joint is present (:meth:`_locate`), so all exposures of a joint are
        coplanar up to waviness and curvature and continuous across patch borders.
        """
        key = (fi, k)
        if key in self._plane_key:
            return self._plane_key[key]
        f = self.families[fi]
        rng, n = self._instance_rng(fi, k)
        c = self._instance_centre(fi, k)
        e1, e2 = self._inplane_basis(n)
        sp = f.spec
        wav = np.zeros((N_WAVES, 4))
        cur = np.array([1.0, 0.0, 0.0, 1.0])
        crad = np.inf
        if sp is not None:
            amp = rng.uniform(*sp.waviness_amplitude_m)
            lam = rng.uniform(*sp.waviness_wavelength_m)
            jrc = rng.uniform(*sp.jrc)
        else:
            amp, lam, jrc = rng.uniform(0.03, 0.08), rng.uniform(0.5, 1.5), 16.0
        # break-family planes are random joints (set_id -1): planar discontinuities that
        # belong to no set; they are facets like any joint (see jointmap.synth.truth)
        kind = K.KIND_JOINT
        for wi, (lf, af) in enumerate(((1.0, 0.65), (rng.uniform(0.35, 0.6), 0.35))):
            th = rng.uniform(0, np.pi)
            kw = 2 * np.pi / (lam * lf)
            wav[wi] = (kw * np.cos(th), kw * np.sin(th), amp * af, rng.uniform(0, 2 * np.pi))
        if sp is not None and n[2] >= 0.5 and rng.random() < sp.curvature_share:
            crad = rng.uniform(*sp.curvature_radius_m)
            ell = max(3.0, 2.0 * sp.spacing_mean_m)
            tdir = np.cross(n, [0.0, 0.0, 1.0])
            sdir = np.cross(n, tdir / np.linalg.norm(tdir)) if np.linalg.norm(tdir) > 0.2 else e1
            sgn = 1.0 if rng.random() < 0.5 else -1.0
            cur = np.array([sdir @ e1, sdir @ e2, sgn * ell**2 / crad, ell])
        rough = spectral_roughness(rng, float(z2_from_jrc(jrc)), np.array([1.0, 0.0]))
        idx = len(self._plane_rows)
        self._plane_rows.append(
            dict(
                n=n,
                d=float(n @ c),
                q=c,
                e1=e1,
                e2=e2,
                wav=wav,
                cur=cur,
                rough=rough,
                fam=fi,
                set=f.set_id,
                k=k,
                jrc=jrc,
                wamp=amp,
                crad=crad,
                kind=kind,
            )
        )
        self._plane_key[key] = idx
        return idx

    def _finish_planes(self) -> None:
        rows = self._plane_rows
        a = self.arrays
        for key, col in (
            ("PN", "n"),
            ("PD", "d"),
            ("PQ", "q"),
            ("PE1", "e1"),
            ("PE2", "e2"),
            ("PWAV", "wav"),
            ("PCUR", "cur"),
            ("PROUGH", "rough"),
        ):
            a[key] = np.array([r[col] for r in rows], float)
        self.planes = {
            "family": np.array([r["fam"] for r in rows], np.int32),
            "set_id": np.array([r["set"] for r in rows], np.int16),
            "k": np.array([r["k"] for r in rows], np.int32),
            "jrc_target": np.array([r["jrc"] for r in rows], float),
            "waviness_amplitude_m": np.array([r["wamp"] for r in rows], float),
            "curvature_radius_m": np.array([r["crad"] for r in rows], float),
            "kind": np.array([r["kind"] for r in rows], np.int8),
        }
        pn = a["PN"]
        disp = (
            np.abs(a["PWAV"][:, :, 2]).sum(1)
            + 2 * np.abs(a["PCUR"][:, 2])
            + np.abs(a["PROUGH"][:, :, 2]).sum(1)
        )
        a["PM"] = disp / pn[:, 2] + 1e-4

    def _locate(self, pts: np.ndarray):
        """Arrangement cell of each point (M, 3): for every family the nearest joint
        instances present in the point's persistence patch ahead of and behind the point
        along the family mean normal m (the instances' own, Fisher-scattered planes, so
        joints of a set that cross terminate against each other). Returns keys (M, nf, 2)
        = (k_ahead, k_behind), ``good`` (a plane on both sides in every family) and the w
        of the cell's bottom in the point's column (the highest of the planes behind)."""
        nf = len(self.families)
        M = len(pts)
        pick = np.full((M, nf, 2), -1, np.int64)
        wbot = np.full(M, -np.inf)
        good = np.ones(M, bool)
        for fi, f in enumerate(self.families):
            e1m, e2m, L = self._fbasis[fi]
            rel = pts - self._xc
            pi = np.floor(rel @ e1m / L).astype(np.int64)
            pj = np.floor(rel @ e2m / L).astype(np.int64)
            N, D = self._inst_n[fi], self._inst_d[fi]
            nk = len(D)
            if nk == 0:
                good[:] = False
                continue
            base = np.int64(self.seed) * 15485863 + fi * 1000003 + pi * 104729 + pj * 1299709
            key = base[:, None] + np.arange(nk, dtype=np.int64)[None, :] * 7919
            present = _splitmix(key.view(np.uint64)) < f.persistence
            # signed distance along m from the point to each instance plane
            s = (D[None, :] - pts @ N.T) / (N @ f.mean_face)[None, :]
            ahead = np.where(present & (s > 0), s, np.inf)
            behind = np.where(present & (s <= 0), s, -np.inf)
            ka = np.argmin(ahead, axis=1)
            kb = np.argmax(behind, axis=1)
            fa = np.isfinite(ahead[np.arange(M), ka])
            fb = np.isfinite(behind[np.arange(M), kb])
            good &= fa & fb
            pick[:, fi, 0] = np.where(fa, ka, -1)
            pick[:, fi, 1] = np.where(fb, kb, -1)
            # the cell's bottom in the column: its planes that are below it in w (kb where
            # n . m > 0, ka where n . m < 0; normals have n . w > 0), see _cell_planes
            nm = N @ f.mean_face
            for kx, ok, below in ((ka, fa, nm[ka] < 0), (kb, fb, nm[kb] > 0)):
                nx_ = N[kx]
                hx = (D[kx] - pts[:, 0] * nx_[:, 0] - pts[:, 1] * nx_[:, 1]) / nx_[:, 2]
                wbot = np.maximum(wbot, np.where(ok & below, hx, -np.inf))
        return pick, good, wbot

    def _cell_planes(self, key: np.ndarray):
        """(CP row, CR row) of the cell with key (nf, 2) = (k_ahead, k_behind) per family."""
        nf = len(self.families)
        cp = np.empty(2 * nf, np.int32)
        cr = np.empty(2 * nf, np.int8)
        for fi in range(nf):
            ka, kb = (int(x) for x in key[fi])
            m = self.families[fi].mean_face
            for col, kx, side in ((2 * fi, ka, -1.0), (2 * fi + 1, kb, 1.0)):
                p = self._plane(fi, kx)
                n = self._plane_rows[p]["n"]
                # the block is on the `side` of the plane along m; with n . w > 0 the
                # plane is the block's top where that side is the plane's -n side
                along = side * np.sign(n @ m)
                cp[col] = p
                cr[col] = 1 if along < 0 else 0
        return cp, cr

    def _protrusion(self, CP: np.ndarray, CR: np.ndarray) -> np.ndarray:
        """Max over each block polytope's vertices of (w - envelope) (undisplaced planes);
        -inf for an empty polytope."""
        pn = np.array([self._plane_rows[p]["n"] for p in CP.ravel()]).reshape(*CP.shape, 3)
        pd_ = np.array([self._plane_rows[p]["d"] for p in CP.ravel()]).reshape(CP.shape)
        sg = np.where(CR == 1, 1.0, -1.0)
        A = pn * sg[:, :, None]  # A . x <= b
        b = pd_ * sg
        C, M = CP.shape
        top = np.full(C, -np.inf)
        from itertools import combinations

        e = self.arrays["ENV"]
        for tri in combinations(range(M), 3):
            Am = A[:, tri, :]
            bm = b[:, tri]
            det = np.linalg.det(Am)
            ok = np.abs(det) > 1e-9
            x = np.zeros((C, 3))
            if ok.any():
                x[ok] = np.linalg.solve(Am[ok], bm[ok][:, :, None])[:, :, 0]
            feas = ok & np.all(np.einsum("cmk,ck->cm", A, x) <= b + 1e-6, axis=1)
            env = e[0] * np.cos(e[1] * x[:, 0] + e[2] * x[:, 1] + e[3])
            top = np.where(feas, np.maximum(top, x[:, 2] - env), top)
        return top

    def _build_cones(self, rng: np.random.Generator) -> None:
        """Blocks of the arrangement that make the face: a column walk from the face
        envelope at seed points; a block standing more than ``protrude_m`` out of the
        envelope has been excavated, so the walk continues below it (exposing the block
        behind) until it meets a kept block or the fill."""
        u0, u1, v0, v1 = self._domain()
        smin = min(f.spacing_mean for f in self.families)
        step = max(smin / 3.0, np.sqrt((u1 - u0) * (v1 - v0) / 40000.0))
        gu = np.arange(u0 + step / 2, u1, step)
        gv = np.arange(v0 + step / 2, v1, step)
        uu, vv = np.meshgrid(gu, gv, indexing="ij")
        uu = uu.ravel() + rng.uniform(-0.4, 0.4, uu.size) * step
        vv = vv.ravel() + rng.uniform(-0.4, 0.4, vv.size) * step
        env0 = self.envelope(uu, vv)
        ww = env0 - 1e-3
        nf = len(self.families)
        cell_id: dict[bytes, int] = {}
        CPl, CRl, keep = [], [], []
        final = np.full(len(uu), -1, np.int64)
        act = np.arange(len(uu))
        for _ in range(MAX_WALK):
            if not len(act):
                break
            pts = np.stack([uu[act], vv[act], ww[act]], axis=1)
            pick, good, wbot = self._locate(pts)
            act, pick, wbot = act[good], pick[good], wbot[good]
            if not len(act):
                break
            flat = np.ascontiguousarray(pick.reshape(len(act), -1))
            uk, first, inv = np.unique(flat, axis=0, return_index=True, return_inverse=True)
            gid = np.empty(len(uk), np.int64)
            new = []
            for r in range(len(uk)):
                kb = uk[r].tobytes()
                if kb not in cell_id:
                    cell_id[kb] = len(CPl)
                    cp, cr = self._cell_planes(uk[r].reshape(nf, 2))
                    CPl.append(cp)
                    CRl.append(cr)
                    keep.append(False)
                    new.append(len(CPl) - 1)
                gid[r] = cell_id[kb]
            if new:
                prot = self._protrusion(
                    np.array([CPl[c] for c in new]), np.array([CRl[c] for c in new])
                )
                for c, pr in zip(new, prot, strict=True):
                    keep[c] = bool(np.isfinite(pr) and pr <= self.protrude_m)
            g = gid[inv.ravel()]
            kept = np.array(keep)[g]
            final[act[kept]] = g[kept]
            act, wbot = act[~kept], wbot[~kept]
            ww[act] = wbot - 1e-3
            act = act[ww[act] > env0[act] - self.fill_depth_m]
        used = np.unique(final[final >= 0])
        self._finish_planes()
        self.arrays["CP"] = np.array([CPl[c] for c in used], np.int32).reshape(-1, 2 * nf)
        self.arrays["CR"] = np.array([CRl[c] for c in used], np.int8).reshape(-1, 2 * nf)
        ok = final >= 0
        self._seeds = np.stack([uu, vv, ww], axis=1)[ok]
        self._seed_cone = np.searchsorted(used, final[ok]).astype(np.int32)
        self.n_cells_walked = len(CPl)

    def _build_index_and_raster(self) -> None:
        a = self.arrays
        u0, u1, v0, v1 = self._domain()
        gs = 0.5
        gnu = int(np.ceil((u1 - u0) / gs))
        gnv = int(np.ceil((v1 - v0) / gs))
        e = a["ENV"]
        cu = u0 + gs * np.arange(gnu + 1)
        cv = v0 + gs * np.arange(gnv + 1)
        Ec = e[0] * np.cos(e[1] * cu[:, None] + e[2] * cv[None, :] + e[3])
        L = np.minimum.reduce([Ec[:-1, :-1], Ec[1:, :-1], Ec[:-1, 1:], Ec[1:, 1:]])
        L = (
            L
            - e[5]
            - np.abs(e[K.N_ENV + 2 :: 4]).sum()
            - 0.01
            - 0.25 * abs(e[0]) * (gs * np.hypot(e[1], e[2])) ** 2
        )
        Lmin = float(L.min())
        bbox = self._cone_bboxes(Lmin)
        gstart, gcones, gubs = K.build_index(
            bbox, L, u0, v0, gs, a["CP"], a["CR"], a["PN"], a["PD"], a["PM"]
        )
        self.grid = dict(gu0=u0, gv0=v0, gs=gs, gnu=gnu, gnv=gnv, gstart=gstart, gcones=gcones)
        res = self.res
        nu = int(np.ceil((u1 - u0) / res))
        nv = int(np.ceil((v1 - v0) / res))
        H, AC, AP = K.build_raster(
            u0,
            v0,
            res,
            nu,
            nv,
            v0,
            v1,
            u0,
            v0,
            gs,
            gnu,
            gnv,
            gstart,
            gcones,
            gubs,
            a["CP"],
            a["CR"],
            a["ENV"],
            a["PN"],
            a["PD"],
            a["PQ"],
            a["PE1"],
            a["PE2"],
            a["PWAV"],
            a["PCUR"],
        )
        self.raster = dict(u0=u0, v0=v0, res=res, H=H, AC=AC, AP=AP)
        hv = H[H > -1e29]
        self.w_bounds = (float(hv.min()) - 0.05, float(hv.max()) + 0.05)

    def _cone_bboxes(self, level: float) -> np.ndarray:
        """(u0, u1, v0, v1) of each block polytope (planes widened by their displacement
        margin) above ``w = level``, by vertex enumeration."""
        a = self.arrays
        CP, CR = a["CP"], a["CR"]
        n = a["PN"][CP]  # (C, M, 3)
        mn = a["PM"][CP] * n[:, :, 2]
        sg = np.where(CR == 1, 1.0, -1.0)
        A = n * sg[:, :, None]  # A . x <= b
        b = a["PD"][CP] * sg + mn
        C, M = CP.shape
        A = np.concatenate([A, np.tile([[[0.0, 0.0, -1.0]]], (C, 1, 1))], axis=1)
        b = np.concatenate([b, np.full((C, 1), -level)], axis=1)
        bb = np.tile(np.array([np.inf, -np.inf, np.inf, -np.inf]), (C, 1))
        from itertools import combinations

        for tri in combinations(range(M + 1), 3):
            Am = A[:, tri, :]
            bm = b[:, tri]
            det = np.linalg.det(Am)
            ok = np.abs(det) > 1e-9
            x = np.full((C, 3), np.nan)
            if ok.any():
                x[ok] = np.linalg.solve(Am[ok], bm[ok][:, :, None])[:, :, 0]
            feas = ok & np.all(np.einsum("cmk,ck->cm", A, np.nan_to_num(x)) <= b + 1e-6, axis=1)
            bb[:, 0] = np.where(feas, np.minimum(bb[:, 0], x[:, 0]), bb[:, 0])
            bb[:, 1] = np.where(feas, np.maximum(bb[:, 1], x[:, 0]), bb[:, 1])
            bb[:, 2] = np.where(feas, np.minimum(bb[:, 2], x[:, 1]), bb[:, 2])
            bb[:, 3] = np.where(feas, np.maximum(bb[:, 3], x[:, 1]), bb[:, 3])
        u0, u1, v0, v1 = self._domain()
        empty = ~np.isfinite(bb[:, 0])
        bb[empty] = [u0 - 10, u0 - 10, v0 - 10, v0 - 10]
        return bb

    def _build_components(self) -> None:
        """Facets of joint planes = connected components of each plane's raster label."""
        AP = self.raster["AP"]
        joint = (AP >= 0) & (self.planes["kind"][np.maximum(AP, 0)] == K.KIND_JOINT)
        lab = np.where(joint, AP, -1)
        FR = np.full(AP.shape, -1, np.int32)
        comp_plane = []
        objs = ndimage.find_objects(lab + 1)
        nxt = 0
        for li, sl in enumerate(objs):
            if sl is None:
                continue
            p = li
            sub = lab[sl] == p
            cl, nc = ndimage.label(sub)
            if nc == 0:
                continue
            view = FR[sl]
            view[sub] = (cl[sub] - 1 + nxt).astype(np.int32)
            comp_plane.extend([p] * nc)
            nxt += nc
        self.raster["FR"] = FR
        self.comp_plane = np.array(comp_plane, np.int32)
        self.n_surface_facets = nxt

    def _build_slots(self, rng: np.random.Generator) -> None:
        """Open joints on joint planes steep to the face (|n . w| < 0.6)."""
        a = self.arrays
        pn = a["PN"]
        u0, u1, v0, v1 = self._domain()
        vt = self.v_top
        rows = []
        exposed = np.zeros(len(pn), bool)
        exposed[np.unique(self.raster["AP"][self.raster["AP"] >= 0])] = True
        for p in range(len(pn)):
            sid = int(self.planes["set_id"][p])
            if sid < 0 or not exposed[p]:
                continue
            sp = self.scenario.sets[sid]
            if sp.open_share <= 0 or abs(pn[p, 2]) >= 0.6:
                continue
            if rng.random() >= sp.open_share:
                continue
            n = pn[p]
            tdir = np.cross(n, [0.0, 0.0, 1.0])
            if np.linalg.norm(tdir) < 0.3:
                continue
            tdir /= np.linalg.norm(tdir)
            # centre: a point on the plane near w = 0 inside the face, along the trace
            q0 = a["PQ"][p]
            lim = np.inf
            for ax in (0, 1):
                if abs(tdir[ax]) > 1e-6:
                    lo, hi = (u0 + 3, u1 - 3) if ax == 0 else (1.0, vt - 1.0)
                    ta, tb = sorted(((lo - q0[ax]) / tdir[ax], (hi - q0[ax]) / tdir[ax]))
                    lim = min(lim, max(abs(ta), abs(tb)))
            tt = []
            for ax in (0, 1):
                if abs(tdir[ax]) > 1e-6:
                    lo, hi = (u0 + 3, u1 - 3) if ax == 0 else (1.0, vt - 1.0)
                    tt.append(sorted(((lo - q0[ax]) / tdir[ax], (hi - q0[ax]) / tdir[ax])))
            tlo = max(t[0] for t in tt)
            thi = min(t[1] for t in tt)
            if thi - tlo < 2.0:
                continue
            length = min(rng.uniform(3.0, 10.0), thi - tlo)
            # uniform over the admissible centres; written so that rounding can never make
            # the interval negative when the slot fills the whole trace (same draw as uniform)
            c = tlo + length / 2 + rng.random() * max(0.0, (thi - tlo) - length)
            q = q0 + c * tdir
            # push q onto the current surface height (w) so the slot depth is measured there
            ap = rng.uniform(*sp.aperture_mm) / 1000.0
            rows.append((p, n, float(a["PD"][p]) - ap / 2.0, ap, q, tdir, length))
        nsl = len(rows)
        a["SN"] = np.array([r[1] for r in rows], float).reshape(nsl, 3)
        a["SD"] = np.array([r[2] for r in rows], float)
        a["SA"] = np.array([r[3] for r in rows], float)
        a["SQ"] = np.array([r[4] for r in rows], float).reshape(nsl, 3)
        a["ST"] = np.array([r[5] for r in rows], float).reshape(nsl, 3)
        a["SL"] = np.array([r[6] for r in rows], float)
        a["SDEP"] = np.full(nsl, SLOT_DEPTH_M)
        self.slot_plane = np.array([r[0] for r in rows], np.int32)
        # facet ids of the walls follow the surface facets: wall A = base + 2s, B = base + 2s + 1
        self.wall_base = self.n_surface_facets
        self.n_facets = self.n_surface_facets + 2 * nsl

    def _build_spheres(self, rng: np.random.Generator) -> None:
        """Rubble (lumpy blobs on the ground at the toe) and vegetation tufts on the face."""
        sc = self.scenario
        W = sc.width_m
        vt = self.v_top
        zf = self.R @ np.array([0.0, 0.0, 1.0])
        out_h = self.R @ normal_from_dip(90.0, sc.slope_dip_direction)  # horizontal, outward
        cen, rad, kind = [], [], []
        # rubble: number of blobs so that their footprint covers `share` of the face area
        face_area = W * vt
        lo, hi = sc.rubble_size_m
        mean_area = np.pi * ((lo + hi) / 2) ** 2
        nblob = int(round(sc.rubble_share * face_area / mean_area))
        for _ in range(nblob):
            size = rng.uniform(lo, hi)
            u = rng.uniform(-W / 2, W / 2)
            dist = rng.exponential(sc.rubble_toe_band_m / 2.0)
            base = np.array([u, 0.0, 0.0]) + (0.2 + dist) * out_h
            for _ in range(int(rng.integers(3, 8))):
                r = size * rng.uniform(0.35, 0.6)
                off = rng.normal(0, size * 0.3, 3)
                c = base + off
                c = c - (c @ zf) * zf + (r * rng.uniform(0.1, 0.6)) * zf  # partly buried
                cen.append(c)
                rad.append(r)
                kind.append(K.KIND_RUBBLE)
        # vegetation: tufts of small spheres on the face
        lo, hi = sc.tuft_radius_m
        ntuft = int(round(sc.vegetation_share * face_area / (np.pi * ((lo + hi) / 2) ** 2)))
        H = self.raster["H"]
        for _ in range(ntuft):
            tr = rng.uniform(lo, hi)
            u = rng.uniform(-W / 2, W / 2)
            v = rng.uniform(0.5, vt - 0.5)
            iu = int((u - self.raster["u0"]) / self.res)
            iv = int((v - self.raster["v0"]) / self.res)
            w = float(H[iu, iv])
            if w < -1e29:
                continue
            nsph = int(rng.integers(40, 120))
            for _ in range(nsph):
                d = rng.normal(0, 1, 3)
                d /= np.linalg.norm(d)
                rr = tr * rng.random() ** (1 / 3)
                c = np.array([u, v, w]) + rr * d * np.array([1.0, 1.0, 0.6])
                c[2] = w + abs(c[2] - w) + 0.02
                cen.append(c)
                rad.append(rng.uniform(0.01, 0.035))
                kind.append(K.KIND_VEG)
        a = self.arrays
        a["SC"] = np.array(cen, float).reshape(-1, 3)
        a["SR"] = np.array(rad, float)
        a["SK"] = np.array(kind, np.int8)
        # bins on (u, v)
        bs = 1.0
        if len(rad):
            cu, cv = a["SC"][:, 0], a["SC"][:, 1]
            bu0 = float((cu - a["SR"]).min()) - 1e-6
            bv0 = float((cv - a["SR"]).min()) - 1e-6
            bnu = int(np.ceil(((cu + a["SR"]).max() - bu0) / bs)) + 1
            bnv = int(np.ceil(((cv + a["SR"]).max() - bv0) / bs)) + 1
            pairs = []
            for s in range(len(rad)):
                for i in range(
                    int((cu[s] - rad[s] - bu0) // bs), int((cu[s] + rad[s] - bu0) // bs) + 1
                ):
                    for j in range(
                        int((cv[s] - rad[s] - bv0) // bs), int((cv[s] + rad[s] - bv0) // bs) + 1
                    ):
                        pairs.append((i * bnv + j, s))
            pairs = np.array(pairs, np.int64)
            order = np.lexsort((pairs[:, 1], pairs[:, 0]))
            pairs = pairs[order]
            bstart = np.searchsorted(pairs[:, 0], np.arange(bnu * bnv + 1)).astype(np.int64)
            bidx = pairs[:, 1].astype(np.int32)
            swlo = float((a["SC"][:, 2] - a["SR"]).min())
            swhi = float((a["SC"][:, 2] + a["SR"]).max())
        else:
            bu0 = bv0 = 0.0
            bnu = bnv = 1
            bstart = np.zeros(2, np.int64)
            bidx = np.zeros(0, np.int32)
            swlo, swhi = 0.0, 0.0
        self.sphere_bins = dict(
            bu0=bu0,
            bv0=bv0,
            bs=bs,
            bnu=bnu,
            bnv=bnv,
            bstart=bstart,
            bidx=bidx,
            swlo=swlo,
            swhi=swhi,
        )

    def _build_cover(self) -> None:
        """Contiguous soil / vegetation mantle of the scenario's ``cover`` block.

        A smooth Gaussian random field (sigma ``patch_size_m / 2``) is thresholded into
        patches; inside a patch the mantle top is a smooth upper envelope of the rock (block
        maxima, ``COVER_ENVELOPE_M`` max filter + Gaussian) lowered by ``thickness_m`` at the
        patch edge and raised by ``thickness_m`` in the core (ramp over ``COVER_RAMP_SD``
        field sd), so the mantle fills hollows at its edges and buries the blocks in its
        core. The threshold is found by bisection so that the share of the face (strike
        width x face height) whose rock lies below the mantle is ``share``. Uses its own
        random stream, so the rock and everything else are those of the scenario without
        the block.
        """
        cs = self.scenario.cover
        if cs is None or cs.share <= 0.0:
            self.cover = None
            return
        rng = np.random.default_rng([self.seed, COVER_SEED])
        r = self.raster
        H = r["H"]
        f = max(1, int(round(COVER_RES_M / r["res"])))
        cres = f * r["res"]
        nu, nv = H.shape[0] // f, H.shape[1] // f
        Hb = H[: nu * f, : nv * f].reshape(nu, f, nv, f)
        valid = (Hb > -1e29).all(axis=(1, 3))
        hmean = np.where(valid, Hb.mean(axis=(1, 3)), K.NEG)
        hmax = Hb.max(axis=(1, 3))
        # fill invalid cells with the nearest valid value before smoothing
        idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
        hfill = hmax[idx[0], idx[1]]
        size = max(3, int(round(COVER_ENVELOPE_M / cres)) | 1)
        env = ndimage.gaussian_filter(
            ndimage.maximum_filter(hfill, size=size), size / 4.0, mode="nearest"
        )
        uc = r["u0"] + (np.arange(nu) + 0.5) * cres
        vc = r["v0"] + (np.arange(nv) + 0.5) * cres
        sc = self.scenario
        face = (
            valid
            & (np.abs(uc) <= sc.width_m / 2)[:, None]
            & ((vc >= 0.0) & (vc <= self.v_top))[None, :]
        )
        field_ = ndimage.gaussian_filter(
            rng.standard_normal((nu, nv)), cs.patch_size_m / 2.0 / cres, mode="wrap"
        )
        field_ = (field_ - field_[face].mean()) / max(field_[face].std(), 1e-12)
        t0 = cs.thickness_m

        def top(tau: float) -> np.ndarray:
            ramp = np.clip((field_ - tau) / COVER_RAMP_SD, 0.0, 1.0)
            ramp = ramp * ramp * (3.0 - 2.0 * ramp)
            return np.where(face & (field_ > tau), env - t0 + 2.0 * t0 * ramp, K.NEG)

        def share(tau: float) -> float:
            return float((top(tau) > hmean)[face].mean())

        lo, hi = -6.0, 6.0  # share(lo) ~ 1 (or its maximum), share(hi) = 0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if share(mid) > cs.share:
                lo = mid
            else:
                hi = mid
        tau = hi if abs(share(hi) - cs.share) <= abs(share(lo) - cs.share) else lo
        wc = top(tau)
        # a ray (which stops at the rock) can only be inside the mantle between the rock and
        # the mantle top where the top is above the rock: that range is the casting slab
        ok = (wc > hmean) & face
        near = ndimage.binary_dilation(ok, iterations=2) & valid
        hmin = Hb.min(axis=(1, 3))
        self.cover = dict(
            WC=np.ascontiguousarray(wc),
            u0=float(r["u0"]),
            v0=float(r["v0"]),
            res=float(cres),
            wlo=float(hmin[near].min()) - 0.05 if ok.any() else 0.0,
            whi=float(wc[ok].max()) + 0.01 if ok.any() else 0.0,
            share=share(tau),
            covered=(wc > hmean) & face,
            face=face,
        )
        log.info("cover: %.3f of the face (target %.3f)", self.cover["share"], cs.share)

    def cover_height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Mantle top w (face frame) at (u, v); NaN where there is no mantle."""
        u = np.asarray(u, float)
        out = np.full(u.shape, np.nan)
        if self.cover is None:
            return out
        c = self.cover
        x = (u - c["u0"]) / c["res"] - 0.5
        y = (np.asarray(v, float) - c["v0"]) / c["res"] - 0.5
        w = ndimage.map_coordinates(c["WC"], np.stack([x, y]), order=0, mode="constant", cval=K.NEG)
        return np.where(w > -1e29, w, out)

    # ------------------------------------------------------------------ casting
    _SURFACE_KEYS = ("CP", "CR", "ENV", "PN", "PD", "PQ", "PE1", "PE2", "PWAV", "PCUR", "PROUGH")

    def _surface_args(self) -> tuple:
        """Block and plane arrays every exact surface kernel takes, in kernel order."""
        return tuple(self.arrays[k] for k in self._SURFACE_KEYS)

    def _cast_face_frame(self, O: np.ndarray, D: np.ndarray, tmax: float = 1e4, cover: bool = True):
        a = self.arrays
        r = self.raster
        zf = self.R @ np.array([0.0, 0.0, 1.0])
        T, P, C, Kd, N = K.cast_face(
            O,
            D,
            r["H"],
            r["AC"],
            r["u0"],
            r["v0"],
            r["res"],
            self.w_bounds[0],
            self.w_bounds[1],
            tmax,
            zf,
            self.scenario.height_m,
            *self._surface_args(),
        )
        pk = self.planes["kind"]
        brk = (P >= 0) & (pk[np.maximum(P, 0)] == K.KIND_BREAK)
        Kd[brk] = K.KIND_BREAK
        if len(a["SD"]):
            K.cast_slots(
                O,
                D,
                T,
                Kd,
                N,
                P,
                a["SN"],
                a["SD"],
                a["SA"],
                a["SQ"],
                a["ST"],
                a["SL"],
                a["SDEP"],
                self.slot_plane,
                a["PQ"],
                a["PE1"],
                a["PE2"],
                a["PROUGH"],
            )
        if cover and self.cover is not None:
            c = self.cover
            K.cast_cover(
                O, D, T, Kd, N, P, c["WC"], c["u0"], c["v0"], c["res"], c["wlo"], c["whi"]
            )  # fmt: skip
        if len(a["SR"]):
            b = self.sphere_bins
            K.cast_spheres(
                O,
                D,
                T,
                Kd,
                N,
                P,
                a["SC"],
                a["SR"],
                a["SK"],
                b["bu0"],
                b["bv0"],
                b["bs"],
                b["bnu"],
                b["bnv"],
                b["bstart"],
                b["bidx"],
                b["swlo"],
                b["swhi"],
            )
        # facets
        X = O + np.where(np.isfinite(T), T, 0.0)[:, None] * D
        F = np.full(len(T), -1, np.int32)
        onj = (Kd == K.KIND_JOINT) & (P >= 0)
        if onj.any():
            idx = np.flatnonzero(onj)
            F[idx] = K.assign_facets(
                X[idx, 0],
                X[idx, 1],
                P[idx],
                r["FR"],
                r["u0"],
                r["v0"],
                r["res"],
                self.comp_plane,
                2,
            )
        wall = Kd == K.KIND_WALL
        if wall.any():
            code = -2 - P[wall]  # 2 s + wall
            F[wall] = self.wall_base + code
            P[wall] = self.slot_plane[code // 2]
        S = np.full(len(T), -1, np.int16)
        hasp = P >= 0
        S[hasp] = self.planes["set_id"][P[hasp]]
        return T, F, N, Kd, P, S

    def cast(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        *,
        chunk: int = 1 << 20,
        tmax: float = 1e4,
        cover: bool = True,
    ) -> RayHits:
        """Cast rays given in world-local coordinates (world minus :attr:`origin`).

        ``directions`` need not be unit; ``t`` is returned in units of the unit direction.
        ``cover=False`` ignores the soil / vegetation mantle (the bare rock, for truth).
        """
        O = np.ascontiguousarray(origins, dtype=float).reshape(-1, 3)
        D = np.ascontiguousarray(directions, dtype=float).reshape(-1, 3)
        if len(O) == 1 and len(D) > 1:
            O = np.broadcast_to(O, D.shape)
        D = D / np.linalg.norm(D, axis=1, keepdims=True)
        outs = []
        for s in range(0, len(D), chunk):
            Of = np.ascontiguousarray(self.world_to_face(O[s : s + chunk]))
            Df = np.ascontiguousarray(self.world_to_face(D[s : s + chunk]))
            T, F, N, Kd, P, S = self._cast_face_frame(Of, Df, tmax, cover)
            outs.append((T, F, self.face_to_world(N), Kd, P, S))
        cat = [np.concatenate([o[i] for o in outs]) if outs else np.zeros(0) for i in range(6)]
        return RayHits(
            t=cat[0], facet_id=cat[1], normal=cat[2], kind=cat[3], plane=cat[4], set_id=cat[5]
        )

    def intersect(self, origins: np.ndarray, directions: np.ndarray):
        """Vectorised ray casting in world-local coordinates.

        Returns ``(t (M,), facet_id (M,) int32 (-1 none), normal (M, 3))``; ``t`` is inf
        and the normal NaN where a ray hits nothing.
        """
        h = self.cast(origins, directions)
        return h.t, h.facet_id, h.normal

    def surface_height(self, u: np.ndarray, v: np.ndarray):
        """Exact face height w (with roughness) and plane index at face coords (u, v)."""
        r = self.raster
        return K.surface_points(
            np.ascontiguousarray(u, float),
            np.ascontiguousarray(v, float),
            r["AC"],
            r["u0"],
            r["v0"],
            r["res"],
            *self._surface_args(),
        )
