#!/usr/bin/env bash
# Idempotent setup of jointmap on a fresh machine: Debian packages, PDAL, .venv with pinned pips.
# Usage: bash envs/setup.sh            (from the repository root; re-running is a no-op when done)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
say() { echo "[setup] $*" >&2; }

# 1. Debian packages (as root; others are told what to install).
missing=()
while read -r pkg; do
  [ -z "$pkg" ] && continue
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done < <(grep -vE '^\s*(#|$)' envs/apt.txt)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    say "missing system packages: ${missing[*]} (install them with your package manager)"
  fi
fi

# 2. PDAL C++ library >= 2.7 (no Debian/PyPI package here: the vendored build in ../shared).
pdal_ok() {
  local have; have=$(pdal-config --version 2>/dev/null || true)
  [ -n "$have" ] && [ "$(printf '2.7\n%s\n' "$have" | sort -V | head -1)" = "2.7" ]
}
if ! pdal_ok; then
  vendor="$root/../shared/vendor/pdal/install-pdal.sh"
  if [ -f "$vendor" ] && [ "$(id -u)" = 0 ]; then
    say "installing PDAL 2.8.4 from ../shared/vendor/pdal"
    bash "$vendor" >&2
  else
    say "PDAL >= 2.7 not found. Install it first: with conda, 'conda install -c conda-forge pdal python-pdal';"
    say "on Debian/Ubuntu/Fedora/Homebrew, your OS package 'pdal' (and its -dev package), then re-run this script."
    exit 1
  fi
fi

# 3. Python virtual environment with the pinned requirements (skipped when already up to date).
py=${PYTHON:-python3.11}
command -v "$py" >/dev/null || py=python3
stamp=.venv/.jointmap-setup
want=$(cat envs/requirements.txt envs/constraints.txt pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && .venv/bin/python -c "import jointmap" 2>/dev/null; then
  say ".venv is up to date"
  exit 0
fi
[ -x .venv/bin/python ] || { say "creating .venv with $py"; "$py" -m venv .venv; }
pipq() { .venv/bin/python -m pip -q --disable-pip-version-check "$@" 2> >(grep -v "^WARNING: Location" >&2); }
say "installing torch==2.13.0 (CPU build)"
pipq install torch==2.13.0
say "installing pinned requirements (envs/requirements.txt, envs/constraints.txt)"
pipq install -r envs/requirements.txt -c envs/constraints.txt
pipq install --no-deps --no-build-isolation -e . 2>/dev/null || pipq install --no-deps -e .
.venv/bin/python -c "import jointmap, pdal, laspy, open3d, pycolmap, torch, snakemake" \
  || { say "import check failed"; exit 1; }
echo "$want" > "$stamp"
say "done: $(.venv/bin/python --version), jointmap $(.venv/bin/python -c 'import jointmap; print(jointmap.__version__)')"
