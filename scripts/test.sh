#!/usr/bin/env bash
# Set up (if needed) and run lint + the test suite. CI runs exactly this (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check rlmpc_sumo tests scripts
.venv/bin/ruff format --check rlmpc_sumo tests scripts
.venv/bin/python -m pytest -q "$@"
