"""The shortest stop under the MPC's limits, and the MPC terminal condition built on it."""

import json
from pathlib import Path

import numpy as np
import pytest

from rlmpc_sumo.config import from_dict
from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.control.mpc import MPCConfig, MPCController
from rlmpc_sumo.env.intersection_env import EnvConfig, validate_config
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.train.evaluate import evaluate
from rlmpc_sumo.train.trainer import load_run_config
from rlmpc_sumo.vehicle.kinematics import EgoModel, EgoState

J, A_MIN = 10.0, -5.0


def simulated_stop(v, a, dt=1e-4):
    """Brake as hard as the limits allow (jerk -J, a >= A_MIN, a >= -2 v) until v = 0."""
    s = 0.0
    while v > 1e-4:
        a = max(a - J * dt, A_MIN, -(J / -A_MIN) * v)
        s += v * dt + 0.5 * a * dt**2
        v += a * dt
    return s


def test_shortest_stop_reduces_to_the_stop_point_on_the_viability_line():
    assert shortest_stop(2.0, -4.0, J, A_MIN)[0] == pytest.approx(2.0 / 2.0)
    assert shortest_stop(0.0, 0.0, J, A_MIN)[0] == 0.0
    # 27 m/s: the stop point v / c charges 13.6 m, the real stop takes 81 m
    assert shortest_stop(27.2, 0.0, J, A_MIN)[0] == pytest.approx(81.4, abs=0.1)


STATES = [(27.2, 0.0), (30.0, 5.0), (12.0, -3.0), (4.0, -5.0), (3.0, 2.0), (2.0, 3.0), (1.0, 0.0)]


@pytest.mark.parametrize("v, a", STATES)
def test_shortest_stop_matches_a_simulated_stop(v, a):
    # it also ramps down below 2.5 m/s: (2, 3) takes 2.40 m, not the stop point's 1
    expected = pytest.approx(simulated_stop(v, a), rel=5e-5, abs=1e-3)
    assert shortest_stop(v, a, J, A_MIN)[0] == expected


def test_shortest_stop_is_convex_with_the_gradient_it_reports():
    """Every tangent plane lies below the function on the viable set (what makes the braking
    rule "tangent" a relaxation), and the gradient is the finite-difference one."""
    grid = [(v, a) for v in np.linspace(0.0, 33.0, 67) for a in np.linspace(-5, 5, 21)]
    pts = np.array([(v, a) for v, a in grid if a >= -2.0 * v])  # viable: a >= -c v, c = 2
    vals = np.array([shortest_stop(v, a, J, A_MIN) for v, a in pts])
    h = 1e-6
    for (v, a), (d, d_v, d_a) in zip(pts[::7], vals[::7], strict=True):
        tangent = d + d_v * (pts[:, 0] - v) + d_a * (pts[:, 1] - a)
        assert np.max(tangent - vals[:, 0]) <= 1e-7
        if v > h and a - h >= -2.0 * v:
            fd_v = shortest_stop(v + h, a, J, A_MIN)[0] - shortest_stop(v - h, a, J, A_MIN)[0]
            fd_a = shortest_stop(v, a + h, J, A_MIN)[0] - shortest_stop(v, a - h, J, A_MIN)[0]
            assert (fd_v / (2 * h), fd_a / (2 * h)) == pytest.approx((d_v, d_a), abs=1e-6)
    # continuous at 2.5 m/s, where the viability line starts to limit the braking
    assert shortest_stop(2.5 - 1e-9, 5.0, J, A_MIN)[0] == pytest.approx(
        shortest_stop(2.5 + 1e-9, 5.0, J, A_MIN)[0], abs=1e-6
    )


def closed_loop_stop(terminal_braking: bool, gap_m: float, steps: int = 240):
    """Ego at 27 m/s, a line it may not pass held over the whole horizon, 8 s closed loop.
    Returns (final state, line, p_crash steps, solves)."""
    cfg = MPCConfig(terminal_braking=terminal_braking)
    mpc = MPCController(cfg, 30.0)
    line = shortest_stop(27.0, 0.0, J, A_MIN)[0] + gap_m
    ego = EgoModel(cfg.dt_s, EgoState(0.0, 27.0, 0.0))
    lower = np.full(cfg.horizon + 1, -np.inf)
    upper = np.r_[np.inf, np.full(cfg.horizon, line)]
    crashes = solves = 0
    for _ in range(steps):
        r = mpc.solve(ego.state.as_array(), lower, upper)
        crashes += r.p_crash
        solves += r.solves
        ego.step(r.jerk_mps3)
    return ego.state, line, crashes, solves


