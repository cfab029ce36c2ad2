"""A reproduction's protocol and folder: its config (the paper's comparison, Table I and Fig. 6),
the paper's figures, run names, and what a folder holds.

Layout of a reproduction folder OUT: `config.json`, `run.json`; `runs/CONTROLLER_SCENARIO_sSEED/`
(a training run: checkpoints, evals.csv, train_episodes.csv); `evals/RUN_final|best/` (the
checkpoint on the held-out test episodes); `baselines/CONTROLLER_SCENARIO_ACTION/` (a fixed action
on the same episodes); the summaries (table.csv, table.md, table1.md, convergence.csv,
dcross.csv, curves.png: `summaries.py`). A folder refuses a re-run with other settings.
"""

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from rlmpc_sumo.agent.dqn import read_checkpoint
from rlmpc_sumo.config import differences, from_dict, to_dict
from rlmpc_sumo.control.mpc import check_braking_rule
from rlmpc_sumo.env.intersection_env import ACTION_NAMES
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.rundir import write_run_info
from rlmpc_sumo.scenario.catalog import load_scenarios
from rlmpc_sumo.train.trainer import TrainConfig, with_free_settings

PAPER = {  # Tram et al. 2019, Table I
    ("sm", "single"): {"success_rate": 0.961, "ctr": 0.72},
    ("sm", "double"): {"success_rate": 0.909, "ctr": 0.93},
    ("mpc", "single"): {"success_rate": 0.973, "ctr": 0.45},
    ("mpc", "double"): {"success_rate": 0.952, "ctr": 0.76},
}


PAPER_CONVERGENCE = {"sm": 4e4, "mpc": 1e4}  # episodes (paper, Fig. 6 text)


@dataclass
class ReproduceConfig:
    """The whole comparison."""

    seeds: tuple[int, ...] = (1, 2, 3)  # training seeds per controller and scenario
    episodes: int = 10_000  # training episodes per run
    eval_episodes: int = 300  # greedy episodes per final/best evaluation (paper protocol)
    eval_seed: int = 2019  # fixed seed set of the evaluations during training (selects best.pt)
    test_seed: int = 7  # a different fixed seed set for the final/best evaluation: best.pt was
    # chosen on the eval_seed set, so scoring it there again would be biased upwards
    workers: int = 0  # rollout processes per run; 0 = one per core
    controllers: tuple[str, ...] = ("sm", "mpc")  # agents compared
    scenarios: tuple[str, ...] = ("single", "double")  # double: d_cross drawn per episode
    baseline_actions: tuple[str, ...] = ACTION_NAMES  # fixed-action policies scored on the
    # same test episodes: what the DQN must beat; all six give the hindsight ceiling
    convergence_tolerance: float = 0.01  # within 1 point of the final plateau
    bootstrap_samples: int = 2000  # resamples for the intervals
    train: TrainConfig = field(default_factory=TrainConfig)  # everything else of a run


def scenario_label(scenario: str) -> str:
    """A scenario as a folder and table name: a spec path by its file's stem."""
    return Path(scenario).stem if scenario.endswith(".toml") else scenario


def run_name(controller: str, scenario: str, seed: int) -> str:
    return f"{controller}_{scenario_label(scenario)}_s{seed}"


def baseline_name(controller: str, scenario: str, action: str) -> str:
    """The folder of a fixed-action baseline in baselines/."""
    return f"{controller}_{scenario_label(scenario)}_{action}"


def is_finished(run: Path, episodes: int) -> bool:
    """final.pt is written once a run has trained and evaluated all its episodes; it is small
    and committed, so a finished run is recognised without its (uncommitted) latest.pt."""
    path = run / "checkpoints" / "final.pt"
    if not path.is_file():
        return False
    extra = read_checkpoint(path)["extra"]
    return extra.get("next_episode") == episodes and extra.get("last_eval_at") == episodes


def finished_seeds(cfg: ReproduceConfig, out: Path, controller: str, scenario: str) -> list:
    """Seeds whose run has trained all its episodes: an unfinished run has no plateau yet."""
    return [
        seed
        for seed in cfg.seeds
        if is_finished(out / "runs" / run_name(controller, scenario, seed), cfg.episodes)
    ]


def prepare_reproduction(cfg: ReproduceConfig, out: Path) -> None:
    """Refuse a folder made with other settings; write config.json and run.json."""
    out = Path(out)
    for scenario in cfg.scenarios:  # an unknown scenario fails here, before any file exists
        load_scenarios(scenario)
    if "mpc" in cfg.controllers:  # a retired braking rule, before any run starts
        check_braking_rule(cfg.train.env.mpc)
    check_same_config(cfg, out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    write_run_info(out, cfg, cfg.seeds[0])


def holds_results(out: Path) -> bool:
    """Whether any run, evaluation or baseline of the folder has written a file."""
    return any(
        p.is_file() for sub in ("runs", "evals", "baselines") for p in (out / sub).rglob("*")
    )


MPC_ONLY = ("train.env.mpc.", "train.env.constraints.")  # settings only the MPC ego reads


def check_same_config(cfg: ReproduceConfig, out: Path) -> None:
    """Resuming into a results folder made with other settings would mix two experiments;
    only the number of episodes may grow (runs then continue from their checkpoints), seeds
    may be added (the runs of the earlier seeds are kept), TensorBoard logging may be
    switched (it logs what runs from then on) and the workers' niceness changed (it changes
    no result)."""
    path = out / "config.json"
    if not path.is_file() or not holds_results(out):
        return  # a folder whose command failed before any result: the new settings replace it
    # keys this version added take their defaults, as the older version behaved
    saved = from_dict(ReproduceConfig, json.loads(path.read_text()), str(path))
    plain = lambda c: json.loads(json.dumps(to_dict(c)))  # noqa: E731 (tuples -> lists)
    seeds = cfg.seeds if set(saved.seeds) <= set(cfg.seeds) else saved.seeds
    train = with_free_settings(saved.train, cfg.train)  # e.g. an output setting
    same = replace(saved, episodes=cfg.episodes, seeds=seeds, train=train)
    changed = differences(plain(same), plain(cfg))
    if "mpc" not in cfg.controllers + saved.controllers:  # unused settings change nothing
        changed = [c for c in changed if not c.startswith(MPC_ONLY)]
    if changed:
        raise ConfigError(
            f"{out} holds a reproduction with other settings ({'; '.join(changed[:3])}); "
            "re-run it with its own options (see its config.json) or choose a new --out"
        )
