"""`rlmpc-sumo analyze rescore` for real on a committed checkpoint: under constant velocity it
re-plays the committed masked evaluation's episodes exactly (the default prediction changes
nothing), the intention model's evaluation records its prediction in config.json, the rules
run, and a second call runs nothing again."""

import json
from pathlib import Path

import pandas as pd
from click.testing import CliRunner

from rlmpc_sumo.cli import cli as main

ROOT = Path(__file__).resolve().parents[2]
V3 = ROOT / "results/protocol_v3"
COMMITTED = V3 / "infeasible_mask_least_violation/evals/mpc_single_s1_final/episodes.csv"
SAME = ["outcome", "episode_time_s", "action_sequence", "n_decisions", "infeasible_all"]


def test_rescore_runs_replays_constant_velocity_and_resumes(tmp_path, monkeypatch, v3_single_run):
    monkeypatch.chdir(tmp_path)
    args = ["analyze", "rescore", "--results", "v3", "--out", "out", "--episodes", "2",
            "--predictions", "constant_velocity,intention"]  # fmt: skip
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    out = tmp_path / "out"
    cv = pd.read_csv(out / "constant_velocity/agents/mpc_single_s1/episodes.csv")
    committed = pd.read_csv(COMMITTED).head(2)
    pd.testing.assert_frame_equal(cv[SAME], committed[SAME])
    config = json.loads((out / "intention/agents/mpc_single_s1/config.json").read_text())
    assert config["env"]["prediction"]["model"] == "intention"
    assert config["env"]["infeasible_fallback"] == "least_violation"
    for rule in ("take_way", "random"):
        assert len(pd.read_csv(out / f"intention/rules/mpc_single_{rule}/episodes.csv")) == 2
    rates = pd.read_csv(out / "rescore.csv")
    assert len(rates) == 2 * 3 and set(rates["prediction"]) == {"constant_velocity", "intention"}
    assert "## single" in (out / "rescore.md").read_text()
    stamp = (out / "intention/agents/mpc_single_s1/episodes.csv").stat().st_mtime_ns
    again = CliRunner().invoke(main, args)  # everything done: only the tables
    assert again.exit_code == 0, again.output
    assert (out / "intention/agents/mpc_single_s1/episodes.csv").stat().st_mtime_ns == stamp