def test_terminal_braking_stops_before_a_line_the_stop_point_runs_over():
    state, line, crashes, _ = closed_loop_stop(terminal_braking=True, gap_m=1.0)
    assert crashes == 0 and state.position_m <= line + 1e-3 and state.speed_mps < 0.1
    # the paper's terminal condition keeps speed too long: infeasible later, over the line
    state, line, crashes, _ = closed_loop_stop(terminal_braking=False, gap_m=1.0)
    assert crashes > 0 and state.position_m > line + 1.0


def test_tangent_rule_keeps_its_margin_and_solves_once_per_step():
    # the bound at N is charged braking_tol_m (1 cm) more than the continuous-time stop: the
    # 33 ms plans lose ~3 mm of it where the braking meets the viability line
    state, line, crashes, solves = closed_loop_stop(True, gap_m=1.0)
    assert line - 0.015 <= state.position_m <= line - 0.005 and crashes == 0
    assert solves <= 240 + 3  # re-solves only while the first guess is the measured state


def test_terminal_braking_reports_a_line_closer_than_the_shortest_stop_at_once():
    _, _, crashes, _ = closed_loop_stop(terminal_braking=True, gap_m=-0.5, steps=1)
    assert crashes == 1
    _, _, crashes, _ = closed_loop_stop(terminal_braking=False, gap_m=-0.5, steps=1)
    assert crashes == 0  # the stop point alone does not see it yet


# the braking rules "grow" and "fixed_point" were retired; 71f6c18 is the last commit with them
RESULTS = Path(__file__).resolve().parents[2] / "results"
RETIRED = r"mpc\.braking_rule '(grow|fixed_point)' .*was retired.*`git checkout 71f6c18`"


@pytest.mark.parametrize("rule", ["grow", "fixed_point"])
def test_a_retired_braking_rule_is_a_config_error_that_names_the_commit(rule):
    cfg = MPCConfig(terminal_braking=True, braking_rule=rule)
    with pytest.raises(ConfigError, match=RETIRED.replace("(grow|fixed_point)", rule)):
        MPCController(cfg, 20.0)
    with pytest.raises(ConfigError, match=RETIRED):
        validate_config(EnvConfig(controller="mpc", mpc=cfg))
    with pytest.raises(ConfigError, match="braking_rule must be 'tangent'"):
        from_dict(MPCConfig, {"braking_rule": "gorw"}, "f.json: mpc")


@pytest.mark.parametrize(
    "run, rule",
    [
        ("confirm_mpc_ensemble/runs/mpc_single_s1", "grow"),
        ("protocol_v2/runs/mpc_double_s1", "fixed_point"),  # saved without braking_rule
    ],
)
def test_a_committed_run_made_with_a_retired_rule_fails_with_the_commit(run, rule, tmp_path):
    cfg = load_run_config(RESULTS / run)  # the record loads, as saved
    assert (cfg.env.controller, cfg.env.mpc.terminal_braking) == ("mpc", True)
    assert cfg.env.mpc.braking_rule == rule  # not mapped onto "tangent"
    with pytest.raises(ConfigError, match=RETIRED):
        validate_config(cfg.env)  # train --resume, simulate, the env
    with pytest.raises(ConfigError, match=RETIRED):  # its checkpoint's stored config
        evaluate(RESULTS / run / "checkpoints/final.pt", tmp_path / "eval", episodes=1)
    assert not (tmp_path / "eval").exists()


@pytest.mark.parametrize(
    "run",
    [
        "protocol_v2/runs/sm_double_s1",  # the SM ego never ran the MPC
        "ablations/ttc3_gaps_lrdecay_ensemble3_e10000/runs/sm_single_s1",  # SM, "grow"
        "mpc_exact_e10000/runs/mpc_single_s1",  # terminal_braking false: the rule had no effect
    ],
)
def test_a_committed_run_on_which_the_retired_rule_had_no_effect_still_loads(run):
    cfg = load_run_config(RESULTS / run)
    assert cfg.env.controller == "sm" or not cfg.env.mpc.terminal_braking
    validate_config(cfg.env)
    saved = json.loads((RESULTS / run / "config.json").read_text())["env"]["mpc"]
    assert saved.get("braking_iters", 3) == 3  # the SM runs saved it: a removed field, dropped
    assert not hasattr(cfg.env.mpc, "braking_iters")
