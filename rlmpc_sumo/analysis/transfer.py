"""One reproduction's agents scored in another's world, so that the two can be paired.

Two reproductions trained in different envs (protocol v3 before issue 46's feasible starts,
protocol v4 after) have different test episodes under the same seed set, so
`analyze compare --against` cannot pair them. This scores the final checkpoints of
`--results` on the test episodes of `--env-of`: each agent keeps its own observation, reward,
controller and prediction (the MPC agents behind the default safety layer, the infeasible mask
with the least-violation fallback; the SM agents as trained), and takes the other folder's
world (`WORLD`: SUMO options, background traffic, where episodes start and end), test seed set
and number of test episodes.

    rlmpc-sumo analyze transfer --results results/protocol_v3 --env-of results/protocol_v4 \\
        --out results/protocol_v3_in_v4
    rlmpc-sumo analyze compare --results results/protocol_v4 --against results/protocol_v3_in_v4

OUT/evals/<run>_final/ has one evaluation per checkpoint (resumable: one with its summary.json
and all its episodes is kept); OUT/config.json is the resolved config these evaluations ran
under (the agents' own with the other world), transfer.md their rates.
"""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.mask import reproduce_config, seed_of
from rlmpc_sumo.analysis.safety import MASK, agents
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig, run_name, scenario_label
from rlmpc_sumo.experiment.statistics import bootstrap_rate, episode_outcomes
from rlmpc_sumo.experiment.summaries import markdown_table
from rlmpc_sumo.train.evaluate import deployed, evaluate, load_policy

WORLD = ("sumo", "traffic", "episode")  # EnvConfig fields that make the episodes; the rest
# (observation, reward, mpc, constraints, prediction, ...) is the agent's
BOOTSTRAP = 2000  # resamples per interval


def in_world(agent_env: EnvConfig, world: EnvConfig) -> EnvConfig:
    """The agent's env with the episodes of `world`."""
    return replace(agent_env, **{name: getattr(world, name) for name in WORLD})


def transferred_config(source: ReproduceConfig, target: ReproduceConfig) -> ReproduceConfig:
    """`source`'s agents on `target`'s test episodes behind the default safety layer: what
    OUT/config.json records (so `analyze rules` on OUT runs the rules behind that layer too)."""
    scenarios = tuple(s for s in source.scenarios if s in target.scenarios)
    if not scenarios:
        raise ConfigError(
            f"no scenario in both folders ({', '.join(source.scenarios)} against "
            f"{', '.join(target.scenarios)}): the agents have no test episodes there"
        )
    env = in_world(source.train.env, target.train.env)
    safety = replace(source.train.safety, **MASK)  # what the MPC agents are scored behind
    return replace(
        source,
        scenarios=scenarios,
        test_seed=target.test_seed,
        eval_episodes=target.eval_episodes,
        train=replace(source.train, env=env, safety=safety),
    )


def scored_env(checkpoint: Path, controller: str, world: EnvConfig):
    """(env, dqn) a checkpoint is scored with: its deployed ones, the MPC agents behind the
    default safety layer, in `world`."""
    env, dqn = deployed(load_policy(checkpoint)[1])
    if controller == "mpc":
        env = replace(env, **MASK)
    return in_world(env, world), dqn


def planned_config(
    results: Path, env_of: Path, episodes: int | None, seed_set: str
) -> ReproduceConfig:
    """The config `results`' agents are scored under: `env_of`'s world and its test (or
    validation) seed set as test_seed, `episodes` of it (default: as many as `env_of` tests
    on)."""
    source, target = reproduce_config(results), reproduce_config(env_of)
    cfg = replace(transferred_config(source, target), test_seed=seed_of(target, seed_set))
    return cfg if episodes is None else replace(cfg, eval_episodes=episodes)


