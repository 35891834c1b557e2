"""In-plane geometry of a discontinuity exposure: frame, trace length, area, persistence.

Frame: x = East, y = North, z = Up, metres. A plane has an upward unit normal n; its
in-plane axes are the down-dip unit vector e_dip and the strike unit vector e_strike
(right-hand rule: strike = dip direction - 90 deg).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from jointmap.arrays import sorted_unique

__all__ = [
    "plane_frame",
    "project_to_plane",
    "trace_length_m",
    "face_trace_length_m",
    "footprint_area_m2",
    "hull_area_m2",
    "trace_and_hull_area",
]


def plane_frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Down-dip and strike unit vectors of a plane.

    Parameters
    ----------
    normal : (3,) array_like
        Plane normal (either sign).

    Returns
    -------
    e_dip : (3,) ndarray
        In-plane unit vector of steepest descent (e_dip_z <= 0). For a horizontal plane
        it is North (0, 1, 0), i.e. dip direction 0.
    e_strike : (3,) ndarray
        e_strike = e_dip x n (right-hand rule, horizontal).
    """
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if n[2] < 0:
        n = -n
    h = np.hypot(n[0], n[1])
    if h < 1e-12:
        e_dip = np.array([0.0, 1.0, 0.0])
    else:
        # Horizontal azimuth of the normal = dip direction; descend along it.
        az = n[:2] / h
        e_dip = np.array([az[0] * n[2], az[1] * n[2], -h])
        e_dip /= np.linalg.norm(e_dip)
    e_strike = np.cross(e_dip, n)
    return e_dip, e_strike / np.linalg.norm(e_strike)


def project_to_plane(
    xyz_m: np.ndarray, normal: np.ndarray, origin_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """In-plane coordinates (u down-dip, v along strike) and signed residual w, metres.

    Returns
    -------
    uv : (N, 2) ndarray
    w : (N,) ndarray
        Signed distance along the upward normal.
    """
    e_dip, e_str = plane_frame(normal)
    n = np.cross(e_str, e_dip)
    q = np.asarray(xyz_m, dtype=np.float64) - np.asarray(origin_m, dtype=np.float64)
    return np.stack([q @ e_dip, q @ e_str], axis=1), q @ n


def _hull(uv: np.ndarray) -> ConvexHull | None:
    if len(uv) < 3:
        return None
    try:
        return ConvexHull(uv)
    except QhullError:
        return None


def trace_length_m(uv_m: np.ndarray) -> float:
    """Maximum extension of in-plane points: the largest pairwise distance.

    Parameters
    ----------
    uv_m : (N, 2) ndarray
        Points projected on the fitted plane, metres.

    Returns
    -------
    float
        Diameter of the point set (the diagonal for a rectangle); NaN if N < 2.

    Notes
    -----
    Liu et al. (2026), Table 2: "maximum extension length after projecting the point
    cloud onto the fitting plane". The diameter is attained between convex-hull vertices,
    so only those pairs are tested.
    """
    uv = np.asarray(uv_m, dtype=np.float64)
    if len(uv) < 2:
        return float("nan")
    return _diameter(uv, _hull(uv))


def trace_and_hull_area(uv_m: np.ndarray) -> tuple[float, float]:
    """(:func:`trace_length_m`, :func:`hull_area_m2`) of the same points from one hull."""
    uv = np.asarray(uv_m, dtype=np.float64)
    h = _hull(uv)
    trace = _diameter(uv, h) if len(uv) >= 2 else float("nan")
    return trace, float(h.volume) if h is not None else float("nan")


def _diameter(uv: np.ndarray, h: ConvexHull | None) -> float:
    """Largest distance between hull vertices (the two extreme u points without a hull)."""
    v = uv[h.vertices] if h is not None else uv[[np.argmin(uv[:, 0]), np.argmax(uv[:, 0])]]
    if len(v) > 3000:
        v = v[np.linspace(0, len(v) - 1, 3000).astype(int)]
    diff = v[:, None, :] - v[None, :, :]
    return float(np.sqrt((diff**2).sum(-1).max()))


def face_trace_length_m(
    xyz_m: np.ndarray, normal: np.ndarray, slope_normal: np.ndarray, *, min_angle_deg: float = 10
) -> float:
    """Length of the plane's trace on the slope face.

    Parameters
    ----------
    xyz_m : (N, 3) ndarray
        Points of the exposure.
    normal : (3,) ndarray
        Discontinuity normal.
    slope_normal : (3,) ndarray
        Mean slope-face normal.
    min_angle_deg : float
        Below this angle between the planes the trace is undefined (NaN).

    Returns
    -------
    float
        Extent (max - min) of the points along the intersection line direction
        t = n x n_slope, metres.
    """
    t = np.cross(np.asarray(normal, float), np.asarray(slope_normal, float))
    s = np.linalg.norm(t)
    if s < np.sin(np.radians(min_angle_deg)) or len(xyz_m) < 2:
        return float("nan")
    p = np.asarray(xyz_m, float) @ (t / s)
    return float(p.max() - p.min())


def hull_area_m2(uv_m: np.ndarray) -> float:
    """Area of the convex hull of in-plane points, m^2 (NaN when degenerate)."""
    h = _hull(np.asarray(uv_m, float))
    return float(h.volume) if h is not None else float("nan")


def footprint_area_m2(uv_m: np.ndarray, *, cell_m: float) -> float:
    """Exposed area: occupied cells of a square raster of the in-plane points.

    Parameters
    ----------
    uv_m : (N, 2) ndarray
    cell_m : float
        Raster cell edge, metres; about twice the point spacing, so that an exposure
        has no empty cells inside while holes larger than a cell are not counted.

    Returns
    -------
    float
        n_occupied * cell_m^2, corrected for the half cell lost along the boundary
        (+ perimeter_cells * cell_m^2 / 2 is not added: cells at the edge are counted
        whole, which compensates the boundary strip the samples miss).
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    uv = np.asarray(uv_m, dtype=np.float64)
    if len(uv) == 0:
        return 0.0
    ij = np.floor((uv - uv.min(axis=0)) / cell_m).astype(np.int64)
    n_v = int(ij[:, 1].max()) + 1
    key = ij[:, 0] * n_v + ij[:, 1]
    if (int(ij[:, 0].max()) + 1) * n_v <= 4 * len(uv) + 1_000_000:
        occupied = np.zeros(int(key.max()) + 1, bool)  # a raster: no sort
        occupied[key] = True
        return float(np.count_nonzero(occupied) * cell_m**2)
    return float(len(sorted_unique(key)) * cell_m**2)
