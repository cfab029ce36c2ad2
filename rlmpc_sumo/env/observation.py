"""Simulation state -> the DQN's input: four car slots of the paper's eight features.

Slot j holds background car j for the whole episode (spawn order), so "follow car j" keeps its
meaning. Per slot: [p_e, v_e, a_e, delta_e, p_n, v_n, a_n, delta_n] with p_e the ego's front
distance to the crossing point it shares with car n, p_n car n's front distance to that point,
delta the distance from the crossing point back to where the intersection starts on each
car's route. Normalised: distances / p_max (sight range), speeds / v_max, accelerations /
a_max, clipped to [-1, 1]. A slot without a car (never spawned, or left the network) has its
car part [p_n, v_n, a_n, delta_n] at -1 (paper: "empty observations of other vehicles ... a
default value of -1"); its ego part still describes the ego, measured to the first crossing
point the ego has not passed (the last one once all are passed). Its follow action is masked.

A merge car (its route joins the ego's, docs/design.md "Merges") is observed like a crossing
car, with the merge point (where the shared lane starts on each route) as the crossing point:
p_e and p_n are the ego's and car n's front distances to it (negative once on the shared lane;
the car's is then how far ahead on the shared lane it is, in its own route's coordinates), delta
the distance from the merge point back to where the junction (or the merge zone, if earlier)
starts on each route. The conflict gaps take the merge zone: entered where the bodies can first
touch, cleared with the rear on the shared lane (front L past the merge point).

Beyond the paper (`ObservationConfig.time_to_cross`, off by default): two more features per
slot, the ego's and car n's time to reach the crossing point at their current speed, d / v,
divided by `time_scale_s` and clipped to [-1, 1] (a car at rest, or one that has passed the
point, reads 1 or a negative value; an empty slot's car value is -1 like its other features).

Beyond the paper (`ObservationConfig.conflict_gaps`, off by default): two more per slot, the
time margins of the two orders through the conflict area at current speeds, each divided by
`time_scale_s` and clipped: car n's time to enter minus the ego's time to clear ("the ego goes
first" margin) and the ego's time to enter minus car n's time to clear ("car n goes first").
Both negative: at constant speeds the two cars meet. The area is where the bodies can touch:
a front within [-W/2, W/2 + L] of the crossing point (W = 2 m car width, L = 4 m length) on a
right-angle crossing; the measured conflict zone on an own network (scenario/conflicts.py). An
empty slot reads +1 (no conflict), a car that has cleared the area reads +1 in both.

Beyond the paper (`ObservationConfig.previous_action`, off by default): six more per slot, the
action the ego executed at the previous decision, one-hot (all 0 before the first decision).
With `RewardConfig.switch_cost` the reward depends on that action; the feature keeps the state
Markov (an LSTM over the other features cannot tell give way from follow j).

Diagnostic only (`ObservationConfig.reveal_intentions`, off by default): three more features per
slot, car n's true intention one-hot (take way, give way, cautious; -1 for an empty slot). An
agent trained with them is an upper-bound experiment (how well could the learner do if the
hidden intentions were known?), not a deployable policy.
"""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rlmpc_sumo.control.constraints import FOLLOW_0, N_ACTIONS, N_SLOTS
from rlmpc_sumo.sim.cosim import CoSimulation
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M

N_FEATURES = 8  # the paper's features per slot
EGO_PART = slice(0, 4)
MIN_SPEED_MPS = 0.1  # [m/s] d / v uses at least this speed (a car at rest reads "far")


@dataclass
class ObservationConfig:
    """Normalisation of the DQN's input features."""

    sight_range_m: float = 100.0  # [m] p_max: distances are divided by this
    v_max_mps: float = 30.0  # [m/s] speeds are divided by this
    a_max_mps2: float = 5.0  # [m/s^2] accelerations are divided by this
    time_to_cross: bool = False  # beyond the paper: add d/v of the ego and car n to each slot
    time_scale_s: float = 10.0  # [s] the times to cross are divided by this
    conflict_gaps: bool = False  # beyond the paper: add the two order margins per car
    reveal_intentions: bool = False  # diagnostic: add car n's true intention (one-hot)
    previous_action: bool = False  # beyond the paper: add the previous executed action (one-hot)

    # configs saved before these fields existed ran with these values (config.from_dict); each
    # entry is kept for the committed runs whose saved config lacks the key (the features
    # change the network's input, so their checkpoints need them)
    LEGACY_VALUES: ClassVar[dict] = {
        # the first results (full_e10000, reduced_s123_e1500, crossing_reading_e10000)
        "time_to_cross": False,
        # those, confirm_mpc_single and the learner ablations without "gaps" in their name
        # (reveal_intentions: most of them, base ... ttc3_period05)
        "conflict_gaps": False,
        "reveal_intentions": False,
        # every run before the switch-cost ablations (protocol_v2, mpc_exact_e10000,
        # confirm_mpc_single, the learner ablations up to ttc3_gaps_lrdecay_e10000)
        "previous_action": False,
    }


INTENTIONS = tuple(Intention)  # order of the one-hot intention features


def _offsets(cfg: ObservationConfig) -> dict[str, int]:
    """First column of each optional feature group, in order after the paper's 8."""
    sizes = {
        "time_to_cross": 2 * cfg.time_to_cross,
        "conflict_gaps": 2 * cfg.conflict_gaps,
        "reveal_intentions": len(INTENTIONS) * cfg.reveal_intentions,
        "previous_action": N_ACTIONS * cfg.previous_action,
    }
    out, at = {}, N_FEATURES
    for name, size in sizes.items():
        out[name] = at
        at += size
    out["end"] = at
    return out


