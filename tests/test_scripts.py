"""The scripts that stay scripts (benchmarks, studies, the MPC fixture, collect_runs) and the
sweep tables: their parsing and counting, pinned on hand-made inputs. The analyses moved to
rlmpc_sumo/analysis/ (tests/test_analysis.py)."""

import importlib.util
import json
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


def test_mpc_fixture_script_stores_consistent_references(tmp_path, monkeypatch):
    """scripts/make_mpc_fixture.py on one short episode per policy: every stored problem's
    feasibility matches its least violation, and feasible ones have a finite hard optimum."""
    import sys

    import numpy as np

    monkeypatch.syspath_prepend(str(ROOT / "scripts" / "bench"))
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
