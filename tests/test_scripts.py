"""The analysis scripts are code: their parsing and counting, pinned on hand-made inputs."""

import importlib.util
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.rollout.episodes import run_episode

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    """A script's module: scripts/NAME.py or scripts/{bench,studies,examples}/NAME.py."""
    path = next(ROOT.glob(f"scripts/**/{name}.py"))
    spec = importlib.util.spec_from_file_location(name, path)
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


def test_memory_report_reads_growth_after_the_replay_is_full(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"dqn": {"replay_capacity_episodes": 100}}')
    memory = pd.DataFrame(
        {
            "episode": [100, 200, 300, 400],
            "learner_rss_mb": [300.0, 400.0, 402.0, 404.0],  # fills, then +1 % in 200 episodes
            "worker_rss_mb_max": [450.0, 450.0, 450.0, 450.0],
            "replay_episodes": [100, 200, 200, 200],
        }
    )
    memory.to_csv(run / "memory.csv", index=False)
    row = _script("memory_report").report(run)
    assert row["episodes"] == "200-400"
    assert row["learner_growth_%"] == pytest.approx(1.0)
    assert row["learner_mb_per_1000"] == pytest.approx(20.0)
    assert row["worker_growth_%"] == 0.0
    assert _script("memory_report").main([str(run)]) == 0
    assert "200-400" in capsys.readouterr().out
    assert _script("memory_report").main([str(tmp_path)]) == 2


def test_mpc_fixture_script_stores_consistent_references(tmp_path, monkeypatch):
    """scripts/make_mpc_fixture.py on one short episode per policy: every stored problem's
    feasibility matches its least violation, and feasible ones have a finite hard optimum."""
    import sys

    import numpy as np

    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    out = tmp_path / "fixture.npz"
    monkeypatch.setattr(
        sys,
        "argv",
        ["make_mpc_fixture.py", "--out", str(out), "--episodes", "1", "--per-class", "5"],
    )
    module = _script("make_mpc_fixture")
    module.main()
    data = np.load(out)
    n = len(data["x0"])
    assert 5 <= n and data["lower"].shape == data["upper"].shape == (n, 101)
    tol = module.MPCConfig().feasibility_tol_m
    np.testing.assert_array_equal(data["feasible"], data["least_violation"] <= tol)
    assert np.all(np.isfinite(data["cost"]))
    assert not np.any(data["soft_uses_slack"] & ~data["feasible"])


def test_give_way_study_rates_and_the_variants_it_names():
    study = _script("give_way_study")
    base = EnvConfig(scenario="single", controller="mpc")
    table = study.study(base, ["paper", "held_creep_braking"], episodes=3, seed=7)
    assert table["variant"].tolist() == ["paper", "held_creep_braking"]
    rates = table[["success", "collision", "timeout"]]
    assert ((rates >= 0) & (rates <= 1)).all(axis=None)
    assert (rates.sum(axis=1) - 1).abs().max() < 1e-12
    assert (table["collision_lo"] <= table["collision"]).all()
    assert (table["collision"] <= table["collision_hi"]).all()
    assert "| held_creep_braking |" in study.markdown(table)
    # every variant is a valid override of the env config
    for name, overrides in study.VARIANTS.items():
        study.with_overrides(base, overrides, name)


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


