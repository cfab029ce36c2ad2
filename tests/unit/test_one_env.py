"""One env: what `train` trains on, what `gym.make` builds and what `simulate --ego mpc|sm`
drives in are the same env (the default preset's); a test that fails if they drift apart."""

import gymnasium as gym

from rlmpc_sumo.config import to_dict
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.rollout.simulate import SimulateConfig, simulation_env
from rlmpc_sumo.train.trainer import train_config

SHARED = (
    "sumo",
    "traffic",
    "episode",
    "mpc",
    "constraints",
    "prediction",
    "decision_steps",
    "scenario",
)


def test_train_gym_make_and_simulate_build_the_default_presets_env():
    default = env_config()
    assert to_dict(train_config().env) == to_dict(default)
    import rlmpc_sumo  # noqa: F401  (registers the env id)

    made = gym.make("rlmpc_sumo/Intersection-v0", disable_env_checker=True)
    try:
        assert to_dict(made.unwrapped.cfg) == to_dict(default)
    finally:
        made.close()
    for ego in ("mpc", "sm"):
        sim = simulation_env(SimulateConfig(ego_policy=ego))
        for part in SHARED:
            assert to_dict(sim)[part] == to_dict(default)[part], f"simulate --ego {ego}: {part}"
    assert default.episode.feasible_start and default.traffic.feasible_start
