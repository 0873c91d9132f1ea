#!/usr/bin/env bash
# Install what VRobotix needs on a fresh Debian machine: system packages where missing, uv, and the locked
# Python environment. Safe to run again: it only installs what is not there yet.
set -euo pipefail
cd "$(dirname "$0")/.."

# System packages: Chromium (dashboard and client tests), ffmpeg (video decoding for LeRobot datasets), Mesa GL
# for headless rendering (EGL by default, OSMesa as fallback). Add names here.
APT_PACKAGES=(chromium ffmpeg libosmesa6 libegl1 libgl1-mesa-dri)
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing system packages: ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi

if ! command -v uv >/dev/null 2>&1; then
  echo "installing uv"
  python3 -m pip install --quiet --disable-pip-version-check uv
fi
# Bytecode compiled at install: with PYTHONDONTWRITEBYTECODE set (as on these machines) every process would
# otherwise compile numba, torch and the rest from source at each start (a sim-worker took 9 s to import, not 2).
uv sync --frozen --quiet --compile-bytecode
.venv/bin/python -m compileall -q -j 0 schemas/src services/*/src src >/dev/null
# The sim-worker's compiled IK kernels into numba's cache (20-30 s the first time, about a second after that).
uv run --frozen python -c "from vrx_sim.control.ik import compile_kernels; compile_kernels()"
