"""The gymnasium environment: `gymnasium.make("rlmpc_sumo/Intersection-v0", scenario=...)`
(registered by `import rlmpc_sumo`)."""

from rlmpc_sumo import ENV_ID
from rlmpc_sumo.env.intersection_env import ACTION_NAMES, EnvConfig, IntersectionEnv

__all__ = ["ACTION_NAMES", "ENV_ID", "EnvConfig", "IntersectionEnv"]
