"""Training end to end: a smoke run into a temp folder, exact resume after an interruption,
clear errors for corrupt or mismatched checkpoints, and evaluation output."""

import json
from dataclasses import replace

import pandas as pd
import pytest

from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.env.intersection_env import ACTION_NAMES, EnvConfig
from rlmpc_sumo.errors import CheckpointError, ConfigError
from rlmpc_sumo.record.records import EPISODE_COLUMNS
from rlmpc_sumo.rollout.episodes import DECISION_COLUMNS
from rlmpc_sumo.train import trainer as trainer_mod
from rlmpc_sumo.train.evaluate import evaluate
from rlmpc_sumo.train.trainer import (
    EVAL_COLUMNS,
    TRAIN_COLUMNS,
    TrainConfig,
    Trainer,
    chosen_dqn,
    chosen_env,
    train,
)
from rlmpc_sumo.view.curves import plot_training_curves


def small_cfg(controller="sm", episodes=12, **kw):
    return TrainConfig(
        episodes=episodes,
        seed=3,
        workers=1,
        episodes_per_worker=2,
        eval_every=6,
        eval_episodes=4,
        checkpoint_every=6,
        env=replace(chosen_env(), scenario="double", controller=controller),
        dqn=replace(chosen_dqn(), learning_starts=20, epsilon_decay_episodes=8),
        **kw,
    )


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """small_cfg() trained without interruption: the documented files, and what an interrupted
    and resumed run must equal. Shared by the tests of the `straight_run` xdist group (one
    worker trains it, once); they only read it."""
    out = tmp_path_factory.mktemp("straight") / "run"
    train(small_cfg(), out, show_progress=False)
    return out


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    """small_cfg(episodes=6) trained: the checkpoint the evaluation and checkpoint tests read
    (the `six_episodes` xdist group; a resume refused names its reason before it writes)."""
    out = tmp_path_factory.mktemp("six") / "r"
    train(small_cfg(episodes=6), out, show_progress=False)
    return out


def check_rates(evals: pd.DataFrame):
    rates = evals[["success_rate", "collision_rate", "timeout_rate"]]
    assert ((rates >= 0) & (rates <= 1)).all().all()
    assert (rates.sum(axis=1) - 1.0).abs().max() < 1e-5


@pytest.mark.xdist_group("straight_run")
def test_training_smoke_run_writes_the_documented_files(tmp_path, straight):
    out = straight
    rows = pd.read_csv(out / "train_episodes.csv")
    evals = pd.read_csv(out / "evals.csv")
    assert list(rows.columns) == TRAIN_COLUMNS and list(evals.columns) == EVAL_COLUMNS
    assert rows["episode"].tolist() == list(range(12))
    assert set(rows["outcome"]) <= {"success", "collision", "timeout"}
    assert set(rows["d_cross_m"]) <= {4, 8, 12, 25, 30, 40}
    assert rows["epsilon"].iloc[0] == 1.0 and rows["epsilon"].iloc[-1] == pytest.approx(0.05)
    assert rows["updates"].iloc[-1] > 0 and rows["updates"].is_monotonic_increasing
    assert evals["after_episodes"].tolist() == [6, 12]
    assert (evals["n_episodes"] == 4).all()
    check_rates(evals)
    assert (out / "checkpoints" / "latest.pt").is_file()
    assert (out / "checkpoints" / "best.pt").is_file()
    final, latest = out / "checkpoints" / "final.pt", out / "checkpoints" / "latest.pt"
    assert final.is_file() and final.stat().st_size < latest.stat().st_size  # no replay inside
    run = json.loads((out / "run.json").read_text())
    assert run["seed"] == 3 and run["git_revision"]
    assert json.loads((out / "config.json").read_text())["env"]["controller"] == "sm"
    # the learning diagnostics: plausible values, and the fixed actions on the same episodes
    fixed = pd.read_csv(out / "eval_fixed_actions.csv")
    assert list(fixed.columns) == ["episode", *ACTION_NAMES] and len(fixed) == 4
    solved = (fixed[list(ACTION_NAMES)] == "success").any(axis=1).mean()
    assert (evals["fixed_ceiling"] == solved).all()
    assert (evals["lost_to_fixed"] <= evals["fixed_ceiling"]).all()
    assert (evals["lost_to_fixed"] >= evals["fixed_ceiling"] - evals["success_rate"] - 1e-9).all()
    q_cols = ["q_last_success", "q_last_collision", "q_last_timeout"]
    assert evals[q_cols].notna().any(axis=None) and (evals[q_cols].abs().fillna(0) < 5).all(
        axis=None
    )
    assert (evals["action_gap_median"] >= 0).all() and (evals["switches_mean"] >= 0).all()
    png = plot_training_curves([out], tmp_path / "curve.png")
    assert png.stat().st_size > 10_000


def test_plot_curve_of_a_run_without_evaluations_is_a_clear_error(tmp_path):
    (tmp_path / "run").mkdir()
    pd.DataFrame(columns=EVAL_COLUMNS).to_csv(tmp_path / "run" / "evals.csv", index=False)
    with pytest.raises(ConfigError, match="no evaluations yet"):
        plot_training_curves([tmp_path / "run"], tmp_path / "c.png")


