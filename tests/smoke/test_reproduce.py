"""The reproduction pipeline on a tiny budget: tables, figure, resume-by-skipping."""

import json
import shutil
from dataclasses import replace

import pandas as pd
import pytest

from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.errors import CheckpointError, ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.experiment.runners import reproduce as run_all
from rlmpc_sumo.experiment.summaries import summarise
from rlmpc_sumo.train.trainer import TrainConfig


def test_tiny_reproduction_writes_tables_and_resumes_by_skipping(tmp_path):
    """One cell (SM on the double crossing: d_cross per episode), one seed, 8 episodes
    (evaluations at 4 and 8, the hindsight diagnostics with take way alone), 3 test episodes."""
    train = TrainConfig(
        eval_every=4,
        eval_episodes=3,
        checkpoint_every=4,
        eval_fixed_actions=("take_way",),
        dqn=DQNConfig(learning_starts=20, epsilon_decay_episodes=4),
    )
    cfg = ReproduceConfig(
        seeds=(1,),
        episodes=8,
        eval_episodes=3,
        workers=1,
        controllers=("sm",),
        scenarios=("double",),
        train=train,
        bootstrap_samples=200,
        baseline_actions=("take_way",),
    )
    out = tmp_path / "rep"
    run_all(cfg, out, show_progress=False)
    table = pd.read_csv(out / "table.csv")
    assert table["checkpoint"].tolist() == ["final", "best", "always take_way"]
    baseline = table[table["checkpoint"] == "always take_way"]
    assert (baseline["seeds"] == 0).all() and (baseline["episodes"] == 3).all()
    assert (baseline["timeout_rate"] == 0).all()  # a take-way ego never waits
    ep = pd.read_csv(out / "baselines" / "sm_double_take_way" / "episodes.csv")
    assert (ep["seed"] == cfg.test_seed).all() and set(ep["actions"].str[:8]) == {"take_way"}
    for name in ("success_rate", "collision_rate", "timeout_rate"):
        assert ((table[f"{name}_lo"] <= table[name]) & (table[name] <= table[f"{name}_hi"])).all()
    sums = table[["success_rate", "collision_rate", "timeout_rate"]].sum(axis=1)
    assert (sums - 1).abs().max() < 2e-4  # three rates of 4 decimals (table.csv): 3 x 1/3
    agents = table["seeds"] > 0  # the paper scored agents, not fixed actions
    assert (table.loc[agents, "paper_success_rate"] > 0.9).all()
    assert table.loc[~agents, "paper_success_rate"].isna().all()
    conv = pd.read_csv(out / "convergence.csv")
    assert len(conv) == 1 and conv["episodes_to_convergence"].isin([4, 8]).all()
    assert set(pd.read_csv(out / "dcross.csv")["d_cross_m"]) <= {4, 8, 12, 25, 30, 40}
    assert (out / "curves.png").stat().st_size > 0 and (out / "table.md").exists()
    # test episodes use their own seed set, not the training evaluations' set
    ep = pd.read_csv(out / "evals" / "sm_double_s1_final" / "episodes.csv")
    assert (ep["seed"] == cfg.test_seed).all()

    files = [
        out / "runs" / "sm_double_s1" / "train_episodes.csv",
        out / "evals" / "sm_double_s1_best" / "episodes.csv",
        out / "baselines" / "sm_double_take_way" / "episodes.csv",
    ]
    stamps = [f.stat().st_mtime_ns for f in files]
    run_all(replace(cfg), out, show_progress=False)  # everything finished: nothing re-run
    assert [f.stat().st_mtime_ns for f in files] == stamps

    # runs that have not trained all their episodes have no plateau: left out of convergence
    summarise(replace(cfg, episodes=12), out)
    assert len(pd.read_csv(out / "convergence.csv")) == 0
    summarise(cfg, out)
    assert len(pd.read_csv(out / "convergence.csv")) == 1

    # a fresh clone has final.pt but not latest.pt (with the replay): no silent restart
    (out / "runs" / "sm_double_s1" / "checkpoints" / "latest.pt").unlink()
    run_all(cfg, out, show_progress=False)  # finished runs still count as finished
    with pytest.raises(ConfigError, match="finished with fewer episodes than 12"):
        run_all(replace(cfg, episodes=12), out, show_progress=False)
    assert files[0].stat().st_mtime_ns == stamps[0]

    # a best.pt lost with an uncommitted folder keeps the evaluation that scored it
    best = out / "evals" / "sm_double_s1_best" / "summary.json"
    stamp = best.stat().st_mtime_ns
    (out / "runs" / "sm_double_s1" / "checkpoints" / "best.pt").unlink()
    run_all(cfg, out, show_progress=False)
    assert best.stat().st_mtime_ns == stamp
    shutil.rmtree(best.parent)  # with neither, the error names the missing checkpoint
    with pytest.raises(CheckpointError, match="best.pt: file not found"):
        run_all(cfg, out, show_progress=False)


def test_config_file_overrides_and_command_line_wins(tmp_path, rlmpc_main):
    toml = tmp_path / "tuned.toml"
    toml.write_text(
        "episodes = 4\n[dqn]\nn_step = 3\ntarget_update_every = 7\n[env]\ncontroller = 'sm'\n"
    )
    run = tmp_path / "run"
    result = rlmpc_main(
        "train", "--config", str(toml), "--episodes", "2", "--eval-every", "2",
        "--eval-episodes", "1", "--workers", "1", "--eval-fixed-actions", "",
        "--out", str(run),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    saved = json.loads((run / "config.json").read_text())
    assert saved["dqn"]["n_step"] == 3 and saved["dqn"]["target_update_every"] == 7
    assert saved["env"]["controller"] == "sm" and saved["episodes"] == 2  # option beats file
    assert saved["dqn"]["lr"] == DQNConfig().lr  # untouched keys keep their defaults


@pytest.mark.parametrize(
    "text, message",
    [
        ("[dqn]\nn_stepp = 3\n", "unknown key(s) ['n_stepp']"),
        ("[dqn]\nn_step = 0\n", "n_step=0"),
        ("[dqn\n", "is not valid TOML"),
    ],
)
def test_bad_config_file_is_one_clear_error(tmp_path, text, message, rlmpc_main):
    toml = tmp_path / "bad.toml"
    for command, header in (("train", "[dqn"), ("reproduce", "[train.dqn")):
        toml.write_text(text.replace("[dqn", header))  # reproduce nests TrainConfig in [train]
        result = rlmpc_main(command, "--config", str(toml), "--out", str(tmp_path / command))
        assert result.returncode == 2, result.stderr
        assert message in result.stderr and "Traceback" not in result.stderr
        assert not (tmp_path / command).exists()
