"""UAV flight plans in front of a synthetic face: intrinsics, true poses, GNSS-like centres.

Frames (DESIGN.md): world = the cloud CRS (x = E, y = N, z = Up); a
:class:`~jointmap.synth.model.SlopeModel` works in world-local coordinates (world minus
``model.origin``). Cameras follow COLMAP: ``cam_from_world`` maps world to camera
(x right, y down, z forward), ``x_cam = R @ X + t``, the camera centre is ``C = -R.T @ t`` and
pixel ``(i, j)`` (column, row) covers ``[i, i + 1) x [j, j + 1)``, its centre at
``(i + 0.5, j + 0.5)``.

Flight plan (:func:`flight_plan`): 2-3 horizontal-ish strips parallel to the face strike at a
stand-off ``d`` (15-40 m, measured along the face normal) with the camera looking into the
face ("facade mode"), image x along strike, image y down the dip line. ``d`` is chosen (within
the range) so that the strips cover the face with at least the requested forward (along the
strip) and side (between strips) overlap; images are then spaced evenly, and each pose gets
small random tilts (default 2 degrees rms per axis) and position jitter.

Intrinsics (:class:`Intrinsics`): pinhole ``fx, fy, cx, cy`` with optional one-term radial
distortion ``k1`` (COLMAP ``SIMPLE_RADIAL`` where ``fx == fy``, else ``OPENCV`` with
``k2 = p1 = p2 = 0``): normalised ``(x, y)`` maps to ``(x, y) * (1 + k1 r^2)``.

GNSS (:func:`gnss_centres`): ``"consumer"`` 1.5 m horizontal rms / 3 m vertical rms,
``"rtk"`` 0.03 m / 0.05 m, or a ``(horizontal, vertical)`` pair; half of each variance is a
per-flight bias (GNSS errors are correlated in time), half is independent per image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jointmap.errors import ConfigError

GNSS_PRESETS = {"consumer": (1.5, 3.0), "rtk": (0.03, 0.05), "none": (0.0, 0.0)}
STANDOFF_RANGE_M = (15.0, 40.0)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera with optional radial distortion (pixels; COLMAP conventions)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float = 70.0, k1: float = 0.0):
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(int(width), int(height), f, f, width / 2.0, height / 2.0, float(k1))

    @property
    def colmap_model(self) -> str:
        return "SIMPLE_RADIAL" if self.fx == self.fy else "OPENCV"

    @property
    def colmap_params(self) -> list[float]:
        if self.fx == self.fy:
            return [self.fx, self.cx, self.cy, self.k1]
        return [self.fx, self.fy, self.cx, self.cy, self.k1, 0.0, 0.0, 0.0]

    def distort(self, x: np.ndarray, y: np.ndarray):
        """Normalised undistorted -> distorted coordinates."""
        r2 = x * x + y * y
        s = 1.0 + self.k1 * r2
        return x * s, y * s

    def undistort(self, xd: np.ndarray, yd: np.ndarray, iters: int = 12):
        """Normalised distorted -> undistorted (fixed-point iteration)."""
        x, y = np.array(xd, float), np.array(yd, float)
        if self.k1 == 0.0:
            return x, y
        for _ in range(iters):
            s = 1.0 + self.k1 * (x * x + y * y)
            x, y = xd / s, yd / s
        return x, y

    def pixel_rays(self, rows: np.ndarray | None = None, cols: np.ndarray | None = None):
        """Camera-frame ray directions (z = 1) through pixel centres, shape (H, W, 3)."""
        cols = np.arange(self.width) if cols is None else np.asarray(cols)
        rows = np.arange(self.height) if rows is None else np.asarray(rows)
        xd = (cols[None, :] + 0.5 - self.cx) / self.fx
        yd = (rows[:, None] + 0.5 - self.cy) / self.fy
        xd, yd = np.broadcast_arrays(xd, yd)
        x, y = self.undistort(xd, yd)
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def project(self, Xc: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> pixel coordinates (N, 2) (continuous, COLMAP)."""
        Xc = np.asarray(Xc, float)
        x = Xc[:, 0] / Xc[:, 2]
        y = Xc[:, 1] / Xc[:, 2]
        x, y = self.distort(x, y)
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)


@dataclass(frozen=True)
class CameraPose:
    """A true camera pose: ``R`` (3, 3) and ``t`` (3,) of cam_from_world in world-local."""

    name: str
    R: np.ndarray
    t: np.ndarray
    strip: int

    @property
    def centre(self) -> np.ndarray:
        """Camera centre, world-local."""
        return -self.R.T @ self.t

    def world_pose(self, origin: np.ndarray):
        """(R, t) of cam_from_world in the full world frame (t = t_local - R @ origin)."""
        return self.R, self.t - self.R @ np.asarray(origin, float)

    def to_camera(self, X_local: np.ndarray) -> np.ndarray:
        return np.asarray(X_local, float) @ self.R.T + self.t