@pytest.mark.xdist_group("straight_run")
def test_resume_after_interruption_continues_without_gaps_or_duplicates(
    tmp_path, monkeypatch, straight
):
    real_learn = Trainer._learn

    def crash_at_9(self, result):
        if result.index == 9:
            raise KeyboardInterrupt  # the process dies after writing episodes 0..8
        real_learn(self, result)

    monkeypatch.setattr(Trainer, "_learn", crash_at_9)
    with pytest.raises(KeyboardInterrupt):
        train(small_cfg(), tmp_path / "broken", show_progress=False)
    assert len(pd.read_csv(tmp_path / "broken" / "train_episodes.csv")) == 9
    monkeypatch.setattr(Trainer, "_learn", real_learn)
    train(small_cfg(), tmp_path / "broken", resume=True, show_progress=False)

    resumed = pd.read_csv(tmp_path / "broken" / "train_episodes.csv")
    assert resumed["episode"].tolist() == list(range(12))
    for name in ("train_episodes.csv", "evals.csv", "eval_fixed_actions.csv"):
        # exactly the uninterrupted run: the same bytes (no column is measured)
        assert (tmp_path / "broken" / name).read_bytes() == (straight / name).read_bytes(), name
    memory = [pd.read_csv(r / "memory.csv")["episode"] for r in (tmp_path / "broken", straight)]
    # one RSS row per checkpoint; the one at the evaluation after 6 episodes waits for its
    # record (policy lag 1: the evaluation overlaps the round 6-8), so it is written at 8
    assert memory[0].tolist() == memory[1].tolist() == [8, 12]
    assert (tmp_path / "broken" / "run.json").is_file()  # the original command is kept
    assert (tmp_path / "broken" / "run_resumed_at_8.json").is_file()  # from the checkpoint at 8
    # timing covers the whole run: the checkpointed first part plus the resumed part
    timing = json.loads((tmp_path / "broken" / "timing.json").read_text())
    whole = json.loads((straight / "timing.json").read_text())
    assert timing["episodes"] == whole["episodes"] == 12
    assert timing["control_steps"] == whole["control_steps"]
    assert timing["wall_s"] >= timing["rollout_s"] + timing["learn_s"] > 0
    # the fixed costs are their own parts of the wall time (two starts: the resumed run's too)
    parts = ("rollout_s", "learn_s", "eval_s", "startup_s", "checkpoint_s")
    for t in (timing, whole):
        assert t["startup_s"] > 0 and t["checkpoint_s"] > 0
        assert t["wall_s"] >= sum(t[k] for k in parts)


@pytest.mark.xdist_group("six_episodes")
def test_resume_refuses_a_different_config(tmp_path, six):
    other = replace(small_cfg(episodes=12), seed=4)
    with pytest.raises(CheckpointError, match="configuration differs"):
        Trainer(other, six, resume=True, show_progress=False)
    with pytest.raises(CheckpointError, match="does not exist"):
        Trainer(small_cfg(), tmp_path / "nothing", resume=True, show_progress=False)


@pytest.mark.xdist_group("six_episodes")
def test_evaluate_writes_csvs_and_summary(tmp_path, capsys, six):
    summary = evaluate(
        six / "checkpoints" / "latest.pt",
        tmp_path / "ev",
        scenario="single",
        episodes=6,
        seed=5,
        workers=1,
        show_progress=False,
    )
    ep = pd.read_csv(tmp_path / "ev" / "episodes.csv")
    assert list(ep.columns) == EPISODE_COLUMNS + DECISION_COLUMNS
    assert len(ep) == 6 and (ep["scenario"] == "single").all()
    assert summary["n_success"] + summary["n_collision"] + summary["n_timeout"] == 6
    for key in ("success_rate", "collision_rate", "timeout_rate"):
        assert summary[f"{key}_lo"] <= summary[key] <= summary[f"{key}_hi"]
    assert (tmp_path / "ev" / "trips.csv").is_file()
    err = capsys.readouterr().err
    assert "note: evaluating with scenario single; the checkpoint was trained with double" in err
    assert summary["infeasible_mask"] is False and (ep["infeasible_masked"] == 0).all()
    # the infeasible mask asks the MPC: an SM checkpoint with it is a clear error, no run dir
    with pytest.raises(ConfigError, match="infeasible_mask needs the MPC ego"):
        evaluate(
            six / "checkpoints" / "latest.pt",
            tmp_path / "ev2",
            episodes=2,
            infeasible_mask=True,
            show_progress=False,
        )
    assert not (tmp_path / "ev2").exists()


@pytest.mark.xdist_group("six_episodes")
def test_corrupt_and_mismatched_checkpoints_name_the_file(tmp_path, six):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt"):
        evaluate(bad, tmp_path / "ev", episodes=2, show_progress=False)
    assert not (tmp_path / "ev").exists()
    wide = replace(small_cfg(episodes=12), net=QNetConfig(hidden_1=32))
    with pytest.raises(CheckpointError, match="latest.pt.*hidden_1"):
        Trainer(wide, six, resume=True, show_progress=False)


