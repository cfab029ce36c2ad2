"""One episode of co-simulation: spawn, then per step move the ego and traffic, mirror both into
SUMO, and detect the outcome. Controllers stay outside: `step` takes the ego's jerk.

Per step: ego model integrates the jerk -> traffic SM accelerations -> both commanded to SUMO as
speeds (p_next - p)/dt -> SUMO step -> mirror check, arrivals, collisions (SUMO and Python) ->
outcome. SUMO is authoritative for nothing but collisions and arrivals; the Python model is
the state, and the mirror check raises if SUMO ever disagrees with it.
"""

import math
from dataclasses import dataclass, field
from enum import StrEnum
from itertools import combinations

import numpy as np

from rlmpc_sumo.errors import SimulationError
from rlmpc_sumo.scenario.geometry import ScenarioGeometry
from rlmpc_sumo.sim.collision import box_gap_m, crossing_gap_m, pose_box
from rlmpc_sumo.sim.starts import ego_stoppable_speed, within_limit
from rlmpc_sumo.sim.sumo_drivers import (
    DRIVER_VTYPE_ID,
    check_routes_file,
    driver_attributes,
    driver_vtype_xml,
    flows_xml,
)
from rlmpc_sumo.sim.sumo_session import DriverStart, SumoConfig, SumoSession
from rlmpc_sumo.sim.traffic import (
    BackgroundCar,
    TrafficConfig,
    advance,
    spawn_traffic,
    traffic_accels,
)
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M
from rlmpc_sumo.vehicle.kinematics import EgoModel, EgoState

EGO_ID = "ego"
ARRIVAL_EPS_M = 0.1  # [m] SUMO removes a car once its front is within POSITION_EPS of its end


class Outcome(StrEnum):
    RUNNING = "running"
    SUCCESS = "success"
    COLLISION = "collision"
    TIMEOUT = "timeout"


@dataclass
class EpisodeConfig:
    """Episode spawning of the ego and ending rules."""

    timeout_s: float = 25.0  # [s] tau_m (paper)
    ego_spawn_speed_mps: tuple[float, float] = (10.0, 30.0)  # [m/s] uniform range (paper)
    ego_spawn_distance_m: tuple[float, float] = (10.0, 55.0)  # [m] uniform range (paper's p0)
    spawn_measured_from: str = "crossing"  # what that range measures: "crossing" = front
    # distance to the first crossing point (own networks: to the start of its junction);
    # "route_start" = position along the route from its
    # start (the paper's Frenet position p0; with a 100 m approach: 45-90 m to the crossing)
    feasible_start: bool = False  # lower the drawn start speed to the road's speed limit and
    # to the fastest from which the ego stops before its first conflict zone (sim/starts.py);
    # False: the paper's draws as they are
    start_a_min_mps2: float = -5.0  # [m/s^2] feasible_start: the stop's deceleration (the
    # MPC's a_min; the env checks they agree) ...
    start_j_max_mps3: float = 10.0  # [m/s^3] ... reached at this jerk (the MPC's j_max)
    start_margin_m: float = 1.0  # [m] feasible_start: the stop ends this far before the zone
    network_speed_limit: bool = False  # own networks: the ego's speed limit (its MPC reference,
    # the start speed cap) is the network's lane speed unless the spec sets [ego]
    # speed_limit_mps; False: 30 m/s unless the spec sets it (runs before this field)
    goal_after_junction_m: float = math.inf  # [m] own networks: success once the ego's front
    # is this far past the end of its last junction (a network's exit edge may be long); inf:
    # at its route's end, as on the generated roads (30 m past the last crossing point)
    safety_margin_m: float = 0.0  # [m] Python check: gap below this is a collision
    mirror_tolerance_m: float = 1e-6  # [m] SUMO vs model position; larger is an error


@dataclass
class EgoTrack:
    """The ego's crossing times and extremes over an episode."""

    entered_s: dict[int, float] = field(default_factory=dict)  # crossing -> [s]
    left_s: dict[int, float] = field(default_factory=dict)  # crossing -> [s]
    max_abs_accel: float = 0.0  # [m/s^2]
    max_abs_jerk: float = 0.0  # [m/s^3]
    min_gap_m: float = math.inf  # [m] smallest gap to any background car


