"""rlmpc-sumo: learning when to drive in intersections (DQN decisions, MPC control, SUMO).

Importing the package registers the gymnasium environment ``rlmpc_sumo/Intersection-v0``
(by entry point: SUMO and the controllers load only when an env is built). It is the env
`rlmpc-sumo train` trains on by default (the "default" preset, rlmpc_sumo/presets.py);
``preset="paper"`` gives the paper's; keywords override its settings::

    import gymnasium as gym
    env = gym.make("rlmpc_sumo:rlmpc_sumo/Intersection-v0", scenario="single", controller="sm")
    env = gym.make("rlmpc_sumo/Intersection-v0", preset="paper", observation={"sight_range_m": 80})
"""

import gymnasium as _gym

__version__ = "0.1.0"

ENV_ID = "rlmpc_sumo/Intersection-v0"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="rlmpc_sumo.presets:make_env")
