"""The re-scoring study (analysis/rescore.py) on hand-made evaluation folders: the plan, the
rates with intervals, the paired differences against constant velocity and the all-infeasible
ratio, and the errors for episodes that do not match or a study without its base."""

import json
from pathlib import Path

import pandas as pd
import pytest

from rlmpc_sumo.analysis import rescore
from rlmpc_sumo.errors import ConfigError

pytestmark = pytest.mark.unit


def _folder(path: Path, outcomes: list[str], infeasible: int = 0, decisions: int = 10) -> Path:
    path.mkdir(parents=True)
    n = len(outcomes)
    pd.DataFrame(
        {"episode": range(n), "n_cars": 2, "intentions": "give_way", "outcome": outcomes,
         "n_decisions": decisions, "infeasible_all": [infeasible] + [0] * (n - 1)}
    ).to_csv(path / "episodes.csv", index=False)  # fmt: skip
    return path


def _scored(tmp: Path, prediction: str, per_seed: list[list[str]], infeasible: int):
    folders = tuple(
        _folder(tmp / prediction / f"s{i}", o, infeasible) for i, o in enumerate(per_seed)
    )
    return rescore.Scored(rescore.AGENT, "single", prediction, folders)


def test_rates_and_the_paired_difference_against_constant_velocity(tmp_path):
    cv = _scored(tmp_path, "constant_velocity", [["collision"] * 2 + ["success"] * 8] * 2, 8)
    better = [["collision"] + ["success"] * 9, ["success"] * 9 + ["timeout"]]
    intention = _scored(tmp_path, "intention", better, 2)
    unstoppable = {"single": {k: k == 0 for k in range(10)}}  # episode 0 lost from the start
    rates, paired = rescore.tables([cv, intention], unstoppable)
    r = rates.set_index("prediction")
    assert r.loc["constant_velocity", "collisions"] == 4  # episodes 0 and 1, both seeds
    assert r.loc["constant_velocity", "collisions_unstoppable_start"] == 2  # episode 0's
    assert r.loc["intention", "collisions_unstoppable_start"] == 1
    assert r.loc["constant_velocity", "all_infeasible_unstoppable_start"] == 16  # 8 per seed
    assert r.loc["constant_velocity", "collision_rate"] == pytest.approx(0.2)
    assert r.loc["intention", "collision_rate"] == pytest.approx(0.05)
    assert r.loc["intention", "timeout_rate"] == pytest.approx(0.05)
    assert r.loc["intention", "all_infeasible_share"] == pytest.approx(4 / 200)
    lo, hi = r.loc["intention", ["collision_rate_lo", "collision_rate_hi"]]
    assert 0.0 <= lo <= 0.05 <= hi
    p = paired.iloc[0]
    assert (p["prediction"], p["against"]) == ("intention", "constant_velocity")
    assert p["collision_diff"] == pytest.approx(0.05 - 0.2)
    assert p["collision_diff_lo"] <= -0.15 <= p["collision_diff_hi"] <= 0.0
    assert p["success_diff"] == pytest.approx(0.9 - 0.8)
    assert p["all_infeasible_ratio"] == pytest.approx(4 / 16)
    text = rescore.markdown(rates, paired, 10)
    assert "| MPC agent + mask | intention | 2 | 90.0 [" in text
    assert " (1; 1 unstoppable) |" in text
    assert "2.00 % (4; 4 unstoppable), 0.25x | -15.0 [" in text


def test_evaluations_of_other_episodes_are_refused(tmp_path):
    cv = _scored(tmp_path, "constant_velocity", [["success"] * 10], 0)
    intention = _scored(tmp_path, "intention", [["success"] * 9], 0)  # 9 episodes, not 10
    with pytest.raises(ConfigError, match="not the same episodes"):
        rescore.tables([cv, intention])


def test_the_plan_covers_every_scenario_prediction_agent_and_rule(tmp_path):
    results = tmp_path / "results"
    for run in ("mpc_single_s1", "mpc_single_s2", "sm_single_s1", "mpc_double_s1"):
        ckpt = results / "runs" / run / "checkpoints" / "final.pt"
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(b"")
    cfg = {"controllers": ["sm", "mpc"], "scenarios": ["single", "double"], "seeds": [1, 2]}
    (results / "config.json").write_text(json.dumps(cfg))
    plan = rescore.plan(results, tmp_path / "out", ("constant_velocity", "intention"))
    assert len(plan) == 2 * 2 * 3  # scenarios x predictions x (agent + two rules)
    agent = next(s for s in plan if (s.scenario, s.agent, s.prediction)
                 == ("single", rescore.AGENT, "intention"))  # fmt: skip
    assert [f.name for f in agent.folders] == ["mpc_single_s1", "mpc_single_s2"]
    assert agent.folders[0].parent == tmp_path / "out" / "intention" / "agents"
    with pytest.raises(ConfigError, match="must include constant_velocity"):
        rescore.study(results, tmp_path / "out", ("intention",))
    with pytest.raises(ConfigError, match="must include"):
        rescore.study(results, tmp_path / "out", ("constant_velocity", "kalman"))


def test_seed_sets_name_the_reproductions_test_and_validation_seeds():
    from rlmpc_sumo.experiment.protocol import ReproduceConfig

    cfg = ReproduceConfig(test_seed=7, eval_seed=2019)
    assert (rescore.seed_of(cfg, "test"), rescore.seed_of(cfg, "validation")) == (7, 2019)
    with pytest.raises(ConfigError, match="unknown seed set 'train'"):
        rescore.seed_of(cfg, "train")
