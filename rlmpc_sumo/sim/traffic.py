"""Background cars on the crossing roads: spawning and intention-driven speed commands.

Each car's acceleration is the sliding-mode law with intention-specific targets, capped by
car-following of the car ahead in its lane, saturated at +-5 m/s^2. Integration is semi-implicit
Euler (v += a*dt; p += v*dt), which is exactly SUMO's own position update for a commanded speed,
so Python and SUMO agree on every position.

Intentions (hidden from the ego; the ego "has passed" a crossing once its rear bumper is beyond
the crossing car's lane):
- take way: keeps its set speed (its spawn speed), never yields;
- give way: targets a stop at the start of the intersection while the ego has not passed, then
  drives on (a car that cannot stop before the intersection any more drives on);
- cautious: slows towards a reduced speed (never a stop) while the ego has not passed.
"""

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.scenario.geometry import CrossingGeometry
from rlmpc_sumo.sim.starts import car_stoppable_speed, within_limit
from rlmpc_sumo.sim.sumo_drivers import TRAFFIC_MODELS, check_driver, check_flow
from rlmpc_sumo.sim.yielding import yield_caps
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M
from rlmpc_sumo.vehicle.sliding_mode import (
    SlidingModeConfig,
    follow_target,
    saturate,
    sliding_mode_accel,
    sm_command,
    speed_accel,
)


class Intention(StrEnum):
    TAKE_WAY = "take_way"
    GIVE_WAY = "give_way"
    CAUTIOUS = "cautious"


@dataclass
class TrafficConfig:
    """Spawning and behaviour of background cars."""

    min_cars: int = 1  # fewest background cars per episode
    max_cars: int = 4  # most background cars per episode (paper: up to four)
    spawn_speed_mps: tuple[float, float] = (10.0, 30.0)  # [m/s] uniform range (paper)
    spawn_distance_m: tuple[float, float] = (10.0, 55.0)  # [m] uniform range (paper's p0)
    spawn_measured_from: str = "crossing"  # "crossing": front distance to the crossing point
    # (on an own network: to where the junction starts on the car's route);
    # "route_start": position along the car's route from its start (Frenet p0, as the ego's)
    spawn_brake_mps2: float = 5.0  # [m/s^2] a follower must be able to stop behind its leader
    spawn_extra_gap_m: float = 2.0  # [m] bumper gap on top of that braking distance
    feasible_start: bool = False  # lower each drawn start speed to its road's speed limit and
    # to the fastest from which the car stops (at spawn_brake_mps2) before its stop line
    # (sim/starts.py; needs sm.brake_envelope_mps2 > 0: the paper's SM law overshoots stops
    # from above about 22 m/s); False: the paper's draws as they are
    cautious_speed_fraction: float = 0.3  # cautious cars slow to this fraction of set speed
    cautious_min_speed_mps: float = 3.0  # [m/s] ... but never below this (never a stop)
    stop_margin_m: float = 0.5  # [m] give-way cars stop this far before the intersection
    see_each_other: bool = False  # own networks: at a crossing of two traffic routes one car
    # waits for the other (sim/yielding.py); False: cars see only their own route's cars
    intention_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)  # relative odds of take
    # way, give way, cautious (paper: equal); another mix is an out-of-distribution test set
    sm: SlidingModeConfig = field(default_factory=SlidingModeConfig)  # SM gains
    model: str = "intentions"  # who drives the background cars: "intentions" (the paper's
    # scripted cars, SM speed profiles) or "sumo" (SUMO's own drivers, sim/sumo_drivers.py;
    # the spawned cars start as drawn above, then SUMO drives them)
    driver: dict = field(default_factory=dict)  # model "sumo": SUMO vType attributes of its
    # drivers over sumo_drivers.DEFAULT_DRIVER (e.g. {sigma = 0.9, impatience = 1.0})
    flow: dict = field(default_factory=dict)  # model "sumo": SUMO flow attributes, one flow per
    # traffic route from the episode's start (e.g. {vehsPerHour = 600}); {}: no flow
    routes_file: str = ""  # model "sumo": a user's SUMO route file (.rou.xml) loaded as well,
    # departures counted from each episode's start; "": none

    def __post_init__(self) -> None:
        if self.model not in TRAFFIC_MODELS:
            raise ConfigError(
                f"traffic.model must be one of {', '.join(TRAFFIC_MODELS)}, got {self.model!r}"
            )
        check_driver(self.driver)
        check_flow(self.flow)
        if self.model != "sumo" and (self.driver or self.flow or self.routes_file):
            raise ConfigError(
                "traffic.driver, traffic.flow and traffic.routes_file are for SUMO's drivers: "
                'set traffic.model = "sumo" too'
            )
        w = self.intention_weights
        if len(w) != 3 or min(w) < 0 or sum(w) <= 0:
            raise ConfigError(
                f"traffic.intention_weights must be 3 weights >= 0 (take way, give way, "
                f"cautious) with a positive sum, got {list(w)}"
            )
        if not 0 <= self.min_cars <= self.max_cars:
            raise ConfigError(
                f"traffic.min_cars ({self.min_cars}) must be >= 0 and <= traffic.max_cars "
                f"({self.max_cars})"
            )

    def draw_intention(self, rng: np.random.Generator) -> Intention:
        """One car's intention; equal weights draw as the paper's runs did (same episodes)."""
        w = self.intention_weights
        if w[0] == w[1] == w[2]:
            return list(Intention)[int(rng.integers(3))]
        return list(Intention)[int(rng.choice(3, p=np.asarray(w) / sum(w)))]


