"""Test helper (not a package module): clouds of known rectangular planes.

Frame: x = East, y = North, z = Up, metres, with a UTM-sized offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jointmap.params.orientation import dip_dipdir2normal
from jointmap.params.trace import plane_frame

UTM = np.array([500_000.0, 4_000_000.0, 250.0])


@dataclass
class Truth:
    xyz: np.ndarray  # (N, 3) world
    label: np.ndarray  # (N,) truth plane, -1 clutter
    set_of_plane: np.ndarray  # (P,)
    normals: np.ndarray  # (P, 3)
    offsets_m: np.ndarray  # (P,) position along the set normal
    size_m: np.ndarray  # (P, 2) rectangle edges (down-dip, strike)


def rectangle(
    rng, dip, dipdir, centre, size=(1.2, 1.0), spacing=0.02, noise=0.002, wavy=(0.0, 1.0)
):
    """Points on a rectangle (jittered grid), Gaussian noise along the normal, optional
    waviness A sin(2 pi u / lambda) along dip."""
    n = dip_dipdir2normal(dip, dipdir)[0]
    e_dip, e_str = plane_frame(n)
    nu, nv = int(size[0] / spacing), int(size[1] / spacing)
    u, v = np.meshgrid((np.arange(nu) + 0.5) * spacing, (np.arange(nv) + 0.5) * spacing)
    u = u.ravel() + rng.uniform(-0.3, 0.3, u.size) * spacing - size[0] / 2
    v = v.ravel() + rng.uniform(-0.3, 0.3, v.size) * spacing - size[1] / 2
    amp, lam = wavy
    h = rng.normal(0, noise, u.size) + amp * np.sin(2 * np.pi * u / lam)
    pts = np.asarray(centre) + u[:, None] * e_dip + v[:, None] * e_str + h[:, None] * n
    return pts, n


def make_sets_cloud(
    orientations=((40.0, 120.0), (75.0, 250.0), (10.0, 355.0)),
    n_per_set=3,
    spacing_m=0.4,
    point_spacing=0.02,
    noise=0.002,
    clutter=1500,
    wavy=(0.0, 1.0),
    seed=0,
    size=(1.2, 1.0),
):
    """n_per_set parallel rectangles per orientation, each set in its own region of space,
    at a known normal spacing; plus uniform clutter in the bounding box."""
    rng = np.random.default_rng(seed)
    pts, lab, sets, nrms, offs, sizes = [], [], [], [], [], []
    pid = 0
    for s, (dip, dd) in enumerate(orientations):
        n = dip_dipdir2normal(dip, dd)[0]
        base = np.array([s * 4.0, 0.0, 0.0])
        for j in range(n_per_set):
            c = base + n * spacing_m * j
            q, _ = rectangle(rng, dip, dd, c, size, point_spacing, noise, wavy)
            pts.append(q)
            lab.append(np.full(len(q), pid))
            sets.append(s)
            nrms.append(n)
            offs.append(n @ c)
            sizes.append(size)
            pid += 1
    xyz = np.concatenate(pts)
    label = np.concatenate(lab)
    if clutter:
        lo, hi = xyz.min(0), xyz.max(0)
        cl = rng.uniform(lo, hi, size=(clutter, 3))
        xyz = np.concatenate([xyz, cl])
        label = np.concatenate([label, np.full(clutter, -1)])
    perm = rng.permutation(len(xyz))
    return Truth(
        xyz[perm] + UTM,
        label[perm],
        np.array(sets),
        np.array(nrms),
        np.array(offs),
        np.array(sizes, float),
    )


def match_planes(truth_label, pred_label):
    """For each truth plane: best IoU with a predicted plane, and that plane's id."""
    ious, ids = [], []
    for t in np.unique(truth_label[truth_label >= 0]):
        tm = truth_label == t
        cand = pred_label[tm]
        cand = cand[cand >= 0]
        if len(cand) == 0:
            ious.append(0.0)
            ids.append(-1)
            continue
        best = np.bincount(cand).argmax()
        pm = pred_label == best
        ious.append((tm & pm).sum() / (tm | pm).sum())
        ids.append(best)
    return np.array(ious), np.array(ids)
