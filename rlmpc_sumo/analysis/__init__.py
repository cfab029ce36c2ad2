"""Analyses of finished results folders (`rlmpc-sumo analyze ...`): each reads the CSVs and
JSON files that `reproduce`, `train` or `evaluate` wrote; the studies that score checkpoints or
rules (mask, safety, rescore, learned, rules, sumo_drivers, transfer) also run the episodes
they miss into their --out folder, and their help says so ("runs them").

table1 (the paper's Table I with the mask's rows), compare (MPC against SM, or one
reproduction against another, paired on the test episodes), transfer (one reproduction's
agents on another's episodes, so the two pair), learning_speed (the learning curves at fixed
budgets), failures (failure rates by situation), baselines (what the policies do against the
fixed actions), memory (RSS growth of training runs), mask (the infeasible mask study); output
holds the rules of where they write.

Where they write: without `--out` an analysis prints its result and writes nothing; with
`--out FOLDER` it also writes its files there (the folder is created if missing). It never
overwrites a file whose content would change unless `--force` is given, so re-making a
committed table from its CSVs (`--out` naming the results folder) leaves it as it is or stops
with a message naming the files that would change.
"""
