"""The MPC ego's settings of the "default" preset (`presets.chosen_env` says why each was
chosen), in a module that needs no torch: `rlmpc-sumo simulate --ego mpc` runs them too."""

from rlmpc_sumo.control.constraints import ConstraintConfig
from rlmpc_sumo.control.mpc import MPCConfig
from rlmpc_sumo.prediction import PredictionConfig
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
    """The ego starts 45-90 m before its first crossing point (own networks: before its first
    junction): on the generated roads, whose approach is 100 m, the distances of protocol v3's
    Frenet p0 of 10-55 m (the paper's); made feasible: its speed at most the road's limit (own
    networks: the network's) and one from which the MPC stops before the first conflict zone
    (sim/starts.py). Counted from the junction, a network's long approach edges do not put the
    ego 130 m away (the route's start is wherever its first edge begins); for the same reason an
    own network's episode succeeds 30 m past the ego's last junction (the generated roads' exit),
    not at the end of a long exit edge."""
    return EpisodeConfig(
        ego_spawn_distance_m=(45.0, 90.0),
        spawn_measured_from="crossing",
        feasible_start=True,
        network_speed_limit=True,
        goal_after_junction_m=30.0,
    )


def chosen_traffic() -> TrafficConfig:
    """Background cars start 45-90 m before their crossing point (own networks: their junction),
    as the ego, with feasible starts: their SM law's braking envelope on (the paper's law
    overshoots a stop from above about 22 m/s) and each start speed one from which the car stops
    before its stop line, at most its road's limit; cars of different routes yield to each other
    (sim/yielding.py; towards the ego they keep the paper's intentions)."""
    return TrafficConfig(
        spawn_distance_m=(45.0, 90.0),
        spawn_measured_from="crossing",
        feasible_start=True,
        see_each_other=True,
        sm=SlidingModeConfig(brake_envelope_mps2=2.5),
    )


def chosen_prediction() -> PredictionConfig:
    """The intention predictor with raw windows, mode threshold 0.1 (protocol v4's agents
    trained with it and score higher with it than with constant velocity on the validation
    episodes, results/protocol_v4/validation; the calibrated windows made 1.2-4.6x more
    decisions all-infeasible, results/prediction_closed_loop). The SM ego never reads it."""
    return PredictionConfig(model="intention", calibrated=False, mode_threshold=0.1, delta=0.05)
