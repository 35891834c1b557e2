"""Density that varies across a scan (TLS: ~1 / (r^2 cos i)): the outlier test keeps the
sparse parts of a surface, and the segmentation's connection radii follow the local
spacing (``density_scaled_distances``)."""

from __future__ import annotations

import numpy as np

from jointmap.ingest import flag_outliers
from jointmap.ingest.outliers import sor_outliers
from jointmap.segment import segment_cloud
from jointmap.segment.pipeline import density_scale

UTM = np.array([500_000.0, 4_000_000.0, 250.0])


def _two_density_plane(rng, fine=0.01, coarse=0.07, noise=0.001):
    """A tilted 2.5 x 1 m rectangle: 1.5 m sampled every ``fine`` m, the last metre
    (x > 1.5 m) every ``coarse`` m (jittered grids; 7x sparser, like a face seen from
    7x the range), Gaussian noise along the normal."""
    parts = []
    for x0, x1, step in ((0.0, 1.5, fine), (1.5, 2.5, coarse)):
        u, v = np.meshgrid(np.arange(x0, x1, step), np.arange(0.0, 1.0, step))
        u = u.ravel() + rng.uniform(-0.2, 0.2, u.size) * step
        v = v.ravel() + rng.uniform(-0.2, 0.2, v.size) * step
        parts.append(np.column_stack([u, v]))
    uv = np.concatenate(parts)
    n = np.array([0.0, -np.sin(np.radians(60)), np.cos(np.radians(60))])
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    h = rng.normal(0.0, noise, len(uv))
    return uv[:, :1] * e1 + uv[:, 1:] * e2 + h[:, None] * n, n


def test_density_scale_hand_example():
    # rows: (self, 4 neighbours); three at spacing 1, one at spacing 3, one denser (0.5)
    d = np.array(
        [
            [0, 1, 1, 1, 1],
            [0, 1, 1, 1, 1],
            [0, 1, 1, 1, 1],
            [0, 3, 3, 3, 3],
            [0, 0.5, 0.5, 0.5, 0.5],
        ],
        np.float32,
    )
    # median local spacing 1: the sparse row is 3x sparser, no row counts as denser than 1
    np.testing.assert_allclose(density_scale(d), [1, 1, 1, 3, 1])


def test_outlier_test_keeps_the_sparse_half_of_a_surface_and_flags_floating_points():
    rng = np.random.default_rng(3)
    plane, n = _two_density_plane(rng)
    # 40 points floating 0.2-0.6 m in front of the plane, 60 in a 0.3 m ball behind it
    fl = plane[rng.choice(len(plane), 40)] + rng.uniform(0.2, 0.6, (40, 1)) * n
    ball = np.array([1.0, 0.5, -1.0]) + rng.normal(0, 0.1, (60, 3))
    xyz = np.concatenate([plane, fl, ball]) + UTM
    is_plane = np.arange(len(xyz)) < len(plane)
    plain = sor_outliers(xyz, keep_surface=False)
    # the plain SOR criterion flags the coarse half (the reason for the surface test)
    assert plain.outlier[is_plane].sum() > 0.5 * (is_plane & (plane_x(xyz) > 1.5)).sum()
    kept = flag_outliers(xyz)
    assert kept[is_plane].mean() < 0.005
    assert kept[len(plane) : len(plane) + 40].mean() >= 0.9
    assert kept[len(plane) + 40 :].mean() >= 0.9


def plane_x(xyz):
    return xyz[:, 0] - UTM[0]


def test_a_plane_sampled_at_two_densities_is_one_plane():
    rng = np.random.default_rng(5)
    plane, n = _two_density_plane(rng)
    r = segment_cloud(plane + UTM)
    ids, cnt = np.unique(r.plane_id[r.plane_id >= 0], return_counts=True)
    assert len(ids) >= 1
    best = ids[cnt.argmax()]
    coarse = plane[:, 0] > 1.5
    # one plane holds both halves, the sparse one too
    assert (r.plane_id == best).mean() >= 0.95
    assert (r.plane_id[coarse] == best).mean() >= 0.95
    p = r.planes.set_index("plane_id").loc[best]
    ang = np.degrees(np.arccos(min(1.0, abs(float(p[["nx", "ny", "nz"]].to_numpy(float) @ n)))))
    assert ang < 0.5