def test_compare_agents_pairs_the_same_test_episodes(tmp_path):
    study = _script("compare_agents")
    outcomes = {  # 4 test episodes; episode 3 is failed by every seed of both agents
        "mpc_single_s1": ["success", "success", "collision", "collision"],
        "mpc_single_s2": ["success", "success", "success", "timeout"],
        "sm_single_s1": ["success", "collision", "success", "collision"],
        "sm_single_s2": ["success", "collision", "collision", "collision"],
    }
    for run, rows in outcomes.items():
        folder = tmp_path / "evals" / f"{run}_final"
        folder.mkdir(parents=True)
        frame = pd.DataFrame({"episode": range(4), "n_cars": 1, "intentions": "take_way"})
        frame.assign(outcome=rows).to_csv(folder / "episodes.csv", index=False)
    row = study.compare(tmp_path, "single", "final", n=200)
    assert row["success mpc - sm"].startswith("+0.250 [")  # 5/8 - 3/8
    assert row["collision mpc - sm"].startswith("-0.375 [")  # 2/8 - 5/8
    assert (row["failed by every seed: both"], row["only mpc"], row["only sm"]) == (1, 0, 1)
    assert study.compare(tmp_path, "double", "final") is None  # no evaluation: no row
    lo, hi = study.paired_difference(
        np.ones((5, 2)), np.zeros((5, 3)), 50, np.random.default_rng(0)
    )[1:]
    assert lo == hi == 1.0

    other = tmp_path / "other" / "evals" / "sm_single_s1_final"  # one seed, every episode won
    other.mkdir(parents=True)
    frame.assign(outcome="success").to_csv(other / "episodes.csv", index=False)
    row = study.compare_against(tmp_path, tmp_path / "other", "sm", "single", "final", n=200)
    assert row["success difference"].startswith("-0.625 [")  # 3/8 - 4/4
    assert (row["success other"], row[f"seeds ({tmp_path.name}, other)"]) == ("1.000", "2, 1")
    assert study.compare_against(tmp_path, tmp_path / "other", "mpc", "single", "final") is None

    moved = tmp_path / "evals" / "sm_single_s2_final" / "episodes.csv"
    pd.read_csv(moved).assign(episode=[4, 5, 6, 7]).to_csv(moved, index=False)
    with pytest.raises(RlmpcError, match="not the same"):
        study.compare(tmp_path, "single", "final")
    with pytest.raises(RlmpcError, match="not the same"):
        study.compare_against(tmp_path, tmp_path / "other", "sm", "single", "final")


def test_env_benchmark_runs_the_safe_give_way_and_counts_its_re_solves():
    bench = _script("bench_env")
    assert bench.env_config("mpc-safe", "single").mpc.braking_rule == "tangent"  # the default
    assert bench.env_config("mpc-safe-mask", "single").infeasible_mask
    assert not bench.env_config("mpc-safe", "single").infeasible_mask
    r = bench.run("mpc-safe", "single", 1, "random")
    assert r["steps_per_s"] > 0 and 0.0 <= r["resolved_share"] <= 1.0
    assert 0 < r["solve_median_ms"] <= r["solve_p99_ms"]


def test_solver_benchmark_records_the_default_mpc_and_both_backends_agree():
    bench = _script("bench_mpc")
    assert bench.env_config("default", "single").mpc.braking_rule == "tangent"
    assert not bench.env_config("paper", "single").mpc.terminal_braking
    problems = bench.record_env_problems(1, 0, "single", "default")
    mpc = bench.env_config("default", "single").mpc
    ipm, osqp = (bench.solve_all(b, problems, mpc) for b in ("ipm", "osqp"))
    assert len(problems) > 50 and len(ipm) == len(osqp) == len(problems)
    assert [r.p_crash for r in ipm] == [r.p_crash for r in osqp]


def test_mask_study_pairs_the_masked_agent_with_the_unmasked_one_and_sm(tmp_path):
    from rlmpc_sumo.config import to_dict
    from rlmpc_sumo.experiment.protocol import ReproduceConfig

    study = _script("mask_study")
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
    tab = study.table(tmp_path, "final").set_index("agent")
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
    text = study.markdown(study.table(tmp_path, "final"))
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
    assert (rows["seeds"] == 1).all() and rows["success_rate"].between(0, 1).all()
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


def _fake_reproduce(root, scenario, evals: dict) -> None:
    """A `reproduce` folder with 4 test episodes: config.json, runs/, <evals key>/episodes.csv."""
    from rlmpc_sumo.config import to_dict
    from rlmpc_sumo.experiment.protocol import ReproduceConfig

    root.mkdir(parents=True)
    cfg = ReproduceConfig(seeds=(1,), scenarios=(scenario,), eval_episodes=4)
    (root / "config.json").write_text(json.dumps(to_dict(cfg)))
    for path, outcomes in evals.items():
        (root / path).mkdir(parents=True)
        if "/evals/" in f"/{path}":  # an agent's evaluation: its run is on disk
            run = path.rsplit("/", 1)[1].removesuffix("_final")
            (root / "runs" / run).mkdir(parents=True, exist_ok=True)
        frame = pd.DataFrame({"episode": range(4), "d_cross_m": [4.0, 4.0, 8.0, 8.0]})
        frame = frame.assign(n_cars=1, intentions="take_way", outcome=outcomes, n_decisions=10)
        frame = frame.assign(infeasible_masked=[0, 5, 0, 5], infeasible_all=[0, 0, 1, 0])
        frame.to_csv(root / path / "episodes.csv", index=False)


