#!/usr/bin/env bash
# Creates .venv with torch (CPU build) first, then zoo and its pinned dependencies, and makes sure
# the EGL/Mesa libraries that MuJoCo's offscreen renderer needs are present. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
EGL_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libglvnd0"

have_egl() {
  ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1 ' && ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so.0 '
}
if ! have_egl; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing EGL/Mesa for offscreen rendering: $EGL_PACKAGES"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $EGL_PACKAGES >/dev/null
  fi
  have_egl || { echo "setup: EGL/Mesa libraries missing: install the Debian packages: $EGL_PACKAGES" >&2; exit 1; }
fi

stamp=.venv/.zoo-installed
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ]; then exit 0; fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first, pinned: the range in pyproject.toml accepts it, so nothing pulls a multi-GB CUDA build
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[dev]"
touch "$stamp"
