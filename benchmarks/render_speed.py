"""Render speed of synthetic UAV imagery, one core (numba 1 thread).

    .venv/bin/python benchmarks/render_speed.py [--big]

Writes ``benchmarks/results/render_speed.md``: seconds per image (cast + shade, the light
map and model build excluded: they are per site) for 1024 x 768 on each scenario and, with
``--big``, 4000 x 3000 on one scenario.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numba
import numpy as np

from jointmap.io import atomic_output
from jointmap.synth import SCENARIOS, SlopeModel
from jointmap.synth.cameras import Intrinsics, flight_plan
from jointmap.synth.render import LightMap, cast_view, shade, sun_direction


def time_views(model, w, h, n, light):
    intr = Intrinsics.from_hfov(w, h, 70.0)
    poses = flight_plan(model, intr, max(n, 6), seed=1)
    out = []
    for p in poses[:n]:
        t0 = time.perf_counter()
        geo = cast_view(model, p, intr)
        t1 = time.perf_counter()
        shade(model, geo, intr, light)
        t2 = time.perf_counter()
        out.append((t1 - t0, t2 - t1, geo.n_cast / (w * h)))
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--big", action="store_true")
    ap.add_argument("--n", type=int, default=3)
    args = ap.parse_args()
    numba.set_num_threads(1)
    rows = []
    for name in sorted(SCENARIOS):
        m = SlopeModel.build(SCENARIOS[name], 1)
        t0 = time.perf_counter()
        light = LightMap.build(m, sun_direction(m, np.random.default_rng(0)))
        tl = time.perf_counter() - t0
        time_views(m, 160, 120, 1, light)  # compile
        sizes = [(1024, 768)] + ([(4000, 3000)] if args.big and name == "limestone_blocky" else [])
        for w, h in sizes:
            r = time_views(m, w, h, args.n if w < 2000 else 1, light)
            rows.append((name, f"{w}x{h}", r[:, 0].mean(), r[:, 1].mean(), r.sum(1).mean(),
                         r[:, 2].mean(), tl))  # fmt: skip
            print(rows[-1], flush=True)
    lines = [
        "# Render speed (synthetic UAV imagery)",
        "",
        f"One core (numba 1 thread), {platform.processor() or platform.machine()}; "
        "seconds per image, mean over the first views of a 12-image flight (hfov 70 deg).",
        "The light map (per site, reused by every image) is listed separately.",
        "",
        "| scenario | size | cast s | shade s | total s/image | rays cast / pixel | light map s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.2f} | {r[5]:.3f} | {r[6]:.1f} |"
        )
    out = Path(__file__).parent / "results" / "render_speed.md"
    with atomic_output(out) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
