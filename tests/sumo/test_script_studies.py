"""The scripts that stay scripts, on real SUMO episodes: the MPC fixture, the give-way study,
the env and solver benchmarks, the fallback study's env."""

import importlib.util
import math
from pathlib import Path
from statistics import NormalDist

import numpy as np
from envs import env_before_issue_46

from rlmpc_sumo.control.mpc import MPCController
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.rollout.episodes import run_episode

ROOT = Path(__file__).resolve().parents[2]


def _script(name: str):
    """A script's module: scripts/NAME.py or scripts/{bench,studies,examples}/NAME.py."""
    path = next(ROOT.glob(f"scripts/**/{name}.py"))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def wilson_95(k: int, n: int) -> tuple[float, float]:
    """Wilson's score interval for k of n, in its textbook form (the study's is its own)."""
    z = NormalDist().inv_cdf(0.975)
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    return centre - half, centre + half


def test_give_way_study_rates_and_the_variants_it_names(monkeypatch):
    study = _script("give_way_study")
    runs = []  # (outcome, first decision had p_crash) of every episode, variant by variant
    episode = study.give_way_episode
    monkeypatch.setattr(study, "give_way_episode", lambda *a: runs.append(episode(*a)) or runs[-1])
    base = EnvConfig(scenario="single", controller="mpc")
    table = study.study(base, ["paper", "held_creep_braking"], episodes=3, seed=7)
    assert table["variant"].tolist() == ["paper", "held_creep_braking"] and len(runs) == 6
    # each row: its 3 episodes' outcome shares, Wilson's interval on the collisions,
    # and the share of those collisions whose first decision already had p_crash
    for row, mine in zip(table.itertuples(), (runs[:3], runs[3:]), strict=True):
        outcomes = [o for o, _ in mine]
        for k in ("success", "collision", "timeout"):
            assert getattr(row, k) == outcomes.count(k) / 3
        ci = wilson_95(outcomes.count("collision"), 3)
        assert np.allclose([row.collision_lo, row.collision_hi], ci, atol=1e-12)
        firsts = [first for o, first in mine if o == "collision"]
        share = sum(firsts) / len(firsts) if firsts else np.nan
        np.testing.assert_equal(row.collisions_infeasible_at_start, share)
    assert "| held_creep_braking |" in study.markdown(table)
    # every variant is a valid override of the env config
    for name, overrides in study.VARIANTS.items():
        study.with_overrides(base, overrides, name)


def test_env_benchmark_runs_the_safe_give_way_and_counts_its_re_solves(monkeypatch):
    bench = _script("bench_env")
    assert bench.env_config("mpc-safe", "single").mpc.braking_rule == "tangent"  # the default
    assert bench.env_config("mpc-safe-mask", "single").infeasible_mask
    assert not bench.env_config("mpc-safe", "single").infeasible_mask
    # re-solves are rare (0.4 % of steps, none in this episode): every 4th control step's MPC
    # reports 2 solves, and the share must be what the controller reported
    solves, solve = [], MPCController.solve

    def reported(self, *args):
        res = solve(self, *args)
        res.solves = 1 + (len(solves) % 4 == 0)
        solves.append(res.solves)
        return res

    monkeypatch.setattr(MPCController, "solve", reported)
    r = bench.run("mpc-safe", "single", 1, "random")
    assert r["resolved_share"] == np.mean(np.asarray(solves) > 1) > 0
    assert r["steps_per_s"] > 0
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


def test_fallback_study_env_is_the_least_violation_fallback_and_overrides_one_decision():
    """The study's env chooses as the env's own least-violation fallback does (the same masks
    over an episode with 5 all-infeasible decisions, tests/sumo/test_env.py), records each such
    decision, and with an override allows only the given action at that one decision."""
    from dataclasses import replace

    study = _script("fallback_study")
    cfg = env_before_issue_46(scenario="double", controller="mpc", infeasible_mask=True)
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
