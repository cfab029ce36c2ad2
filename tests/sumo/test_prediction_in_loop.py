"""The prediction layer in the loop: constant velocity (the default) keeps no history and runs
no predictor; the intention model binds the MPC on the single and double crossing and an own
network, from per-car history buffers whose zone is the MPC's; `simulate` and a reproduce
TOML take it through the config path and config.json records it."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.control.constraints import GIVE_WAY, TAKE_WAY
from rlmpc_sumo.env import car_history, intersection_env
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv, control_input
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.train.trainer import chosen_env

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL_V3 = ROOT / "results/configs/protocol_v3.toml"
TJUNCTION = str(ROOT / "sumo_scenarios/examples/tjunction_left.toml")
MERGE = str(ROOT / "sumo_scenarios/examples/ramp_merge.toml")  # the predicted merge bounds


def masked(cfg: EnvConfig, scenario: str, **kw) -> EnvConfig:
    return replace(cfg, scenario=scenario, infeasible_mask=True,
                   infeasible_fallback="least_violation", **kw)  # fmt: skip


def test_constant_velocity_and_the_sm_ego_keep_no_history_and_run_no_predictor(monkeypatch):
    def forbidden(*_, **__):
        raise AssertionError("prediction work under constant velocity")

    monkeypatch.setattr(intersection_env, "predict_decision", forbidden)
    monkeypatch.setattr(intersection_env, "make_predictor", forbidden)
    monkeypatch.setattr(car_history.CarHistories, "note", forbidden)
    assert chosen_env().prediction.model == "intention"  # the default preset's
    for cfg in (
        masked(replace(chosen_env(), prediction=PredictionConfig()), "double"),
        masked(with_env_of(EnvConfig(), PROTOCOL_V3), "single"),
        replace(chosen_env(), scenario="double", controller="sm"),  # the intention model: a
    ):  # record the SM ego never reads
        env = IntersectionEnv(cfg)
        try:
            _, info = env.reset(seed=3)
            for _ in range(15):
                inp = control_input(env.sim, env.slots)
                assert all(c is None or c.prediction is None for c in inp.cars)
                _, _, term, trunc, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
                if term or trunc:
                    break
        finally:
            env.close()


@pytest.mark.parametrize("scenario", ["single", "double", TJUNCTION, MERGE])
def test_the_intention_model_binds_the_mpc(scenario):
    cfg = masked(chosen_env(), scenario, prediction=PredictionConfig(model="intention"))
    env = IntersectionEnv(cfg)
    differs = predicted = 0
    try:
        for seed in (1, 2):
            _, info = env.reset(seed=seed)
            while True:
                cars = [c for c in env.slots if c is not None]
                assert set(env._histories.buffers) == {
                    c.veh_id for c in env.sim.cars if c.in_network
                }
                inp = env._control_input(env.slots)
                b = env.controller.builder
                for car, cp in zip(env.slots, inp.cars, strict=True):
                    if car is None:
                        continue
                    buf = env._histories.buffers[car.veh_id]
                    assert (buf.zone_enter_m, buf.zone_clear_m) == pytest.approx(b._own(cp))
                    assert buf.history().now == (cp.dist_to_cross_m, cp.speed_mps)
                    assert len(cp.prediction.modes) == 3
                    predicted += 1
                cv = control_input(env.sim, env.slots)
                for a in (TAKE_WAY, GIVE_WAY):
                    pos = inp.ego.position_m
                    got = b.bounds(a, pos, inp.cars)
                    old = b.bounds(a, pos, cv.cars)
                    differs += any(
                        x.tobytes() != y.tobytes() for x, y in zip(got, old, strict=True)
                    )
                action = GIVE_WAY if cars and info["action_mask"][GIVE_WAY] else TAKE_WAY
                _, _, term, trunc, info = env.step(action)
                if term or trunc:
                    break
    finally:
        env.close()
    assert predicted > 20 and differs > 5  # the intention windows are not constant velocity's


def test_simulate_and_a_reproduce_toml_take_the_prediction(tmp_path, rlmpc_main):
    out = tmp_path / "run"
    r = rlmpc_main("simulate", "--ego", "mpc", "--action", "give_way", "--episodes", "1",
                   "--set", "prediction.model=intention", "--set", "prediction.calibrated=true",
                   "--out", out)  # fmt: skip
    assert r.returncode == 0, r.stderr
    saved = json.loads((out / "config.json").read_text())
    pred = saved.get("config", saved).get("prediction")
    assert pred["model"] == "intention" and pred["calibrated"] is True
    r = rlmpc_main("simulate", "--ego", "mpc", "--episodes", "1", "--set",
                   "prediction.model=kalman", "--out", tmp_path / "bad")  # fmt: skip
    assert r.returncode != 0
    assert "unknown prediction model 'kalman'" in r.stderr and r.stderr.strip().count("\n") == 0
    episodes = []  # the SM ego has no MPC: a prediction is a record, the episode the same
    for model in ("intention", "constant_velocity"):
        r = rlmpc_main("simulate", "--ego", "sm", "--episodes", "1", "--set",
                       f"prediction.model={model}", "--out", tmp_path / model)  # fmt: skip
        assert r.returncode == 0, r.stderr
        episodes.append(pd.read_csv(tmp_path / model / "episodes.csv").drop(columns="ego_policy"))
    pd.testing.assert_frame_equal(*episodes)
    toml = tmp_path / "r.toml"
    toml.write_text('[train.env.prediction]\nmodel = "intention"\nmode_threshold = 0.2\n')
    cfg = with_env_of(EnvConfig(), toml)
    assert (cfg.prediction.model, cfg.prediction.mode_threshold) == ("intention", 0.2)


def test_the_trace_records_the_windows_the_mpc_was_bound_by():
    """With the intention model each traced step holds, per car, the hull of its bound modes'
    windows as the MPC read them then (what the replay's space-time diagram draws); under
    constant velocity those columns are empty."""
    from rlmpc_sumo.view.trace import TRACE_COLUMNS

    for model in ("intention", "constant_velocity"):
        env = IntersectionEnv(replace(chosen_env(), scenario="single",
                                      prediction=PredictionConfig(model=model)))  # fmt: skip
        env.trace = []
        try:
            env.reset(seed=9)
            expected = {}  # the first decision's predictions: its mask and first step read them
            if model == "intention":
                env._control_input(env.slots, 0)  # what the first step reads (made once)
                cars = [c for c in env.slots if c is not None]
                for car, pred in zip(cars, env._aged[0], strict=True):
                    bound = [m for m in pred.bound_modes(0.1) if np.isfinite(m.lower_s)]
                    if bound:
                        hi = min(max(m.upper_s for m in bound), 100 * env.sim.dt_s)
                        expected[car.veh_id] = (min(m.lower_s for m in bound), hi)
            for _ in range(12):
                _, _, term, trunc, _ = env.step(GIVE_WAY)
                if term or trunc:
                    break
            first = env.trace[0]
            assert set(first) == set(TRACE_COLUMNS)
            for j, car in enumerate(env.sim.cars[:4]):
                got = (first[f"car{j}_window_from_s"], first[f"car{j}_window_to_s"])
                if car.veh_id in expected:
                    assert got == pytest.approx(expected[car.veh_id])
                else:
                    assert np.isnan(got).all()
            windows = [r[f"car{j}_window_from_s"] for r in env.trace for j in range(4)]
            if model == "intention":
                assert expected and np.isfinite(windows).any()
            else:
                assert np.isnan(windows).all()
        finally:
            env.close()
