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
uv sync --frozen --quiet
# The sim-worker's compiled IK kernels into numba's cache (20-30 s the first time, about a second after that).
uv run --frozen python -c "from vrx_sim.control.ik import compile_kernels; compile_kernels()"
