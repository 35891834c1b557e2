"""Speed of the synthetic site generator (``jointmap.synth.generate_site``).

Runs each (scenario, n_points) in a fresh subprocess and records wall time (model build,
scan, total from site.yaml) and peak RSS; prints a markdown table and writes
``benchmarks/results/synth_speed.md``.

    python benchmarks/synth_speed.py                       # 1 M for every scenario + 12.8 M once
    python benchmarks/synth_speed.py --sizes 1000000 --scenarios limestone_blocky
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, resource, sys, time, yaml
from jointmap.synth import generate_site
name, n, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
t0 = time.perf_counter()
info = generate_site(name, n_points=n, seed=1, out_dir=out)
wall = time.perf_counter() - t0
site = yaml.safe_load(open(info.site_yaml))
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
print(json.dumps(dict(wall=wall, rss_gb=rss, **site["timing_s"])))
"""


def run(name: str, n: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-c", CHILD, name, str(n), tmp],
            capture_output=True,
            text=True,
            check=True,
        )
        res = json.loads(p.stdout.strip().splitlines()[-1])
        res["process_s"] = time.perf_counter() - t0
        return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", nargs="*", default=None)
    ap.add_argument("--sizes", nargs="*", type=int, default=[1_000_000])
    ap.add_argument("--big", type=int, default=12_800_000, help="run once (first scenario)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "synth_speed.md"))
    a = ap.parse_args()
    from jointmap.synth import SCENARIOS

    names = a.scenarios or sorted(SCENARIOS)
    jobs = [(s, n) for s in names for n in a.sizes]
    if a.big:
        jobs.append((names[0], a.big))
    lines = [
        "| scenario | points | model s | scan s | total s | peak RSS GiB |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for s, n in jobs:
        r = run(s, n)
        lines.append(
            f"| {s} | {n:,} | {r['model']:.1f} | {r['scan']:.1f} | {r['total']:.1f} "
            f"| {r['rss_gb']:.2f} |"
        )
        print(lines[-1], flush=True)
    head = (
        "# synth speed\n\n"
        f"`python benchmarks/synth_speed.py` on {os.cpu_count()} CPU cores (shared), "
        "default raster resolution 0.03 m, seed 1, numba caches warm.\n\n"
    )
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(head + "\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
