"""Background cars that see each other: who waits at a route-route conflict (own networks).

At each conflict (scenario/route_conflicts.py) only the head of each route counts: its
frontmost car that has not cleared the zone (the cars behind follow it, sim/traffic.py). Of
the two heads the one with the lower key goes first; the other yields, and the yielder stops
with the sliding-mode stop command before the junction (before the zone once it is past the
junction's start) until the first has cleared its zone. The key, compared in order:

1. committed first: a car that can no longer stop before its zone entry (at the SM's
   deceleration limit) never yields, so the other must;
2. take way before give way or cautious: the intention a car shows the ego it shows all;
3. a car free to go before a give-way car waiting for the ego (it would block the other);
4. first come, first served: the earlier arrival at the zone at the current speed (a car
   standing still arrives never);
5. ties: the nearer car, then the lower crossing index.

One pair never waits for each other (one of two heads goes), and a yielder only gets later by
braking, so it stays the yielder: no oscillation while the first car drives on. The key is
re-evaluated every step, so a first car that stops for something else (the ego) gives the
turn away. Towards the ego the cars keep the paper's intentions (sim/traffic.py); the yield is
only a further cap on the acceleration.
"""

import math
from dataclasses import replace

from rlmpc_sumo.scenario.geometry import RouteConflict
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig, sm_command

# a car is a sim/traffic.BackgroundCar (not imported: traffic.py calls this module)


def stop_sm(sm: SlidingModeConfig) -> SlidingModeConfig:
    """The SM gains for a yield's stop: with the braking envelope at |a_min| / 2 (the largest
    at which the law tracks a stop, vehicle/sliding_mode.py) unless a larger one is set, so a
    car that can stop at a_min does stop (the paper's law alone overshoots from high speeds)."""
    envelope = max(sm.brake_envelope_mps2, -sm.a_min_mps2 / 2)
    return replace(sm, brake_envelope_mps2=envelope)


def can_stop(car, stop_m: float, sm: SlidingModeConfig) -> bool:
    """True if the car stops before route position `stop_m` braking at the SM's limit."""
    return car.speed_mps**2 / (2 * -sm.a_min_mps2) <= stop_m - car.position_m


def _head(cars: list, route: int, clear_m: float):
    """The route's frontmost car whose front has not cleared the zone (None: no car)."""
    waiting = [c for c in cars if c.crossing.index == route and c.position_m < clear_m]
    return max(waiting, key=lambda c: c.position_m, default=None)


def _key(car, held: bool, enter_m: float, sm: SlidingModeConfig, margin_m):
    """The rank at a conflict (module docstring; lower goes first)."""
    committed = not can_stop(car, enter_m - margin_m, sm)
    to_zone = max(enter_m - car.position_m, 0.0)
    arrival = to_zone / car.speed_mps if car.speed_mps > 0 else math.inf
    takes_way = car.intention == "take_way"  # Intention is a StrEnum (sim/traffic.py)
    return (not committed, not takes_way, held, arrival, to_zone, car.crossing.index)


def _yield_accel(car, conflict: RouteConflict, sm: SlidingModeConfig, margin_m: float) -> float:
    """The SM stop before the junction, or before the zone if it is past the junction's start
    (+inf: it can stop at neither; only a committed pair gets here)."""
    k = conflict.side(car.crossing.index)
    for stop in (conflict.junction_starts_m[k] - margin_m, conflict.zones_m[k][0] - margin_m):
        if car.position_m <= stop and can_stop(car, stop, sm):
            return sm_command(stop_sm(sm), car.position_m, car.speed_mps, car.set_speed_mps, stop)
    return math.inf


def yield_caps(
    cars: list,
    held: list[bool],
    conflicts: tuple[RouteConflict, ...],
    sm: SlidingModeConfig,
    margin_m: float,
) -> list[float]:
    """[m/s^2] per car (order of `cars`, those in the network; `held`: each waits for the ego,
    traffic.waits_for_ego): the cap its yields put on its acceleration, +inf where it yields
    to nobody."""
    waits = {id(c): h for c, h in zip(cars, held, strict=True)}
    caps = {id(c): math.inf for c in cars}
    for conflict in conflicts:
        heads = [_head(cars, r, conflict.zones_m[k][1]) for k, r in enumerate(conflict.routes)]
        if None in heads:
            continue
        keys = [
            _key(h, waits[id(h)], conflict.zones_m[k][0], sm, margin_m) for k, h in enumerate(heads)
        ]
        if not keys[0][0] and not keys[1][0]:
            continue  # both committed: neither can wait any more
        loser = heads[1] if keys[0] < keys[1] else heads[0]
        a = _yield_accel(loser, conflict, sm, margin_m)
        caps[id(loser)] = min(caps[id(loser)], a)
    return [caps[id(c)] for c in cars]