def test_mask_study_pairs_agents_trained_with_the_mask_with_those_masked_at_evaluation(tmp_path):
    study = _script("mask_study")
    s, c = "success", "collision"
    for scenario in ("single", "double"):
        base, trained = tmp_path / scenario / "base", tmp_path / scenario / "trained"
        _fake_reproduce(base, scenario, {
            f"evals/mpc_{scenario}_s1_final": [s, c, c, c],
            f"evals/sm_{scenario}_s1_final": [c, c, c, c],
            f"infeasible_mask/evals/mpc_{scenario}_s1_final": [s, s, c, c],
            f"infeasible_mask/baselines/mpc_{scenario}_take_way": [s, c, s, c],  # the rule
            f"infeasible_mask/baselines/mpc_{scenario}_random": [s, s, s, c],  # chance, masked
        })  # fmt: skip
        _fake_reproduce(trained, scenario, {
            f"evals/mpc_{scenario}_s1_final": [s, s, s, c],
            f"evals/mpc_{scenario}_s2_final": [s, s, s, s],
        })  # fmt: skip
    base, trained = tmp_path / "single" / "base", tmp_path / "single" / "trained"
    assert "MPC trained with the mask" not in set(study.table(base, "final")["agent"])
    row = study.table(base, "final", trained).set_index("agent").loc["MPC trained with the mask"]
    assert row["seeds"] == 2 and row["success_rate"] == 7 / 8
    assert row["success_minus_masked"] == 7 / 8 - 2 / 4
    assert row["success_minus_sm"] == 7 / 8 and row["success_minus_rule"] == 7 / 8 - 2 / 4
    assert row["success_minus_masked_lo"] <= row["success_minus_masked"]
    assert row["success_minus_random"] == 7 / 8 - 3 / 4
    masked = study.table(base, "final").set_index("agent").loc["MPC + infeasible mask"]
    assert masked["success_minus_random"] == 2 / 4 - 3 / 4
    assert (row["collisions_left"], row["collisions_unmasked"]) == (1, 0)  # episode 3: masked 5
    assert "| MPC trained with the mask | single | 2 | 0.875 [" in study.markdown(
        study.table(base, "final", trained)
    )
    masked = study.table(base, "final").set_index("agent").loc["MPC + infeasible mask"]
    assert (masked["collisions_left"], masked["collisions_unmasked"]) == (2, 1)  # episode 2
    shutil.copytree(base / "infeasible_mask", study.mask_root(base, "least_violation"))
    masked = study.table(base, "final", fallback="least_violation").set_index("agent")
    assert masked.loc["MPC + infeasible mask", "collisions_unmasked"] == 0  # the fallback acted
    assert masked.loc["MPC + infeasible mask", "success_minus_no_fallback"] == 0.0  # a copy
    assert "success_minus_no_fallback" not in study.table(base, "final").columns
    double = tmp_path / "double"
    per_dcross = study.dcross_table(double / "base", "final", double / "trained")
    assert per_dcross.set_index("d_cross_m")["MPC trained with the mask"].tolist() == [1.0, 0.75]
    shifted = trained / "evals/mpc_single_s2_final/episodes.csv"
    pd.read_csv(shifted).assign(episode=range(10, 14)).to_csv(shifted, index=False)
    with pytest.raises(RlmpcError, match="not the same episodes"):
        study.table(base, "final", trained)
    with pytest.raises(RlmpcError, match="not a `rlmpc-sumo reproduce` folder"):
        study.reproduce_config(tmp_path)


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


def test_table1_copies_each_cell_from_the_csv_that_made_it(tmp_path):
    """Table I of protocol v2: the agents' rows from reproduce's table.csv and convergence.csv,
    the mask's rows from each fallback's mask_study table; without them, the four agent rows."""
    table1 = _script("table1")
    results = ROOT / "results" / "protocol_v2"
    rows = table1.rows(results)
    assert len(rows) == 16 and [r["scenario"] for r in rows] == ["single"] * 8 + ["double"] * 8
    sm = rows[0]
    assert (sm["agent"], sm["success"], sm["paper"], sm["ceiling"]) == (
        "SM",
        "0.940 [0.921, 0.957]",
        "0.961",
        "0.997",
    )
    assert sm["convergence"] == "7,000 [5,500-7,500] (paper 40,000)" and sm["runs"] == "3 x 300"
    fallback = rows[5]
    assert fallback["agent"] == "MPC + infeasible mask (evaluation only) + least-violation fallback"
    assert (fallback["success"], fallback["paper"], fallback["paper_ctr"]) == (
        "0.993 [0.988, 0.998]",
        "0.973",
        "0.45",
    )
    rule = rows[14]
    assert rule["agent"].startswith("no DQN: take way") and rule["success"].startswith("0.943")
    assert rule["paper"] == "-" and rule["runs"] == "1 x 300"
    assert table1.markdown(rows).count("\n") == 18  # header, rule, 16 rows
    for name in ("table.csv", "convergence.csv", "config.json"):
        shutil.copy(results / name, tmp_path / name)
    assert [r["agent"] for r in table1.rows(tmp_path)] == ["SM", "MPC", "SM", "MPC"]


