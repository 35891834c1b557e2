"""Segmentation of large clouds in tiles with overlap (same method, bounded memory).

Frame: the cloud's projected CRS, x = East, y = North, z = Up, metres (DESIGN.md).

The cloud is split on a square grid in plan (x / y). Each tile's *core* is one grid cell;
its *extended* region adds ``overlap_m`` on every side. Every tile is segmented by
:func:`jointmap.segment.pipeline.segment_cloud` on its extended points (so normals, exposures
and planes near a core border see their neighbours across it), with the spacing and the
working voxel of the whole cloud (:func:`working_voxel_m`: the voxel the untiled run would
pick, so every tile works at the untiled resolution and neighbourhood size). Then:

1. each point takes the plane of the tile whose core contains it (tiles whose core holds
   fewer than max(``min_points``, 1 % of the fullest core) points, e.g. stray far returns,
   are not segmented: their points take the plane a neighbouring tile gave them in its
   overlap);
2. planes of neighbouring tiles are merged where they are one surface: among the points of
   tile A's overlap that tile B owns, the plane a that A gave them and the plane b that B
   gave them share at least ``SHARE_MIN`` of the smaller of a's and b's counts there
   (``SHARED_MIN_POINTS`` at least), their normals differ by at most ``merge_angle_deg``,
   and each plane pairs with at most one plane of that neighbour, the one sharing most
   points (:func:`border_merge_pairs`, evaluated as soon as both tiles are done);
3. on the merged planes, over the whole cloud: least-squares planes, fragments under
   ``min_plane_points`` and the scanned ground dropped (cloud-wide elevation band, as in the
   untiled run), sets from the poles of all planes
   (:func:`jointmap.segment.pipeline.plane_level_sets`, so set ids are global), per-plane and
   per-set parameters.

Memory: one tile's neighbour graph and working arrays exist at a time. Cloud-wide arrays are
the input coordinates, the per-point result (``plane_id`` int32, ``set_id`` int16,
``roi_id`` int32, ``normals`` float32) and the owning tile (uint16); the overlap labels of a
finished tile are kept only until its neighbour is done (tiles run along the grid's long
axis), and every cloud-wide step after the tiles streams in chunks of ``CHUNK`` rows.
"""

from __future__ import annotations

import dataclasses
import logging
import resource
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from jointmap.arrays import sorted_unique
from jointmap.params.orientation import orient_upward
from jointmap.segment.normals import median_spacing_m
from jointmap.segment.pipeline import (
    PLANE_COLUMNS,
    SET_COLUMNS,
    SegmentConfig,
    SegmentResult,
    _empty_frame,
    _plane_table,
    _UnionFind,
    roi_union,
    segment_cloud,
    set_table,
    sets_in_plane_order,
)

__all__ = [
    "TileGrid",
    "auto_tile_size_m",
    "auto_overlap_m",
    "make_grid",
    "border_merge_pairs",
    "working_voxel_m",
    "segment_tiled",
]

logger = logging.getLogger(__name__)

SHARE_MIN = 0.5
SHARED_MIN_POINTS = 10
CHUNK = 2_000_000  # rows per chunk of the cloud-wide steps


