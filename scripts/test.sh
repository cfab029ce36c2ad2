#!/usr/bin/env bash
# Set up (if needed) and run lint + the test suite. CI runs exactly this (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# the optional extras are tested too: the SB3 client example and env checker (~4 s to
# install), the Ray backend of sweep / reproduce (~15 s)
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev,sb3,ray]"
.venv/bin/ruff check rlmpc_sumo tests scripts
.venv/bin/ruff format --check rlmpc_sumo tests scripts
# two test processes (pytest-xdist): the suite is mostly single-process work, 2 cores here
.venv/bin/python -m pytest -q -n 2 "$@"
