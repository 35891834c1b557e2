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

logger = logging.getLogger(__name__)

__all__ = ["Camera", "quat2rotmat", "project_points", "visible_mask"]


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
    c = camera.centre
    pc = (xyz - c) @ camera.rotation.T  # R (X - C) = R X + t
    depth = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = pc[:, 0] / depth
        y = pc[:, 1] / depth
    if camera.k1 or camera.k2:
        r2 = x * x + y * y
        f = 1.0 + camera.k1 * r2 + camera.k2 * r2 * r2
        x, y = x * f, y * f
    uv = np.column_stack([camera.fx * x + camera.cx, camera.fy * y + camera.cy])
    uv[depth <= 0] = np.nan
    return uv, depth


def visible_mask(
    camera: Camera,
    xyz: np.ndarray,
    *,
    spacing_m: float,
    uv: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    depth_tolerance_spacings: float = 4.0,
    depth_tolerance_rel: float = 0.01,
) -> np.ndarray:
    """Points of the cloud seen by the camera (z-buffer on an adaptive pixel grid).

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
    key = (uv[idx, 1] // cell).astype(np.int64) * ncol + (uv[idx, 0] // cell).astype(np.int64)
    zmin = np.full(int(key.max()) + 1, np.inf)
    np.minimum.at(zmin, key, d)
    tol = np.maximum(depth_tolerance_spacings * spacing_m, depth_tolerance_rel * d)
    vis[idx] = d <= zmin[key] + tol
    logger.debug(
        "visibility: %d in view, %d visible (cell %.1f px)", len(idx), int(vis.sum()), cell
    )
    return vis
