"""The policy lag (TrainConfig.policy_lag): 0 is the loop as it was; 1 overlaps
the learning with the rollouts and evaluations and stays deterministic and resumable."""

import os
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
from envs import env_before_issue_46

from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.rollout.workers import WorkerPool
from rlmpc_sumo.train.trainer import (
    TrainConfig,
    Trainer,
    chosen_dqn,
    resolved,
    train,
)

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "lag0_reference"
# `short_rounds_config()`'s CSVs as lag 1 wrote them at 8a259e5, its workers not niced
LAG1_REFERENCE = REFERENCE.parent / "lag1_reference"
CSVS = ("train_episodes.csv", "evals.csv", "eval_fixed_actions.csv")


def reference_config(**changes) -> TrainConfig:
    """A short SM run with 2 workers, 2 evaluations, checkpoints every 4 episodes and a small
    Q-ensemble: tests/data/lag0_reference holds its CSVs as the loop wrote them before the
    policy lag existed (at 8c0e9cd)."""
    cfg = TrainConfig(
        episodes=16,
        seed=5,
        workers=2,
        episodes_per_worker=2,
        eval_every=8,
        eval_episodes=3,
        checkpoint_every=4,
        eval_fixed_actions=("take_way",),
        env=env_before_issue_46(scenario="single", controller="sm"),  # as recorded
        dqn=replace(chosen_dqn(), learning_starts=30, epsilon_decay_episodes=12),
        net=QNetConfig(hidden_1=16, hidden_2=16, hidden_3=16, lstm_size=16, ensemble_size=2),
        policy_lag=0,
    )
    return replace(cfg, **changes)


def short_rounds_config() -> TrainConfig:
    """Lag 1 with rounds of 2 episodes, 24 episodes, evaluations after 16 and 24."""
    return reference_config(
        policy_lag=1, episodes=24, episodes_per_worker=1, eval_every=16, checkpoint_every=4
    )


def _csvs(run: Path) -> dict[str, bytes]:
    return {name: (run / name).read_bytes() for name in CSVS}