@dataclass
class BackgroundCar:
    """One background car: true intention (None: SUMO drives it), state along its own route,
    trip bookkeeping."""

    veh_id: str
    crossing: CrossingGeometry
    intention: Intention | None
    position_m: float  # [m] front bumper along its route
    speed_mps: float  # [m/s]
    set_speed_mps: float  # [m/s] the speed it wants to drive
    spawn_distance_m: float  # [m] front to crossing point at spawn
    accel_mps2: float = 0.0  # [m/s^2] last applied
    in_network: bool = True  # False once it reached the end of its route
    entered_s: float | None = None  # [s] front reached the intersection
    left_s: float | None = None  # [s] rear left the intersection
    slot: int | None = None  # the observation slot it holds (env/observation.py); None: unseen
    pose: tuple[float, float, float] | None = None  # SUMO-driven on an own network: SUMO's
    # ([m] x, [m] y, [deg] heading) of its front (it may change lanes); None: from its route

    @property
    def label(self) -> str:
        """Its intention's name, or "sumo" for a car SUMO drives (records, plots)."""
        return "sumo" if self.intention is None else self.intention.value

    @property
    def dist_to_cross_m(self) -> float:
        """[m] front bumper to the crossing point (negative once past)."""
        return self.crossing.p_cross_own_m - self.position_m

    @property
    def stop_line_m(self) -> float:
        """[m] route position of the start of the intersection."""
        return self.crossing.p_cross_own_m - self.crossing.delta_own_m


def _spawn_ok(d: float, v: float, others: list[tuple[float, float]], cfg: TrafficConfig) -> bool:
    """True if a car at distance d, speed v keeps a safe gap to every car of its lane."""
    for d_o, v_o in others:
        (d_lead, v_lead), (d_foll, v_foll) = (
            ((d, v), (d_o, v_o)) if d < d_o else ((d_o, v_o), (d, v))
        )
        brake = max(0.0, v_foll**2 - v_lead**2) / (2 * cfg.spawn_brake_mps2)
        if d_foll - d_lead < CAR_LENGTH_M + cfg.spawn_extra_gap_m + brake:
            return False
    return True


def _feasible_speed(v: float, d: float, cross: CrossingGeometry, cfg: TrafficConfig) -> float:
    """[m/s] a drawn speed `v` at `d` m before the crossing point, within the road's limit and
    stoppable before the stop line a give-way car targets (sim/starts.py)."""
    v = within_limit(v, cfg.spawn_speed_mps, cross.speed_limit_mps)
    room = d - cross.delta_own_m - cfg.stop_margin_m
    return min(v, car_stoppable_speed(room, cfg.spawn_brake_mps2))


