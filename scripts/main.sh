#!/usr/bin/env bash
# Set up (if needed) and run the main job: a short real training of the MPC agent on the
# single crossing, its evaluation on 300 greedy episodes, and the figures. Output folder:
# runs/quickstart (or $1); a previous quickstart folder there is replaced.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${1:-runs/quickstart}
BIN=.venv/bin/rlmpc-sumo
rm -rf "$OUT"
mkdir -p "$OUT"
$BIN train --scenario single --controller mpc --episodes 400 --seed 1 \
  --eval-every 200 --eval-episodes 100 --epsilon-decay-episodes 300 --learning-starts 1000 \
  --eval-fixed-actions take_way,give_way \
  --out "$OUT/train"
$BIN evaluate --checkpoint "$OUT/train/checkpoints/best.pt" --episodes 300 --out "$OUT/eval"
$BIN plot curve "$OUT/train" --out "$OUT/curve.png"
$BIN plot intentions --out "$OUT/intentions.png"
echo "results in $OUT: train/ (train_episodes.csv, evals.csv, checkpoints), eval/ (episodes.csv, trips.csv, summary.json), curve.png, intentions.png"