def assert_same_csvs(run: Path, reference: Path) -> None:
    """Every column equal; the float ones (losses, Q, rewards) to 1e-5: a reference recorded
    on one CPU, and another one's BLAS kernels may round a matrix product apart."""
    for name in CSVS:
        got, want = (pd.read_csv(r / name) for r in (run, reference))
        assert list(got.columns) == list(want.columns) and len(got) == len(want) > 0
        floats = [c for c in want.columns if want[c].dtype == float]
        pd.testing.assert_frame_equal(got.drop(columns=floats), want.drop(columns=floats))
        pd.testing.assert_frame_equal(got[floats], want[floats], rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def lagged(tmp_path_factory) -> Path:
    """The reference run with policy lag 1, uninterrupted."""
    out = tmp_path_factory.mktemp("lag1") / "run"
    train(reference_config(policy_lag=1), out, show_progress=False)
    return out


@pytest.mark.xdist_group("policy_lag")
def test_lag_0_writes_the_csvs_of_the_loop_before_the_lag(tmp_path):
    train(reference_config(), tmp_path / "run", show_progress=False)
    assert_same_csvs(tmp_path / "run", REFERENCE)


@pytest.mark.xdist_group("policy_lag")
def test_lag_1_with_niced_workers_writes_the_csvs_of_workers_not_niced(tmp_path):
    """The workers' niceness (19 by default) changes when they run, not what they compute."""
    assert short_rounds_config().worker_niceness == 19
    train(short_rounds_config(), tmp_path / "run", show_progress=False)
    assert_same_csvs(tmp_path / "run", LAG1_REFERENCE)


@pytest.mark.xdist_group("policy_lag")
def test_lag_1_is_deterministic_and_learns_from_other_rollouts(tmp_path, lagged):
    train(reference_config(policy_lag=1), tmp_path / "again", show_progress=False)
    assert _csvs(tmp_path / "again") == _csvs(lagged)
    rows, reference = (pd.read_csv(r / "train_episodes.csv") for r in (lagged, REFERENCE))
    assert rows["episode"].tolist() == reference["episode"].tolist() == list(range(16))
    # round 0 (episodes 0-3) rolls out with the initial weights and learns alike with either
    # lag; from then on lag 1 rolls out with weights one round older (other episodes, losses)
    assert rows.iloc[:4].equals(reference.iloc[:4])
    assert rows["seed"].equals(reference["seed"]) and rows["epsilon"].equals(reference["epsilon"])
    assert not rows["loss"].equals(reference["loss"])
    evals = pd.read_csv(lagged / "evals.csv")
    assert evals["after_episodes"].tolist() == [8, 16]
    # the fixed actions ran in the same pool run as the first greedy evaluation, split back
    # into their own table: the same outcomes (they do not depend on the weights)
    fixed = lagged / "eval_fixed_actions.csv"
    assert fixed.read_bytes() == (REFERENCE / "eval_fixed_actions.csv").read_bytes()


@pytest.mark.xdist_group("policy_lag")
def test_lag_1_interrupted_and_resumed_equals_the_uninterrupted_run(tmp_path, monkeypatch, lagged):
    """Interrupted while the evaluation after 8 episodes runs on the workers and the learner
    learns episodes 8-11: latest.pt is from episode 4 (the checkpoint at 8 waits for that
    evaluation's record, so a resumed run never logs an evaluation twice)."""
    real_learn = Trainer._learn

    def crash_at_10(self, result):
        if result.index == 10:
            raise KeyboardInterrupt
        real_learn(self, result)

    monkeypatch.setattr(Trainer, "_learn", crash_at_10)
    with pytest.raises(KeyboardInterrupt):
        train(reference_config(policy_lag=1), tmp_path / "broken", show_progress=False)
    assert len(pd.read_csv(tmp_path / "broken" / "train_episodes.csv")) == 10
    monkeypatch.setattr(Trainer, "_learn", real_learn)
    resumed = reference_config(policy_lag=1, worker_niceness=0)  # a resumption may change it
    train(resumed, tmp_path / "broken", resume=True, show_progress=False)
    assert (tmp_path / "broken" / "run_resumed_at_4.json").is_file()
    assert not (tmp_path / "broken" / "run_resumed_at_8.json").exists()
    assert _csvs(tmp_path / "broken") == _csvs(lagged)


def test_policy_lag_is_0_or_1_and_the_niceness_0_to_19():
    with pytest.raises(ConfigError, match="policy_lag must be 0 or 1"):
        Trainer(reference_config(policy_lag=2), Path("unused"), show_progress=False)
    with pytest.raises(ConfigError, match="worker_niceness must be 0 .* to 19"):
        Trainer(reference_config(worker_niceness=-1), Path("unused"), show_progress=False)


def test_the_pool_nices_its_workers():
    cfg = resolved(reference_config())
    with WorkerPool(1, cfg.env, cfg.dqn, cfg.net, niceness=3) as pool:
        (pid,) = pool.pids
        niceness = os.getpriority(os.PRIO_PROCESS, pid) - os.getpriority(os.PRIO_PROCESS, 0)
    assert niceness == 3


@pytest.mark.xdist_group("policy_lag")
def test_lag_1_runs_the_fixed_actions_beside_the_greedy_evaluation(tmp_path):
    """With lag 1 the fixed actions' episodes share the first evaluation's pool run; split
    back, each action's column equals the one lag 0 writes (one pool run per action)."""
    short = {"episodes": 8, "eval_episodes": 4, "eval_fixed_actions": ("take_way", "give_way")}
    for lag in (0, 1):
        train(
            reference_config(policy_lag=lag, **short), tmp_path / f"lag{lag}", show_progress=False
        )
    tables = [pd.read_csv(tmp_path / f"lag{lag}" / "eval_fixed_actions.csv") for lag in (0, 1)]
    assert list(tables[1].columns) == ["episode", "take_way", "give_way"]
    assert tables[1]["episode"].tolist() == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(tables[0], tables[1])
    assert (tables[1]["take_way"] != tables[1]["give_way"]).any()  # the columns are not swapped