def _lane_mates(cross, d: float, placed: dict, shares: tuple, by_index: dict) -> list:
    """(distance, speed) of the placed cars of routes that share lanes with `cross`, in its
    coordinates, where they or the new car (`d` before its point) are on the shared run."""
    out, mine = [], cross.p_cross_own_m - d
    for share in shares:
        if cross.index not in share.routes:
            continue
        other = share.other(cross.index)
        for d_o, v_o in placed[other]:
            pos_o = by_index[other].p_cross_own_m - d_o
            if share.on_run(pos_o, other) or share.on_run(mine, cross.index):
                out.append((cross.p_cross_own_m - share.to_route(pos_o, other), v_o))
    return out


def spawn_traffic(
    rng: np.random.Generator,
    crossings: tuple[CrossingGeometry, ...],
    cfg: TrafficConfig,
    max_tries: int = 200,
    lane_shares: tuple = (),
) -> list[BackgroundCar]:
    """Draw 1..max_cars cars with random road, intention, speed and distance (paper's ranges);
    a car keeps its gap to the cars of its lane, of routes sharing it (`lane_shares`) too."""
    n_cars = int(rng.integers(cfg.min_cars, cfg.max_cars + 1))
    placed: dict[int, list[tuple[float, float]]] = {c.index: [] for c in crossings}
    by_index = {c.index: c for c in crossings}
    cars = []
    for k in range(n_cars):
        for _ in range(max_tries):
            cross = crossings[int(rng.integers(len(crossings)))]
            intention = cfg.draw_intention(rng)
            v = float(rng.uniform(*cfg.spawn_speed_mps))
            d = float(rng.uniform(*cfg.spawn_distance_m))
            if cfg.spawn_measured_from == "route_start":
                d = cross.p_cross_own_m - d
            else:  # own networks: from the junction's start (CrossingGeometry.spawn_lead_own_m)
                d = d + cross.spawn_lead_own_m
            if cfg.feasible_start:
                v = _feasible_speed(v, d, cross, cfg)
            others = placed[cross.index]
            if lane_shares:
                others = others + _lane_mates(cross, d, placed, lane_shares, by_index)
            if _spawn_ok(d, v, others, cfg):
                break
        else:  # lanes are full: fewer cars this episode, drawn deterministically
            break
        placed[cross.index].append((d, v))
        cars.append(BackgroundCar(f"car{k}", cross, intention, cross.p_cross_own_m - d, v, v, d))
    return cars


def waits_for_ego(car: BackgroundCar, ego_passed: bool, cfg: TrafficConfig) -> bool:
    """A give-way car that stops (or stands) at its stop line while the ego has not passed."""
    late = car.position_m > car.stop_line_m - cfg.stop_margin_m + 0.5  # too late to stop
    return car.intention is Intention.GIVE_WAY and not ego_passed and not late


def _intention_accel(car: BackgroundCar, ego_passed: bool, cfg: TrafficConfig) -> float:
    sm = cfg.sm
    if car.intention is Intention.TAKE_WAY or ego_passed:
        return sm_command(sm, car.position_m, car.speed_mps, car.set_speed_mps)
    stop_line = car.stop_line_m - cfg.stop_margin_m
    if car.intention is Intention.GIVE_WAY:
        if not waits_for_ego(car, ego_passed, cfg):  # too late to stop: clear the intersection
            return sm_command(sm, car.position_m, car.speed_mps, car.set_speed_mps)
        return sm_command(sm, car.position_m, car.speed_mps, car.set_speed_mps, stop_line, 0.0)
    slow = max(cfg.cautious_min_speed_mps, cfg.cautious_speed_fraction * car.set_speed_mps)
    if car.position_m < stop_line:
        return sm_command(sm, car.position_m, car.speed_mps, car.set_speed_mps, stop_line, slow)
    return saturate(sm, speed_accel(sm, car.speed_mps, slow))


