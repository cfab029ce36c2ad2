#!/usr/bin/env bash
# Set up (if needed) and run lint + the test suite. CI runs exactly this (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
# the optional extras are tested too: the SB3 client example and env checker, the Ray backend
# of sweep / reproduce, TensorBoard logging, highway-env beside this env (bench_highway)
EXTRAS=dev,sb3,ray,tensorboard,bench bash scripts/setup.sh
.venv/bin/ruff check rlmpc_sumo tests scripts
.venv/bin/ruff format --check rlmpc_sumo tests scripts
# tiers: tests/unit (no SUMO), tests/sumo (a simulation), tests/smoke (end to end); all run
# here (`-m unit` alone is the fast tier). Two test processes (pytest-xdist), one per core;
# loadgroup keeps the tests that share a module's trained runs (xdist_group) on one worker
.venv/bin/python -m pytest -q -n 2 --dist loadgroup "$@"
