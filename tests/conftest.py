"""Shared test helpers: tool paths, running the workflow, site-table rows of synthetic sites."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from jointmap.config import REPO_ROOT

BIN = Path(sys.executable).parent


def tool(name: str) -> str:
    """Path of a console script installed beside this Python (the .venv), else on PATH."""
    found = shutil.which(name, path=str(BIN)) or shutil.which(name)
    assert found, f"{name} is not installed (run envs/setup.sh)"
    return found


def load_benchmark(name: str, module: str | None = None):
    """Import ``benchmarks/<name>.py`` (not a package) as module ``module`` (default
    ``name``), registered in ``sys.modules`` so its own imports of it resolve."""
    import importlib.util

    module = module or name
    spec = importlib.util.spec_from_file_location(module, REPO_ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[module] = mod
    spec.loader.exec_module(mod)
    return mod


def run_snakemake(workdir: Path, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run the repository's workflow in ``workdir`` and capture its output."""
    cmd = [
        tool("snakemake"),
        "--snakefile",
        str(REPO_ROOT / "Snakefile"),
        "--directory",
        str(workdir),
        "--cores",
        "2",
        *args,
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


EXAMPLE_SITE = REPO_ROOT / "resources" / "example_site"


def site_row(site_dir: Path, name: str) -> dict:
    """A site-table row for a synthetic site folder (cloud + truth + site.yaml)."""
    import yaml

    doc = yaml.safe_load((site_dir / "site.yaml").read_text())
    cloud = next(p for p in (site_dir / "cloud.laz", site_dir / "cloud.las") if p.exists())
    return {
        "site": name,
        "cloud": str(cloud),
        "truth": str(site_dir / "truth"),
        "slope_dip_direction": doc["slope"]["dip_direction"],
        "slope_dip": doc["slope"]["dip"],
        "friction_angle": doc["friction_angle"],
    }


@pytest.fixture
def one_torch_thread():
    """Tiny models run several times faster on one thread on a busy 2-core machine."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
