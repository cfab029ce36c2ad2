"""results/configs/protocol_v4.toml: the default preset's env (the intention predictor for the
MPC runs: chosen on protocol v4's validation episodes), learner and safety layer; the SM runs
and baselines of the same reproduction get constant velocity (their ego has no MPC), and both
envs pass the env's own checks."""

from dataclasses import replace
from pathlib import Path

import pytest

from rlmpc_sumo.cli_config import load_toml
from rlmpc_sumo.config import to_dict, with_overrides
from rlmpc_sumo.env.intersection_env import validate_config
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.experiment.tasks import run_env
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.train.trainer import train_config

pytestmark = pytest.mark.unit
TOML = Path(__file__).resolve().parents[2] / "results/configs/protocol_v4.toml"


def test_protocol_v4_is_the_default_preset():
    default = ReproduceConfig(train=train_config())
    v4 = with_overrides(default, load_toml(TOML), str(TOML))
    assert v4.train.env.prediction == PredictionConfig(model="intention")
    assert v4.train.env == default.train.env  # the validation made its predictor the default
    for part in ("dqn", "net", "safety"):
        assert to_dict(getattr(v4.train, part)) == to_dict(getattr(default.train, part)), part
    assert v4.train.safety.infeasible_mask and v4.train.safety.infeasible_fallback == (
        "least_violation"
    )
    assert (v4.seeds, v4.episodes, v4.train.policy_lag) == ((1, 2, 3), 10000, 1)


def test_the_sm_runs_of_a_prediction_reproduction_predict_at_constant_velocity():
    v4 = with_overrides(ReproduceConfig(train=train_config()), load_toml(TOML), str(TOML))
    mpc = run_env(v4.train.env, "double", "mpc")
    sm = run_env(v4.train.env, "double", "sm")
    assert (mpc.controller, mpc.scenario, mpc.prediction.model) == ("mpc", "double", "intention")
    assert (sm.controller, sm.prediction) == ("sm", PredictionConfig())
    validate_config(mpc)
    validate_config(sm)
    validate_config(replace(v4.train.env, controller="sm"))  # a record there, never read