def n_features(cfg: ObservationConfig) -> int:
    """Features per slot: the paper's 8, plus 2 with `time_to_cross`, 2 with
    `conflict_gaps`, 3 with `reveal_intentions` and 6 with `previous_action`."""
    return _offsets(cfg)["end"]


RIGHT_ANGLE_ZONE_M = (CAR_WIDTH_M / 2, CAR_WIDTH_M / 2 + CAR_LENGTH_M) * 2  # [m] see below


def conflict_gaps(
    ego_dist_m, ego_speed_mps, car_dist_m, car_speed_mps, zone_m=RIGHT_ANGLE_ZONE_M
) -> tuple[float, float]:
    """[s] (ego-first margin, car-first margin) at current speeds; +inf once a car has
    cleared the conflict area (front distances to the crossing point, negative past it).
    `zone_m` [m]: where each front enters and clears the area, before / past the point (ego's
    two, then the car's: CrossingGeometry's ego_enter_m ... own_clear_m)."""

    def enter_clear(d, v, near, far):
        v = max(v, MIN_SPEED_MPS)
        if d + far < 0:
            return np.inf, -np.inf  # has cleared it
        return max(d - near, 0.0) / v, (d + far) / v

    ego_in, ego_out = enter_clear(ego_dist_m, ego_speed_mps, *zone_m[:2])
    car_in, car_out = enter_clear(car_dist_m, car_speed_mps, *zone_m[2:])
    return car_in - ego_out, ego_in - car_out


def car_slots(sim: CoSimulation) -> list[BackgroundCar | None]:
    """The car each slot holds, None for an empty one. A car keeps its slot while it is in the
    network: the spawned cars take slots 0.. in spawn order, so car j is in slot j; a slot a
    car left goes to the next car, in the order they appeared, that has not yet cleared its
    crossing (SUMO's flows bring cars during an episode; scripted episodes have none)."""
    slots: list[BackgroundCar | None] = [None] * N_SLOTS
    used = {car.slot for car in sim.cars if car.slot is not None and car.in_network}
    for car in sim.cars:
        if not car.in_network:
            continue
        if car.slot is None and len(used) < N_SLOTS and _not_cleared(car):
            car.slot = min(set(range(N_SLOTS)) - used)
            used.add(car.slot)
        if car.slot is not None:
            slots[car.slot] = car
    return slots


def _not_cleared(car: BackgroundCar) -> bool:
    """Has its front not yet cleared its conflict zone with the ego's route?"""
    return car.dist_to_cross_m > -car.crossing.own_clear_m


def _next_crossing(sim: CoSimulation):
    """The first crossing the ego has not passed (the last one once it has passed all)."""
    crossings = sim.geometry.crossings
    return next((c for c in crossings if not sim.ego_passed(c.index)), crossings[-1])


def _time_to(distance_m: float, speed_mps: float, cfg: ObservationConfig) -> float:
    return distance_m / max(speed_mps, MIN_SPEED_MPS) / cfg.time_scale_s


def observe(
    sim: CoSimulation,
    cfg: ObservationConfig,
    slots: list[BackgroundCar | None],
    previous_action: int | None = None,
) -> np.ndarray:
    """float32 (4, n_features(cfg)) in [-1, 1]; `previous_action`: the action executed at the
    last decision (None before the first), read only with `cfg.previous_action`."""
    offsets = _offsets(cfg)
    obs = np.full((N_SLOTS, offsets["end"]), -1.0, dtype=np.float32)
    if cfg.previous_action:
        at = offsets["previous_action"]
        obs[:, at : at + N_ACTIONS] = 0.0
        if previous_action is not None:
            obs[:, at + previous_action] = 1.0
    ego = sim.ego.state
    free = _next_crossing(sim)  # the ego part of empty slots refers to this crossing
    for j, car in enumerate(slots):
        c = free if car is None else car.crossing
        p_e = c.p_cross_ego_m - ego.position_m
        obs[j, EGO_PART] = (
            p_e / cfg.sight_range_m,
            ego.speed_mps / cfg.v_max_mps,
            ego.accel_mps2 / cfg.a_max_mps2,
            c.delta_ego_m / cfg.sight_range_m,
        )
        if cfg.time_to_cross:
            obs[j, N_FEATURES] = _time_to(p_e, ego.speed_mps, cfg)
        if car is None:
            if cfg.conflict_gaps:  # no car, no conflict
                obs[j, offsets["conflict_gaps"] : offsets["conflict_gaps"] + 2] = 1.0
            continue
        obs[j, 4:N_FEATURES] = (
            car.dist_to_cross_m / cfg.sight_range_m,
            car.speed_mps / cfg.v_max_mps,
            car.accel_mps2 / cfg.a_max_mps2,
            c.delta_own_m / cfg.sight_range_m,
        )
        if cfg.time_to_cross:
            obs[j, N_FEATURES + 1] = _time_to(car.dist_to_cross_m, car.speed_mps, cfg)
        if cfg.conflict_gaps:
            gaps = conflict_gaps(p_e, ego.speed_mps, car.dist_to_cross_m, car.speed_mps, c.zone_m)
            at = offsets["conflict_gaps"]
            obs[j, at : at + 2] = np.divide(gaps, cfg.time_scale_s)
        if cfg.reveal_intentions:
            at = offsets["reveal_intentions"]
            obs[j, at : at + len(INTENTIONS)] = [i is car.intention for i in INTENTIONS]
    np.clip(obs, -1.0, 1.0, out=obs)
    return obs


def action_mask(slots: list[BackgroundCar | None]) -> np.ndarray:
    """bool (6,): take way and give way always; follow j only if slot j holds a car."""
    mask = np.ones(N_ACTIONS, dtype=bool)
    for j, car in enumerate(slots):
        mask[FOLLOW_0 + j] = car is not None
    return mask
