"""The analyses on episodes SUMO really ran: switches counted from a decision sequence, and
the mask study's baselines (tests/unit/test_analysis.py has them on hand-made inputs)."""

import json

import pandas as pd
import pytest

from rlmpc_sumo.analysis import baselines, mask
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.rollout.episodes import run_episode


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
    row = baselines.describe(frame)
    assert row["switches_mean"] == 4 and row["share_give_way"] == pytest.approx(2 / n)


def test_mask_study_pairs_the_masked_agent_with_the_unmasked_one_and_sm(tmp_path):
    from rlmpc_sumo.config import to_dict
    from rlmpc_sumo.experiment.protocol import ReproduceConfig

    study = mask
    with pytest.raises(RlmpcError, match="not a `rlmpc-sumo reproduce` folder"):
        study.masked_evaluations(tmp_path, "final", 1)
    cfg = ReproduceConfig(seeds=(1,), scenarios=("single",), eval_episodes=4)  # seed 2: on disk
    (tmp_path / "config.json").write_text(json.dumps(to_dict(cfg)))
    assert study.masked_evaluations(tmp_path, "final", 1) == []  # no run trained yet
    outcomes = {  # 4 test episodes per seed
        "evals/mpc_single_s1": ["success", "collision", "collision", "success"],
        "evals/mpc_single_s2": ["success", "success", "collision", "success"],
        "evals/sm_single_s1": ["collision"] * 4,
        "evals/sm_single_s2": ["success", "collision", "collision", "collision"],
        "infeasible_mask/evals/mpc_single_s1": ["success", "success", "timeout", "success"],
        "infeasible_mask/evals/mpc_single_s2": ["success", "success", "collision", "success"],
        "infeasible_mask/baselines/mpc_single_take_way": ["success", "collision"] * 2,  # the rule
        "infeasible_mask/baselines/mpc_single_random": ["success"] * 3 + ["collision"],  # chance
    }
    for run, rows in outcomes.items():
        folder = tmp_path / (run if "baselines" in run else f"{run}_final")
        folder.mkdir(parents=True)
        if "evals" in run:
            (tmp_path / "runs" / run.rsplit("/", 1)[1]).mkdir(parents=True, exist_ok=True)
        frame = pd.DataFrame({"episode": range(4), "n_cars": 1, "intentions": "take_way"})
        frame = frame.assign(outcome=rows, n_decisions=10)
        if run.startswith("infeasible_mask"):
            frame = frame.assign(infeasible_masked=[0, 5, 10, 5])
        frame.to_csv(folder / "episodes.csv", index=False)
    first = study.table(tmp_path, "final")
    tab = first.set_index("agent")
    assert tab.loc["MPC", "success_rate"] == 5 / 8 and tab.loc["SM", "success_rate"] == 1 / 8
    masked = tab.loc["MPC + infeasible mask"]
    assert masked["success_rate"] == 6 / 8 and masked["timeout_rate"] == 1 / 8
    assert masked["ctr"] == 0.5 and masked["masked_decisions_share"] == 0.5
    assert masked["success_minus_mpc"] == 1 / 8 and masked["collision_minus_mpc"] == -2 / 8
    assert masked["success_minus_sm"] == 5 / 8 and masked["collision_minus_sm"] == -6 / 8
    assert (masked["failures_fixed"], masked["successes_lost"]) == (1, 0)  # s1: C -> S, C -> T
    assert masked["success_minus_rule"] == 6 / 8 - 2 / 4
    assert masked["success_minus_random"] == 6 / 8 - 3 / 4
    assert (masked["collisions_left"], masked["collisions_unmasked"]) == (1, 0)  # s2 ep 2: 10
    for key in ("success_minus_mpc", "collision_minus_sm"):
        assert masked[f"{key}_lo"] <= masked[key] <= masked[f"{key}_hi"]
    text = study.markdown(first)
    assert "| MPC + infeasible mask | single | 2 | 0.750 [" in text and "| -0.750 [" in text
    lost = tmp_path / "infeasible_mask/evals/mpc_single_s2_final/episodes.csv"
    pd.read_csv(lost).assign(outcome=["timeout", "success", "collision", "success"]).to_csv(
        lost, index=False
    )
    again = study.table(tmp_path, "final").set_index("agent")
    assert again.loc["MPC + infeasible mask", "successes_lost"] == 1

    # the other baseline runs for real (4 test episodes), once; the rule's and chance's are complete
    study.masked_baselines(tmp_path, show_progress=False)
    random_plain = study.baseline_folder(tmp_path, "single", "random, no mask") / "episodes.csv"
    before = random_plain.stat().st_mtime_ns
    study.masked_baselines(tmp_path, show_progress=False)
    assert random_plain.stat().st_mtime_ns == before  # complete: read, not re-run
    rows = study.table(tmp_path, "final").set_index("agent").loc[list(study.BASELINES)]
    assert (rows["seeds"] == 1).all()
    for name in study.BASELINES:  # each row's rates: its 4 episodes' outcome shares
        ep = pd.read_csv(study.baseline_folder(tmp_path, "single", name) / "episodes.csv")
        for k in ("success", "collision", "timeout"):
            assert rows.loc[name, f"{k}_rate"] == (ep["outcome"] == k).sum() / 4
    assert study.dcross_table(tmp_path, "final") is None  # no double crossing here
    double = tmp_path / "double"
    for run, rows in {"evals/mpc_double_s1": ["success", "collision", "success", "success"],
                      "infeasible_mask/evals/mpc_double_s1": ["success"] * 4}.items():  # fmt: skip
        (double / f"{run}_final").mkdir(parents=True)
        frame = pd.DataFrame({"episode": range(4), "d_cross_m": [4.0, 4.0, 8.0, 8.0]})
        frame.assign(outcome=rows).to_csv(double / f"{run}_final" / "episodes.csv", index=False)
    (double / "runs" / "mpc_double_s1").mkdir(parents=True)
    per_dcross = study.dcross_table(double, "final").set_index("d_cross_m")
    assert per_dcross["MPC"].tolist() == [0.5, 1.0]
    assert per_dcross["MPC + infeasible mask"].tolist() == [1.0, 1.0]
    unmasked = pd.read_csv(
        study.baseline_folder(tmp_path, "single", "random, no mask") / "episodes.csv"
    )
    assert len(unmasked) == 4 and (unmasked["infeasible_masked"] == 0).all()
    # the least-violation fallback: its own masked baselines, the unmasked one shared
    study.masked_baselines(tmp_path, show_progress=False, fallback="least_violation")
    rule = study.baseline_folder(tmp_path, "single", study.RULE, "least_violation")
    assert rule.parent.parent == tmp_path / "infeasible_mask_least_violation"
    assert json.loads((rule / "config.json").read_text())["env"]["infeasible_fallback"] == (
        "least_violation"
    )
    assert len(pd.read_csv(rule / "episodes.csv")) == 4
    assert not (rule.parent / "mpc_single_random_nomask").exists()
    assert study.baseline_folder(tmp_path, "single", "random, no mask", "least_violation") == (
        study.baseline_folder(tmp_path, "single", "random, no mask")
    )
