"""scripts/bench/bench_highway.py: this env beside highway-env's intersection, in one run."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
from conftest import require_extra

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    sys.path.insert(0, str(ROOT / "scripts" / "bench"))
    spec = importlib.util.spec_from_file_location(
        "bench_highway", ROOT / "scripts/bench/bench_highway.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class OneSecondClock:
    """The benchmark's clock: every call is one second later, so each episode takes 1 s of
    wall time and its rate is its simulated time in seconds."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now


def test_a_rate_is_the_episodes_simulated_time_over_its_wall_time(monkeypatch):
    require_extra("highway_env", "bench")
    bench = _bench()
    monkeypatch.setattr(bench, "clock", OneSecondClock())
    highway = bench.highway_env()
    rate = bench._highway_episode(highway, seed=0)
    assert rate == highway.unwrapped.time > 0  # highway-env's own simulated clock [s]
    env = bench.IntersectionEnv(bench.env_config("mpc-safe", "single"))
    try:
        rate = bench._own_episode(env, 0, np.random.default_rng(0))
        decisions, dt = len(env.stats.actions), env.sim.dt_s
        # each decision holds its action for 6 control steps (the last may end early)
        assert (decisions - 1) * 6 * dt < rate <= decisions * 6 * dt + 1e-9
    finally:
        env.close()
        highway.close()


def test_every_row_runs_alternating_and_is_reported_against_highway_env():
    require_extra("highway_env", "bench")
    bench = _bench()
    rates = bench.measure(episodes=1, rounds=2, scenario="single")
    assert list(rates) == ["highway-env", "mpc", "mpc-mask"]
    assert all(len(v) == 2 and min(v) > 0 for v in rates.values())  # two rounds of one episode
    lines = bench.report(rates)
    assert len(lines) == 4 and lines[1].split()[-1] == "1.00"  # highway-env over itself
    ratio = float(lines[2].split()[-1])
    assert abs(ratio - np.median(rates["mpc"]) / np.median(rates["highway-env"])) < 0.006


def test_without_highway_env_its_row_is_skipped_with_a_note(monkeypatch):
    bench = _bench()
    monkeypatch.setattr(bench, "highway_env", lambda: None)
    rates = bench.measure(episodes=1, rounds=1, scenario="single")
    assert list(rates) == ["mpc", "mpc-mask"]
    lines = bench.report(rates)
    assert "not installed" in lines[-1] and lines[1].split()[-1] == "-"
