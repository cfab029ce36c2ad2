"""The scripts that stay scripts, on checkpoints trained here: the hysteresis study and the
ensemble study (their tables on hand-made inputs: tests/unit/test_script_tables.py)."""

import importlib.util
from functools import partial
from itertools import pairwise
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.env.intersection_env import ACTION_NAMES, IntersectionEnv
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.rollout.episodes import ACTION_LETTERS, episode_seed

ROOT = Path(__file__).resolve().parents[2]
LETTERS = dict(zip(ACTION_NAMES, ACTION_LETTERS, strict=True))  # as in action_sequence


def switches_by_choice(decisions: pd.DataFrame) -> int:
    """One episode's decisions (decisions.csv) that changed action while the previous action
    was still allowed."""
    rows = decisions.to_dict("records")
    return sum(
        r["action"] != p["action"] and r[f"allowed_{p['action']}"] == 1 for p, r in pairwise(rows)
    )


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
def test_hysteresis_study_pools_runs_per_margin_and_resumes(tmp_path, checkpoints, monkeypatch):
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
    # (each also writes decisions.csv: the mask every decision saw)
    monkeypatch.setattr(study, "evaluate", partial(study.evaluate, decisions=True))
    ckpt = checkpoints[0]
    eps = study.evaluations([ckpt], [0.0, 10.0], tmp_path / "h", episodes=3, seed=7, workers=1)
    assert len(eps) == 6 and set(eps["run"]) == {"r1_latest"}
    letters = eps["action_sequence"].astype(str)  # "11111" reads as a number
    # what the table's switches count: the changes of action within an episode
    assert eps["switches"].tolist() == [sum(a != b for a, b in pairwise(s)) for s in letters]
    by_choice, first = {}, {}
    for m in (0.0, 10.0):
        dec = pd.read_csv(tmp_path / "h" / f"r1_latest_m{m:g}" / "decisions.csv")
        episodes = [g for _, g in dec.groupby("episode")]
        assert ["".join(LETTERS[a] for a in g["action"]) for g in episodes] == list(
            letters[eps["margin"] == m]
        )
        by_choice[m] = sum(map(switches_by_choice, episodes))
        first[m] = [g["action"].iloc[0] for g in episodes]
    # margin 0 switches by choice here; margin 10 only leaves an action the mask took away
    # (a followed car gone); the first decisions, before any previous action, are the same
    assert by_choice[0.0] > 0 and by_choice[10.0] == 0 and first[0.0] == first[10.0]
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
    rows = pd.read_csv(tmp_path / "two" / "episodes.csv")
    assert two["n_episodes"] == len(rows) == 4
    for k in ("success", "collision", "timeout"):  # its rates: its episodes' outcome shares
        assert two[f"{k}_rate"] == (rows["outcome"] == k).sum() / 4
    # each episode's first decision: the allowed action of highest mean Q of the two agents
    agents, env_cfg = study.load_ensemble(checkpoints)
    env = IntersectionEnv(env_cfg)
    try:
        for i, seq in enumerate(rows["action_sequence"].astype(str)):
            obs, info = env.reset(seed=episode_seed(7, i), options={"episode": i})
            q = []
            for agent in agents:
                agent.reset_episode()
                q.append(agent.q_values(obs))
            allowed = info["action_mask"] == 1
            assert seq[0] == ACTION_LETTERS[np.argmax(np.where(allowed, np.mean(q, 0), -np.inf))]
    finally:
        env.close()
    rate = (greedy.outcome == "success").mean()
    assert study.pooled([tmp_path / "one"] * 2).startswith(f"2 x 4 episodes: success {rate:.3f} [")
    # a checkpoint of the same network that records another env (the MPC ego)
    agent, extra = DQNAgent.from_checkpoint(checkpoints[1])
    extra["train_config"]["env"]["controller"] = "mpc"
    agent.save(tmp_path / "mpc.pt", extra)
    with pytest.raises(RlmpcError, match="mpc.pt was trained in another env"):
        study.load_ensemble([checkpoints[0], tmp_path / "mpc.pt"])
