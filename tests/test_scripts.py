"""The analysis scripts are code: their parsing and counting, pinned on hand-made inputs."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.train.episodes import run_episode

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_switches_are_counted_from_the_decision_sequence():
    """The old report read the per-action totals as runs: T G T G T has 4 switches, not 1."""
    env = IntersectionEnv(EnvConfig(scenario="single", controller="sm"))
    sequence = iter([0, 1, 0, 1, 0] + [0] * 200)
    try:
        r = run_episode(env, lambda obs, mask: next(sequence), 0, 11, "x", 0)
    finally:
        env.close()
    n = r.episode_row["n_decisions"]
    assert n >= 5 and r.episode_row["action_sequence"] == "TGTGT" + "T" * (n - 5)
    assert r.episode_row["switches"] == 4
    assert r.episode_row["actions"] == f"take_way:{n - 2};give_way:2"  # totals, not runs
    frame = pd.DataFrame([r.episode_row])
    row = _script("policy_vs_baselines").describe(frame)
    assert row["switches_mean"] == 4 and row["share_give_way"] == pytest.approx(2 / n)


def test_policy_report_leaves_switches_out_for_evaluations_without_the_column():
    frame = pd.DataFrame({"actions": ["take_way:8;follow_1:20"], "outcome": ["success"]})
    row = _script("policy_vs_baselines").describe(frame)
    assert "switches_mean" not in row and row["share_take_way"] == pytest.approx(8 / 28)


def test_the_committed_ablation_config_resolves_and_bad_files_are_named(tmp_path):
    ablation = _script("ablation")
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
