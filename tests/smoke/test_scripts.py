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


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> list[Path]:
    """latest.pt of two 6-episode SM runs (seeds 1 and 2), shared by the tests of this file
    (which only read them; `xdist_group`: one worker trains them, once)."""
    from dataclasses import replace

    from rlmpc_sumo.train.trainer import TrainConfig, chosen_dqn, chosen_env, train

    folder = tmp_path_factory.mktemp("runs")
    env = replace(chosen_env(), scenario="single", controller="sm")
    dqn = replace(chosen_dqn(), learning_starts=20, epsilon_decay_episodes=4)
    for seed in (1, 2):
        cfg = TrainConfig(episodes=6, workers=1, eval_every=6, eval_episodes=2, env=env, dqn=dqn)
        cfg = replace(cfg, seed=seed, eval_fixed_actions=())
        train(cfg, folder / f"r{seed}", show_progress=False)
    return [folder / f"r{seed}" / "checkpoints" / "latest.pt" for seed in (1, 2)]


@pytest.mark.xdist_group("script_checkpoints")
def test_hysteresis_study_pools_runs_per_margin_and_resumes(tmp_path, checkpoints):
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
    ckpt = checkpoints[0]
    eps = study.evaluations([ckpt], [0.0, 10.0], tmp_path / "h", episodes=3, seed=7, workers=1)
    assert len(eps) == 6 and set(eps["run"]) == {"r1_latest"}
    summary = tmp_path / "h" / "r1_latest_m10" / "summary.json"
    before = summary.stat().st_mtime_ns
    again = study.evaluations([ckpt], [0.0, 10.0], tmp_path / "h", episodes=3, seed=7, workers=1)
    assert summary.stat().st_mtime_ns == before and again.equals(eps)  # read, not re-run


@pytest.mark.xdist_group("script_checkpoints")
def test_ensemble_of_one_checkpoint_is_its_own_greedy_evaluation(tmp_path, checkpoints):
    from rlmpc_sumo.agent.dqn import DQNAgent
    from rlmpc_sumo.train.evaluate import evaluate

    study = _script("ensemble_study")
    evaluate(checkpoints[0], tmp_path / "greedy", None, 4, 7, 1, show_progress=False)
    study.run(checkpoints[:1], tmp_path / "one", episodes=4, seed=7)
    greedy, one = (pd.read_csv(tmp_path / d / "episodes.csv") for d in ("greedy", "one"))
    same = ["outcome", "action_sequence", "episode_time_s", "min_gap_m"]
    assert greedy[same].equals(one[same])

    two = study.run(checkpoints, tmp_path / "two", episodes=4, seed=7)
    assert two["n_episodes"] == 4 and 0.0 <= two["success_rate"] <= 1.0
    rate = (greedy.outcome == "success").mean()
    assert study.pooled([tmp_path / "one"] * 2).startswith(f"2 x 4 episodes: success {rate:.3f} [")
    # a checkpoint of the same network that records another env (the MPC ego)
    agent, extra = DQNAgent.from_checkpoint(checkpoints[1])
    extra["train_config"]["env"]["controller"] = "mpc"
    agent.save(tmp_path / "mpc.pt", extra)
    with pytest.raises(RlmpcError, match="mpc.pt was trained in another env"):
        study.load_ensemble([checkpoints[0], tmp_path / "mpc.pt"])
