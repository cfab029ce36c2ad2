"""The reproduction pipeline on a tiny budget: tables, figure, resume-by-skipping."""

from dataclasses import replace

import pandas as pd

from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.reproduce import ReproduceConfig, run_all
from rlmpc_sumo.train.trainer import TrainConfig


def test_tiny_reproduction_writes_tables_and_resumes_by_skipping(tmp_path):
    train = TrainConfig(
        eval_every=4,
        eval_episodes=3,
        checkpoint_every=4,
        dqn=DQNConfig(learning_starts=20, epsilon_decay_episodes=4),
    )
    cfg = ReproduceConfig(
        seeds=(1, 2),
        episodes=8,
        eval_episodes=3,
        workers=1,
        controllers=("sm",),
        scenarios=("single", "double"),
        train=train,
        bootstrap_samples=200,
    )
    out = tmp_path / "rep"
    run_all(cfg, out, show_progress=False)
    table = pd.read_csv(out / "table.csv")
    assert len(table) == 4  # single/double x final/best
    assert set(table["checkpoint"]) == {"final", "best"}
    for name in ("success_rate", "collision_rate", "timeout_rate"):
        assert ((table[f"{name}_lo"] <= table[name]) & (table[name] <= table[f"{name}_hi"])).all()
    sums = table[["success_rate", "collision_rate", "timeout_rate"]].sum(axis=1)
    assert (sums - 1).abs().max() < 1e-9
    assert (table["paper_success_rate"] > 0.9).all()
    conv = pd.read_csv(out / "convergence.csv")
    assert len(conv) == 4 and conv["episodes_to_convergence"].isin([4, 8]).all()
    assert set(pd.read_csv(out / "dcross.csv")["d_cross_m"]) <= {4, 8, 12, 25, 30, 40}
    assert (out / "curves.png").stat().st_size > 0 and (out / "table.md").exists()
    # test episodes use their own seed set, not the training evaluations' set
    ep = pd.read_csv(out / "evals" / "sm_single_s1_final" / "episodes.csv")
    assert (ep["seed"] == cfg.test_seed).all()

    stamp = (out / "runs" / "sm_single_s1" / "train_episodes.csv").stat().st_mtime_ns
    run_all(replace(cfg), out, show_progress=False)  # everything finished: nothing re-run
    assert (out / "runs" / "sm_single_s1" / "train_episodes.csv").stat().st_mtime_ns == stamp