def test_fallback_study_env_is_the_least_violation_fallback_and_overrides_one_decision():
    """The study's env chooses as the env's own least-violation fallback does (the same masks
    over an episode with 5 all-infeasible decisions, tests/test_env.py), records each such
    decision, and with an override allows only the given action at that one decision."""
    from dataclasses import replace

    from rlmpc_sumo.train.trainer import chosen_env

    study = _script("fallback_study")
    cfg = replace(chosen_env(), scenario="double", controller="mpc", infeasible_mask=True)
    cfg = replace(cfg, infeasible_fallback="least_violation")

    def take_way(obs, mask):
        return 0

    env = IntersectionEnv(cfg)
    try:
        plain = run_episode(env, take_way, 0, 2, "take_way", 0)
    finally:
        env.close()
    env = study.FallbackStudyEnv(cfg)
    try:
        env.plan("least_violation")
        same = run_episode(env, take_way, 0, 2, "take_way", 0)
        records = env.records
        assert len(records) == plain.episode_row["infeasible_all"] == 5
        assert np.array_equal(same.masks, plain.masks) and same.outcome == plain.outcome
        first = records[0]
        assert first["choice"] == int(np.argmin(first["violations_m"]))
        assert np.flatnonzero(same.masks[first["decision"]]).tolist() == [first["choice"]]
        other = int(np.flatnonzero(np.isfinite(first["violations_m"]))[-1])
        assert other != first["choice"]
        env.plan("least_violation", (first["decision"], other))
        changed = run_episode(env, take_way, 0, 2, "take_way", 0)
        assert np.flatnonzero(changed.masks[first["decision"]]).tolist() == [other]
        assert np.array_equal(changed.masks[: first["decision"]], plain.masks[: first["decision"]])
        env.plan("take_way")
        run_episode(env, take_way, 0, 2, "take_way", 0)
        assert all(r["choice"] == 0 for r in env.records) and env.records
    finally:
        env.close()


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


def test_learning_speed_reads_finished_curves_at_the_budgets(tmp_path):
    study = _script("learning_speed")
    (tmp_path / "config.json").write_text(json.dumps({"episodes": 1000}))
    curves = {  # success after 500 and 1,000 episodes; n = 10^6 makes the binomial draws exact
        "sm_single_s1": [0.50, 0.80],
        "sm_single_s2": [0.60, 0.90],
        "mpc_single_s1": [0.75, 0.85],
        "mpc_single_s2": [0.75, 0.85],
        "mpc_single_s3": [0.10],  # unfinished: left out
    }
    for run, rates in curves.items():
        folder = tmp_path / "runs" / run
        folder.mkdir(parents=True)
        after = [500, 1000][: len(rates)]
        pd.DataFrame({"after_episodes": after, "n_episodes": 10**6, "success_rate": rates}).to_csv(
            folder / "evals.csv", index=False
        )
    table = study.rows(tmp_path, [500, 1000], n=400)
    assert [r["after episodes"] for r in table] == [
        "500",
        "1,000",
        "mean of the evaluations up to 1,000",
    ]
    assert all(r["seeds (sm, mpc)"] == "2, 2" for r in table)  # the unfinished run is not read
    numbers = lambda text: [float(x) for x in re.findall(r"[-+]?\d+\.\d+", text)]  # noqa: E731
    assert numbers(table[0]["SM success"]) == pytest.approx([0.55, 0.50, 0.60], abs=0.002)
    assert numbers(table[0]["MPC success"]) == pytest.approx([0.75, 0.75, 0.75], abs=0.002)
    assert numbers(table[0]["MPC - SM"]) == pytest.approx([0.20, 0.15, 0.25], abs=0.002)
    # over the curve: SM (0.65 + 0.75) / 2 = 0.70, MPC 0.80
    assert numbers(table[2]["MPC - SM"])[0] == pytest.approx(0.10)
    with pytest.raises(RlmpcError, match="no training evaluation after 700"):
        study.rows(tmp_path, [700], n=10)
