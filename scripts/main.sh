#!/usr/bin/env bash
# Set up (if needed) and run the main job, into runs/quickstart (or $1; a previous folder there
# is replaced):
#  1. a brief real training of the MPC agent on the single crossing (the pipeline: CSVs,
#     checkpoints), scored on the first N held-out test episodes;
#  2. the committed protocol-v4 MPC agent (seed 1, final checkpoint; intention prediction) with
#     the infeasible mask and the least-violation fallback, re-evaluated on the same N test
#     episodes;
#  3. one of those episodes replayed as a GIF;
#  4. one table: brief agent, committed agent, always take way, the paper
#     (`rlmpc-sumo analyze quickstart`; it also checks that the committed agent's episodes
#     re-ran exactly as committed, and fails if not).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${1:-runs/quickstart}
N=${MAIN_TEST_EPISODES:-100}  # test episodes per evaluation (the committed records hold 300)
BIN=.venv/bin/rlmpc-sumo
RESULTS=results/protocol_v4
AGENT=$RESULTS/runs/mpc_single_s1/checkpoints/final.pt
MASK=(--set env.infeasible_mask=true --set env.infeasible_fallback=least_violation)
rm -rf "$OUT"
mkdir -p "$OUT"

echo "== 1/4 brief training (300 episodes) and its test evaluation"
$BIN train --scenario single --controller mpc --episodes 300 --seed 1 \
  --eval-every 150 --eval-episodes 30 --epsilon-decay-episodes 200 --learning-starts 1000 \
  --eval-fixed-actions take_way --out "$OUT/train"
$BIN evaluate --checkpoint "$OUT/train/checkpoints/final.pt" --episodes "$N" --seed 7 \
  --out "$OUT/brief_eval"

echo "== 2/4 the committed agent on the same test episodes"
$BIN evaluate --checkpoint "$AGENT" --episodes "$N" --seed 7 "${MASK[@]}" \
  --out "$OUT/committed_eval"

echo "== 3/4 one test episode of the committed agent as a GIF"
$BIN replay --checkpoint "$AGENT" --seed 7 --episode 8 "${MASK[@]}" --out "$OUT/episode"

echo "== 4/4 the table"
$BIN analyze quickstart --run "$OUT" --results "$RESULTS" | tee "$OUT/table.md"
echo "results in $OUT: train/ (train_episodes.csv, evals.csv, checkpoints), brief_eval/ and"
echo "committed_eval/ (episodes.csv, trips.csv, summary.json), episode/episode.gif, table.md"
