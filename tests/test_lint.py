"""Static checks: ruff (lint + format), snakefmt and snakemake --lint over the repository."""

from __future__ import annotations

import subprocess

from conftest import tool

from jointmap.config import REPO_ROOT


def _run(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)


def test_ruff_check():
    res = _run(tool("ruff"), "check", ".")
    assert res.returncode == 0, res.stdout + res.stderr


def test_ruff_format():
    res = _run(tool("ruff"), "format", "--check", ".")
    assert res.returncode == 0, res.stdout + res.stderr


def test_snakefmt():
    res = _run(tool("snakefmt"), "--check", "Snakefile", "rules")
    assert res.returncode == 0, res.stdout + res.stderr


def test_snakemake_lint():
    res = _run(tool("snakemake"), "--lint", "--cores", "1")
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "Congratulations, your workflow is in a good condition" in out, out