class CoSimulation:
    """Ego + background traffic in one SUMO session; reset per episode, step per control tick."""

    def __init__(
        self,
        geometry: ScenarioGeometry,
        sumo_cfg: SumoConfig | None = None,
        traffic_cfg: TrafficConfig | None = None,
        episode_cfg: EpisodeConfig | None = None,
    ):
        self.geometry = geometry
        self.sumo_cfg = sumo_cfg or SumoConfig()
        self.traffic_cfg = traffic_cfg or TrafficConfig()
        self.episode_cfg = episode_cfg or EpisodeConfig()
        self.dt_s = self.sumo_cfg.step_length_s
        self.max_steps = math.ceil(self.episode_cfg.timeout_s / self.dt_s - 1e-9)
        self.session = SumoSession(geometry, self.sumo_cfg)  # started by the first reset()
        self._resets = 0  # episodes begun (names SUMO output files when no name is given)
        self.ego: EgoModel | None = None
        self.cars: list[BackgroundCar] = []
        self.step_count = 0
        self.outcome = Outcome.RUNNING
        self.collision_sumo = False
        self.collision_python = False
        self.colliders: set[str] = set()  # background cars the ego collided with
        self.bg_overlap_episodes = 0  # episodes in which cars of two traffic routes overlapped
        self._bg_pairs: set[tuple[str, str]] = set()  # this episode's overlapping pairs
        self.sumo_drives = self.traffic_cfg.model == "sumo"  # SUMO's own drivers (below)
        self._routes_file = (
            check_routes_file(self.traffic_cfg.routes_file)
            if self.traffic_cfg.routes_file
            else None
        )
        self._drivers_for = None  # the geometry SUMO's drivers' files were written for
        self._driver = driver_attributes(self.traffic_cfg.driver)  # their vType
        self.unobserved: set[str] = set()  # SUMO-driven cars on no traffic route of the spec

    def close(self) -> None:
        """Release the SUMO session (idempotent; a later reset() starts a new one)."""
        self.session.close()

    # --- reset -----------------------------------------------------------------------------
    def reset(
        self,
        rng: np.random.Generator,
        ego_state: EgoState | None = None,
        cars: list[BackgroundCar] | None = None,
        geometry: ScenarioGeometry | None = None,
        output_name: str | None = None,
    ) -> None:
        """Spawn a new episode (random, or the given ego state and cars) and insert it in SUMO.

        `geometry` switches to another scenario's network first (same process, same session).
        With SumoConfig.outputs, SUMO writes this episode's output files as `output_name`
        (SumoSession.open_outputs; the simulation restarts at time 0).
        """
        switch = geometry is not None and geometry is not self.geometry
        if switch:
            self.geometry = geometry
            self.session.geometry = geometry
        if self.sumo_drives:
            self._write_drivers()  # before any load: its flows name this geometry's routes
        if self.sumo_cfg.outputs:
            self.session.open_outputs(output_name or f"reset_{self._resets:06d}")
        elif switch and self.session.started and not self.sumo_drives:  # (theirs: the reload)
            self.session.switch(geometry)
        self._resets += 1
        if not self.session.started:
            self.session.start()
        if ego_state is None:
            ego_state = self._draw_ego_start(rng)
        self.cars = (
            cars
            if cars is not None
            else spawn_traffic(
                rng,
                self.geometry.crossings,
                self.traffic_cfg,
                lane_shares=self.geometry.lane_shares,
            )
        )
        for car in self.cars:
            car.slot = car.pose = None  # the observation assigns slots afresh
        if self.sumo_drives:
            self._reload_for_drivers(rng)
        self.ego = EgoModel(self.dt_s, ego_state)
        self._ego_depart_m = ego_state.position_m
        # ([m/s], [m]): spawn speed and front distance to the first crossing point
        self.ego_spawn = (
            ego_state.speed_mps,
            self.geometry.crossings[0].p_cross_ego_m - ego_state.position_m,
        )
        self._car_depart_m = {c.veh_id: c.position_m for c in self.cars}
        if not self.sumo_drives:  # (reloaded afresh: its route files' cars are to come)
            self.session.clear()
        own = self.geometry.any_angle  # own networks: start lanes given, no lane changes
        self.session.add_car(
            EGO_ID,
            "ego_route",
            ego_state.position_m,
            ego_state.speed_mps,
            self.geometry.ego_start_lane if own else None,
        )
        for car in self.cars:
            self.session.add_car(
                car.veh_id,
                f"x{car.crossing.index}_route",
                car.position_m,
                car.speed_mps,
                car.crossing.start_lane if own else None,
                self._driver_start(car),
            )
        self.unobserved = set()
        self.session.step()  # insertion step: cars appear at their spawn spots, not moved
        self.session.check_inserted([EGO_ID] + [c.veh_id for c in self.cars])
        if self.sumo_drives:
            self._sync_driven()
        self.step_count = 0
        self.outcome = Outcome.RUNNING
        self.collision_sumo = self.collision_python = False
        self.colliders = set()
        self.track = EgoTrack()
        self.track.min_gap_m = self._min_gap()
        self._bg_pairs = set()
        self.goal_m = self._goal_m()  # [m] (constant over the episode)

    # --- SUMO's own drivers (traffic.model "sumo") -----------------------------------------
    def _write_drivers(self) -> None:
        """The drivers' files (vType, flows, the user's route file) for this geometry."""
        if self._drivers_for is self.geometry:
            return
        routes = [f"x{c.index}_route" for c in self.geometry.crossings]
        self.session.use_sumo_drivers(
            driver_vtype_xml(self.traffic_cfg.driver),
            flows_xml(self.traffic_cfg.flow, routes, self.episode_cfg.timeout_s + 1.0),
            self._routes_file,
        )
        self._drivers_for = self.geometry

    def _reload_for_drivers(self, rng: np.random.Generator) -> None:
        """Load the scenario afresh with this episode's SUMO seed, drawn after the spawns so
        that the cars start where the scripted ones would."""
        self.session.reload(int(rng.integers(2**31 - 1)))
        for car in self.cars:
            car.intention = None  # SUMO drives it: no scripted intention

    def _driver_start(self, car: BackgroundCar) -> DriverStart | None:
        """SUMO drives a spawned car at the speed it was drawn with as its desired speed."""
        if not self.sumo_drives:
            return None
        factor = car.set_speed_mps / car.crossing.speed_limit_mps
        return DriverStart(DRIVER_VTYPE_ID, factor, float(self._driver["minGap"]))

    def _sync_driven(self) -> None:
        """Read the cars SUMO drives: their route positions, speeds and accelerations (and on
        an own network their poses: they may change lanes); add the cars SUMO departed."""
        present = set(self.session.vehicle_ids())
        for veh_id in self.session.departed_ids():  # each car once, in its insertion step
            if veh_id != EGO_ID and veh_id not in self._car_depart_m:  # not a spawned one
                self._add_departed(veh_id)
        for car in self.cars:
            if not car.in_network:
                continue
            if car.veh_id not in present:
                car.in_network = False  # SUMO removed it at its route end
                continue
            odometer, car.speed_mps, car.accel_mps2 = self.session.driven_state(car.veh_id)
            car.position_m = self._car_depart_m[car.veh_id] + odometer
            if self.geometry.any_angle:
                car.pose = self.session.pose(car.veh_id)

    def _add_departed(self, veh_id: str) -> None:
        """A car of SUMO's flows or of the route file: on a traffic route of the spec it is
        observed like a spawned car; on any other route SUMO drives it unobserved."""
        route_id, edges = self.session.route_of(veh_id)
        crossing = next(
            (
                c
                for c in self.geometry.crossings
                if route_id.split("@")[0] == f"x{c.index}_route" or edges == c.route_edges
            ),
            None,
        )
        if crossing is None:
            self.unobserved.add(veh_id)
            return
        lane, lane_pos = self.session.lane_position(veh_id)
        lanes = crossing.path.lane_ids if crossing.path is not None else ()
        start = crossing.path.lane_starts_m[lanes.index(lane)] if lane in lanes else 0.0
        position = start + lane_pos - self.session.distance_driven(veh_id)
        self._car_depart_m[veh_id] = position
        # its set speed and spawn distance are SUMO's, unknown here
        self.cars.append(BackgroundCar(veh_id, crossing, None, position, 0.0, math.nan, math.nan))

    def _draw_ego_start(self, rng: np.random.Generator) -> EgoState:
        """The paper's draw of the ego's start (speed, then distance); with feasible_start the
        speed is then limited as sim/starts.py says (no further random numbers)."""
        cfg = self.episode_cfg
        v0 = float(rng.uniform(*cfg.ego_spawn_speed_mps))
        p0 = float(rng.uniform(*cfg.ego_spawn_distance_m))
        first = self.geometry.crossings[0]
        position = (
            first.p_cross_ego_m - (p0 + first.spawn_lead_ego_m)
            if cfg.spawn_measured_from == "crossing"
            else p0
        )
        if cfg.feasible_start:
            limit = self.geometry.ego_speed_limit_mps(cfg.network_speed_limit)
            v0 = within_limit(v0, cfg.ego_spawn_speed_mps, limit)
            room = first.p_cross_ego_m - first.ego_enter_m - cfg.start_margin_m - position
            v0 = min(v0, ego_stoppable_speed(room, cfg.start_a_min_mps2, cfg.start_j_max_mps3))
        return EgoState(position, v0, 0.0)

    # --- step ------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.step_count * self.dt_s

    def _goal_m(self) -> float:
        """[m] ego front position at which the episode succeeds: its route's end, or on an own
        network with EpisodeConfig.goal_after_junction_m that far past its last junction."""
        end = self.geometry.ego_route_length_m - ARRIVAL_EPS_M
        if not self.geometry.any_angle:
            return end
        last = max(c.junction_end_ego_m for c in self.geometry.crossings)
        return min(end, last + self.episode_cfg.goal_after_junction_m)

    def ego_passed(self, crossing_index: int) -> bool:
        """True once the ego's rear bumper is beyond the crossing car's lane (has left the
        conflict zone: on a right-angle crossing, beyond p_cross + W/2; at a merge, on the
        shared lane: a merge car also needs the ego ahead of it, sim/traffic.py `_passed`)."""
        c = self.geometry.crossings[crossing_index]
        rear_clear = c.ego_clear_m - CAR_LENGTH_M  # W/2 on a right-angle crossing
        return self.ego.state.position_m - CAR_LENGTH_M > c.p_cross_ego_m + rear_clear

    def step(self, ego_jerk_mps3: float) -> Outcome:
        """Advance one control step with the given ego jerk; returns the outcome so far."""
        if self.outcome is not Outcome.RUNNING:
            raise SimulationError(f"episode already ended ({self.outcome}); call reset()")
        if not math.isfinite(ego_jerk_mps3):
            raise SimulationError(f"ego jerk must be finite, got {ego_jerk_mps3}")
        before = self.ego.state
        after = self.ego.step(ego_jerk_mps3)
        self.session.set_speed(EGO_ID, (after.position_m - before.position_m) / self.dt_s)
        self._move_traffic()
        self.session.step()
        self.step_count += 1
        if self.sumo_drives:
            self._sync_driven()
        gaps = self._gaps()  # once per step: used by the track and the collision check
        self._note_bg_overlaps()
        self._update_track(ego_jerk_mps3, gaps)
        self.outcome = self._judge(gaps)
        return self.outcome

    def _move_traffic(self) -> None:
        if self.sumo_drives:
            return  # SUMO moves them (read back in _sync_driven)
        active = [c for c in self.cars if c.in_network]
        passed = {c.index: self.ego_passed(c.index) for c in self.geometry.crossings}
        accels = traffic_accels(
            active,
            passed,
            self.traffic_cfg,
            self.geometry.route_conflicts,
            ego=self.ego.state,
            lane_shares=self.geometry.lane_shares,
        )
        for car, a in zip(active, accels, strict=True):
            advance(car, a, self.dt_s)
            self.session.set_speed(car.veh_id, car.speed_mps)

    @property
    def bg_overlaps(self) -> int:
        """Pairs of background cars of different routes that overlapped in this episode."""
        return len(self._bg_pairs)

    def _note_bg_overlaps(self) -> None:
        """Python box check of every pair of cars of different routes, on own networks whose
        routes cross each other (elsewhere they never meet: nothing to check)."""
        if not self.geometry.route_conflicts:
            return
        pairs, had = self._bg_pairs, bool(self._bg_pairs)
        reach = 2 * CAR_LENGTH_M + CAR_WIDTH_M  # [m] fronts farther apart: bodies apart
        for a, b in combinations([c for c in self.cars if c.in_network], 2):
            if a.crossing.index == b.crossing.index or (a.veh_id, b.veh_id) in pairs:
                continue
            box_a, box_b = _car_box(a), _car_box(b)
            if np.linalg.norm(box_a[0] - box_b[0]) > reach:
                continue
            if box_gap_m(box_a, box_b) < 0:
                pairs.add((a.veh_id, b.veh_id))
        self.bg_overlap_episodes += bool(pairs) and not had

    def _update_track(self, jerk: float, gaps: list[tuple[BackgroundCar, float]]) -> None:
        t, ego, track = self.time_s, self.ego.state, self.track
        rear = ego.position_m - CAR_LENGTH_M
        track.max_abs_accel = max(track.max_abs_accel, abs(ego.accel_mps2))
        track.max_abs_jerk = max(track.max_abs_jerk, abs(jerk))
        for c in self.geometry.crossings:
            if c.index not in track.entered_s and ego.position_m >= c.p_cross_ego_m - c.delta_ego_m:
                track.entered_s[c.index] = t
            if c.index not in track.left_s and rear >= c.junction_end_ego_m:
                track.left_s[c.index] = t
        for car in self.cars:
            if car.entered_s is None and car.position_m >= car.stop_line_m:
                car.entered_s = t
            car_rear = car.position_m - CAR_LENGTH_M
            if car.left_s is None and car_rear >= car.crossing.junction_end_own_m:
                car.left_s = t
        track.min_gap_m = min(track.min_gap_m, min((g for _, g in gaps), default=math.inf))

    def _gaps(self) -> list[tuple[BackgroundCar, float]]:
        """[m] frame gap between the ego and each background car still in the network: on an
        own network between oriented rectangles (each car's pose from its lanes), else in the
        right-angle frame of each crossing (the same value, cheaper)."""
        ego_p = self.ego.state.position_m
        if self.geometry.any_angle:
            ego_box = self.geometry.ego_path.box(ego_p)
            return [(c, box_gap_m(ego_box, _car_box(c))) for c in self.cars if c.in_network]
        return [
            (c, crossing_gap_m(c.crossing.p_cross_ego_m - ego_p, c.dist_to_cross_m))
            for c in self.cars
            if c.in_network
        ]

    def _min_gap(self) -> float:
        return min((gap for _, gap in self._gaps()), default=math.inf)

    def _judge(self, gaps: list[tuple[BackgroundCar, float]]) -> Outcome:
        present = set(self.session.vehicle_ids())
        self._check_mirror(present)
        sumo_hits = {v for pair in self.session.collisions() if EGO_ID in pair for v in pair}
        python_hits = {c.veh_id for c, gap in gaps if gap < self.episode_cfg.safety_margin_m}
        self.collision_sumo = self.collision_sumo or bool(sumo_hits)
        self.collision_python = self.collision_python or bool(python_hits)
        self.colliders |= (sumo_hits | python_hits) - {EGO_ID}
        if self.collision_sumo or self.collision_python:
            return Outcome.COLLISION
        if self.ego.state.position_m >= self.goal_m:
            return Outcome.SUCCESS
        if self.step_count >= self.max_steps:
            return Outcome.TIMEOUT
        return Outcome.RUNNING

    def _check_mirror(self, present: set[str]) -> None:
        """SUMO must hold every car where the model has it (or have removed it at its end)."""
        tol = self.episode_cfg.mirror_tolerance_m
        ego_p = self.ego.state.position_m
        if ego_p < self.geometry.ego_route_length_m - ARRIVAL_EPS_M:
            if EGO_ID not in present:
                raise self.session.error("the ego vanished from SUMO before its route end")
            sumo_p = self._ego_depart_m + self.session.distance_driven(EGO_ID)
            if abs(sumo_p - ego_p) > tol:
                raise self.session.error(
                    f"SUMO has the ego at {sumo_p:.6f} m, the model at "
                    f"{ego_p:.6f} m (tolerance {tol} m)"
                )
        if self.sumo_drives:
            return  # SUMO is the state of the cars it drives (_sync_driven)
        for car in self.cars:
            if not car.in_network:
                continue
            if car.position_m >= car.crossing.route_length_m - ARRIVAL_EPS_M:
                car.in_network = False  # SUMO removes it at its route end
                continue
            if car.veh_id not in present:
                raise self.session.error(f"car {car.veh_id} vanished from SUMO")


def _car_box(car: BackgroundCar) -> np.ndarray:
    """[m] (4, 2) a car's body on an own network: from SUMO's pose for a car SUMO drives (it
    may have changed lanes), else from its route's lanes."""
    if car.pose is not None:
        return pose_box(*car.pose)
    return car.crossing.path.box(car.position_m)
