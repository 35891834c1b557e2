"""split_disconnected: one plane_id = one spatially connected exposure (DESIGN.md)."""

import numpy as np

from jointmap.segment.planes import split_disconnected


def _square(x0, size, spacing, rng):
    """Points on z = 0 in [x0, x0 + size] x [0, size], jittered grid of ``spacing``."""
    g = np.arange(0.0, size, spacing)
    u, v = np.meshgrid(g, g, indexing="ij")
    xy = np.c_[u.ravel() + x0, v.ravel()] + rng.uniform(-0.2, 0.2, (u.size, 2)) * spacing
    return np.c_[xy, rng.normal(0.0, 0.001, u.size)]


def test_coplanar_pieces_across_a_gap_become_two_planes():
    rng = np.random.default_rng(0)
    a = _square(0.0, 1.0, 0.02, rng)  # 2500 points
    b = _square(1.3, 0.6, 0.02, rng)  # 900 points, 30 cm (15 spacings) away
    xyz = np.r_[a, b]
    lab = np.zeros(len(xyz), np.int64)
    out, parent = split_disconnected(xyz, lab, 1, radius_m=0.05, cell_m=0.02, min_size=200)
    assert parent.tolist() == [0]
    # the larger piece keeps id 0, the other is plane 1, point for point
    assert np.all(out[: len(a)] == 0) and np.all(out[len(a) :] == 1)


def test_touching_pieces_small_parts_and_unlabelled_points_stay():
    rng = np.random.default_rng(1)
    a = _square(0.0, 1.0, 0.02, rng)
    b = _square(1.01, 0.6, 0.02, rng)  # 2-4 cm gap: within the 5 cm connection radius
    c = _square(3.0, 0.2, 0.02, rng)  # 100 points far away: below min_size
    d = _square(5.0, 0.5, 0.02, rng)  # unlabelled
    xyz = np.r_[a, b, c, d]
    lab = np.r_[np.zeros(len(a) + len(b) + len(c), np.int64), np.full(len(d), -1)]
    out, parent = split_disconnected(xyz, lab, 1, radius_m=0.05, cell_m=0.02, min_size=200)
    assert len(parent) == 0
    assert np.array_equal(out, lab)


