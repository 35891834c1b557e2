"""Engineering outputs for every synthetic scenario, checked against the scenario truth.

For each scenario of :data:`jointmap.synth.SCENARIOS` a small site (40k points) is generated
and run through the stage functions ingest -> segment -> analyse -> export -> report (no
Snakemake). The outputs are checked independently of the code under test:

* set means against the truth sets (``truth/sets.parquet``), as the angle between normals;
* kinematic flags of each detected set against a hand check written here from the *truth*
  orientation of the matched set and the scenario's slope and friction angle (Markland /
  Hoek & Bray criteria). A flag is compared only where the truth orientation is farther from
  every criterion boundary than the detected set is from the truth, so that a measurement
  error within that distance cannot flip it;
* the exports parse: Dips CSV columns, 3DEC lines against the documented keyword grammar,
  PLY read back (Open3D for the points, a header-driven reader for the scalar fields).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from jointmap.analysis.stage import analyse_stage
from jointmap.export.stage import export_stage
from jointmap.ingest import ingest_cloud
from jointmap.report.stage import report_stage
from jointmap.segment.stage import segment_stage
from jointmap.synth import SCENARIOS
from jointmap.synth.generate import generate_site

N_POINTS = 40_000
LATERAL = 20.0  # default lateral limit of the kinematic tests, degrees
#: Largest angle between a detected set mean and its truth set. Measured at 40k points,
#: seed 0: granite_steep 61.6/063 vs 60.7/064 and 44.5/249 vs 37.7/249 (6.8 deg: few, partly
#: exposed sheeting planes), limestone_blocky 74.5/139 vs 78.4/140, sandstone_bedded 82.6/023
#: vs 86.0/026.
SET_TOL_DEG = 10.0


def _normal(dip, dd):
    b, a = math.radians(dip), math.radians(dd)
    return np.array([math.sin(b) * math.sin(a), math.sin(b) * math.cos(a), math.cos(b)])


def _angle(p, q):
    c = abs(float(_normal(*p) @ _normal(*q)))
    return math.degrees(math.acos(min(1.0, c)))


def _azdiff(a, b):
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


def _face_apparent_dip(slope_dip, slope_dd, azimuth):
    return math.degrees(
        math.atan(math.tan(math.radians(slope_dip)) * math.cos(math.radians(azimuth - slope_dd)))
    )


def _hand_planar(dip, dd, sc):
    """(critical, margin_deg): Markland planar sliding from first principles."""
    lat = LATERAL - _azdiff(dd, sc.slope_dip_direction)
    fric = dip - sc.friction_angle
    day = _face_apparent_dip(sc.slope_dip, sc.slope_dip_direction, dd) - dip
    crit = bool(lat >= 0 and fric > 0 and day > 0)
    margins = (lat, fric, day)
    margin = min(abs(m) for m in margins) if crit else max(-m for m in margins if m <= 0)
    return crit, margin


def _hand_flexural(dip, dd, sc):
    """(critical, margin_deg): Goodman & Bray flexural toppling, dip > (90 - slope) + phi."""
    lat = LATERAL - _azdiff(dd, (sc.slope_dip_direction + 180.0) % 360.0)
    steep = dip - ((90.0 - sc.slope_dip) + sc.friction_angle)
    crit = bool(lat >= 0 and steep > 0)
    margin = min(abs(lat), abs(steep)) if crit else max(-m for m in (lat, steep) if m <= 0)
    return crit, margin


def _hand_intersection(p, q):
    """Trend, plunge of the line of two planes: written out with the cross product."""
    v = np.cross(_normal(*p), _normal(*q))
    v = v / np.linalg.norm(v)
    if v[2] > 0:
        v = -v
    return math.degrees(math.atan2(v[0], v[1])) % 360.0, math.degrees(math.asin(-v[2]))


def _hand_wedge(trend, plunge, sc):
    """(critical, margin_deg): Markland wedge test phi < plunge < face apparent dip."""
    fric = plunge - sc.friction_angle
    day = _face_apparent_dip(sc.slope_dip, sc.slope_dip_direction, trend) - plunge
    crit = bool(fric > 0 and day > 0)
    margin = min(fric, day) if crit else max(-m for m in (fric, day) if m <= 0)
    return crit, margin


def _read_ply(path):
    """Header-driven binary little-endian PLY reader (independent of the writer)."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0"
    types = {"double": "<f8", "float": "<f4", "int": "<i4", "uchar": "u1", "short": "<i2"}
    n = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    fields = [(h.split()[2], types[h.split()[1]]) for h in header if h.startswith("property")]
    return np.frombuffer(raw[end:], dtype=np.dtype(fields), count=n)


