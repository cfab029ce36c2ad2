"""The scripts that stay scripts, on checkpoints trained here: the hysteresis study and the
ensemble study (their tables on hand-made inputs: tests/unit/test_script_tables.py)."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

from rlmpc_sumo.errors import RlmpcError

ROOT = Path(__file__).resolve().parents[2]


def _script(name: str):
    """A script's module: scripts/NAME.py or scripts/{bench,studies,examples}/NAME.py."""
    path = next(ROOT.glob(f"scripts/**/{name}.py"))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_hysteresis_study_pools_runs_per_margin_and_resumes(tmp_path):
    from dataclasses import replace

    from rlmpc_sumo.train.trainer import TrainConfig, chosen_dqn, chosen_env, train

    study = _script("hysteresis_study")
    frame = pd.DataFrame(
        {
            "margin": [0.0] * 4 + [0.05] * 4,
            "run": ["a", "a", "b", "b"] * 2,
            "outcome": ["success", "collision", "success", "success"]
            + ["success"] * 3
            + ["timeout"],
            "switches": [6, 8, 4, 2, 1, 0, 2, 1],
        }
    )
    tab = study.table(frame)
    assert tab["margin"].tolist() == [0.0, 0.05]
    assert tab["success"].tolist() == [0.75, 0.75] and tab["timeout"].tolist() == [0.0, 0.25]
    assert tab["switches_median"].tolist() == [5.0, 1.0]
    assert tab["success_per_run"].tolist() == ["0.500 / 1.000", "1.000 / 0.500"]
    assert "| 0.05 | 2 x 2 | 0.750 [" in study.markdown(tab)
    with pytest.raises(RlmpcError, match="margins"):
        study.parse_margins("0,-1")

    # real evaluations: a margin larger than any Q difference never switches by choice
    env = replace(chosen_env(), scenario="single", controller="sm")
    dqn = replace(chosen_dqn(), learning_starts=20, epsilon_decay_episodes=4)
    cfg = TrainConfig(episodes=6, workers=1, eval_every=6, eval_episodes=2, env=env, dqn=dqn)
    train(cfg, tmp_path / "r", show_progress=False)
    ckpt = tmp_path / "r" / "checkpoints" / "latest.pt"
    eps = study.evaluations([ckpt], [0.0, 10.0], tmp_path / "h", episodes=3, seed=7, workers=1)
    assert len(eps) == 6 and set(eps["run"]) == {"r_latest"}
    summary = tmp_path / "h" / "r_latest_m10" / "summary.json"
    before = summary.stat().st_mtime_ns
    again = study.evaluations([ckpt], [0.0, 10.0], tmp_path / "h", episodes=3, seed=7, workers=1)
    assert summary.stat().st_mtime_ns == before and again.equals(eps)  # read, not re-run


def test_ensemble_of_one_checkpoint_is_its_own_greedy_evaluation(tmp_path):
    from dataclasses import replace

    from rlmpc_sumo.train.evaluate import evaluate
    from rlmpc_sumo.train.trainer import TrainConfig, chosen_dqn, chosen_env, train

    study = _script("ensemble_study")
    env = replace(chosen_env(), scenario="single", controller="sm")
    dqn = replace(chosen_dqn(), learning_starts=20, epsilon_decay_episodes=4)
    for seed in (1, 2):
        cfg = TrainConfig(
            episodes=6, workers=1, eval_every=6, eval_episodes=2, env=env, dqn=dqn, seed=seed
        )
        train(cfg, tmp_path / f"r{seed}", show_progress=False)
    ckpts = [tmp_path / f"r{s}" / "checkpoints" / "latest.pt" for s in (1, 2)]
    evaluate(ckpts[0], tmp_path / "greedy", None, 4, 7, 1, show_progress=False)
    study.run(ckpts[:1], tmp_path / "one", episodes=4, seed=7)
    greedy, one = (pd.read_csv(tmp_path / d / "episodes.csv") for d in ("greedy", "one"))
    same = ["outcome", "action_sequence", "episode_time_s", "min_gap_m"]
    assert greedy[same].equals(one[same])

    two = study.run(ckpts, tmp_path / "two", episodes=4, seed=7)
    assert two["n_episodes"] == 4 and 0.0 <= two["success_rate"] <= 1.0
    rate = (greedy.outcome == "success").mean()
    assert study.pooled([tmp_path / "one"] * 2).startswith(f"2 x 4 episodes: success {rate:.3f} [")
    with pytest.raises(RlmpcError, match="another env"):
        other = replace(env, controller="mpc")
        cfg = TrainConfig(episodes=2, workers=1, eval_every=2, eval_episodes=1, env=other, dqn=dqn)
        train(cfg, tmp_path / "mpc", show_progress=False)
        study.load_ensemble([ckpts[0], tmp_path / "mpc" / "checkpoints" / "latest.pt"])
