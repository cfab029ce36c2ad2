"""Experiments: many training runs, their evaluations and baselines, and their tables.

protocol (config, folder layout) -> tasks (train / evaluate / baseline, idempotent) ->
runners (local processes or Ray; `reproduce`, `sweep`) -> statistics -> summaries;
variants reads a sweep file. `rlmpc-sumo reproduce` and `rlmpc-sumo sweep` call the runners.
"""
