"""The scripts that stay scripts, on hand-made inputs: the ablation config and table,
collect_runs, the fallback study's counts (their runs: tests/sumo/test_script_studies.py and
tests/smoke/test_scripts.py)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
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


def test_the_committed_ablation_config_resolves_and_bad_files_are_named(tmp_path):
    from rlmpc_sumo.experiment import variants as ablation

    configs = ablation.variant_configs(ROOT / "results/configs/ablation_sm_single.toml")
    assert {"base", "combined"} <= set(configs) and len(configs) >= 8
    base, combined = configs["base"], configs["combined"]
    assert base.seeds == (1, 2, 3) and base.episodes >= 5000
    assert (base.controllers, base.scenarios) == (("sm",), ("single",))
    assert len(base.baseline_actions) == 6  # the hindsight ceiling needs every fixed action
    assert combined.train.dqn.replay == "prioritized" and combined.train.net.dueling
    assert configs["ttc"].train.env.observation.time_to_cross and not base.train.net.dueling
    bad = tmp_path / "bad.toml"
    bad.write_text("[common]\nseeds = [1]\n[variants.x.train.dqn]\nlos = 'mse'\n")
    with pytest.raises(RlmpcError, match=r"variants\.x.*unknown key\(s\) \['los'\]"):
        ablation.variant_configs(bad)


def _fake_variant(folder: Path, cfg, success: list[str], q_collision: float, baselines: bool):
    """A finished one-seed variant: final.pt, the run's evals.csv, a test evaluation."""
    from rlmpc_sumo.agent.dqn import DQNAgent
    from rlmpc_sumo.agent.network import QNetConfig

    run = folder / "runs" / "sm_single_s1"
    (run / "checkpoints").mkdir(parents=True)
    extra = {"next_episode": cfg.episodes, "last_eval_at": cfg.episodes}
    tiny = QNetConfig(hidden_1=4, hidden_2=4, hidden_3=4, lstm_size=4)
    DQNAgent(net_cfg=tiny).save(run / "checkpoints" / "final.pt", extra)
    evals = {"after_episodes": [5, 10], "success_rate": [0.5, 0.75]}
    evals |= {"q_last_collision": [0.9, q_collision], "lost_to_fixed": [0.4, 0.25]}
    pd.DataFrame(evals).to_csv(run / "evals.csv", index=False)
    ep = {"episode": range(4), "outcome": success, "switches": [1, 2, 3, 4]}
    (folder / "evals" / "sm_single_s1_final").mkdir(parents=True)
    pd.DataFrame(ep).to_csv(folder / "evals" / "sm_single_s1_final" / "episodes.csv")
    for action in cfg.baseline_actions if baselines else ():
        (folder / "baselines" / f"sm_single_{action}").mkdir(parents=True)
        outcomes = ["success", "collision", "collision", "collision"]
        frame = pd.DataFrame({"episode": range(4), "outcome": outcomes})
        frame.to_csv(folder / "baselines" / f"sm_single_{action}" / "episodes.csv", index=False)


def test_ablation_table_rows_and_last_evaluation_diagnostics(tmp_path):
    from rlmpc_sumo.experiment.protocol import ReproduceConfig
    from rlmpc_sumo.experiment.summaries import sweep_table as ablation_table
    from rlmpc_sumo.experiment.summaries import write_sweep_summary as write_summary

    cfg = ReproduceConfig(
        seeds=(1,),
        episodes=10,
        eval_episodes=4,
        controllers=("sm",),
        scenarios=("single",),
        baseline_actions=("take_way", "give_way"),
    )
    _fake_variant(tmp_path / "a", cfg, ["success"] * 3 + ["collision"], -0.5, baselines=True)
    _fake_variant(tmp_path / "b", cfg, ["success"] + ["collision"] * 3, 0.7, baselines=False)
    tab = ablation_table({"a": cfg, "b": cfg, "missing": cfg}, tmp_path)
    assert tab["variant"].tolist() == ["a", "b", "fixed actions", "fixed actions"]
    assert tab["success_rate"].tolist()[:2] == [0.75, 0.25]
    assert tab["last_eval_q_last_collision"].tolist()[:2] == [-0.5, 0.7]  # the last evaluation
    assert tab["ceiling"].iloc[0] == 0.25 and pd.isna(tab["ceiling"].iloc[1])  # b: no baselines
    write_summary({"a": cfg, "b": cfg}, tmp_path)
    assert "last_eval_q_last_collision" in (tmp_path / "table.md").read_text()
    assert (tmp_path / "curves.png").stat().st_size > 10_000


