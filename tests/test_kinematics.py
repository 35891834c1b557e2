"""Kinematic tests: hand-picked poles and lines either side of each boundary."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from jointmap.analysis.kinematics import (
    MODES,
    apparent_dip,
    direct_toppling,
    flexural_toppling,
    intersection_trend_plunge,
    kinematic_analysis,
    planar_sliding,
    summarize_kinematics,
    wedge_sliding,
)

SLOPE = dict(slope_dip=60.0, slope_dip_direction=180.0)


@pytest.mark.parametrize(
    "dip, dd, az, expected",
    [
        (45, 120, 180, math.degrees(math.atan(0.5))),  # cos 60 = 0.5
        (45, 180, 180, 45.0),
        (45, 90, 180, 0.0),
        (45, 0, 180, -45.0),
        (
            60,
            350,
            10,
            math.degrees(math.atan(math.tan(math.radians(60)) * math.cos(math.radians(20)))),
        ),
        (90, 100, 100, 90.0),
    ],
)
def test_apparent_dip(dip, dd, az, expected):
    assert apparent_dip(dip, dd, az)[0] == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize(
    "dip, dd, critical",
    [
        (40, 180, True),
        (29, 180, False),  # inside the friction cone (phi = 30)
        (65, 180, False),  # steeper than the face: does not daylight
        (40, 199, True),
        (40, 201, False),  # outside the +-20 lateral limit
        (55, 195, True),  # face apparent dip toward 195 is 59.1
        (59.5, 195, False),
    ],
)
def test_planar_sliding(dip, dd, critical):
    got = planar_sliding(dip, dd, friction_angle=30, lateral_limit=20, **SLOPE)[0]
    assert got == critical


@pytest.mark.parametrize("dd, critical", [(355, True), (345, False), (25, True), (35, False)])
def test_planar_sliding_wraps_at_north(dd, critical):
    got = planar_sliding(40, dd, slope_dip=60, slope_dip_direction=10, friction_angle=30)[0]
    assert got == critical


@pytest.mark.parametrize(
    "trend, plunge, critical",
    [
        (180, 40, True),
        (180, 24, False),  # below phi = 25
        (180, 61, False),  # steeper than the face
        (250, 30, True),  # face apparent dip toward 250 is 30.6
        (250, 31, False),
        (0, 40, False),  # plunges into the slope
    ],
)
def test_wedge_sliding(trend, plunge, critical):
    assert wedge_sliding(trend, plunge, friction_angle=25, **SLOPE)[0] == critical


@pytest.mark.parametrize(
    "dip, dd, slope_dd, critical",
    [
        (65, 0, 180, True),  # limit: dip > (90 - 60) + 30 = 60
        (59, 0, 180, False),
        (65, 19, 180, True),
        (65, 21, 180, False),
        (65, 355, 190, True),  # reverse of 190 is 10, 15 deg away across north
        (65, 345, 190, False),
        (65, 180, 180, False),  # dips out of the slope
    ],
)
def test_flexural_toppling(dip, dd, slope_dd, critical):
    got = flexural_toppling(dip, dd, slope_dip=60, slope_dip_direction=slope_dd, friction_angle=30)
    assert got[0] == critical


@pytest.mark.parametrize(
    "trend, plunge, critical, oblique",
    [
        (180, 10, True, False),
        (215, 10, False, True),
        (0, 10, False, False),
        (180, 65, False, False),
    ],
)
def test_direct_toppling(trend, plunge, critical, oblique):
    c, o = direct_toppling(trend, plunge, **SLOPE)
    assert (c[0], o[0]) == (critical, oblique)


def test_scene_a_wedge_j1_j2():
    """Scene A of Liu, Xiao & Lin (2026), section 3.4: J1 285/72, J2 156/45, J3 030/12
    (dip direction/dip), slope 200/65. The paper reports I12 plunging 38 deg toward 218 deg;
    intersecting the published set means gives 32.3 deg toward 206.8 deg (both lie in J1 and
    J2 by construction), which daylights (face apparent dip 64.8 deg) as the paper says. Its
    back-calculated critical friction angle of ~32 deg equals this plunge, i.e. the planar
    criterion phi_crit = psi_i; the dry cohesionless wedge with the wedge factors gives
    atan(1/(A+B)) = 22.7 deg."""
    trend, plunge = intersection_trend_plunge(72, 285, 45, 156)
    assert trend[0] == pytest.approx(206.84, abs=0.01)
    assert plunge[0] == pytest.approx(32.27, abs=0.01)
    assert abs(trend[0] - 218) < 12 and abs(plunge[0] - 38) < 6  # paper's figure, rounded
    assert plunge[0] == pytest.approx(32.0, abs=0.5)  # phi_crit, planar criterion
    sets = pd.DataFrame({"set_id": [1, 2, 3], "dip": [72, 45, 12], "dip_direction": [285, 156, 30]})
    for phi, crit in ((30.0, True), (33.0, False)):
        tab = kinematic_analysis(
            sets=sets, slope_dip=65, slope_dip_direction=200, friction_angle=phi
        )
        row = tab[(tab["mode"] == "wedge_sliding") & (tab["element"] == "S1xS2")]
        assert bool(row["critical"].iloc[0]) is crit


def _planes():
    return pd.DataFrame(
        {
            "plane_id": [0, 1, 2, 3, 4],
            "set_id": [0, 0, 1, 1, -1],
            "dip": [40.0, 42.0, 65.0, 70.0, 10.0],
            "dip_direction": [180.0, 175.0, 0.0, 5.0, 90.0],
        }
    )


def test_kinematic_table_counts_and_percentages():
    tab = kinematic_analysis(_planes(), friction_angle=30, **SLOPE)
    assert set(tab["mode"]) == set(MODES)
    planar = tab[tab["mode"] == "planar_sliding"]
    assert list(planar["critical"]) == [True, True, False, False, False]
    assert (planar["mode_percent_critical"] == 40.0).all()
    flex = tab[tab["mode"] == "flexural_toppling"]
    assert flex["critical"].sum() == 2
    base = tab[(tab["mode"] == "direct_toppling") & (tab["element_type"] == "pole")]
    assert list(base.loc[base["critical"], "element"]) == ["P4"]
    wedge = tab[tab["mode"] == "wedge_sliding"]
    assert len(wedge) <= 10 and (wedge["element_type"] == "intersection").all()
    summary = summarize_kinematics(tab)
    row = summary[summary["mode"] == "planar_sliding"].iloc[0]
    assert (row.n_total, row.n_critical, row.percent_critical) == (5, 2, 40.0)


def test_kinematic_table_empty_and_nan():
    empty = kinematic_analysis(_planes().iloc[:0], friction_angle=30, **SLOPE)
    assert len(empty) == 0 and "critical" in empty.columns
    assert len(kinematic_analysis(None, None, friction_angle=30, **SLOPE)) == 0
    p = _planes()
    p.loc[0, "dip"] = np.nan
    tab = kinematic_analysis(p, friction_angle=30, **SLOPE)
    assert tab.loc[tab["mode"] == "planar_sliding", "mode_n_total"].iloc[0] == 4


def test_bad_slope_is_value_error():
    with pytest.raises(ValueError, match="slope_dip"):
        kinematic_analysis(_planes(), slope_dip=95, slope_dip_direction=0, friction_angle=30)
    with pytest.raises(ValueError, match="friction_angle"):
        planar_sliding(40, 180, slope_dip=60, slope_dip_direction=180, friction_angle=np.nan)


def test_pair_cap_is_seeded():
    rng = np.random.default_rng(3)
    p = pd.DataFrame(
        {
            "plane_id": range(40),
            "dip": rng.uniform(5, 85, 40),
            "dip_direction": rng.uniform(0, 360, 40),
        }
    )
    a = kinematic_analysis(p, friction_angle=30, max_pairs=100, rng=1, **SLOPE)
    b = kinematic_analysis(p, friction_angle=30, max_pairs=100, rng=1, **SLOPE)
    wa = a[a["mode"] == "wedge_sliding"]
    assert 0 < len(wa) <= 100
    pd.testing.assert_frame_equal(a, b)
