"""One background car's sensor sample at a control step: what `CarHistory` holds (its distance,
speed and acceleration, the car ahead on its route, the ego's progress past its crossing) and
the map facts that come with it. The one place these are computed from the simulation: the
env's history buffers (`IntersectionEnv`, for the prediction layer) and the track recorder
(rollout/car_tracks.py, the data the predictors are fitted on) read the same numbers."""

import math

from rlmpc_sumo.prediction.history import HistoryBuffer
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M

SAMPLE_FIELDS = (
    "dist_m", "speed_mps", "accel_mps2", "ego_passed", "ego_to_pass_m", "ego_speed_mps",
    "lead_gap_m", "lead_speed_mps",
)  # fmt: skip
"""The per-step fields, in `HistoryBuffer.push`'s order."""


def leader(sim, car) -> tuple[float, float]:
    """([m], [m/s]) bumper gap to the nearest car ahead on the same route, and its speed."""
    ahead = [
        (o.position_m, o.speed_mps)
        for o in sim.cars
        if o.in_network and o.crossing.index == car.crossing.index and o.position_m > car.position_m
    ]
    if not ahead:
        return math.inf, 0.0
    front, speed = min(ahead)
    return front - CAR_LENGTH_M - car.position_m, speed


def car_sample(sim, car, margin_m: float) -> dict:
    """The car's sample now (SAMPLE_FIELDS) and its map facts (junction start, padded zone:
    the MPC's padding along the car's route, `margin_m` included)."""
    c = sim.geometry.crossings[car.crossing.index]
    gap, lead_speed = leader(sim, car)
    return {
        "dist_m": car.dist_to_cross_m,
        "speed_mps": car.speed_mps,
        "accel_mps2": car.accel_mps2,
        "ego_passed": sim.ego_passed(c.index),
        "ego_to_pass_m": c.p_cross_ego_m + c.ego_clear_m - sim.ego.state.position_m,
        "ego_speed_mps": sim.ego.state.speed_mps,
        "lead_gap_m": gap,
        "lead_speed_mps": lead_speed,
        "junction_start_m": c.delta_own_m,
        "zone_enter_m": c.own_enter_m + margin_m,
        "zone_clear_m": c.own_clear_m + margin_m,
    }


class CarHistories:
    """One `HistoryBuffer` per background car in the network, keyed by vehicle id: `note`
    after the reset and after every simulation step pushes each car's sample (a car seen for
    the first time gets a buffer; one that left the network is forgotten)."""

    def __init__(self, history_s: float, dt_s: float, margin_m: float):
        self.window_steps = max(1, int(round(history_s / dt_s)) + 1)  # as dataset.build_samples
        self.dt_s, self.margin_m = dt_s, margin_m
        self.buffers: dict[str, HistoryBuffer] = {}

    def clear(self) -> None:
        self.buffers.clear()

    def note(self, sim) -> None:
        seen = {}
        for car in sim.cars:
            if not car.in_network:
                continue
            s = car_sample(sim, car, self.margin_m)
            buf = self.buffers.get(car.veh_id)
            if buf is None:
                zone = (s["zone_enter_m"], s["zone_clear_m"])
                buf = HistoryBuffer(self.window_steps, self.dt_s, s["junction_start_m"], zone)
            buf.push(*(s[k] for k in SAMPLE_FIELDS))
            seen[car.veh_id] = buf
        self.buffers = seen

    def history(self, car):
        """The car's `CarHistory` (it must have been noted)."""
        return self.buffers[car.veh_id].history()