def test_two_planes_split_independently_and_number_after_n_planes():
    rng = np.random.default_rng(2)
    pieces = [_square(x, 0.5, 0.02, rng) for x in (0.0, 1.0, 3.0, 4.0)]
    xyz = np.concatenate(pieces)
    lab = np.concatenate([np.full(len(p), i // 2, np.int64) for i, p in enumerate(pieces)])
    # pieces 0, 1 are plane 0, pieces 2, 3 plane 1; equal sizes: each plane keeps one
    out, parent = split_disconnected(xyz, lab, 2, radius_m=0.05, cell_m=0.02, min_size=200)
    assert sorted(parent.tolist()) == [0, 1]
    ids = [set(np.unique(out[s : s + len(p)]).tolist()) for s, p in _offsets(pieces)]
    assert all(len(i) == 1 for i in ids)
    flat = [i.pop() for i in ids]
    assert len(set(flat)) == 4 and set(flat) == {0, 1, 2, 3}
    assert {flat[0], flat[1]} & {0} and {flat[2], flat[3]} & {1}


def _offsets(pieces):
    s = 0
    for p in pieces:
        yield s, p
        s += len(p)


def _dense_and_sparse(seed, *, x0, spacing, sparsity):
    """A dense 1 m square (2 cm spacing) and a sparse 1.8 m one from ``x0``, one label;
    the sparse points carry local sparsity ``sparsity``."""
    rng = np.random.default_rng(seed)
    dense = _square(0.0, 1.0, 0.02, rng)
    sparse = _square(x0, 1.8, spacing, rng)
    scale = np.r_[np.ones(len(dense)), np.full(len(sparse), sparsity)]
    xyz = np.r_[dense, sparse]
    return xyz, np.zeros(len(xyz), np.int64), scale, len(dense)


def test_sparse_exposure_stays_whole_at_its_own_spacing():
    # a sparse exposure (10 cm spacing, as far from the scanner) beside a dense one; with
    # the local sparsity (3 there) its points connect, without it it breaks into points
    xyz, lab, scale, n_dense = _dense_and_sparse(3, x0=1.0, spacing=0.1, sparsity=3.0)
    kw = dict(radius_m=0.05, cell_m=0.02, min_size=20)
    out, parent = split_disconnected(xyz, lab, 1, scale=scale, **kw)
    assert len(parent) == 0 and np.all(out == 0)
    out, parent = split_disconnected(xyz, lab, 1, scale=None, **kw)
    assert np.all(out[:n_dense] == 0)  # the dense piece is the largest part
    # the sparse points are isolated (>= 6 cm apart): parts of one point, below min_size
    assert len(parent) == 0


def test_sparse_piece_across_a_gap_is_measured_at_the_dense_spacing():
    # the gap (20 cm) is within radius x 3 of the sparse side but not of the dense side
    xyz, lab, scale, n_dense = _dense_and_sparse(4, x0=1.2, spacing=0.06, sparsity=5.0)
    out, parent = split_disconnected(
        xyz, lab, 1, radius_m=0.05, cell_m=0.02, min_size=200, scale=scale
    )
    assert parent.tolist() == [0]
    assert np.all(out[:n_dense] == 0) and np.all(out[n_dense:] == 1)


def _bridged(seed):
    """Two coplanar squares 30 cm apart (2500 and 900 points) and a 10 cm wide strip of
    points in their plane spanning the gap (as a crossing facet's edge strip in the band);
    one label. Returns xyz, label, strip mask, number of points of the first square."""
    rng = np.random.default_rng(seed)
    a = _square(0.0, 1.0, 0.02, rng)
    b = _square(1.3, 0.6, 0.02, rng)
    g = np.arange(1.01, 1.3, 0.02)
    u, v = np.meshgrid(g, np.arange(0.2, 0.3, 0.02), indexing="ij")
    strip = np.c_[u.ravel(), v.ravel(), np.zeros(u.size)]
    xyz = np.r_[a, b, strip]
    is_strip = np.r_[np.zeros(len(a) + len(b), bool), np.ones(len(strip), bool)]
    return xyz, np.zeros(len(xyz), np.int64), is_strip, len(a)


def test_foreign_points_no_longer_chain_coplanar_exposures():
    xyz, lab, is_strip, n_a = _bridged(5)
    kw = dict(radius_m=0.05, cell_m=0.02, min_size=200)
    # every point agreeing (or no test): the strip links the squares into one exposure
    out, parent = split_disconnected(xyz, lab, 1, **kw)
    assert len(parent) == 0
    out, parent = split_disconnected(xyz, lab, 1, connector=np.ones(len(xyz), bool), **kw)
    assert len(parent) == 0
    # the strip's normals disagree with the plane: 15 strip columns cannot chain the gap
    out, parent = split_disconnected(xyz, lab, 1, connector=~is_strip, **kw)
    assert parent.tolist() == [0]
    assert np.all(out[:n_a] == 0)
    assert np.all(out[~is_strip][n_a:] == 1)


def test_a_narrow_row_of_disagreeing_points_does_not_cut_an_exposure():
    # three grid columns (x = 0.50, 0.52, 0.54) of disagreeing normals across a 1 m
    # square: the agreeing columns on either side (0.48, 0.56) are 8 cm apart, beyond the
    # 5 cm radius, but both link to the middle column (4 cm), so the square stays whole
    rng = np.random.default_rng(6)
    xyz = _square(0.0, 1.0, 0.02, rng)
    row = (xyz[:, 0] > 0.49) & (xyz[:, 0] < 0.55)
    lab = np.zeros(len(xyz), np.int64)
    kw = dict(radius_m=0.05, cell_m=0.02, min_size=200)
    out, parent = split_disconnected(xyz, lab, 1, connector=~row, **kw)
    assert len(parent) == 0 and np.all(out == 0)
    # a band of ten columns (20 cm) does separate the halves
    band = (xyz[:, 0] > 0.41) & (xyz[:, 0] < 0.61)
    out, parent = split_disconnected(xyz, lab, 1, connector=~band, **kw)
    assert parent.tolist() == [0]
    assert len(np.unique(out[~band & (xyz[:, 0] < 0.4)])) == 1
    assert len(np.unique(out[~band & (xyz[:, 0] > 0.62)])) == 1
    assert out[~band & (xyz[:, 0] < 0.4)][0] != out[~band & (xyz[:, 0] > 0.62)][0]


def test_normal_agreement_mask_and_config_bounds():
    import pytest

    from jointmap.segment.pipeline import SegmentConfig, _normal_agrees

    # plane 0 horizontal; normals: up, down (unsigned: agrees), 40 deg off, 20 deg off,
    # horizontal, NaN, and one unlabelled point
    t40, t20 = np.radians(40.0), np.radians(20.0)
    nrm = np.array(
        [
            [0, 0, 1],
            [0, 0, -1],
            [np.sin(t40), 0, np.cos(t40)],
            [np.sin(t20), 0, np.cos(t20)],
            [1, 0, 0],
            [np.nan, np.nan, np.nan],
            [0, 0, 1],
        ]
    )
    lab = np.array([0, 0, 0, 0, 0, 0, -1])
    pn = np.array([[0.0, 0.0, 1.0]])
    got = _normal_agrees(nrm, lab, pn, 30.0)
    assert got.tolist() == [True, True, False, True, False, False, False]
    assert _normal_agrees(nrm, lab, pn, 0.0) is None
    for bad in (-1.0, 91.0, float("nan")):
        with pytest.raises(ValueError, match="split_normal_max_deg"):
            SegmentConfig(split_normal_max_deg=bad)
