#!/usr/bin/env bash
# The main job on one machine (embedded default): scripted operators collect every task of the paper with both
# modalities, and the paper's metrics table is printed. Extra arguments go to `vrobotix demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec uv run vrobotix demo "$@"
