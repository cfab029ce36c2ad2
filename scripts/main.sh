#!/usr/bin/env bash
# Set up (if needed) and run the main job into runs/quickstart.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${1:-runs/quickstart}
rm -rf "$OUT"
.venv/bin/rlmpc-sumo simulate --scenario double --episodes 200 --seed 1 --out "$OUT"
.venv/bin/rlmpc-sumo plot intentions --out "$OUT/intentions.png"
echo "results in $OUT: episodes.csv, trips.csv, intentions.png, config.json, run.json"
