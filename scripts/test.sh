#!/usr/bin/env bash
# The whole test suite, as CI runs it: install, start the services the tests need, lint, type-check, test.
# Extra arguments go to pytest (e.g. -k replay).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
bash scripts/services.sh

uv run ruff check .
uv run ruff format --check .
uv run mypy
uv run python schemas/tools/generate.py --check || { echo "generated protobuf code is stale: run uv run python schemas/tools/generate.py"; exit 1; }

set +e
uv run pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: that is a failure"
  exit 1
fi
exit "$rc"
