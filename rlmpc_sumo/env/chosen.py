"""The MPC ego's settings of the "default" preset (`presets.chosen_env` says why each was
chosen), in a module that needs no torch: `rlmpc-sumo simulate --ego mpc` runs them too."""

from rlmpc_sumo.control.constraints import ConstraintConfig
from rlmpc_sumo.control.mpc import MPCConfig


def chosen_constraints() -> ConstraintConfig:
    """The safe give way: held while a car may still be before its crossing, creep prediction."""
    return ConstraintConfig(give_way_until_passed=True, creep_speed_mps=3.0)


def chosen_mpc() -> MPCConfig:
    """The braking terminal condition with the braking rule "tangent"."""
    return MPCConfig(terminal_braking=True, braking_rule="tangent")
