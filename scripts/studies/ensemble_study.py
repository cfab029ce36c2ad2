"""Are the remaining failures the episodes' or the seeds'? Act on the mean Q of several seeds.

Each checkpoint keeps its own recurrent state; at every decision the ensemble takes the allowed
action with the highest Q averaged over the checkpoints (beyond the paper; a diagnostic, not a
learner: K seeds are K times the training). If the seeds fail on different test episodes
(`rlmpc-sumo analyze compare`), their average may fail on fewer. One checkpoint alone gives its
own greedy evaluation, episode for episode (tested).

    python scripts/studies/ensemble_study.py --out results/protocol_v2/ensemble/sm_single \
        --checkpoints results/protocol_v2/runs/sm_single_s*/checkpoints/final.pt

Writes episodes.csv (the columns of `rlmpc-sumo evaluate`), summary.json and run.json into
`--out`; test episodes: seed set 7, as `reproduce` scores its checkpoints. Several ensembles
(e.g. one per seed) pooled, with the reproduce tables' two-level bootstrap interval:

    python scripts/studies/ensemble_study.py \
        --pool results/protocol_v2/ensemble/sm_single_s*_best_final
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from rlmpc_sumo.config import to_dict
from rlmpc_sumo.env import IntersectionEnv
from rlmpc_sumo.errors import ConfigError, RlmpcError
from rlmpc_sumo.experiment.statistics import bootstrap_rate
from rlmpc_sumo.record.records import EPISODE_COLUMNS, CsvAppender
from rlmpc_sumo.rollout.episodes import DECISION_COLUMNS, episode_seed, run_episode
from rlmpc_sumo.rundir import prepare_run_dir, strict_json, write_run_info
from rlmpc_sumo.train.evaluate import load_policy
from rlmpc_sumo.train.metrics import outcome_summary


def load_ensemble(checkpoints: list[Path]):
    """The agents and their common env config (the same env for every checkpoint)."""
    if not checkpoints:
        raise ConfigError("give at least one checkpoint with --checkpoints")
    loaded = [load_policy(Path(c)) for c in checkpoints]
    env_cfg = loaded[0][1].env
    for path, (_, cfg) in zip(checkpoints, loaded, strict=True):
        if to_dict(cfg.env) != to_dict(env_cfg):
            raise ConfigError(f"{path} was trained in another env than {checkpoints[0]}")
    return [agent for agent, _ in loaded], env_cfg


def mean_q_policy(agents):
    """policy(obs, mask): the allowed action of highest mean Q; every agent's state advances."""
    for agent in agents:
        agent.reset_episode()

    def policy(obs, mask):
        q = np.mean([agent.q_values(obs) for agent in agents], axis=0)
        return int(np.argmax(np.where(mask, q, -np.inf)))

    return policy


def run(checkpoints: list[Path], out: Path, episodes: int, seed: int) -> dict:
    agents, env_cfg = load_ensemble(checkpoints)
    out = prepare_run_dir(out)
    write_run_info(out, {"checkpoints": [str(c) for c in checkpoints], "episodes": episodes}, seed)
    table = CsvAppender(out / "episodes.csv", EPISODE_COLUMNS + DECISION_COLUMNS)
    outcomes, switches = [], []
    env = IntersectionEnv(env_cfg)
    try:
        for i in tqdm(range(episodes), unit="ep", desc="ensemble"):
            r = run_episode(
                env, mean_q_policy(agents), i, episode_seed(seed, i), "dqn_mean_q", seed
            )
            table.append([r.episode_row])
            outcomes.append(r.outcome)
            switches.append(r.episode_row["switches"])
    finally:
        env.close()
    summary = outcome_summary(pd.Series(outcomes))
    summary.update(
        {
            "checkpoints": [str(c) for c in checkpoints],
            "scenario": env_cfg.scenario,
            "controller": env_cfg.controller,
            "seed": seed,
            "switches_median": float(np.median(switches)),
        }
    )
    (out / "summary.json").write_text(strict_json(summary, indent=2) + "\n")  # NaN: null
    return summary


def pooled(folders: list[Path]) -> str:
    """Success and collision of several ensembles' episodes.csv, pooled (runs, then episodes)."""
    frames = [pd.read_csv(Path(f) / "episodes.csv") for f in folders]
    parts = [f"{len(frames)} x {len(frames[0])} episodes:"]
    for name in ("success", "collision"):
        per_run = [(f.outcome == name).to_numpy(float) for f in frames]
        rate, lo, hi = bootstrap_rate(per_run, 2000, np.random.default_rng(0))
        parts.append(f"{name} {rate:.3f} [{lo:.3f}, {hi:.3f}]")
    per_run = " / ".join(f"{(f.outcome == 'success').mean():.3f}" for f in frames)
    return " ".join(parts) + f" (success per run {per_run})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoints", type=Path, nargs="+")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--pool", type=Path, nargs="+", help="ensemble folders to pool instead")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7, help="test seed set (reproduce's: 7)")
    args = ap.parse_args()
    if args.pool:
        print(pooled(args.pool))
        return
    if not (args.checkpoints and args.out):
        ap.error("give --checkpoints and --out (or --pool)")
    try:
        s = run(args.checkpoints, args.out, args.episodes, args.seed)
    except RlmpcError as err:
        raise SystemExit(f"error: {err}") from None
    print(
        f"{len(args.checkpoints)} checkpoints, {s['n_episodes']} episodes: success "
        f"{s['success_rate']:.3f} [{s['success_rate_lo']:.3f}, {s['success_rate_hi']:.3f}], "
        f"collision {s['collision_rate']:.3f}, timeout {s['timeout_rate']:.3f}, "
        f"median switches {s['switches_median']:g}"
    )


if __name__ == "__main__":
    main()
