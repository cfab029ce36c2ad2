"""Envs the tests pin: the default env as it was before issue 46, for the tests whose numbers
(golden CSVs, measured counts) were recorded there."""

from dataclasses import replace

from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.sim.cosim import EpisodeConfig
from rlmpc_sumo.sim.traffic import TrafficConfig


def env_before_issue_46(**changes) -> EnvConfig:
    """The default preset's env before feasible starts, network speed limits, the own-network
    goal and cars that see each other: its episode and traffic settings were the dataclass
    defaults (the paper's draws, 10-55 m before the crossing point)."""
    return replace(env_config(), episode=EpisodeConfig(), traffic=TrafficConfig(), **changes)