@dataclass(frozen=True)
class TileGrid:
    """Square tiles in plan.

    Attributes
    ----------
    x0, y0 : float
        South-west corner of tile (0, 0), world metres.
    size_m : float
        Tile edge (core), metres.
    nx, ny : int
        Tiles along x (East) and y (North).
    overlap_m : float
        Margin added to each core on every side (extended region).
    """

    x0: float
    y0: float
    size_m: float
    nx: int
    ny: int
    overlap_m: float

    @property
    def n_tiles(self) -> int:
        return self.nx * self.ny

    def tile_of(self, xy: np.ndarray, chunk: int = 2_000_000, dtype=np.int32) -> np.ndarray:
        """(N,) tile index (ix + nx * iy) of the core holding each point, as ``dtype``
        (computed in chunks, so the temporaries stay small for large clouds)."""
        if self.n_tiles - 1 > np.iinfo(dtype).max:
            raise ValueError(f"{self.n_tiles} tiles do not fit dtype {np.dtype(dtype)}")
        out = np.empty(len(xy), dtype)
        for a in range(0, len(xy), chunk):
            q = xy[a : a + chunk]
            ix = np.clip((q[:, 0] - self.x0) // self.size_m, 0, self.nx - 1).astype(np.int64)
            iy = np.clip((q[:, 1] - self.y0) // self.size_m, 0, self.ny - 1).astype(np.int64)
            out[a : a + chunk] = ix + self.nx * iy
        return out

    def extended_rows(self, xy: np.ndarray, t: int, chunk: int = 2_000_000) -> np.ndarray:
        """Sorted row indices (int64) of the points in tile ``t``'s extended region
        (:meth:`extended_mask`, evaluated in chunks: no cloud-sized temporary)."""
        parts = [
            np.flatnonzero(self.extended_mask(xy[a : a + chunk], t)) + a
            for a in range(0, len(xy), chunk)
        ]
        return np.concatenate(parts) if parts else np.zeros(0, np.int64)

    def extended_mask(self, xy: np.ndarray, t: int) -> np.ndarray:
        """(N,) bool: points in tile ``t``'s core or overlap margin."""
        ix, iy = t % self.nx, t // self.nx
        lo_x = self.x0 + ix * self.size_m - self.overlap_m
        lo_y = self.y0 + iy * self.size_m - self.overlap_m
        hi_x = lo_x + self.size_m + 2 * self.overlap_m
        hi_y = lo_y + self.size_m + 2 * self.overlap_m
        # outer tiles reach to infinity so clipped points (on the far edge) stay inside
        m = np.ones(len(xy), bool)
        if ix > 0:
            m &= xy[:, 0] >= lo_x
        if ix < self.nx - 1:
            m &= xy[:, 0] < hi_x
        if iy > 0:
            m &= xy[:, 1] >= lo_y
        if iy < self.ny - 1:
            m &= xy[:, 1] < hi_y
        return m


def _occupied_area_m2(xy: np.ndarray, n_cells: int = 256) -> tuple[float, np.ndarray, np.ndarray]:
    # the raster spans the 0.1-99.9 percentile box: far stray returns (long ground rays)
    # would otherwise coarsen it; each stray point outside counts as one cell
    lo, hi = np.percentile(xy, [0.1, 99.9], axis=0)
    ext = np.maximum(hi - lo, 1e-9)
    cell = float(max(ext) / n_cells)
    ij = ((np.clip(xy, lo - cell, hi + cell) - lo) // cell).astype(np.int64) + 1
    nxc = int(ij[:, 0].max()) + 1
    occ = sorted_unique(ij[:, 0] + nxc * ij[:, 1]).size
    return occ * cell * cell, lo, hi


def auto_tile_size_m(xy: np.ndarray, target_points: int) -> float:
    """Tile edge (m) so that a tile core holds about ``target_points`` points.

    From the occupied plan area (a 256-cell raster of the x / y extent, so a steep face that
    is a thin strip in plan is not counted as its bounding box; stray far points are
    clipped to the raster's border cells), then shrunk until the fullest core of the
    cloud's grid (:func:`make_grid`) holds at most 1.25 x ``target_points`` (estimated on
    a subsample of at most about 2 M points).
    """
    xy = np.asarray(xy, float)
    if len(xy) <= target_points:
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        return float(max(hi - lo) * 1.001 + 1e-6)
    sub = xy[:: max(1, len(xy) // 2_000_000)]
    area, _, _ = _occupied_area_m2(sub)
    size = float(np.sqrt(area * target_points / len(xy)))
    scale = len(xy) / len(sub)
    extent = (xy.min(axis=0), xy.max(axis=0))  # the grid of the whole cloud, not of `sub`
    for _ in range(30):
        g = make_grid(sub, size, 0.0, extent=extent)
        full = np.bincount(g.tile_of(sub), minlength=g.n_tiles).max() * scale
        if full <= 1.25 * target_points:
            break
        size *= 0.9
    return size


def auto_overlap_m(tile_size_m: float, spacing_m: float, cfg: SegmentConfig) -> float:
    """Overlap margin: 10 PCA neighbourhood radii, and at least 5 % of the tile edge (a
    joint exposure that crosses a border is seen whole, or over a wide strip, by both)."""
    return float(max(10.0 * cfg.normal_radius_spacings * spacing_m, 0.05 * tile_size_m))


def make_grid(xy: np.ndarray, tile_size_m: float, overlap_m: float, *, extent=None) -> TileGrid:
    """Grid of square tiles of edge ``tile_size_m`` covering the x / y extent of ``xy``
    (or ``extent`` = (lo, hi), each (2,)), centred on it."""
    if not tile_size_m > 0:
        raise ValueError(f"tile_size_m must be > 0, got {tile_size_m}")
    if overlap_m < 0:
        raise ValueError(f"overlap_m must be >= 0, got {overlap_m}")
    lo, hi = (xy.min(axis=0), xy.max(axis=0)) if extent is None else extent
    nx = max(1, int(np.ceil((hi[0] - lo[0]) / tile_size_m)))
    ny = max(1, int(np.ceil((hi[1] - lo[1]) / tile_size_m)))
    if nx * ny > 2**31 - 1:
        raise ValueError(
            f"{nx} x {ny} tiles of {tile_size_m} m: too many (extent {hi - lo} m); "
            "use a larger tile_size_m"
        )
    # centre the grid on the extent
    x0 = float(lo[0] - (nx * tile_size_m - (hi[0] - lo[0])) / 2)
    y0 = float(lo[1] - (ny * tile_size_m - (hi[1] - lo[1])) / 2)
    return TileGrid(x0, y0, float(tile_size_m), nx, ny, float(overlap_m))


def border_merge_pairs(
    tile_label: np.ndarray,
    owner_label: np.ndarray,
    owner_tile: np.ndarray,
    normals: np.ndarray,
    *,
    max_angle_deg: float,
    share_min: float = SHARE_MIN,
    shared_min_points: int = SHARED_MIN_POINTS,
    one_to_one: bool = True,
) -> np.ndarray:
    """Pairs of global plane ids that are one surface across a tile border.

    Parameters
    ----------
    tile_label : (M,) int ndarray
        Global plane id that tile A gave to the points of its overlap margin (owned by other
        tiles), -1 none.
    owner_label : (M,) int ndarray
        Global plane id the owning tile gave to the same points, -1 none.
    owner_tile : (M,) int ndarray
        Owning tile of each point.
    normals : (P, 3) ndarray
        Unit normal of every global plane id.
    max_angle_deg : float
    one_to_one : bool
        Keep at most one pair per plane (greedily, most shared points first), so a plane
        that one tile saw as one surface cannot chain two distinct planes of the other
        tile (e.g. two facets of one set a few degrees apart) into one. Call once per pair
        of tiles (the tiled run does).

    Returns
    -------
    (K, 2) int64 ndarray
        Pairs (a, b) to merge: ``shared(a, b) >= share_min x min(n_a, n_b)`` and at least
        ``shared_min_points``, where n_a is a's point count among these points owned by b's
        tile and n_b is b's count among all the points given, and the normals within
        ``max_angle_deg``.
    """
    a = np.asarray(tile_label, np.int64)
    b = np.asarray(owner_label, np.int64)
    ot = np.asarray(owner_tile, np.int64)
    both = (a >= 0) & (b >= 0)
    if not both.any():
        return np.zeros((0, 2), np.int64)
    nt = int(ot.max()) + 1
    # n_a per (a, owner tile)
    sa = a >= 0
    ka, ca = np.unique(a[sa] * nt + ot[sa], return_counts=True)
    sb = b >= 0
    kb, cb = np.unique(b[sb], return_counts=True)
    P = int(max(a.max(), b.max())) + 1
    kab, cab = np.unique(a[both] * P + b[both], return_counts=True)
    pa, pb = kab // P, kab % P
    # tile of b: the owner tile of any point labelled b (one tile owns b)
    tile_b = np.zeros(P, np.int64)
    tile_b[b[sb]] = ot[sb]
    na = ca[np.searchsorted(ka, pa * nt + tile_b[pb])]
    nb = cb[np.searchsorted(kb, pb)]
    ok = (cab >= share_min * np.minimum(na, nb)) & (cab >= shared_min_points)
    cosang = np.abs(np.einsum("ij,ij->i", normals[pa], normals[pb]))
    ok &= cosang >= np.cos(np.radians(max_angle_deg))
    pa, pb, cab = pa[ok], pb[ok], cab[ok]
    if one_to_one and len(pa):
        # each plane pairs with at most one plane across this border, the one sharing most
        order = np.lexsort((pb, pa, -cab))
        used_a, used_b, keep = set(), set(), []
        for i in order:
            if int(pa[i]) in used_a or int(pb[i]) in used_b:
                continue
            used_a.add(int(pa[i]))
            used_b.add(int(pb[i]))
            keep.append(i)
        keep = np.sort(np.array(keep, np.int64))
        pa, pb = pa[keep], pb[keep]
    return np.stack([pa, pb], axis=1)


def _peak_rss_mb() -> float:
    """Peak resident size of this process so far (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _chunks(n: int, chunk: int = CHUNK):
    for a in range(0, n, chunk):
        yield a, min(a + chunk, n)


def _finite_rows(xyz: np.ndarray) -> np.ndarray:
    """(N,) bool: rows with three finite coordinates (chunked, no (N, 3) temporary)."""
    out = np.empty(len(xyz), bool)
    for a, b in _chunks(len(xyz)):
        out[a:b] = np.isfinite(xyz[a:b]).all(axis=1)
    return out


def _extent(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for a, b in _chunks(len(p)):
        lo = np.minimum(lo, p[a:b].min(axis=0))
        hi = np.maximum(hi, p[a:b].max(axis=0))
    return lo, hi


def working_voxel_m(
    p: np.ndarray,
    owner: np.ndarray,
    tiles: Sequence[int],
    spacing_m: float,
    cfg: SegmentConfig,
) -> tuple[float, int, int]:
    """The working voxel :func:`segment_cloud` would pick for the whole cloud ``p``.

    The same rule as the untiled run (start at ``voxel_spacings`` x spacing, grow by
    1.05 sqrt(M / ``max_working_points``) until the M occupied voxels are at most
    ``max_working_points``, at most 6 rounds), with M counted group by group on one voxel
    grid anchored at the cloud's minimum: the core of each tile in ``tiles`` (the dense
    ones), and all other points together (sparse tiles: stray returns). Memory is bounded by
    one core; a voxel cut by a core border counts once per core (a small overcount).

    Parameters
    ----------
    p : (N, 3) float64 ndarray
    owner : (N,) int ndarray
        Owning tile of each point.
    tiles : sequence of int
        Tiles counted one by one.
    spacing_m : float
    cfg : SegmentConfig

    Returns
    -------
    voxel_m : float
    n_working : int
        Occupied voxels (working points of the whole cloud) at ``voxel_m``.
    n_working_first : int
        Occupied voxels at the unenlarged voxel (``voxel_spacings`` x spacing): the
        cloud's points per working point there size the smallest exposure of every tile
        (``segment_cloud(points_per_voxel=...)``).
    """
    lo, hi = _extent(p)
    tiles = [int(t) for t in tiles]
    listed = np.zeros(int(owner.max()) + 1 if len(owner) else 1, bool)
    listed[tiles] = True

    def groups():
        for t in tiles:
            yield np.flatnonzero(owner == t)
        yield np.concatenate(
            [np.flatnonzero(~listed[owner[a:b]]) + a for a, b in _chunks(len(owner))]
            or [np.zeros(0, np.int64)]
        )

    voxel = cfg.voxel_spacings * spacing_m
    n_w = n_first = 0
    for it in range(6):
        dims = np.floor((hi - lo) / voxel).astype(np.int64) + 1
        n_w = 0
        for rows in groups():
            if not len(rows):
                continue
            ijk = np.floor((p[rows] - lo) / voxel).astype(np.int64)
            n_w += sorted_unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]).size
            del ijk
        if it == 0:
            n_first = n_w
        if n_w <= cfg.max_working_points:
            break
        voxel *= 1.05 * np.sqrt(n_w / cfg.max_working_points)
    return float(voxel), int(n_w), int(n_first)


def _moments(p, lab, n_labels: int, origin: np.ndarray):
    """:func:`jointmap.segment.planes.moments_fit` of the labelled rows of ``p`` (label
    ``lab`` >= 0; coordinates minus ``origin``), streamed in chunks of rows (two passes:
    centroids, then centred second moments); no cloud-sized temporary."""
    cnt = np.zeros(n_labels)
    s1 = np.zeros((n_labels, 3))
    for a, b in _chunks(len(lab)):
        lb = lab[a:b]
        m = lb >= 0
        lb = lb[m]
        q = p[a:b][m] - origin
        cnt += np.bincount(lb, minlength=n_labels)
        for k in range(3):
            s1[:, k] += np.bincount(lb, q[:, k], n_labels)
    safe = np.maximum(cnt, 1)
    cen = s1 / safe[:, None]
    cov = np.zeros((n_labels, 3, 3))
    for a, b in _chunks(len(lab)):
        lb = lab[a:b]
        m = lb >= 0
        lb = lb[m]
        q = p[a:b][m] - origin - cen[lb]
        for i in range(3):
            for j in range(i, 3):
                cov[:, i, j] += np.bincount(lb, q[:, i] * q[:, j], n_labels)
    cov /= safe[:, None, None]
    iu = np.triu_indices(3, 1)
    cov[:, iu[1], iu[0]] = cov[:, iu[0], iu[1]]
    w, vec = np.linalg.eigh(cov)
    nrm = orient_upward(vec[:, :, 0])
    bad = (cnt < 3) | ~(w[:, 1] > 1e-12 * np.maximum(w[:, 2], 1e-300))
    nrm[bad] = np.nan
    d = -np.sum(nrm * cen, axis=1)
    rms = np.sqrt(np.clip(w[:, 0], 0, None))
    rms[bad] = np.nan
    return nrm, d, cen, rms, cnt


def _relabel(lab: np.ndarray, new_id: np.ndarray) -> None:
    """In place, chunk by chunk: ``lab = new_id[lab]`` where ``lab`` >= 0."""
    for a, b in _chunks(len(lab)):
        v = lab[a:b]
        m = v >= 0
        v[m] = new_id[v[m]]


def _points_by_plane(p, lab, roi_rows, origin, cntp, budget: int):
    """(q, roi) of plane 0, 1, ... in turn: q the plane's points minus ``origin`` in input
    order, roi their ROI ids (``roi_rows(rows)``). Planes are gathered in batches of at most
    ``budget`` points (a larger plane alone) by one chunked scan of ``lab`` per batch, so
    no cloud-sized index or sort exists."""
    n_pl = len(cntp)
    cum = np.cumsum(cntp)
    i0 = 0
    while i0 < n_pl:
        base = cum[i0 - 1] if i0 else 0
        i1 = max(i0 + 1, int(np.searchsorted(cum, base + budget, side="right")))
        rows, labs = [], []
        for a, b in _chunks(len(lab)):
            v = lab[a:b]
            r = np.flatnonzero((v >= i0) & (v < i1))
            rows.append(r + a)
            labs.append(v[r])
        rows, labs = np.concatenate(rows), np.concatenate(labs)
        o = np.argsort(labs, kind="stable")
        rows, labs = rows[o], labs[o]
        ids = np.arange(i0, i1)
        starts = np.searchsorted(labs, ids)
        ends = np.searchsorted(labs, ids, side="right")
        del o, labs
        for s, e in zip(starts, ends, strict=True):
            r = rows[s:e]
            yield p[r] - origin, roi_rows(r)
        del rows
        i0 = i1


def _tile_order(grid: TileGrid, tiles: np.ndarray) -> list[int]:
    """Tiles along the grid's long axis, the short axis inner: a border strip waits for
    its second tile at most about one short-axis column (pending overlap stays bounded)."""
    ix, iy = tiles % grid.nx, tiles // grid.nx
    key = np.lexsort((iy, ix)) if grid.nx >= grid.ny else np.lexsort((ix, iy))
    return [int(t) for t in tiles[key]]


def segment_tiled(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    config: SegmentConfig | None = None,
    spacing_m: float | None = None,
    tile_size_m: float | None = None,
    overlap_m: float | None = None,
    voxel_m: float | None = None,
) -> SegmentResult:
    """Segment a large cloud tile by tile; same outputs as
    :func:`jointmap.segment.pipeline.segment_cloud` (see the module docstring).

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
        World coordinates (non-finite rows ignored, label -1).
    rois : sequence of index arrays, optional
        ROI-guided mode: only the union is segmented; each plane gets the ROI holding most of
        its points.
    config : SegmentConfig, optional
        ``tile_size_m`` / ``tile_overlap_m`` / ``tile_points`` are used unless the keyword
        arguments below are given.
    spacing_m : float, optional
        Median point spacing (estimated on the three fullest tile cores when None).
    tile_size_m, overlap_m : float, optional
        Tile edge and overlap margin, metres; None: from the config, else automatic
        (:func:`auto_tile_size_m`, :func:`auto_overlap_m`).
    voxel_m : float, optional
        Working voxel of every tile; None: the one the untiled run would use on the whole
        cloud (:func:`working_voxel_m`), so every tile works at the untiled resolution.

    Notes
    -----
    Memory: besides one tile's working arrays, the cloud-wide arrays are the input
    coordinates, the result (``plane_id`` int32, ``set_id`` int16, ``roi_id`` int32,
    ``normals`` float32: 22 bytes per point), the owning tile of each point (uint16 up to
    65 535 tiles) and, in ROI mode or with non-finite rows, the segmented rows and their
    coordinates. Every cloud-wide step after the tiles streams in chunks of ``CHUNK`` rows.
    """
    cfg = config or SegmentConfig()
    t0 = time.perf_counter()
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    if voxel_m is not None and not voxel_m > 0:
        raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
    xyz = xyz.astype(np.float64, copy=False)
    n_all = len(xyz)
    active, roi_all, empty_rois = roi_union(rois, n_all)
    finite = _finite_rows(xyz)
    n_bad = n_all - int(np.count_nonzero(finite))
    active &= finite
    del finite
    n_act = int(np.count_nonzero(active))
    warn: list[str] = []
    reasons: list[str] = []
    if empty_rois:
        reasons.append("empty_rois")
        warn.append(f"{len(empty_rois)} ROI(s) without points: {empty_rois[:20]}")
    if n_bad:
        reasons.append("nonfinite_points")
        warn.append(f"{n_bad} points with non-finite coordinates ignored")
    if n_act < cfg.min_points:
        res = segment_cloud(xyz, rois=rois, config=cfg, spacing_m=spacing_m)
        res.flags["tiled"] = False
        return res
    full = n_act == n_all
    # act: segmented rows (None: all); p_act their coordinates (a view of xyz when all)
    act = None if full else np.flatnonzero(active)
    del active
    p_act = xyz if full else xyz[act]
    origin = np.median(p_act[:: max(1, n_act // 1_000_000)], axis=0)
    xy = p_act[:, :2]
    size = tile_size_m or cfg.tile_size_m or auto_tile_size_m(xy, cfg.tile_points)
    grid0 = make_grid(xy, size, 0.0)
    tdt = np.uint16 if grid0.n_tiles <= 2**16 else np.int32
    owner = grid0.tile_of(xy, dtype=tdt)
    n_core = np.bincount(owner, minlength=grid0.n_tiles)
    sp = spacing_m
    if sp is None:
        # on the (up to) three fullest tile cores: memory bounded by a tile, and the local
        # density is unchanged by the sampling
        sps = [
            median_spacing_m(p_act[owner == t] - origin, rng=cfg.seed)
            for t in np.argsort(-n_core)[:3]
            if n_core[t] >= 2
        ]
        sp = float(np.nanmedian(sps)) if sps else float("nan")
    if not (np.isfinite(sp) and sp > 0):
        res = segment_cloud(xyz, rois=rois, config=cfg, spacing_m=spacing_m)
        res.flags["tiled"] = False
        return res
    # sparse tiles (stray far returns) are not segmented: their points take the plane a
    # neighbouring tile gave them in its overlap, if any
    sparse = n_core < max(cfg.min_points, 0.01 * n_core.max())
    if voxel_m is None:
        vox, n_work, n_first = working_voxel_m(p_act, owner, np.flatnonzero(~sparse), sp, cfg)
        per_voxel = len(p_act) / max(n_first, 1)
    else:
        vox, n_work, per_voxel = float(voxel_m), -1, None
    ov = overlap_m if overlap_m is not None else cfg.tile_overlap_m
    ov = auto_overlap_m(size, sp, cfg) if ov is None else ov
    grid = make_grid(xy, size, ov)
    logger.info(
        "tiled segmentation: %d points, %d x %d tiles of %.2f m, overlap %.2f m, spacing "
        "%.4f m, working voxel %.4f m (%d working points cloud-wide)",
        n_act,
        grid.nx,
        grid.ny,
        size,
        ov,
        sp,
        vox,
        n_work,
    )
    # tiles: the whole cloud's working voxel (never grown per tile), no ground removal
    # (cloud-wide below), every other option as given
    tcfg = dataclasses.replace(
        cfg,
        ground_max_dip_deg=0.0,
        voxel_spacings=vox / sp,
        max_working_points=max(cfg.max_working_points, n_act),
    )
    # per-point label of the segmented rows: the result itself when every row is segmented
    plane_id = np.full(n_all, -1, np.int32)
    lab_act = plane_id if full else np.full(n_act, -1, np.int32)
    normals_out = np.full((n_all, 3), np.nan, np.float32)
    tile_normals, tile_flags, pairs = [], [], []
    done = np.zeros(grid.n_tiles, bool)
    # overlap points of finished tiles owned by tiles still to come: owner -> [(rows, lab)]
    pending: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    n_pend = n_pend_max = 0
    gn = np.zeros((0, 3))

    def merge_stats(rows, lab_tile):
        # lab_tile: labels a tile gave to rows of one other (finished) tile's core
        got = border_merge_pairs(
            lab_tile,
            lab_act[rows],
            np.zeros(len(rows), np.int64),
            gn,
            max_angle_deg=cfg.merge_angle_deg,
        )
        if len(got):
            pairs.append(got)

    todo = int(n_core[~sparse].sum())
    run = _tile_order(grid, np.flatnonzero(~sparse))
    offset = done_pts = max_ext = 0
    for i_run, t in enumerate(run, 1):
        tt = time.perf_counter()
        ext = grid.extended_rows(xy, t)
        res = segment_cloud(p_act[ext], config=tcfg, spacing_m=sp, points_per_voxel=per_voxel)
        n_pl = len(res.planes)
        glab = np.where(res.plane_id >= 0, res.plane_id + np.int32(offset), -1).astype(np.int32)
        own = owner[ext]
        core = own == t
        rows = ext[core]
        lab_act[rows] = glab[core]
        normals_out[rows if full else act[rows]] = res.normals[core]
        tile_normals.append(res.planes[["nx", "ny", "nz"]].to_numpy(float).reshape(-1, 3))
        gn = np.concatenate([gn, tile_normals[-1]])
        tile_flags.append(res.flags)
        n_ext, n_c = len(ext), int(core.sum())
        max_ext = max(max_ext, n_ext)
        mrow, mlab, mown = ext[~core], glab[~core], own[~core]
        del res, ext, glab, own, core, rows
        done[t] = True
        for u in np.unique(mown):
            s = mown == u
            r, lb = mrow[s], mlab[s]
            if sparse[u]:
                lab_act[r[lb >= 0]] = lb[lb >= 0]
            elif done[u]:
                merge_stats(r, lb)
            else:
                idt = np.int32 if n_act < 2**31 else np.int64
                pending.setdefault(int(u), []).append((r.astype(idt), lb))
                n_pend += len(r)
        del mrow, mlab, mown
        n_pend_max = max(n_pend_max, n_pend)
        for r, lb in pending.pop(t, []):
            merge_stats(r.astype(np.int64), lb)
            n_pend -= len(r)
        offset += n_pl
        done_pts += int(n_core[t])
        el = time.perf_counter() - t0
        logger.info(
            "tile %d / %d: %d core + %d overlap points -> %d planes (%.1f s); "
            "%d / %d points done, ETA %.0f s, %d overlap points pending, peak RSS so far "
            "%.0f MB",
            i_run,
            len(run),
            n_c,
            n_ext - n_c,
            n_pl,
            time.perf_counter() - tt,
            done_pts,
            todo,
            el / done_pts * (todo - done_pts),
            n_pend,
            _peak_rss_mb(),
        )
    del pending, owner
    n_glob = offset
    flags: dict = {
        "status": "ok",
        "reasons": reasons,
        "config": dataclasses.asdict(cfg),
        "n_input": n_all,
        "n_active": n_act,
        "tiled": True,
        "n_tiles": len(run),
        "n_sparse_tiles": int((sparse & (n_core > 0)).sum()),
        "tile_size_m": float(size),
        "tile_overlap_m": float(ov),
        "spacing_m": float(sp),
        "voxel_m": vox,
        "n_working_cloud": n_work,
        "origin": origin.tolist(),
        "n_tile_planes": int(n_glob),
        "max_tile_points": int(max_ext),
        "max_pending_overlap_points": int(n_pend_max),
    }
    set_id = np.full(n_all, -1, np.int16)
    roi_id = roi_all

    def finish(planes=None, sets=None) -> SegmentResult:
        planes = _empty_frame(PLANE_COLUMNS) if planes is None else planes
        sets = _empty_frame(SET_COLUMNS) if sets is None else sets
        if len(planes) == 0:
            flags["status"] = "empty"
            plane_id[:] = -1
            if "no_planes" not in flags["reasons"]:
                flags["reasons"].append("no_planes")
                warn.append("no plane passed the size and fit criteria")
        flags["wall_s"] = time.perf_counter() - t0
        logger.info(
            "segment_tiled: %d points, %d tiles -> %d planes, %d sets in %.1f s (status %s, "
            "peak RSS %.0f MB)",
            n_all,
            flags["n_tiles"],
            len(planes),
            len(sets),
            flags["wall_s"],
            flags["status"],
            _peak_rss_mb(),
        )
        return SegmentResult(plane_id, set_id, roi_id, normals_out, planes, sets, warn, flags)

    if n_glob == 0:
        return finish()
    # ---- merge planes across tile borders ---------------------------------------------
    uf = _UnionFind(n_glob)
    n_pairs = 0
    for got in pairs:
        n_pairs += len(got)
        for a, b in got:
            uf.union(int(a), int(b))
    root = np.array([uf.find(i) for i in range(n_glob)])
    _, remap = np.unique(root, return_inverse=True)
    remap = remap.ravel().astype(np.int32)
    n_pl = int(remap.max()) + 1
    _relabel(lab_act, remap)
    flags["n_border_merges"] = int(n_glob - n_pl)
    logger.info(
        "border merge: %d tile planes -> %d planes (%d pairs); peak RSS so far %.0f MB",
        n_glob,
        n_pl,
        n_pairs,
        _peak_rss_mb(),
    )
    # ---- cloud-wide planes: fit, drop fragments and the ground ------------------------
    pn, pd_, cen, rms, cntp = _moments(p_act, lab_act, n_pl, origin)
    keep = (cntp >= cfg.min_plane_points) & np.isfinite(pn[:, 0])
    zs = p_act[:: max(1, n_act // 1_000_000), 2] - origin[2]
    z_low, z_high = np.percentile(zs, [1.0, 99.0])
    if cfg.ground_max_dip_deg > 0 and z_high - z_low >= 10.0 * cfg.ground_band_m:
        ground = (
            keep
            & (np.abs(np.nan_to_num(pn[:, 2])) >= np.cos(np.radians(cfg.ground_max_dip_deg)))
            & (cen[:, 2] <= z_low + cfg.ground_band_m)
        )
        flags["n_ground_planes"] = int(ground.sum())
        keep &= ~ground
    if not keep.any():
        flags["reasons"].append("no_planes")
        warn.append(f"no plane with at least min_plane_points={cfg.min_plane_points} points")
        return finish()
    kept = np.flatnonzero(keep)
    new_id = np.full(n_pl, -1, np.int32)
    new_id[kept] = np.arange(len(kept), dtype=np.int32)
    _relabel(lab_act, new_id)
    pn, pd_, cen, rms, cntp = _moments(p_act, lab_act, len(kept), origin)
    # ---- global sets from all planes' poles -----------------------------------------
    psets, srt, re = sets_in_plane_order(pn, cntp, cfg, flags, warn)
    _relabel(lab_act, np.asarray(re, np.int32))
    pn, pd_, cen, rms, cntp = pn[srt], pd_[srt], cen[srt], rms[srt], cntp[srt]
    n_in = 0
    for a, b in _chunks(n_act):
        v = lab_act[a:b]
        m = v >= 0
        n_in += int(m.sum())
        s = np.full(b - a, -1, np.int16)
        s[m] = psets[v[m]]
        if full:
            set_id[a:b] = s
        else:
            set_id[act[a:b]] = s
    if not full:
        plane_id[act] = lab_act
        del lab_act
        lab_act = None
    flags["n_points_in_planes"] = n_in
    logger.info(
        "%d planes hold %d of %d points (%.1f %%)", len(kept), n_in, n_act, 100.0 * n_in / n_act
    )
    # ---- parameters on the merged planes (points gathered in batches of planes) ---------
    pts = _points_by_plane(xyz, plane_id, roi_all.__getitem__, origin, cntp, cfg.tile_points)
    planes = _plane_table(
        None, None, pn, pd_, cen, rms, cntp, psets, None, origin, sp, cfg, plane_points=pts
    )
    md = [f["merge_distance_m"] for f in tile_flags if "merge_distance_m" in f]
    merge_dist = float(np.median(md)) if md else max(2.0 * sp, cfg.merge_distance_m or 0.0)
    flags["merge_distance_m"] = merge_dist
    sets = set_table(planes, min_gap_m=merge_dist, joint_angle_deg=cfg.merge_angle_deg)
    flags["total_frequency_per_m"] = (
        float(np.nansum(sets["frequency_per_m"])) if len(sets) else float("nan")
    )
    flags["rqd_total_pct"] = float(sets["rqd_pct"].iloc[0]) if len(sets) else float("nan")
    return finish(planes, sets)
