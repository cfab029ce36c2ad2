"""The policy lag (TrainConfig.policy_lag): 0 is the loop as it was; 1 overlaps
the learning with the rollouts and evaluations and stays deterministic and resumable."""

from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from rlmpc_sumo.agent.dqn import DQNAgent, read_checkpoint
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.rollout.episodes import episode_seed
from rlmpc_sumo.rollout.workers import Job, Stage, WorkerPool
from rlmpc_sumo.train.trainer import (
    TrainConfig,
    Trainer,
    chosen_dqn,
    chosen_env,
    resolved,
    train,
)

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "lag0_reference"
# the spread run's CSVs as lag 1 wrote them with each evaluation run at once (at 8a259e5)
SPREAD_REFERENCE = REFERENCE.parent / "lag1_reference"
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
        env=replace(chosen_env(), scenario="single", controller="sm"),
        dqn=replace(chosen_dqn(), learning_starts=30, epsilon_decay_episodes=12),
        net=QNetConfig(hidden_1=16, hidden_2=16, hidden_3=16, lstm_size=16, ensemble_size=2),
        policy_lag=0,
    )
    return replace(cfg, **changes)


def spread_config() -> TrainConfig:
    """Lag 1 with rounds of 2 episodes and a checkpoint every 4: the evaluation after 16
    episodes rides along with the rounds 18-19, 20-21 and 22-23 (its 3 greedy and 3 fixed-action
    episodes, 2 after each round; the checkpoint at 20 keeps its progress); the last one (after
    24) runs at the end."""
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
    """Interrupted while the learner learns episodes 8-11 and the workers roll out 12-15 with
    the evaluation after 8 episodes: the run resumes from latest.pt at 8, written before that
    evaluation began, and evaluates again."""
    real_learn = Trainer._learn

    def crash_at_10(self, result):
        if result.index == 10:
            raise KeyboardInterrupt
        real_learn(self, result)

    monkeypatch.setattr(Trainer, "_learn", crash_at_10)
    with pytest.raises(KeyboardInterrupt):
        train(reference_config(policy_lag=1), tmp_path / "broken", show_progress=False)
    assert len(pd.read_csv(tmp_path / "broken" / "train_episodes.csv")) == 10
    assert not (tmp_path / "broken" / "evals.csv").exists()  # its record was not written
    monkeypatch.setattr(Trainer, "_learn", real_learn)
    train(reference_config(policy_lag=1), tmp_path / "broken", resume=True, show_progress=False)
    assert (tmp_path / "broken" / "run_resumed_at_8.json").is_file()
    assert _csvs(tmp_path / "broken") == _csvs(lagged)


def test_policy_lag_is_0_or_1():
    with pytest.raises(ConfigError, match="policy_lag must be 0 or 1"):
        Trainer(reference_config(policy_lag=2), Path("unused"), show_progress=False)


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


@pytest.fixture(scope="module")
def spread(tmp_path_factory):
    """The spread run, uninterrupted, and the stages of each of its pool runs (the number of
    jobs in each)."""
    out = tmp_path_factory.mktemp("spread") / "run"
    runs = []
    real_start = WorkerPool.start

    def start(pool, stages):
        runs.append([len(stage.jobs) for stage in stages])
        return real_start(pool, stages)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(WorkerPool, "start", start)
        train(spread_config(), out, show_progress=False)
    return out, runs


@pytest.mark.xdist_group("policy_lag")
def test_lag_1_spreads_an_evaluation_over_the_rounds_and_writes_the_same_records(spread):
    """The evaluation after 16 episodes rides along with the next three rounds in equal shares
    (the learner learns meanwhile), and every record equals the one written when it ran at
    once, occupying the workers (tests/data/lag1_reference)."""
    out, runs = spread
    assert runs[:8] == [[2]] * 8  # rounds 0-1 ... 14-15, nothing else
    assert runs[8] == [2]  # round 16-17 starts before the evaluation after 16 is due
    assert runs[9:] == [[2, 2], [2, 2], [2, 2]]  # rounds 18-19, 20-21, 22-23 + its shares
    assert_same_csvs(out, SPREAD_REFERENCE)
    assert pd.read_csv(out / "evals.csv")["after_episodes"].tolist() == [16, 24]
    # the checkpoints go on while the evaluation rides along (at 20)
    assert pd.read_csv(out / "memory.csv")["episode"].tolist() == [4, 8, 12, 16, 20, 24]


@pytest.mark.xdist_group("policy_lag")
def test_lag_1_stopped_during_a_spread_evaluation_resumes_exactly(tmp_path, monkeypatch, spread):
    """Stopped while the evaluation after 16 rides along (its record not yet written): the
    checkpoint at 20 holds its progress (2 episodes back, 4 to run, the 2 given with the round
    20-21 among them), and the resumed run ends as the uninterrupted one."""
    real_learn = Trainer._learn

    def crash_at_22(self, result):
        if result.index == 22:
            raise KeyboardInterrupt
        real_learn(self, result)

    monkeypatch.setattr(Trainer, "_learn", crash_at_22)
    with pytest.raises(KeyboardInterrupt):
        train(spread_config(), tmp_path / "broken", show_progress=False)
    assert not (tmp_path / "broken" / "evals.csv").exists()  # its record was not written
    latest = tmp_path / "broken" / "checkpoints" / "latest.pt"
    saved = read_checkpoint(latest)["extra"]["evaluation"]  # as a resumed run loads it
    assert saved["at"] == 16 and len(saved["results"]) == 2 and len(saved["remaining"]) == 4
    monkeypatch.setattr(Trainer, "_learn", real_learn)
    train(spread_config(), tmp_path / "broken", resume=True, show_progress=False)
    assert (tmp_path / "broken" / "run_resumed_at_20.json").is_file()
    assert _csvs(tmp_path / "broken") == _csvs(spread[0])


def test_a_pool_run_gives_each_stage_its_own_weights():
    """Two stages with different weights (the same episode indices in both): each stage's
    results equal a run of its jobs alone with its weights."""
    cfg = resolved(reference_config())
    weights = [DQNAgent(cfg.dqn, cfg.net, seed=s).get_weights() for s in (0, 1)]
    jobs = [Job(i, episode_seed(5, i), 0.0, "dqn_greedy", 5, diagnose=True) for i in range(2)]
    with WorkerPool(2, cfg.env, cfg.dqn, cfg.net) as pool:
        both = pool.start([Stage(w, jobs) for w in weights]).result()
        alone = [pool.run(w, jobs) for w in weights]
    for staged, single in zip(both, alone, strict=True):
        assert [r.index for r in staged] == [0, 1]
        assert [r.diagnostics for r in staged] == [r.diagnostics for r in single]
    assert both[0][0].diagnostics != both[1][0].diagnostics  # the weights were not the same