#: 3DEC 7.0 / 9.x ``block cut joint-set``: keyword grammar from the Itasca command reference
#: (https://docs.itascacg.com/itasca910/3dec/block/doc/manual/block_manual/block_commands/
#: block/cmd_block.cut.html): dip f, dip-direction f, origin v, spacing f, number i,
#: persistence f, each followed by its value(s).
_NUM = r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?"
_3DEC_LINE = re.compile(
    rf"^block cut joint-set dip (?P<dip>{_NUM}) dip-direction (?P<dd>{_NUM}) "
    rf"origin \((?P<o>{_NUM},{_NUM},{_NUM})\)(?: spacing (?P<s>{_NUM}))?"
    rf"(?: number (?P<n>\d+))?(?: persistence (?P<p>{_NUM}))?\s*(?:;.*)?$"
)


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def run(request, tmp_path_factory):
    name = request.param
    sc = SCENARIOS[name]
    d = tmp_path_factory.mktemp(name)
    generate_site(name, n_points=N_POINTS, seed=0, out_dir=d / "site", res=0.1)
    r = d / "results"
    (r / "segment").mkdir(parents=True)
    ingest_cloud(d / "site" / "cloud.las", r / "cloud.laz", r / "cloud_stats.parquet")
    seg = r / "segment"
    segment_stage(
        r / "cloud.laz",
        seg / "labels.laz",
        seg / "planes.parquet",
        slope_dip=sc.slope_dip,
        slope_dip_direction=sc.slope_dip_direction,
        seed=0,
    )
    a = r / "analyse"
    a.mkdir()
    analyse_stage(
        seg / "planes.parquet",
        a / "sets.parquet",
        a / "spacing.parquet",
        out_kinematics=a / "kinematics.parquet",
        out_wedges=a / "wedges.parquet",
        out_stereonet_svg=a / "stereonet.svg",
        out_stereonet_png=a / "stereonet.png",
        out_rose_svg=a / "rose.svg",
        slope_dip=sc.slope_dip,
        slope_dip_direction=sc.slope_dip_direction,
        friction_angle=sc.friction_angle,
        height_m=sc.height_m,
    )
    e = r / "export"
    e.mkdir()
    export_stage(
        seg / "labels.laz",
        seg / "planes.parquet",
        a / "sets.parquet",
        out_planes_csv=e / "planes.csv",
        out_dips_csv=e / "dips.csv",
        out_3dec=e / "3dec_joints.dat",
        out_udec=e / "udec_joints.dat",
        out_ply=e / "planes.ply",
        slope_dip_direction=sc.slope_dip_direction,
    )
    html = report_stage(
        name,
        r,
        r / "report" / "report.html",
        site_info={
            "slope_dip": sc.slope_dip,
            "slope_dip_direction": sc.slope_dip_direction,
            "friction_angle": sc.friction_angle,
            "mode": "unguided",
        },
    )
    truth = pd.read_parquet(d / "site" / "truth" / "sets.parquet")
    return sc, r, truth, html


def _matches(sets, truth):
    """Detected set_id -> (truth row, angle between the means)."""
    out = {}
    for s in sets.itertuples(index=False):
        angles = [
            _angle((s.dip, s.dip_direction), (t.dip, t.dip_direction)) for t in truth.itertuples()
        ]
        k = int(np.argmin(angles))
        out[s.set_id] = (truth.iloc[k], angles[k])
    return out


def test_set_means_match_truth(run):
    sc, r, truth, _ = run
    sets = pd.read_parquet(r / "analyse" / "sets.parquet")
    assert 1 <= len(sets) <= len(truth)
    matches = _matches(sets, truth)
    for sid, (t, ang) in matches.items():
        assert ang < SET_TOL_DEG, f"set {sid} is {ang:.1f} deg from truth {t['name']}"
    matched = [t["set_id"] for t, _ in matches.values()]
    assert len(set(matched)) == len(matched), "two detected sets match one truth set"