def rotmat_to_qvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0 (COLMAP order)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def qvec_to_rotmat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _rot_small(rng: np.random.Generator, sigma_deg: float) -> np.ndarray:
    a = np.radians(rng.normal(0.0, sigma_deg, 3))
    th = np.linalg.norm(a)
    if th < 1e-15:
        return np.eye(3)
    k = a / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def _strip_counts(n_images: int, n_strips: int) -> list[int]:
    base = [n_images // n_strips] * n_strips
    for i in range(n_images - sum(base)):
        base[i] += 1
    return base


def flight_plan(
    model,
    intr: Intrinsics,
    n_images: int,
    *,
    seed: int = 0,
    n_strips: int | None = None,
    standoff_m: float | None = None,
    overlap: tuple[float, float] = (0.6, 0.6),
    tilt_deg: float = 2.0,
    jitter_m: float = 0.3,
    coverage: tuple[float, float, float, float] | None = None,
    name_fmt: str = "IMG_{:04d}",
) -> list[CameraPose]:
    """Camera poses of a facade-mode UAV survey of ``model``'s face (world-local).

    Parameters
    ----------
    n_images : int
        Total number of images (>= 2 per strip).
    n_strips : int, optional
        Strips (2 or 3; default 2 below 12 images, else 3).
    standoff_m : float, optional
        Distance to the face plane; default: the smallest in [15, 40] m that covers the face
        with the requested overlap.
    overlap : (forward, side)
        Minimum overlaps (fractions); ``(0.6, 0.6)`` by default.
    coverage : (u0, u1, v0, v1), optional
        Face-frame extent to cover (default: the whole face, toe to crest).
    """
    n_images = int(n_images)
    if n_strips is None:
        n_strips = 1 if n_images < 4 else 2 if n_images < 12 else 3
    n_strips = int(n_strips)
    if n_strips < 1 or n_images < 2 * n_strips:
        raise ConfigError(
            f"a flight plan needs >= 2 images per strip, got {n_images} images / {n_strips} strips"
        )
    rng = np.random.default_rng([int(seed), 0xF11])
    sc = model.scenario
    if coverage is None:
        coverage = (-sc.width_m / 2.0, sc.width_m / 2.0, 0.0, float(model.v_top))
    u0, u1, v0, v1 = coverage
    wu, wv = u1 - u0, v1 - v0
    counts = _strip_counts(n_images, n_strips)
    n_per = min(counts)
    fo, so = overlap
    fw_per_d = intr.width / intr.fx
    fh_per_d = intr.height / intr.fy
    if standoff_m is None:
        # footprint needed so that n images at (1 - overlap) spacing span the extent
        need_w = wu / (1.0 + (1.0 - fo) * (n_per - 1))
        need_h = wv / (1.0 + (1.0 - so) * (n_strips - 1))
        d = max(need_w / fw_per_d, need_h / fh_per_d)
        d = float(np.clip(d, *STANDOFF_RANGE_M))
    else:
        d = float(standoff_m)
    fw, fh = d * fw_per_d, d * fh_per_d
    dv = min((1.0 - so) * fh, max(wv - fh, 0.0) / max(n_strips - 1, 1))
    vc = 0.5 * (v0 + v1) + (np.arange(n_strips) - (n_strips - 1) / 2.0) * dv
    Ru = model.R  # rows u, v, w in world
    base = np.stack([Ru[0], -Ru[1], -Ru[2]])  # camera x = u, y = -v (down dip), z = -w
    poses = []
    k = 0
    for s, n in enumerate(counts):
        du = min((1.0 - fo) * fw, max(wu - fw, 0.0) / max(n - 1, 1))
        uc = 0.5 * (u0 + u1) + (np.arange(n) - (n - 1) / 2.0) * du
        if s % 2 == 1:
            uc = uc[::-1]  # serpentine flight
        for u in uc:
            face = np.array([u, vc[s], d + model.envelope(u, vc[s])])
            face[:2] += rng.normal(0.0, jitter_m, 2)
            face[2] += rng.normal(0.0, jitter_m)
            C = model.face_to_world(face)
            R = _rot_small(rng, tilt_deg) @ base
            poses.append(CameraPose(name_fmt.format(k + 1), R, -R @ C, s))
            k += 1
    return poses


def gnss_centres(
    centres_world: np.ndarray, gnss: str | tuple[float, float] = "consumer", *, seed: int = 0
) -> np.ndarray:
    """Noisy GNSS-like camera centres (N, 3) from true centres (world, metres).

    ``gnss`` is a preset name (``consumer``, ``rtk``, ``none``) or a (horizontal rms,
    vertical rms) pair; half of each variance is a common per-flight bias.
    """
    if isinstance(gnss, str):
        try:
            sh, sv = GNSS_PRESETS[gnss]
        except KeyError:
            raise ValueError(f"gnss must be one of {sorted(GNSS_PRESETS)} or (h, v)") from None
    else:
        sh, sv = (float(x) for x in gnss)
    rng = np.random.default_rng([int(seed), 0x6255])
    C = np.asarray(centres_world, float)
    sig = np.array([sh / np.sqrt(2.0), sh / np.sqrt(2.0), sv])
    bias = rng.normal(0.0, 1.0, 3) * sig * np.sqrt(0.5)
    per = rng.normal(0.0, 1.0, C.shape) * sig * np.sqrt(0.5)
    return C + bias + per
