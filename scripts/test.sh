#!/usr/bin/env bash
# Set up (if needed) and run lint + the test suite. CI runs exactly this (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# the SB3 client example and the SB3 env checker are tested too (optional extra, ~4 s)
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev,sb3]"
.venv/bin/ruff check rlmpc_sumo tests scripts
.venv/bin/ruff format --check rlmpc_sumo tests scripts
.venv/bin/python -m pytest -q "$@"
