"""The infeasible mask by certificates (`MPCEgo.feasible_actions`) is the mask of one full solve
per action (`MPCEgo.feasibility`, `IntersectionEnv.full_solve_mask`): at every decision of
masked episodes, and in the episodes' records byte for byte (control/feasibility.py)."""

import csv
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.control.ego_controllers import MPCEgo
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.train.trainer import chosen_env

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL_V3 = ROOT / "results/configs/protocol_v3.toml"
TIMING = ("solve_ms_median", "solve_ms_p99", "solve_ms_max")  # wall times: differ every run


def masked(cfg: EnvConfig, scenario: str) -> EnvConfig:
    return replace(
        cfg, scenario=scenario, infeasible_mask=True, infeasible_fallback="least_violation"
    )


ENVS = {
    "default": lambda s: masked(chosen_env(), s),  # terminal braking, the safe give way
    "protocol_v3": lambda s: masked(with_env_of(EnvConfig(), PROTOCOL_V3), s),
    "paper": lambda s: replace(EnvConfig(scenario=s), infeasible_mask=True),  # the stop point
}


@pytest.fixture
def side_by_side(monkeypatch):
    """Every `feasible_actions` call also answers the old way and must agree: the same
    feasibility for each action and, where no allowed action is feasible (the fallback reads
    them), the same violations. Yields the counts of how the answers came and of decisions."""
    new = MPCEgo.feasible_actions
    seen = Counter()

    def both(self, inp, allowed):
        answers = new(self, inp, allowed)
        old = [self.feasibility(inp, a) if ok else (False, np.inf) for a, ok in enumerate(allowed)]
        assert [ok for ok, _ in answers] == [ok for ok, _ in old]
        seen["decisions"] += 1
        if not any(ok for ok, _ in old):
            assert [v for _, v in answers] == [v for _, v in old]
            seen["none_feasible"] += 1
        return answers

    monkeypatch.setattr(MPCEgo, "feasible_actions", both)
    yield seen


def run_random(env: IntersectionEnv, episodes: int, seed: int) -> Counter:
    """Episodes under random allowed actions; the certificate counts of the MPC egos."""
    rng = np.random.default_rng(seed)
    for ep in range(episodes):
        _, info = env.reset(seed=seed + ep)
        done = False
        while not done:
            action = int(rng.choice(np.flatnonzero(info["action_mask"])))
            _, _, term, trunc, info = env.step(action)
            done = term or trunc
    return sum((c.mask_counts for c in env._controllers.values()), Counter())


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_decision_masks_as_the_full_solves(name, side_by_side):
    counts = Counter()
    for scenario, episodes in (("single", 2), ("double", 3)):
        env = IntersectionEnv(ENVS[name](scenario))
        try:
            counts += run_random(env, episodes, seed=11)
        finally:
            env.close()
    assert side_by_side["decisions"] >= 100
    assert counts["certified"] > counts["solved"] + counts["decided"]  # most without a solve
    assert counts["decided"] > 0  # decide-only solves ran, and agreed


def test_a_decision_where_no_action_is_feasible_keeps_its_violations(side_by_side):
    """The least-violation fallback reads each action's violation from the full solve (an
    infeasible start of protocol v3's env: 4 such decisions of 12)."""
    env = IntersectionEnv(ENVS["protocol_v3"]("single"))
    try:
        run_random(env, 1, seed=4)
    finally:
        env.close()
    assert side_by_side["none_feasible"] >= 3


def _columns(path: Path, cols) -> list[tuple]:
    with open(path, newline="") as f:
        return [tuple(row[c] for c in cols) for row in csv.DictReader(f)]


def _batch(env_cfg, out: Path, full: bool, monkeypatch) -> dict:
    monkeypatch.setattr(IntersectionEnv, "full_solve_mask", full)
    run_action_batch(env_cfg, "random", 4, 5, out, {}, show_progress=False)
    lines = (out / "episodes.csv").read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, col in enumerate(header) if col not in TIMING]
    rows = [[row.split(",")[i] for i in keep] for row in lines]  # no column holds a comma
    return {"episodes": rows, "trips": (out / "trips.csv").read_bytes()}


@pytest.mark.parametrize("name", ["default", "protocol_v3"])
def test_episode_records_are_byte_identical(name, tmp_path, monkeypatch):
    env_cfg = ENVS[name]("double")
    old = _batch(env_cfg, tmp_path / "old", True, monkeypatch)
    new = _batch(env_cfg, tmp_path / "new", False, monkeypatch)
    assert len(old["episodes"]) == 5 and len(old["trips"]) > 0
    assert new == old


def test_the_committed_agent_re_runs_its_masked_evaluation(tmp_path, rlmpc_main):
    """Protocol v3's MPC agent (seed 1, final) with the default safety layer on its first test
    episodes, as the main job re-runs it (in worker processes: the certificates' mask): every
    decision as committed with the full solves."""
    n = 6
    committed = ROOT / "results/protocol_v3/infeasible_mask_least_violation/evals"
    agent = ROOT / "results/protocol_v3/runs/mpc_single_s1/checkpoints/final.pt"
    run = rlmpc_main(
        "evaluate", "--checkpoint", agent,
        "--episodes", n, "--seed", 7, "--set", "env.infeasible_mask=true",
        "--set", "env.infeasible_fallback=least_violation", "--out", tmp_path / "eval",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    cols = ("outcome", "reward", "action_sequence", "infeasible_masked", "infeasible_all")
    mine = _columns(tmp_path / "eval/episodes.csv", cols)
    assert mine == _columns(committed / "mpc_single_s1_final/episodes.csv", cols)[:n]