def test_kinematics_agree_with_hand_check(run):
    sc, r, truth, _ = run
    sets = pd.read_parquet(r / "analyse" / "sets.parquet").set_index("set_id")
    kin = pd.read_parquet(r / "analyse" / "kinematics.parquet")
    kin = kin[kin["source"] == "sets"].set_index(["mode", "element"])
    matches = _matches(sets.reset_index(), truth)
    compared = 0
    for sid, (t, _) in matches.items():
        s = sets.loc[sid]
        err = max(abs(s["dip"] - t["dip"]), _azdiff(s["dip_direction"], t["dip_direction"]))
        for mode, hand in (("planar_sliding", _hand_planar), ("flexural_toppling", _hand_flexural)):
            crit, margin = hand(t["dip"], t["dip_direction"], sc)
            if margin > err + 1.0:
                got = bool(kin.loc[(mode, f"S{sid}"), "critical"])
                assert got is crit, f"{sc.name} S{sid} {mode}: got {got}, hand check {crit}"
                compared += 1
    ids = sorted(matches)
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            ta, tb = matches[a][0], matches[b][0]
            trend, plunge = _hand_intersection(
                (ta["dip"], ta["dip_direction"]), (tb["dip"], tb["dip_direction"])
            )
            row = kin.loc[("wedge_sliding", f"S{a}xS{b}")]
            err = _angle((row["plunge"], row["trend"]), (plunge, trend))  # lines as poles
            crit, margin = _hand_wedge(trend, plunge, sc)
            if margin > err + 1.0:
                assert bool(row["critical"]) is crit
                compared += 1
    # every scenario has at least one set whose flags the hand check decides
    assert compared >= 1


def test_exports_parse(run):
    import open3d as o3d

    sc, r, _, _ = run
    e = r / "export"
    sets = pd.read_parquet(r / "analyse" / "sets.parquet")
    planes = pd.read_parquet(r / "segment" / "planes.parquet")
    dips = pd.read_csv(e / "dips.csv")
    assert list(dips.columns[:3]) == ["Dip", "Dip Direction", "Set"]
    assert len(dips) == len(planes)
    assert dips["Dip"].between(0, 90).all() and dips["Dip Direction"].between(0, 360).all()
    assert (dips["Dip"] - planes["dip"]).abs().max() <= 0.051
    want_set = np.where(planes["set_id"] >= 0, planes["set_id"] + 1, 0)  # Dips sets from 1
    assert (dips["Set"].to_numpy() == want_set).all()

    lines = [ln for ln in (e / "3dec_joints.dat").read_text().splitlines() if ln.strip()]
    assert all(ln.startswith(";") or ln.startswith("block cut joint-set") for ln in lines)
    cuts = [_3DEC_LINE.match(ln) for ln in lines if ln.startswith("block")]
    assert cuts and all(cuts), [ln for ln in lines if ln.startswith("block")]
    assert len(cuts) == len(sets)
    for m, s in zip(cuts, sets.itertuples(index=False), strict=True):
        assert float(m["dip"]) == pytest.approx(s.dip, abs=0.006)
        assert float(m["dd"]) == pytest.approx(s.dip_direction % 360, abs=0.006)
        assert float(m["s"]) == pytest.approx(s.spacing_mean_m, rel=1e-5)
        assert int(m["n"]) >= 1

    cloud = o3d.io.read_point_cloud(str(e / "planes.ply"))
    ply = _read_ply(e / "planes.ply")
    assert len(cloud.points) == len(ply) > 0
    assert {"scalar_plane_id", "scalar_set_id"} <= set(ply.dtype.names)
    labelled = ply["scalar_plane_id"] >= 0
    assert labelled.any()
    assert set(np.unique(ply["scalar_plane_id"][labelled])) <= set(planes["plane_id"])
    assert set(np.unique(ply["scalar_set_id"])) <= set(sets["set_id"]) | {-1}


def test_report_lists_sets(run):
    sc, r, _, html = run
    text = html.read_text(encoding="utf-8")
    assert "<html" in text.lower() and sc.name in text
    assert "http://" not in text.replace("http://www.w3.org", "")  # self-contained
    for s in pd.read_parquet(r / "analyse" / "sets.parquet").itertuples(index=False):
        assert f"{s.dip:.0f}/{int(round(s.dip_direction)) % 360:03d}" in text