def test_small_real_mpc_training_run(tmp_path):
    """CI's small version of the slow MPC training run below."""
    out = tmp_path / "mpc"
    # the hindsight diagnostics' fixed actions (24 MPC episodes) are the smoke run's to check
    train(small_cfg("mpc", episodes=6, eval_fixed_actions=()), out, show_progress=False)
    rows = pd.read_csv(out / "train_episodes.csv")
    assert len(rows) == 6 and (rows["n_decisions"] > 0).all()
    check_rates(pd.read_csv(out / "evals.csv"))
    summary = evaluate(
        out / "checkpoints" / "final.pt",
        tmp_path / "ev",
        episodes=4,
        seed=7,
        workers=1,
        show_progress=False,
    )  # scored with its safety layer (TrainConfig.safety): the mask and its fallback
    ep = pd.read_csv(tmp_path / "ev" / "episodes.csv")
    assert summary["infeasible_mask"] is True and len(ep) == 4
    assert (ep["infeasible_masked"] + ep["infeasible_all"]).between(0, ep["n_decisions"]).all()
    assert summary["infeasible_fallback"] == "least_violation"
    with pytest.raises(ConfigError, match="needs infeasible_mask = true"):  # before any run dir
        evaluate(out / "checkpoints" / "final.pt", tmp_path / "ev3", episodes=1,
                 infeasible_mask=False, infeasible_fallback="least_violation",
                 show_progress=False)  # fmt: skip
    assert not (tmp_path / "ev3").exists()


@pytest.mark.slow
def test_mpc_training_reaches_the_measured_plateau(tmp_path):
    """600 single-crossing MPC episodes (about 2 minutes on 2 cores). The reduced reproduction
    (results/reduced_s123_e1500) plateaus at a greedy success rate of 0.6-0.65; a broken
    learner, mask or controller falls well below (always giving way: about 0.42)."""
    cfg = replace(
        small_cfg("mpc", episodes=600),
        workers=2,
        eval_every=300,
        eval_episodes=100,
        env=EnvConfig(scenario="single", controller="mpc"),
        dqn=DQNConfig(learning_starts=2000, epsilon_decay_episodes=400),
    )
    train(cfg, tmp_path / "slow", show_progress=False)
    evals = pd.read_csv(tmp_path / "slow" / "evals.csv")
    assert evals["after_episodes"].tolist() == [300, 600]
    assert evals["success_rate"].iloc[-1] >= 0.5


def test_the_trainer_module_is_still_the_home_of_the_chosen_configs():
    """trainer.py re-exports chosen_* from rlmpc_sumo.presets (their old home: scripts and
    tests import them from it), and TrainConfig() is made of them (what `train` runs)."""
    from rlmpc_sumo import presets

    names = ("chosen_env", "chosen_dqn", "chosen_net")
    assert [getattr(trainer_mod, n) for n in names] == [getattr(presets, n) for n in names]
    cfg = TrainConfig()
    assert (cfg.env, cfg.dqn, cfg.net) == (chosen_env(), chosen_dqn(), presets.chosen_net())


def test_unknown_fixed_action_for_the_diagnostics_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"eval_fixed_actions: unknown action\(s\) \['wait'\]"):
        Trainer(replace(small_cfg(), eval_fixed_actions=("take_way", "wait")), tmp_path / "r")
    assert not (tmp_path / "r").exists()


@pytest.mark.xdist_group("straight_run")
@pytest.mark.parametrize("resume", [False, True])
def test_a_run_interrupted_before_its_first_checkpoint_starts_over(
    tmp_path, monkeypatch, resume, straight
):
    real_learn = Trainer._learn

    def crash_at_3(self, result):
        if result.index == 3:
            raise KeyboardInterrupt  # before the first checkpoint (episode 6)
        real_learn(self, result)

    monkeypatch.setattr(Trainer, "_learn", crash_at_3)
    with pytest.raises(KeyboardInterrupt):
        train(small_cfg(), tmp_path / "broken", show_progress=False)
    assert not list((tmp_path / "broken" / "checkpoints").glob("*.pt"))
    monkeypatch.setattr(Trainer, "_learn", real_learn)
    train(small_cfg(), tmp_path / "broken", resume=resume, show_progress=False)  # no refusal
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "broken" / "train_episodes.csv"),
        pd.read_csv(straight / "train_episodes.csv"),
    )


def test_training_follows_the_lr_decay(tmp_path):
    cfg = small_cfg(eval_fixed_actions=())
    cfg = replace(cfg, dqn=replace(cfg.dqn, lr=1e-3, lr_end=2e-4, lr_decay_episodes=10))
    trainer = train(cfg, tmp_path / "run", show_progress=False)
    # the last round starts at episode 10 (rounds of 2 episodes): the decay is complete
    assert trainer.agent.optimizer.param_groups[0]["lr"] == pytest.approx(2e-4)