def test_collect_runs_copies_finished_runs_without_latest_pt_and_complete_baselines(tmp_path):
    study = _script("collect_runs")
    src, dst = tmp_path / "src", tmp_path / "dst"
    with pytest.raises(RlmpcError, match="not a `rlmpc-sumo reproduce` folder"):
        study.collect(src, dst)
    files = {
        "config.json": '{"eval_episodes": 2}',
        "run.json": "{}",
        "runs/sm_single_s1/checkpoints/final.pt": "f",
        "runs/sm_single_s1/checkpoints/latest.pt": "big",
        "runs/sm_single_s1/train_episodes.csv": "a\n1\n",
        "runs/mpc_single_s1/checkpoints/latest.pt": "unfinished",
        "evals/sm_single_s1_final/summary.json": "{}",
        "evals/sm_single_s1_best/episodes.csv": "x\n",  # no summary.json: interrupted
        "baselines/sm_single_take_way/episodes.csv": "outcome\nsuccess\ncollision\n",
        "baselines/sm_single_give_way/episodes.csv": "outcome\nsuccess\n",  # 1 of 2
    }
    for rel, text in files.items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text(text)
    copied = study.collect(src, dst)
    assert copied == [
        "runs/sm_single_s1",
        "evals/sm_single_s1_final",
        "baselines/sm_single_take_way",
    ]
    assert (dst / "runs/sm_single_s1/checkpoints/final.pt").read_text() == "f"
    assert not (dst / "runs/sm_single_s1/checkpoints/latest.pt").exists()
    assert (
        not (dst / "runs/mpc_single_s1").exists() and not (dst / "evals/sm_single_s1_best").exists()
    )
    assert (dst / "config.json").read_text() == files["config.json"]
    assert study.collect(src, dst) == copied  # again: the same, harmless
    (dst / "config.json").write_text('{"eval_episodes": 3}')
    with pytest.raises(RlmpcError, match="different config.json"):
        study.collect(src, dst)


def test_fallback_study_counts_saves_and_what_take_way_fixes_and_breaks(tmp_path):
    study = _script("fallback_study")
    episodes = pd.DataFrame(
        {
            "episode": [0, 1, 2, 3, 4],
            "outcome": ["success", "collision", "collision", "success", "timeout"],
            "all_infeasible": [2, 3, 1, 0, 0],
            "outcome_take_way": ["collision", "success", "collision", np.nan, np.nan],
        }
    )
    cf = pd.DataFrame(
        {
            "episode": [1, 1, 2],
            "violation_m": [50.0, 1.0, 9.0],
            "fallback_violation_m": [4.0, 4.0, 2.0],
            "outcome": ["success", "success", "collision"],
        }
    )
    counts = study.summary(episodes, cf)
    assert counts["failures"] == 3 and counts["failures_with_all_infeasible_decisions"] == 2
    assert counts["episodes_with_all_infeasible_decisions"] == 3
    assert counts["failures_one_other_choice_saves"] == 1
    assert counts["saving_violation_median_multiple_of_the_fallbacks"] == 6.4  # 12.5, 0.25
    assert (counts["take_way_fixes"], counts["take_way_breaks"]) == (1, 1)
    assert study.summary(episodes, None)["failures_one_other_choice_saves"] == "not run"
    episodes.to_csv(tmp_path / "episodes.csv", index=False)  # --summary-only re-makes it
    (tmp_path / "config.json").write_text(json.dumps({"checkpoint": "c.pt", "scenario": "double"}))
    (tmp_path / "run.json").write_text(json.dumps({"seed": 2019}))
    cf.to_csv(tmp_path / "counterfactuals.csv", index=False)
    text = study.write_summary(tmp_path)
    assert text.startswith("# Fallback study: c.pt, double, seed set 2019")
    assert "- take way fixes: 1\n" in text and "fallbacks: 6.4" in text
    assert (tmp_path / "summary.md").read_text() == text + "\n"
