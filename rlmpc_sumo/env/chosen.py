"""The MPC ego's settings of the "default" preset (`presets.chosen_env` says why each was
chosen), in a module that needs no torch: `rlmpc-sumo simulate --ego mpc` runs them too."""

from rlmpc_sumo.control.constraints import ConstraintConfig
from rlmpc_sumo.control.mpc import MPCConfig
from rlmpc_sumo.sim.cosim import EpisodeConfig
from rlmpc_sumo.sim.traffic import TrafficConfig
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig


def chosen_constraints() -> ConstraintConfig:
    """The safe give way: held while a car may still be before its crossing, creep prediction."""
    return ConstraintConfig(give_way_until_passed=True, creep_speed_mps=3.0)


def chosen_mpc() -> MPCConfig:
    """The braking terminal condition with the braking rule "tangent"."""
    return MPCConfig(terminal_braking=True, braking_rule="tangent")


def chosen_episode() -> EpisodeConfig:
    """The ego's start as protocol v3's (the paper's Frenet p0: 10-55 m from the route's
    start), made feasible: its speed at most the road's limit (own networks: the network's) and
    one from which the MPC can stop before the first conflict zone (sim/starts.py)."""
    return EpisodeConfig(
        spawn_measured_from="route_start", feasible_start=True, network_speed_limit=True
    )


def chosen_traffic() -> TrafficConfig:
    """Background cars as protocol v3's (10-55 m from their route's start), with feasible
    starts: their SM law's braking envelope on (the paper's law overshoots a stop from above
    about 22 m/s) and each start speed one from which the car stops before its stop line."""
    return TrafficConfig(
        spawn_measured_from="route_start",
        feasible_start=True,
        sm=SlidingModeConfig(brake_envelope_mps2=2.5),
    )
