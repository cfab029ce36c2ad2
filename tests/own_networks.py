"""Forced encounters on an own network: SUMO's junction collision check against the Python
oriented-rectangle check on the same episodes (tests/sumo/test_own_network.py,
tests/smoke/test_own_intersection.py)."""

import math

import numpy as np

from rlmpc_sumo.sim.collision import box_gap_m
from rlmpc_sumo.sim.cosim import CoSimulation, Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.kinematics import EgoState


def forced_encounters(geo, n, seed=0):
    """(SUMO's lag in steps behind Python's first overlap or None, Python's gap [m] when SUMO
    first reports) for n encounters timed to collide, each crossing in turn."""
    sim = CoSimulation(geo)
    rng = np.random.default_rng(seed)
    out = []
    try:
        for k in range(n):
            c = geo.crossings[k % len(geo.crossings)]
            ve, vc = rng.uniform(4, 14, 2)
            de = rng.uniform(15, 30)
            dc = vc * de / ve + rng.uniform(-4, 4)  # both reach the point at about one time
            car = BackgroundCar("car0", c, Intention.TAKE_WAY, c.p_cross_own_m - dc, vc, vc, dc)
            sim.reset(rng, ego_state=EgoState(c.p_cross_ego_m - de, ve, 0.0), cars=[car])
            while sim.step(0.0) is Outcome.RUNNING:
                pass
            if sim.outcome is Outcome.COLLISION:
                out.append(_sumo_report(sim, c, ve, vc))
    finally:
        sim.close()
    return out


def _sumo_report(sim, crossing, ve, vc):
    """(steps until SUMO reports the overlap, None beyond 29; Python's gap [m] then), driving
    on at the same speeds after the episode's end."""
    pe, pc = sim.ego.state.position_m, sim.cars[0].position_m
    reported = sim.collision_sumo
    for lag in range(30):
        if reported:
            return lag, box_gap_m(sim.geometry.ego_path.box(pe), crossing.path.box(pc))
        pe, pc = pe + ve * sim.dt_s, pc + vc * sim.dt_s
        sim.session.set_speed("ego", ve)
        sim.session.set_speed("car0", vc)
        sim.session.step()
        reported = bool(sim.session.collisions())
    return None, math.nan
