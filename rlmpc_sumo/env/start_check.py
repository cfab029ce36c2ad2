"""Could the drivers of this episode's start still stop? The ego before its first conflict zone
(the MPC's braking: jerk ramp to a_min, control/braking.py) and every background car before its
stop line (at TrafficConfig.spawn_brake_mps2), each at most its road's speed limit. An episode
that starts where the ego cannot stop is lost to any planner and any prediction: the studies
count their collisions apart (scripts/studies/infeasible_starts.py, analysis/rescore.py)."""

import math

from rlmpc_sumo.control.braking import shortest_stop


def unstoppable_start(env) -> tuple[bool, bool]:
    """(ego, any background car) of `env`'s current episode start where no stop is possible
    (`env` an IntersectionEnv just reset)."""
    cfg, sim = env.cfg, env.sim
    ego, first = sim.ego.state, sim.geometry.crossings[0]
    room = first.p_cross_ego_m - first.ego_enter_m - ego.position_m
    need = shortest_stop(ego.speed_mps, 0.0, cfg.mpc.j_max_mps3, cfg.mpc.a_min_mps2)[0]
    limit = sim.geometry.ego_speed_limit_mps(cfg.episode.network_speed_limit)
    ego_bad = need > room + 1e-9 or ego.speed_mps > limit + 1e-9
    cars_bad = False
    for car in sim.cars:
        car_room = car.stop_line_m - cfg.traffic.stop_margin_m - car.position_m
        v_max = math.sqrt(2 * cfg.traffic.spawn_brake_mps2 * max(car_room, 0.0))
        cars_bad |= car.speed_mps > min(v_max, car.crossing.speed_limit_mps) + 1e-9
    return ego_bad, cars_bad
