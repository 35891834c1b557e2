"""The conda env file, the pip pins and the full constraints agree; every rule has conda:."""

from __future__ import annotations

import re

import yaml

from jointmap.config import REPO_ROOT

ENVS = REPO_ROOT / "envs"


def _pins(lines) -> dict[str, str]:
    out = {}
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if not line or line.startswith("-"):
            continue
        name, _, version = line.partition("==")
        assert version, f"unpinned requirement: {line!r}"
        out[re.sub(r"[-_.]+", "-", name.lower())] = version.strip()
    return out


def test_requirements_pinned_and_in_constraints():
    reqs = _pins((ENVS / "requirements.txt").read_text().splitlines())
    cons = _pins((ENVS / "constraints.txt").read_text().splitlines())
    assert reqs["torch"] == "2.13.0"
    for name in ("snakemake", "pycolmap", "kiss-icp", "open3d", "pdal", "laspy", "lazrs"):
        assert name in reqs, name
    for name, version in reqs.items():
        assert cons.get(name) == version, (
            f"{name}: requirements {version}, constraints {cons.get(name)}"
        )


def test_conda_env_matches_pip_pins():
    env = yaml.safe_load((ENVS / "jointmap.yaml").read_text())
    reqs = _pins((ENVS / "requirements.txt").read_text().splitlines())
    deps = env["dependencies"]
    pip = next(d["pip"] for d in deps if isinstance(d, dict) and "pip" in d)
    conda = {
        d.split("=")[0].strip(): d.split("=", 1)[1].strip("= ")
        for d in deps
        if isinstance(d, str) and "=" in d
    }
    pip_pins = _pins(pip)
    # pdal's Python bindings come from conda-forge (python-pdal) in the conda env.
    assert conda["python-pdal"] == reqs.pop("pdal")
    assert conda["python"] == "3.11"
    assert pip_pins == reqs
    assert "-e .." in pip


def test_every_rule_declares_conda_env():
    for smk in sorted((REPO_ROOT / "rules").glob("*.smk")):
        text = smk.read_text()
        n_rules = len(re.findall(r"^rule \w+:", text, flags=re.M))
        n_conda = len(re.findall(r"^\s+conda:\s*\n\s+\"\.\./envs/jointmap\.yaml\"", text, re.M))
        assert n_conda == n_rules, f"{smk.name}: {n_rules} rules, {n_conda} conda: directives"
