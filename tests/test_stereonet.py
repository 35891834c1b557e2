"""Stereonet and rose figures: element counts, SVG and PNG output, atomic writes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from jointmap.analysis.stereonet import plot_rose, plot_stereonet, save_figure


def _planes(n_per_set=10, n_free=5, seed=0):
    rng = np.random.default_rng(seed)
    means = [(72, 285), (45, 156), (12, 30)]
    rows = []
    for sid, (dip, dd) in enumerate(means):
        for _ in range(n_per_set):
            rows.append((sid, np.clip(rng.normal(dip, 3), 0, 90), rng.normal(dd, 4) % 360))
    for _ in range(n_free):
        rows.append((-1, rng.uniform(0, 90), rng.uniform(0, 360)))
    df = pd.DataFrame(rows, columns=["set_id", "dip", "dip_direction"])
    df.insert(0, "plane_id", np.arange(len(df)))
    return df


SETS = pd.DataFrame(
    {
        "set_id": [0, 1, 2],
        "dip": [72.0, 45.0, 12.0],
        "dip_direction": [285.0, 156.0, 30.0],
        "alpha95_deg": [2.0, 3.0, 4.0],
    }
)


def _net(fig):
    return next(a for a in fig.axes if hasattr(a, "pole"))


def _n_poles(fig):
    ax = _net(fig)
    return sum(
        len(line.get_xdata())
        for line in ax.get_lines()
        if (line.get_gid() or "").startswith("poles-set-")
    )


def test_stereonet_svg_and_png(tmp_path):
    planes = _planes()
    fig = plot_stereonet(
        planes,
        SETS,
        slope_dip=65,
        slope_dip_direction=200,
        friction_angle=32,
        intersections=pd.DataFrame({"trend": [206.8], "plunge": [32.3]}),
    )
    assert _n_poles(fig) == 35
    gids = {a.get_gid() for a in _net(fig).get_children()}
    for gid in (
        "slope-face",
        "friction-cone",
        "daylight-envelope",
        "lateral-limit",
        "set-plane-0",
        "alpha95-2",
        "intersections",
        "density",
    ):
        assert gid in gids, gid
    svg = save_figure(fig, tmp_path / "stereonet.svg")
    png = save_figure(fig, tmp_path / "stereonet.png")
    text = svg.read_text()
    assert text.lstrip().startswith("<?xml") and 'id="poles-set-0"' in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stereonet.png", "stereonet.svg"]


def test_cardinal_points_sit_on_the_circle_inside_the_figure():
    """N / E / S / W are drawn just outside the net's circle, at its top, right, bottom and
    left, and inside the figure (the legend beside the net makes the axes box wider than
    the circle; mplstereonet's own azimuth labels followed that box: E off the circle, W
    clipped)."""
    fig = plot_stereonet(_planes(), SETS, slope_dip=65, slope_dip_direction=200, title="t")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    r = canvas.get_renderer()
    ax = _net(fig)
    circ = ax.get_window_extent(r)  # square after the equal aspect: the circle's box
    assert circ.width == pytest.approx(circ.height, rel=0.01)
    cx, cy = (circ.x0 + circ.x1) / 2, (circ.y0 + circ.y1) / 2
    txt = {t.get_text(): t.get_window_extent(r) for t in ax.texts if t.get_gid() == "cardinal"}
    assert sorted(txt) == ["E", "N", "S", "W"]
    tol = 0.03 * circ.width
    n, e, s, w = txt["N"], txt["E"], txt["S"], txt["W"]
    assert abs((n.x0 + n.x1) / 2 - cx) < tol and circ.y1 <= n.y0 < circ.y1 + tol
    assert abs((s.x0 + s.x1) / 2 - cx) < tol and circ.y0 - tol < s.y1 <= circ.y0
    assert abs((e.y0 + e.y1) / 2 - cy) < tol and circ.x1 <= e.x0 < circ.x1 + tol
    assert abs((w.y0 + w.y1) / 2 - cy) < tol and circ.x0 - tol < w.x1 <= circ.x0
    fw, fh = fig.bbox.width, fig.bbox.height
    for b in txt.values():
        assert 0 <= b.x0 and b.x1 <= fw and 0 <= b.y0 and b.y1 <= fh
    # the title clears the N label
    title = ax.title.get_window_extent(r)
    assert title.y0 >= n.y1


def test_stereonet_nan_and_empty(tmp_path):
    planes = _planes()
    planes.loc[3, "dip"] = np.nan
    assert _n_poles(plot_stereonet(planes)) == 34
    fig = plot_stereonet(planes.iloc[:0], slope_dip=60, slope_dip_direction=0, friction_angle=30)
    assert _n_poles(fig) == 0
    assert save_figure(fig, tmp_path / "empty.png").stat().st_size > 0
    with pytest.raises(ValueError, match="suffix|end in"):
        save_figure(fig, tmp_path / "x.jpg2")


def test_rose_is_bidirectional(tmp_path):
    planes = _planes()
    fig = plot_rose(planes, bin_width_deg=10)
    bars = [p for p in fig.axes[0].patches if p.get_gid() == "rose"]
    assert len(bars) == 36
    heights = np.array([b.get_height() for b in bars])
    assert heights.sum() == 2 * len(planes)
    np.testing.assert_array_equal(heights[:18], heights[18:])
    save_figure(fig, tmp_path / "rose.svg")
    with pytest.raises(ValueError, match="bin_width_deg"):
        plot_rose(planes, bin_width_deg=7)


def test_several_intersections_are_drawn():
    import pandas as pd

    from jointmap.analysis.stereonet import plot_stereonet

    its = pd.DataFrame({"trend": [10.0, 120.0, 250.0], "plunge": [20.0, 35.0, 60.0]})
    fig = plot_stereonet(
        None, None, slope_dip=65, slope_dip_direction=200, friction_angle=30, intersections=its
    )
    lines = [a for ax in fig.axes for a in ax.get_lines() if a.get_gid() == "intersections"]
    assert sum(len(li.get_xdata()) for li in lines) == 3


_RENDER = """
import sys
sys.path.insert(0, sys.argv[1])
from test_stereonet import SETS, _planes
from jointmap.analysis.stereonet import plot_rose, plot_stereonet, save_figure
fig = plot_stereonet(
    _planes(), SETS, slope_dip=65, slope_dip_direction=200, friction_angle=30, lateral_limit=20
)
save_figure(fig, sys.argv[2] + "/net.svg")
save_figure(fig, sys.argv[2] + "/net.png", dpi=80)
save_figure(plot_rose(_planes()), sys.argv[2] + "/rose.svg")
"""


def test_figures_are_byte_identical_across_runs(tmp_path):
    """Two runs on the same input write the same bytes (no date, fixed SVG id salt)."""
    import subprocess
    import sys
    from pathlib import Path

    import matplotlib

    here = str(Path(__file__).parent)
    for run in ("a", "b"):
        (tmp_path / run).mkdir()
        res = subprocess.run(
            [sys.executable, "-c", _RENDER, here, str(tmp_path / run)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, res.stderr[-2000:]
    for name in ("net.svg", "net.png", "rose.svg"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    svg = (tmp_path / "a" / "net.svg").read_text()
    assert "<dc:date>" not in svg and 'id="slope-face"' in svg
    # In-process too, and the salt is set for the save only (no global side effect).
    fig = plot_stereonet(_planes(), SETS, slope_dip=65, slope_dip_direction=200)
    first = save_figure(fig, tmp_path / "c1.svg").read_bytes()
    assert save_figure(fig, tmp_path / "c2.svg").read_bytes() == first
    assert matplotlib.rcParams["svg.hashsalt"] is None


def test_legend_names_every_overlay():
    """Each kinematic overlay drawn has a legend entry with its value (friction circle and
    lateral limits carried none, so the red circle and the dotted lines were unexplained)."""
    fig = plot_stereonet(_planes(), SETS, slope_dip=65, slope_dip_direction=200, friction_angle=32)
    labels = [t.get_text() for t in _net(fig).get_legend().get_texts()]
    for want in ("slope 65/200", "friction circle 32°", "daylight envelope", "lateral limits ±20°"):
        assert want in labels, labels
    assert sum(lab.startswith("lateral limits") for lab in labels) == 1
