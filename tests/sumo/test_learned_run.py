"""`rlmpc-sumo analyze learned` for real on 2 test episodes of a committed checkpoint: the agent
re-plays the committed masked evaluation's episodes and the random rule the committed rule
batch's, every decision row is one of the episode's decisions with its action among the allowed
ones, the record names the command, and a second call runs nothing."""

import json
import sys
from pathlib import Path

import pandas as pd
from click.testing import CliRunner

from rlmpc_sumo.analysis.learned import DECISION_COLUMNS, OUTCOME_COLUMNS
from rlmpc_sumo.cli import cli as main
from rlmpc_sumo.rollout.episodes import ACTION_LETTERS

ROOT = Path(__file__).resolve().parents[2]
V3 = ROOT / "results/protocol_v3"
COMMITTED = {
    "agent": V3 / "infeasible_mask_least_violation/evals/mpc_single_s1_final/episodes.csv",
    "random": ROOT / "results/prediction_rescore/constant_velocity/rules/mpc_single_random"
    / "episodes.csv",
}  # fmt: skip
SAME = ["outcome", "episode_time_s", "time_to_cross_s", "n_decisions", "action_sequence"]
LETTER = {"take_way": "T", "give_way": "G"} | {f"follow_{j}": str(j) for j in range(1, 5)}


def test_learned_replays_the_committed_episodes_and_resumes(tmp_path, monkeypatch, v3_single_run):
    monkeypatch.chdir(tmp_path)
    args = ["analyze", "learned", "--results", "v3", "--out", "out", "--episodes", "2"]
    monkeypatch.setattr(sys, "argv", ["rlmpc-sumo", *args])  # what run.json records
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    out = tmp_path / "out"
    outcomes = pd.read_csv(out / "outcomes.csv")
    assert list(outcomes.columns) == OUTCOME_COLUMNS
    assert outcomes["outcome"].isin(["success", "collision", "timeout"]).all()
    for policy, path in COMMITTED.items():
        mine = outcomes[outcomes["policy"] == policy].reset_index(drop=True)
        pd.testing.assert_frame_equal(mine[SAME], pd.read_csv(path).head(2)[SAME])
    decisions = pd.read_csv(out / "decisions.csv.gz")
    assert list(decisions.columns) == DECISION_COLUMNS
    letters = decisions["action"].map(LETTER)
    assert all(a in allowed for a, allowed in zip(letters, decisions["allowed"], strict=True))
    assert set(decisions["allowed"].str.cat()) <= set(ACTION_LETTERS)
    for (policy, k), rows in decisions.groupby(["policy", "episode"]):
        o = outcomes[(outcomes["policy"] == policy) & (outcomes["episode"] == k)].iloc[0]
        assert "".join(letters[rows.index]) == o["action_sequence"]
        assert rows["time_s"].iloc[0] == 0 and rows["time_s"].diff().dropna().gt(0).all()
    assert decisions["ego_speed_mps"].between(0, 30).all()
    cars = decisions.dropna(subset=["car_slot"])
    assert len(cars) and cars["car_slot"].between(1, 4).all() and cars["car_ttc_s"].ge(0).all()
    assert (cars["ttc_gap_s"] - (cars["car_ttc_s"] - cars["ego_ttc_s"])).abs().max() < 2e-3
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "rlmpc-sumo analyze learned --results v3 --out out --episodes 2"
    assert run["seed"] == 7 and run["git_revision"]
    assert json.loads((out / "config.json").read_text())["episodes"] == 2
    assert "## single (1 seeds x 2 episodes)" in (out / "learned.md").read_text()
    stamp = (out / "runs/mpc_single_s1/outcomes.csv").stat().st_mtime_ns
    again = CliRunner().invoke(main, args)  # everything done: only the tables
    assert again.exit_code == 0, again.output
    assert (out / "runs/mpc_single_s1/outcomes.csv").stat().st_mtime_ns == stamp
    assert "unchanged out/decisions.csv.gz" in again.output