def run(results: Path, cfg: ReproduceConfig, out: Path, workers: int, show_progress: bool):
    """Evaluate what OUT is missing of `results`' final checkpoints under `cfg`."""
    found = [a for a in agents(results) if a[1] in cfg.scenarios]
    if not found:
        raise ConfigError(f"{results}: no run with a final checkpoint in {cfg.scenarios}")
    for controller, scenario, seed in found:
        name = run_name(controller, scenario, seed)
        dest = out / "evals" / f"{name}_final"
        if _finished(dest, cfg.eval_episodes, cfg.test_seed):
            continue
        shutil.rmtree(dest, ignore_errors=True)
        checkpoint = results / "runs" / name / "checkpoints" / "final.pt"
        env, dqn = scored_env(checkpoint, controller, cfg.train.env)
        evaluate(
            checkpoint, dest, episodes=cfg.eval_episodes, seed=cfg.test_seed, workers=workers,
            show_progress=show_progress, env=env, dqn=dqn,
        )  # fmt: skip


def _finished(folder: Path, episodes: int, seed: int) -> bool:
    """An evaluation with its summary and `episodes` episodes of seed set `seed` (else it is
    run again)."""
    if not ((folder / "summary.json").is_file() and (folder / "episodes.csv").is_file()):
        return False
    frame = pd.read_csv(folder / "episodes.csv")
    return len(frame) == episodes and bool(frame["seed"].eq(seed).all())


def rates(out: Path, cfg: ReproduceConfig) -> pd.DataFrame:
    """Per agent and scenario: the outcome rates over its seeds, with 95 % intervals."""
    rows = []
    rng = np.random.default_rng(0)
    for controller in sorted(cfg.controllers):
        for scenario in sorted(cfg.scenarios, key=scenario_label):
            outcomes = episode_outcomes(out, controller, scenario, "final")
            if outcomes.empty:
                continue
            row = {"agent": controller.upper(), "scenario": scenario_label(scenario)}
            row["seeds"] = outcomes.shape[1]
            for outcome in ("success", "collision", "timeout"):
                per_seed = [outcomes[s].eq(outcome).to_numpy(float) for s in outcomes]
                rate, lo, hi = bootstrap_rate(per_seed, BOOTSTRAP, rng)
                row[outcome] = f"{rate:.3f} [{lo:.3f}, {hi:.3f}]"
            times = episode_outcomes(out, controller, scenario, "final", "time_to_cross_s")
            row["median time to cross"] = (
                f"{times.where(outcomes == 'success').stack().median():.2f} s"
            )
            row["episodes"] = outcomes.size
            rows.append(row)
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame, results: Path, env_of: Path, seed_set: str = "test") -> str:
    pairing = (
        f" Pair them with `rlmpc-sumo analyze compare --results {env_of.name} --against <this "
        "folder>`."
        if seed_set == "test"
        else ""
    )  # compare reads the test evaluations (evals/<run>_final) of both folders
    return (
        f"# {results.name}'s final agents on {env_of.name}'s {seed_set} episodes\n\n"
        f"Each agent with its own observation, controller and prediction (MPC: the infeasible "
        f"mask with the least-violation fallback; SM as trained), in {env_of.name}'s world "
        f"({', '.join(WORLD)}); rates over the seeds with 95 % intervals (seeds, then "
        f"episodes).{pairing}\n\n" + markdown_table(table.to_dict("records"))
    )


def study(
    results: Path,
    env_of: Path,
    out: Path,
    episodes: int | None = None,
    workers: int = 1,
    show_progress: bool = True,
    seed_set: str = "test",
) -> tuple[str, dict[str, str]]:
    """Run what is missing into `out`, then the table ({name: text} under `out`)."""
    if Path(results).resolve() == Path(env_of).resolve():
        raise ConfigError("--results and --env-of are the same folder: nothing to transfer")
    cfg = planned_config(results, env_of, episodes, seed_set)
    run(results, cfg, out, workers, show_progress)
    text = markdown(rates(out, cfg), Path(results), Path(env_of), seed_set)
    files = {
        "config.json": json.dumps(to_dict(cfg), indent=2) + "\n",
        "transfer.md": text,
    }
    return text, files
