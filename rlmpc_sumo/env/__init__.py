"""The gymnasium environment: `gymnasium.make("rlmpc_sumo/Intersection-v0", scenario=...)`."""

import gymnasium as gym

from rlmpc_sumo.env.intersection_env import ACTION_NAMES, EnvConfig, IntersectionEnv

ENV_ID = "rlmpc_sumo/Intersection-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="rlmpc_sumo.env.intersection_env:IntersectionEnv")

__all__ = ["ACTION_NAMES", "ENV_ID", "EnvConfig", "IntersectionEnv"]
