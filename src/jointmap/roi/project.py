"""Camera projection and visibility of cloud points (pinhole, COLMAP conventions).

World frame: the cloud's CRS (x = E, y = N, z = Up, metres). A camera maps world points
``X`` to camera coordinates ``Xc = R X + t`` (cam_from_world), then to pixels
``u = fx x' + cx``, ``v = fy y' + cy`` with ``x' = x/z``, ``y' = y/z`` after optional radial
distortion ``x' *= 1 + k1 r^2 + k2 r^4`` (COLMAP SIMPLE_RADIAL / RADIAL). Pixel centres are
at +0.5 (the top-left pixel covers [0, 1) x [0, 1)).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

logger = logging.getLogger(__name__)

__all__ = ["BlockGrid", "Camera", "quat2rotmat", "project_points", "visible_mask"]

#: Frustum culling: the cloud's bounding box is cut into at most this many blocks per axis;
#: blocks are tested against the image frustum widened by ``CULL_MARGIN_PX`` pixels.
CULL_BLOCKS_PER_AXIS = 64
CULL_MARGIN_PX = 2.0


def quat2rotmat(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion (Hamilton convention, as COLMAP)."""
    q = np.array([qw, qx, qy, qz], dtype=np.float64)
    n = np.linalg.norm(q)
    if not n > 0:
        raise ValueError(f"quaternion must be non-zero, got {q}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class Camera:
    """A registered camera in the world frame.

    Attributes
    ----------
    rotation : (3, 3) ndarray
        R of cam_from_world.
    translation : (3,) ndarray
        t of cam_from_world (metres); the centre is ``-R.T @ t``.
    fx, fy, cx, cy : float
        Intrinsics in pixels.
    width, height : int
        Image size in pixels.
    k1, k2 : float
        Radial distortion coefficients (0 for a pinhole).
    """

    rotation: np.ndarray
    translation: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    k1: float = 0.0
    k2: float = 0.0

    @property
    def centre(self) -> np.ndarray:
        return -self.rotation.T @ self.translation

    @classmethod
    def from_quaternion(cls, qwxyz, txyz, **intrinsics) -> Camera:
        return cls(
            rotation=quat2rotmat(*qwxyz),
            translation=np.asarray(txyz, dtype=np.float64),
            **intrinsics,
        )


def project_points(camera: Camera, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into the image.

    Parameters
    ----------
    camera : Camera
    xyz : (N, 3) float64 ndarray
        World coordinates (may be UTM-sized: the camera centre is subtracted first, so no
        precision is lost).

    Returns
    -------
    uv : (N, 2) float64 ndarray
        Pixel coordinates (NaN behind the camera).
    depth : (N,) float64 ndarray
        z in the camera frame, metres (<= 0 behind the camera).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    return project_rows(camera, xyz, None)


def project_rows(
    camera: Camera, xyz: np.ndarray, rows: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_points` of the points ``rows`` of ``xyz`` (all where None), without
    gathering them first: camera coordinates ``R (X - C)``, the perspective division, the
    radial distortion (points beyond its fold count as behind the camera) and the pixel
    coordinates, point by point (so a point's result does not depend on which other points
    are projected with it)."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    rows = np.arange(len(xyz)) if rows is None else np.ascontiguousarray(rows, np.int64)
    fold = _fold_r2(camera.k1, camera.k2) if (camera.k1 or camera.k2) else None
    return _project(
        xyz,
        rows,
        np.ascontiguousarray(camera.rotation, np.float64),
        np.ascontiguousarray(camera.centre, np.float64),
        np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.k1, camera.k2]),
        bool(camera.k1 or camera.k2),
        np.inf if fold is None else float(fold),
    )


def _camera_coords(camera: Camera, xyz: np.ndarray) -> tuple[np.ndarray, ...]:
    """Camera coordinates ``R (X - C)`` (x, y, z arrays), element by element."""
    c = camera.centre
    R = camera.rotation
    d0, d1, d2 = xyz[:, 0] - c[0], xyz[:, 1] - c[1], xyz[:, 2] - c[2]
    return tuple(R[i, 0] * d0 + R[i, 1] * d1 + R[i, 2] * d2 for i in range(3))


@njit(cache=True, error_model="numpy")
def _project(xyz, rows, R, c, intr, distort, fold):
    fx, fy, cx, cy, k1, k2 = intr[0], intr[1], intr[2], intr[3], intr[4], intr[5]
    n = len(rows)
    uv = np.empty((n, 2))
    depth = np.empty(n)
    for r in range(n):
        i = rows[r]
        d0, d1, d2 = xyz[i, 0] - c[0], xyz[i, 1] - c[1], xyz[i, 2] - c[2]
        p0 = R[0, 0] * d0 + R[0, 1] * d1 + R[0, 2] * d2
        p1 = R[1, 0] * d0 + R[1, 1] * d1 + R[1, 2] * d2
        z = R[2, 0] * d0 + R[2, 1] * d1 + R[2, 2] * d2
        depth[r] = z
        x = p0 / z
        y = p1 / z
        behind = z <= 0
        if distort:
            r2 = x * x + y * y
            f = 1.0 + k1 * r2 + k2 * r2 * r2
            x, y = x * f, y * f
            behind = behind or r2 > fold  # beyond the fold points map back into view
        if behind:
            uv[r, 0] = np.nan
            uv[r, 1] = np.nan
        else:
            uv[r, 0] = fx * x + cx
            uv[r, 1] = fy * y + cy
    return uv, depth


def _fold_r2(k1: float, k2: float) -> float | None:
    """Squared undistorted radius where ``r (1 + k1 r^2 + k2 r^4)`` stops increasing (None
    when it increases for every r: no fold)."""
    # d/dr = 1 + 3 k1 r^2 + 5 k2 r^4 = 0, in s = r^2
    roots = np.roots([5.0 * k2, 3.0 * k1, 1.0]) if k2 else np.array([-1.0 / (3.0 * k1)])
    roots = np.real(roots[np.isreal(roots)])
    roots = roots[roots > 0]
    return float(roots.min()) if len(roots) else None


def _undistorted_bounds(camera: Camera, margin_px: float):
    """(x0, x1, y0, y1): normalised undistorted bounds that contain every point projecting
    into the image widened by ``margin_px`` (None where the distortion cannot be inverted
    over the whole image)."""
    m = margin_px
    xs = (np.array([-m, camera.width + m]) - camera.cx) / camera.fx
    ys = (np.array([-m, camera.height + m]) - camera.cy) / camera.fy
    if not (camera.k1 or camera.k2):
        return xs[0], xs[1], ys[0], ys[1]
    # the image border, undistorted (radial map: direction kept, radius inverted); the
    # preimage of the image is the region inside the border's preimage
    t = np.linspace(0.0, 1.0, 513)
    bx = np.concatenate([xs[0] + t * (xs[1] - xs[0]), np.full_like(t, xs[1]),
                         xs[1] - t * (xs[1] - xs[0]), np.full_like(t, xs[0])])  # fmt: skip
    by = np.concatenate([np.full_like(t, ys[0]), ys[0] + t * (ys[1] - ys[0]),
                         np.full_like(t, ys[1]), ys[1] - t * (ys[1] - ys[0])])  # fmt: skip
    rd = np.hypot(bx, by)
    fold = _fold_r2(camera.k1, camera.k2)
    rmax = np.sqrt(fold) if fold is not None else np.inf

    def g(r):
        return r * (1.0 + camera.k1 * r * r + camera.k2 * r**4)

    if fold is not None and rd.max() >= g(rmax):
        return None  # part of the image has no preimage before the fold
    lo = np.zeros_like(rd)
    hi = np.full_like(rd, min(rmax, 10.0 * max(rd.max(), 1.0)))
    while np.isinf(rmax) and (g(hi) < rd).any():
        hi *= 2.0
    for _ in range(60):  # bisection on the monotone branch
        mid = 0.5 * (lo + hi)
        below = g(mid) < rd
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(rd > 0, hi / rd, 1.0)
    ux, uy = bx * s, by * s
    pad_x = 0.01 * (ux.max() - ux.min())
    pad_y = 0.01 * (uy.max() - uy.min())
    return ux.min() - pad_x, ux.max() + pad_x, uy.min() - pad_y, uy.max() + pad_y


class BlockGrid:
    """The cloud cut into axis-aligned blocks, for frustum culling before projection.

    A block is dropped for a camera when all eight corners of its (slightly widened) box
    lie outside one plane of the camera's view frustum (widened by ``CULL_MARGIN_PX``):
    the box is convex, so then none of its points can project into the image, and
    :meth:`candidates` keeps every point that :func:`project_points` could put there.
    """

    def __init__(self, xyz: np.ndarray, blocks_per_axis: int = CULL_BLOCKS_PER_AXIS):
        xyz = np.asarray(xyz, dtype=np.float64)
        self.n = len(xyz)
        if self.n == 0:
            xyz = np.zeros((1, 3))
        # the lattice spans the bulk of the cloud (0.1-99.9 % per axis, from a regular
        # sample) so that a few far outliers do not make the blocks huge; the outer blocks
        # reach out to the extreme points
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        sample = xyz[:: max(1, len(xyz) // 200_000)]
        qlo, qhi = np.percentile(sample, [0.1, 99.9], axis=0)
        qlo, qhi = np.maximum(qlo, lo), np.minimum(np.maximum(qhi, qlo), hi)
        size = max(float((qhi - qlo).max()) / blocks_per_axis, 1e-6)
        self.shape = np.maximum(np.ceil((qhi - qlo) / size).astype(np.int64), 1)
        ijk = np.empty((len(xyz), 3), np.int64)
        for a in range(3):
            ijk[:, a] = np.clip(np.floor((xyz[:, a] - qlo[a]) / size), 0, self.shape[a] - 1)
        self.key = (ijk[:, 0] * self.shape[1] + ijk[:, 1]) * self.shape[2] + ijk[:, 2]
        occ = np.flatnonzero(np.bincount(self.key, minlength=int(np.prod(self.shape))))
        i, rem = np.divmod(occ, self.shape[1] * self.shape[2])
        j, k = np.divmod(rem, self.shape[2])
        idx = np.stack([i, j, k], 1)
        pad = 1e-6 * size + 1e-9 * float(np.abs(lo).max())  # rounding of the block index
        b0 = np.where(idx == 0, lo, qlo + idx * size) - pad
        b1 = np.where(idx == self.shape - 1, hi, qlo + (idx + 1) * size) + pad
        self.occupied = occ
        # (B, 8, 3) corners of the occupied blocks
        corner = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
        self.corners = b0[:, None, :] + corner[None, :, :] * (b1 - b0)[:, None, :]

    def candidates(self, camera: Camera, margin_px: float = CULL_MARGIN_PX) -> np.ndarray:
        """Ascending indices of the points that may project into the camera's image."""
        if self.n == 0:
            return np.zeros(0, np.int64)
        x, y, z = (a.reshape(-1, 8) for a in _camera_coords(camera, self.corners.reshape(-1, 3)))
        keep = (z > 0).any(axis=1)
        b = _undistorted_bounds(camera, margin_px)
        if b is not None:
            x0, x1, y0, y1 = b
            for plane in (x - x0 * z, x1 * z - x, y - y0 * z, y1 * z - y):
                keep &= (plane >= 0).any(axis=1)
        mask = np.zeros(int(np.prod(self.shape)), bool)
        mask[self.occupied[keep]] = True
        return np.flatnonzero(mask[self.key])


@njit(cache=True, error_model="numpy")
def _zbuffer(uv, idx, d, cell, ncol):
    """Cell of each point ``idx`` (row-major cells of ``cell`` px) and the nearest depth
    per cell."""
    key = np.empty(len(idx), np.int64)
    for r in range(len(idx)):
        i = idx[r]
        key[r] = np.int64(uv[i, 1] // cell) * ncol + np.int64(uv[i, 0] // cell)
    zmin = np.full(key.max() + 1, np.inf)
    for r in range(len(idx)):
        if d[r] < zmin[key[r]]:
            zmin[key[r]] = d[r]
    return key, zmin


def visible_mask(
    camera: Camera,
    xyz: np.ndarray | None,
    *,
    spacing_m: float,
    uv: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    depth_tolerance_spacings: float = 4.0,
    depth_tolerance_rel: float = 0.01,
) -> np.ndarray:
    """Points of the cloud seen by the camera (z-buffer on an adaptive pixel grid).

    ``xyz`` is projected here unless its projection ``uv``, ``depth`` is given (then
    ``xyz`` may be None, as :func:`project_rows` of a subset gives it).

    The image is divided into cells about twice the projected point spacing
    (``f * spacing / depth``, median over the points in view), so the splatted surface has
    no holes through which hidden points would show. A point is visible if it projects
    inside the image and its depth is within ``max(tol_s * spacing, tol_rel * depth)`` of
    the nearest depth in its cell.

    Returns
    -------
    (N,) bool ndarray
    """
    if uv is None or depth is None:
        uv, depth = project_points(camera, xyz)
    inside = (
        (depth > 0)
        & (uv[:, 0] >= 0)
        & (uv[:, 0] < camera.width)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] < camera.height)
    )
    vis = np.zeros(len(depth), dtype=bool)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return vis
    d = depth[idx]
    px_spacing = camera.fx * spacing_m / np.median(d)
    cell = max(1.0, 2.0 * px_spacing)
    ncol = int(np.ceil(camera.width / cell))
    key, zmin = _zbuffer(uv, idx, d, cell, ncol)
    tol = np.maximum(depth_tolerance_spacings * spacing_m, depth_tolerance_rel * d)
    vis[idx] = d <= zmin[key] + tol
    logger.debug(
        "visibility: %d in view, %d visible (cell %.1f px)", len(idx), int(vis.sum()), cell
    )
    return vis