def advance(car: BackgroundCar, accel_mps2: float, dt_s: float) -> None:
    """One semi-implicit Euler step (SUMO's own update for a commanded speed); no reversing."""
    v_next = max(0.0, car.speed_mps + accel_mps2 * dt_s)
    car.accel_mps2 = (v_next - car.speed_mps) / dt_s
    car.speed_mps = v_next
    car.position_m += v_next * dt_s


def traffic_accels(
    cars: list[BackgroundCar],
    ego_passed: dict[int, bool],
    cfg: TrafficConfig,
    route_conflicts: tuple = (),
    ego=None,
    lane_shares: tuple = (),
) -> list[float]:
    """Acceleration of each car: its intention, capped by following the car ahead in its lane
    and (see_each_other) by its yields at crossings of traffic routes (sim/yielding.py).
    Merges: `ego` (its state) leads a car of a merge route once on the shared lanes ahead of
    it, and a merge car counts the ego as passed only once the ego is also ahead of it; cars
    of routes sharing lanes (`lane_shares`) follow each other there."""
    passed = [_passed(c, ego_passed, ego) for c in cars]
    caps = None
    if cfg.see_each_other and route_conflicts:
        held = [waits_for_ego(c, p, cfg) for c, p in zip(cars, passed, strict=True)]
        caps = yield_caps(cars, held, route_conflicts, cfg.sm, cfg.stop_margin_m)
    accels = []
    for k, car in enumerate(cars):
        a = _intention_accel(car, passed[k], cfg)
        if caps is not None:
            a = min(a, caps[k])
        lead = _leader(car, cars, ego, lane_shares)
        if lead is not None:
            lead_front, lead_speed = lead
            target = follow_target(cfg.sm, lead_front - CAR_LENGTH_M, car.speed_mps)
            a_follow = sliding_mode_accel(cfg.sm, car.position_m, car.speed_mps, target, lead_speed)
            a = min(a, saturate(cfg.sm, a_follow))
        accels.append(a)
    return accels


def _ego_on_route(car: BackgroundCar, ego) -> float | None:
    """[m] the ego's front on a merge car's route once the ego is on the shared lanes."""
    c = car.crossing
    if ego is None or c.kind != "merge" or ego.position_m < c.p_cross_ego_m:
        return None
    return ego.position_m + c.offset_m


def _passed(car: BackgroundCar, ego_passed: dict[int, bool], ego) -> bool:
    """Does the car stop yielding to the ego? Once the ego has passed its crossing; at a merge
    once the ego is on the shared lane ahead of it (rear beyond the merge point), or the car
    went first (its rear on the shared lane, the ego behind it)."""
    passed = ego_passed[car.crossing.index]
    c = car.crossing
    if c.kind != "merge" or ego is None:
        return passed
    if ego.position_m + c.offset_m > car.position_m:
        return passed
    return car.position_m - CAR_LENGTH_M > c.p_cross_own_m


def _leader(car: BackgroundCar, cars: list[BackgroundCar], ego, lane_shares: tuple):
    """([m] front on the car's route, [m/s] speed) of the nearest car ahead in its lane: of
    its own route, of a route sharing its lanes, or the ego that merged ahead; None."""
    ahead = [
        (o.position_m, o.speed_mps)
        for o in cars
        if o is not car
        and o.in_network
        and o.crossing.index == car.crossing.index
        and o.position_m > car.position_m
    ]
    idx = car.crossing.index
    for share in lane_shares:
        if idx not in share.routes:
            continue
        for o in cars:
            if o.in_network and o.crossing.index == share.other(idx):
                front = share.to_route(o.position_m, o.crossing.index)
                on_run = share.on_run(o.position_m, o.crossing.index) or share.on_run(
                    o.position_m - CAR_LENGTH_M, o.crossing.index
                )
                if on_run and front > car.position_m:
                    ahead.append((front, o.speed_mps))
    ego_front = _ego_on_route(car, ego)
    if ego_front is not None and ego_front > car.position_m:
        ahead.append((ego_front, ego.speed_mps))
    return min(ahead, default=None)
