"""Shared fixtures: small synthetic sites generated once per test session."""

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


@pytest.fixture(scope="session")
def small_site(tmp_path_factory) -> Path:
    """A 40 000-point synthetic site (first scenario, seed 3) with truth, generated once."""
    from jointmap.synth import SCENARIOS, generate_site

    out = tmp_path_factory.mktemp("sites") / "small"
    generate_site(sorted(SCENARIOS)[0], n_points=40_000, seed=3, out_dir=out)
    return out
