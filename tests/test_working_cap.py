"""A dense cloud that ``max_working_points`` thins harder than ``voxel_spacings`` keeps
the plane-size threshold of an unthinned cloud at that working density: it must not
admit planes of fewer working points than a sparser scan of the same surface would."""

from __future__ import annotations

import numpy as np

from jointmap.segment import SegmentConfig, segment_cloud
from jointmap.segment.normals import working_set

UTM = np.array([500_000.0, 4_000_000.0, 250.0])


def _grid(rng, size_u, size_v, step):
    u, v = np.meshgrid(np.arange(0.0, size_u, step), np.arange(0.0, size_v, step))
    u = u.ravel() + rng.uniform(-0.2, 0.2, u.size) * step
    v = v.ravel() + rng.uniform(-0.2, 0.2, v.size) * step
    return u, v


def _floor_and_tiles(step, rng, tile_m=0.08, n_tiles=6):
    """A 1.2 x 1.2 m floor (dip 20) and ``n_tiles`` square tiles of edge ``tile_m`` dipping
    70, 0.3 m above it and 0.35 m apart, all sampled every ``step`` m (1 mm noise).
    Returns xyz and the tile index of each point (-1: floor)."""
    parts, tile = [], []
    u, v = _grid(rng, 1.2, 1.2, step)
    d = np.radians(20)
    parts.append(np.column_stack([u, v * np.cos(d), v * np.sin(d)]))
    tile.append(np.full(len(u), -1))
    d = np.radians(70)
    for t in range(n_tiles):
        u, v = _grid(rng, tile_m, tile_m, step)
        x0 = 0.1 + 0.35 * (t % 3)
        y0 = 0.2 + 0.5 * (t // 3)
        z0 = y0 * np.tan(np.radians(20)) + 0.3
        parts.append(np.column_stack([x0 + u, y0 + v * np.cos(d), z0 + v * np.sin(d)]))
        tile.append(np.full(len(u), t))
    xyz = np.concatenate(parts)
    xyz = xyz + rng.normal(0.0, 0.001, xyz.shape)
    return xyz + UTM, np.concatenate(tile)


def _tiles_found(r, tile):
    """Tiles whose points are mostly (> 50 %) one plane that is not the floor's."""
    floor = np.bincount(r.plane_id[(tile < 0) & (r.plane_id >= 0)]).argmax()
    found = 0
    for t in np.unique(tile[tile >= 0]):
        lab = r.plane_id[tile == t]
        ids, cnt = np.unique(lab, return_counts=True)
        best = ids[cnt.argmax()]
        found += int(best >= 0 and best != floor and cnt.max() > 0.5 * len(lab))
    return found


def test_working_set_points_per_voxel_is_that_of_the_unenlarged_voxel():
    rng = np.random.default_rng(0)
    u, v = _grid(rng, 1.0, 1.0, 0.005)  # a flat square, 5 mm grid: 40 000 points
    xyz = np.column_stack([u, v, np.zeros_like(u)])
    free = working_set(xyz, 0.005, voxel_spacings=2.0, max_points=10**6)
    capped = working_set(xyz, 0.005, voxel_spacings=2.0, max_points=2000)
    # a 1 cm voxel holds 4 points of a 5 mm grid, whatever the cap did to the edge
    assert abs(free.points_per_voxel - 4.0) < 0.3
    assert capped.points_per_voxel == free.points_per_voxel
    assert len(capped.xyz) <= 2000 < len(free.xyz)
    assert capped.voxel_m > 1.5 * free.voxel_m


def test_a_capped_dense_cloud_admits_no_smaller_planes_than_a_sparse_one():
    rng = np.random.default_rng(7)
    # 8 cm tiles: 64 points at 1 cm (under min_plane_points = 200), 711 at 3 mm
    sparse, t_sparse = _floor_and_tiles(0.01, rng)
    dense, t_dense = _floor_and_tiles(0.003, rng)
    assert (t_sparse == 0).sum() < 200 < (t_dense == 0).sum()
    r_sparse = segment_cloud(sparse)
    assert _tiles_found(r_sparse, t_sparse) == 0
    # unthinned, the dense scan resolves the tiles: they are real planes at that density
    r_free = segment_cloud(dense)
    assert _tiles_found(r_free, t_dense) >= 5
    # thinned by the cap to about the sparse scan's working density (voxel ~2 cm): a tile
    # is ~16 working points there, as at 1 cm, so it is no plane either
    cfg = SegmentConfig(max_working_points=4500)
    r_cap = segment_cloud(dense, config=cfg)
    assert r_cap.flags["voxel_m"] > 0.015
    assert _tiles_found(r_cap, t_dense) == 0
    # the floor is still one plane
    floor = np.bincount(r_cap.plane_id[(t_dense < 0) & (r_cap.plane_id >= 0)]).argmax()
    assert (r_cap.plane_id[t_dense < 0] == floor).mean() > 0.9
