"""Simulation state -> the DQN's input: four car slots of the paper's eight features.

Slot j holds background car j for the whole episode (spawn order), so "follow car j" keeps its
meaning. Per slot: [p_e, v_e, a_e, delta_e, p_n, v_n, a_n, delta_n] with p_e the ego's front
distance to the crossing point it shares with car n, p_n car n's front distance to that point,
delta the distance from the crossing point back to where the intersection starts on each
car's route. Normalised: distances / p_max (sight range), speeds / v_max, accelerations /
a_max, clipped to [-1, 1]. A slot without a car (never spawned, or left the network) is all -1
and its follow action is masked.
"""

from dataclasses import dataclass

import numpy as np

from rlmpc_sumo.control.constraints import FOLLOW_0, N_ACTIONS, N_SLOTS
from rlmpc_sumo.sim.cosim import CoSimulation
from rlmpc_sumo.sim.traffic import BackgroundCar

N_FEATURES = 8


@dataclass
class ObservationConfig:
    """Normalisation of the DQN's input features."""

    sight_range_m: float = 100.0  # [m] p_max: distances are divided by this
    v_max_mps: float = 30.0  # [m/s] speeds are divided by this
    a_max_mps2: float = 5.0  # [m/s^2] accelerations are divided by this


def car_slots(sim: CoSimulation) -> list[BackgroundCar | None]:
    """Car j in slot j while it is in the network; None otherwise."""
    slots: list[BackgroundCar | None] = [None] * N_SLOTS
    for j, car in enumerate(sim.cars[:N_SLOTS]):
        if car.in_network:
            slots[j] = car
    return slots


def observe(
    sim: CoSimulation, cfg: ObservationConfig, slots: list[BackgroundCar | None]
) -> np.ndarray:
    """float32 (4, 8) in [-1, 1]."""
    obs = np.full((N_SLOTS, N_FEATURES), -1.0, dtype=np.float32)
    ego = sim.ego.state
    for j, car in enumerate(slots):
        if car is None:
            continue
        c = car.crossing
        obs[j] = (
            (c.p_cross_ego_m - ego.position_m) / cfg.sight_range_m,
            ego.speed_mps / cfg.v_max_mps,
            ego.accel_mps2 / cfg.a_max_mps2,
            c.delta_ego_m / cfg.sight_range_m,
            car.dist_to_cross_m / cfg.sight_range_m,
            car.speed_mps / cfg.v_max_mps,
            car.accel_mps2 / cfg.a_max_mps2,
            c.delta_own_m / cfg.sight_range_m,
        )
    np.clip(obs, -1.0, 1.0, out=obs)
    return obs


def action_mask(slots: list[BackgroundCar | None]) -> np.ndarray:
    """bool (6,): take way and give way always; follow j only if slot j holds a car."""
    mask = np.ones(N_ACTIONS, dtype=bool)
    for j, car in enumerate(slots):
        mask[FOLLOW_0 + j] = car is not None
    return mask
