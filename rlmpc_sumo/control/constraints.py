"""Action -> per-step bounds on the ego position, from constant-velocity predictions of other cars.

This is the paper's "Collision avoidance", "Take way and give way constraint" and "Following an
obstacle" (Tram et al., ITSC 2019, Sec. III-A): the DQN's action decides on which side of each
crossing point the ego must be while the crossing car occupies it; the MPC (``mpc.py``) receives
the result as soft bounds ``lower_k <= p_k <= upper_k`` for ``k = 0..N``.

Geometry and the reading of the paper's padding Delta
-----------------------------------------------------
The ego coordinate ``p`` is the distance of the ego FRONT bumper along its route. Cars are
``L = 4`` m long and ``W = 2`` m wide, roads cross at right angles, and ``m`` is a safety margin.
The crossing road occupies ``[p_cross - W/2, p_cross + W/2]`` on the ego route, so the ego body
(front at ``p``, rear at ``p - L``) overlaps it when ``p in (p_cross - W/2, p_cross + W/2 + L)``.
The paper pads the crossing point by one number Delta on both sides; with the front bumper as the
reference point the two sides differ, so Delta becomes two numbers:

* stop padding ``W/2 + m``: "before the crossing" means ``p <= p_cross - (W/2 + m)``;
* pass padding ``L + W/2 + m``: "past the crossing" means ``p >= p_cross + (L + W/2 + m)``.

The ego front is "in crossing j" when ``p`` lies between those two values. By the same
geometry, car j (front-bumper distance ``d`` to the crossing point, positive before it) is "in its
crossing" when ``d in [-(L + W/2 + m), W/2 + m]``.

Prediction (paper: constant velocity): ``d_k = d - v k dt`` for ``k = 0..N``; car j's occupancy
window is the set of steps at which it is in its crossing (contiguous, possibly empty: a car
stopped before the crossing never enters it).

Rules (per step ``k = 1..N``; ``k = 0`` is the measured state and is never constrained)
------------------------------------------------------------------------------------
* A car is *relevant* when present, its window is non-empty, and the ego has not cleared its
  crossing (``p < p_cross + pass padding``).
* take way (action 0): at every step where any relevant car is in its crossing,
  ``lower_k = max_j p_cross_j + pass padding`` over the relevant cars.
* give way (action 1): at those steps, ``upper_k = min_j p_cross_j - stop padding``. With
  ``give_way_until_passed`` (not the paper's rule) a moving car counts at every step until it
  has left its crossing, not only in its predicted window.
* follow j (action 2 + j): while j has not passed its crossing (``d_j,k >= -(L + W/2 + m)``: the
  whole horizon if j is far away or stopped before the crossing), ``upper_k = p_cross_j - stop
  padding``. Every other relevant car i gives, during i's window, a lower bound
  ``p_cross_i + pass padding`` if its crossing point is earlier on the ego route than j's, an upper
  bound ``p_cross_i - stop padding`` if later; for the same crossing point (within
  ``same_crossing_tol_m``) an upper bound if i enters its crossing before j (i is ahead of j) and a
  lower bound otherwise. If j has already passed its crossing, or the ego has already cleared j's
  crossing, j itself imposes nothing. Following an absent slot raises ``ControllerError``.
* Bounds are combined per step: lower = max of the lower bounds, upper = min of the upper bounds,
  ``-inf`` / ``+inf`` where there are none. Contradictory bounds (lower > upper) are allowed: the
  MPC's slack turns them into ``p_crash = 1``.

Merges (``CarPrediction.kind == "merge"``: the car's route joins the ego's; docs/design.md
"Merges"): the car's front in ego-route coordinates is ``p_cross_ego - d``. From the step it
is predicted to reach its merge zone, "behind" (give way; follow j for j and the cars j goes
after) bounds the ego front above by the car's rear minus a gap (``merge_standstill_gap_m`` +
``merge_time_gap_s`` x its speed), before it by the zone entry; "ahead" (take way; follow j for
the cars j goes before) bounds the ego's rear below by the car's front plus the gap. A car that
leads is followed and one the ego leads is kept behind under every action; crossings are
unchanged.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rlmpc_sumo.errors import ControllerError
from rlmpc_sumo.prediction.base import ZonePrediction

N_SLOTS = 4
"""Number of observed-car slots (paper: at most four other cars)."""

N_ACTIONS = 2 + N_SLOTS
"""Discrete(6) in paper order: 0 take way, 1 give way, 2 + j follow car in slot j."""

TAKE_WAY = 0
GIVE_WAY = 1
FOLLOW_0 = 2


@dataclass(frozen=True)
class CarPrediction:
    """Another car as the MPC sees it: where it crosses the ego path, how far it is from there."""

    p_cross_ego_m: float  # [m] ego-route coordinate of the point where this car's path crosses
    dist_to_cross_m: float  # [m] this car's front bumper to that point (>0 before, <0 once past)
    speed_mps: float  # [m/s] current speed, assumed constant over the horizon (paper)
    zone_m: tuple[float, float, float, float] | None = None  # [m] a measured conflict zone
    # (own networks): the ego's front enters it this far before p_cross_ego_m and clears it this
    # far past, then the same two along this car's route; None: the right-angle zone of
    # ConstraintConfig (W/2 before, W/2 + L past, on both routes)
    kind: str = "crossing"  # "merge": this car's route joins the ego's (its "crossing point"
    # is where the shared lanes start; there, ego front = p_cross_ego_m - dist_to_cross_m is
    # this car's front in ego-route coordinates); the merge rules below apply
    prediction: ZonePrediction | None = None  # its predicted zone occupancy as modes (the
    # prediction layer, prediction/); None: constant velocity from dist_to_cross_m, speed_mps
    mode_threshold: float = 0.1  # [-] with a prediction: the modes of at least this
    # probability bind (the most likely always; ZonePrediction.bound_modes)


@dataclass
class ConstraintConfig:
    """Geometry and padding used to turn an action into position bounds."""

    car_length_m: float = 4.0  # [m] length of every car, ego included (paper)
    car_width_m: float = 2.0  # [m] width of every car = width of the crossed lane (paper)
    margin_m: float = 0.5  # [m] extra safety margin m on every side of the conflict zone (stand-in)
    same_crossing_tol_m: float = 0.1  # [m] crossing points closer than this count as the same one
    give_way_until_passed: bool = False  # give way holds the ego back over the whole horizon
    # while a moving car has not passed its crossing, not only in its predicted window (paper)
    moving_speed_mps: float = 0.5  # [m/s] slower cars (waiting give-way cars) hold nothing
    creep_speed_mps: float = 0.0  # [m/s] > 0: "not yet passed" (held give way, follow j) is
    # predicted for a car that brakes to this speed and creeps on (it may be cautious), not at
    # constant velocity; 0 = constant velocity (paper). Beyond the paper.
    creep_brake_mps2: float = 5.0  # [m/s^2] how hard that car may brake to creep_speed_mps
    merge_standstill_gap_m: float = 2.0  # [m] merges: bumper gap to the car ahead at rest ...
    merge_time_gap_s: float = 1.0  # [s] ... plus this many seconds at the car's speed

    @property
    def stop_padding_m(self) -> float:
        """[m] the ego front stays at or before p_cross - this to be clear of the crossing."""
        return self.car_width_m / 2 + self.margin_m

    @property
    def pass_padding_m(self) -> float:
        """[m] the ego front at or past p_cross + this has cleared the crossing."""
        return self.car_length_m + self.car_width_m / 2 + self.margin_m


class ConstraintBuilder:
    """Builds ``(lower, upper)`` arrays of length ``horizon + 1`` from an action and the slots."""

    def __init__(self, cfg: ConstraintConfig, horizon: int, dt_s: float):
        if horizon < 1 or dt_s <= 0:
            raise ControllerError(f"horizon must be >= 1 and dt_s > 0, got {horizon}, {dt_s}")
        self.cfg = cfg
        self.horizon = horizon
        self.dt_s = dt_s
        self._t_s = np.arange(horizon + 1) * dt_s  # prediction times k * dt

    # -- paddings: the conflict zone plus the margin --------------------------------------
    def stop_at(self, car: CarPrediction) -> float:
        """[m] the ego front at or before p_cross - this is clear of car's zone."""
        return self.cfg.stop_padding_m if car.zone_m is None else car.zone_m[0] + self.cfg.margin_m

    def pass_at(self, car: CarPrediction) -> float:
        """[m] the ego front at or past p_cross + this has cleared car's zone."""
        return self.cfg.pass_padding_m if car.zone_m is None else car.zone_m[1] + self.cfg.margin_m

    def _own(self, car: CarPrediction) -> tuple[float, float]:
        """[m] (enter, clear) paddings of the zone along the car's own route."""
        if car.zone_m is None:
            return self.cfg.stop_padding_m, self.cfg.pass_padding_m
        return car.zone_m[2] + self.cfg.margin_m, car.zone_m[3] + self.cfg.margin_m

    # -- predictions ----------------------------------------------------------------------
    def predicted_dist(self, car: CarPrediction) -> np.ndarray:
        """[m] constant-velocity distance of the car to its crossing point at k = 0..N."""
        return car.dist_to_cross_m - car.speed_mps * self._t_s

    def occupancy(self, car: CarPrediction) -> np.ndarray:
        """Boolean mask over k = 0..N: the car is predicted in its crossing (with a
        prediction: in the window of any bound mode, calibrated where the predictor is)."""
        if car.prediction is not None:
            return car.prediction.occupancy(self._t_s, car.mode_threshold)
        d = self.predicted_dist(car)
        enter, clear = self._own(car)
        return (d >= -clear) & (d <= enter)

    def not_passed(self, car: CarPrediction) -> np.ndarray:
        """Boolean mask over k = 0..N: the car has not yet left its crossing (at constant
        velocity, or with ``creep_speed_mps`` at the latest it may: braking to a creep; with a
        prediction: until the latest bound mode's window ends, and with ``creep_speed_mps``
        also while the creeping car has not: the hedge for a car whose belief is still wrong,
        e.g. a fast give-way car far away read as take way)."""
        creeping = self.cfg.creep_speed_mps > 0
        if car.prediction is not None:
            modes = car.prediction.bound_modes(car.mode_threshold)
            masks = [self._mode_not_passed(car, m) for m in modes]
            if creeping:
                masks.append(self.creep_dist(car) >= -self._own(car)[1])
            return np.logical_or.reduce(masks)
        d = self.creep_dist(car) if creeping else self.predicted_dist(car)
        return d >= -self._own(car)[1]

    def _mode_not_passed(self, car: CarPrediction, mode) -> np.ndarray:
        """k = 0..N before the mode's window ends; a mode with no window binds the whole
        horizon if the car is still before its zone (it may yet come), nothing once past."""
        if np.isfinite(mode.lower_s):
            return self._t_s < mode.upper_s
        return np.full(self.horizon + 1, bool(mode.dist_m[0] >= -self._own(car)[1]))

    def creep_dist(self, car: CarPrediction) -> np.ndarray:
        """[m] distance to the crossing point at k = 0..N of the car braking at
        ``creep_brake_mps2`` to ``creep_speed_mps``, then creeping (never faster than now)."""
        v0, b = car.speed_mps, self.cfg.creep_brake_mps2
        v_creep = min(self.cfg.creep_speed_mps, v0)
        t_brake = (v0 - v_creep) / b
        t = self._t_s
        tb = np.minimum(t, t_brake)
        covered = v0 * tb - 0.5 * b * tb**2 + v_creep * (t - tb)
        return car.dist_to_cross_m - covered

    def _entry_key(self, car: CarPrediction) -> tuple[float, float]:
        """Sort key: who enters the crossing first (earlier entry time, then deeper in; with a
        prediction: the most likely mode's window start)."""
        if car.prediction is not None:
            return (car.prediction.most_likely.lower_s, car.dist_to_cross_m)
        gap = car.dist_to_cross_m - self._own(car)[0]
        if gap <= 0:
            t_enter = 0.0
        elif car.speed_mps > 0:
            t_enter = gap / car.speed_mps
        else:
            t_enter = np.inf
        return (t_enter, car.dist_to_cross_m)

    def _window(self, car: CarPrediction, action: int) -> np.ndarray:
        """Steps at which `car` binds: its predicted occupancy (paper), or, for a held give
        way, every step until a moving car has left its crossing (a slowing car's true window
        comes later than predicted; a stopped one keeps its window, or a waiting give-way car
        and the ego would wait for each other)."""
        held = self.cfg.give_way_until_passed and action == GIVE_WAY
        if held and car.speed_mps > self.cfg.moving_speed_mps:
            return self.not_passed(car)
        return self.occupancy(car)

    # -- bounds ---------------------------------------------------------------------------
    def bounds(
        self,
        action: int,
        ego_position_m: float,
        cars: Sequence[CarPrediction | None],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-step ``(lower, upper)`` position bounds [m] for k = 0..N (k = 0 unconstrained)."""
        _check_inputs(action, ego_position_m, cars)
        n1 = self.horizon + 1
        lower = np.full(n1, -np.inf)
        upper = np.full(n1, np.inf)
        relevant = self._relevant(action, ego_position_m, cars)
        merging = self._merging(ego_position_m, cars)
        if action == TAKE_WAY or action == GIVE_WAY:
            if relevant:
                any_occ = np.logical_or.reduce([occ for _, _, occ in relevant])
                if action == TAKE_WAY:
                    lower[any_occ] = max(c.p_cross_ego_m + self.pass_at(c) for _, c, _ in relevant)
                else:
                    upper[any_occ] = min(c.p_cross_ego_m - self.stop_at(c) for _, c, _ in relevant)
            for _, car, order in merging:
                self._merge_bound(
                    car, order or ("ahead" if action == TAKE_WAY else "behind"), lower, upper
                )
        else:
            self._follow_bounds(action - FOLLOW_0, ego_position_m, cars, relevant, lower, upper)
            self._follow_merges(action - FOLLOW_0, cars, merging, lower, upper)
        lower[0] = -np.inf
        upper[0] = np.inf
        return lower, upper

    def _relevant(
        self, action: int, ego_position_m: float, cars: Sequence[CarPrediction | None]
    ) -> list[tuple[int, CarPrediction, np.ndarray]]:
        """(slot, car, occupancy window) of the cars present, whose crossing the ego has not
        cleared and whose window is not empty."""
        relevant = []
        for slot, car in enumerate(cars):
            if car is None or car.kind == "merge":
                continue
            if ego_position_m >= car.p_cross_ego_m + self.pass_at(car):
                continue
            occ = self._window(car, action)
            if occ.any():
                relevant.append((slot, car, occ))
        return relevant

    def _follow_bounds(self, j, ego_position_m, cars, relevant, lower, upper) -> None:
        """Follow car j: stay behind its crossing until it passed; every other relevant car
        at a farther crossing (or ahead of j at the same one) is an upper bound while it
        occupies its crossing, the others a lower bound. Writes into lower / upper."""
        target = cars[j]
        if target is None:
            raise ControllerError(f"action {FOLLOW_0 + j} follows car slot {j}, which is empty")
        if target.kind == "merge":
            pass  # its own bound: _follow_merges
        elif ego_position_m < target.p_cross_ego_m + self.pass_at(target):
            mask = self.not_passed(target)
            upper[mask] = np.minimum(upper[mask], target.p_cross_ego_m - self.stop_at(target))
        for slot, car, occ in relevant:
            if slot == j:
                continue
            if self._before_target(car, target):
                upper[occ] = np.minimum(upper[occ], car.p_cross_ego_m - self.stop_at(car))
            else:
                lower[occ] = np.maximum(lower[occ], car.p_cross_ego_m + self.pass_at(car))

    def _before_target(self, car: CarPrediction, target: CarPrediction) -> bool:
        """Follow j: does `car` go before j (the ego yields to it), at a farther crossing or
        ahead of j at the same crossing point (or merge)?"""
        diff = car.p_cross_ego_m - target.p_cross_ego_m
        if abs(diff) <= self.cfg.same_crossing_tol_m:
            return self._entry_key(car) < self._entry_key(target)  # ahead of j
        return diff > 0

    # -- merges ---------------------------------------------------------------------------
    def _merging(self, ego_position_m: float, cars: Sequence[CarPrediction | None]):
        """(slot, car, order) of the merge cars the ego has not passed (its rear beyond the
        merge point and its front ahead of the car's). order: "ahead" where the ego already
        leads (it is in the zone, ahead of the car), "behind" where the car leads (it is in
        its zone, ahead of the ego), whatever the action; None: the action decides."""
        out = []
        for slot, car in enumerate(cars):
            if car is None or car.kind != "merge":
                continue
            car_front = car.p_cross_ego_m - car.dist_to_cross_m  # in ego-route coordinates
            ego_ahead = ego_position_m > car_front
            rear_clear = car.zone_m[1] - self.cfg.car_length_m if car.zone_m else 0.0
            if (
                ego_ahead
                and ego_position_m - self.cfg.car_length_m >= car.p_cross_ego_m + rear_clear
            ):
                continue
            order = None
            if ego_ahead and ego_position_m > car.p_cross_ego_m - self.stop_at(car):
                order = "ahead"
            elif not ego_ahead and car.dist_to_cross_m <= self._own(car)[0]:
                order = "behind"
            out.append((slot, car, order))
        return out

    def merge_gap_m(self, speed_mps) -> np.ndarray:
        """[m] the bumper gap kept to the car in front at a merge (at that car's speed)."""
        return self.cfg.merge_standstill_gap_m + self.cfg.merge_time_gap_s * np.asarray(speed_mps)

    def _creep_speed(self, car: CarPrediction) -> np.ndarray:
        """[m/s] speed at k = 0..N of the car braking to a creep (creep_dist's car)."""
        v_creep = min(self.cfg.creep_speed_mps, car.speed_mps)
        return np.maximum(v_creep, car.speed_mps - self.cfg.creep_brake_mps2 * self._t_s)

    def _merge_bound(self, car: CarPrediction, order: str, lower, upper) -> None:
        """One merge car. From the step the car is predicted (constant velocity) to reach its
        merge zone: "ahead": ego rear >= car front + gap (lower bound on the ego front);
        "behind": ego front <= car rear - gap (with creep_speed_mps the car's rear at its
        latest, braking to a creep), before that step the ego stays before its own zone
        entry, and never needs to be farther back than that entry. A car predicted not to
        reach the zone within the horizon (far, or waiting) holds nothing, but for "behind"
        with give_way_until_passed a moving car holds the ego before the entry until then."""
        if car.prediction is not None:
            self._predicted_merge_bound(car, order, lower, upper)
            return
        d_cv = self.predicted_dist(car)
        reached = d_cv <= self._own(car)[0]
        held = self.cfg.give_way_until_passed and car.speed_mps > self.cfg.moving_speed_mps
        if not reached.any() and not (held and order == "behind"):
            return
        length = self.cfg.car_length_m
        if order == "ahead":
            bound = car.p_cross_ego_m - d_cv + length + self.merge_gap_m(car.speed_mps)
            np.maximum(lower, np.where(reached, bound, -np.inf), out=lower)
            return
        if self.cfg.creep_speed_mps > 0:
            d, v = self.creep_dist(car), self._creep_speed(car)
        else:
            d, v = d_cv, np.full_like(d_cv, car.speed_mps)
        entry = car.p_cross_ego_m - self.stop_at(car)
        behind = np.maximum(entry, car.p_cross_ego_m - d - length - self.merge_gap_m(v))
        np.minimum(upper, np.where(reached, behind, entry), out=upper)

    def _predicted_merge_bound(self, car: CarPrediction, order: str, lower, upper) -> None:
        """`_merge_bound` from the bound modes: "ahead" behind the most advanced of them (the
        car's front farthest on), "behind" before the least advanced, each from the step that
        mode reaches the merge zone, the gap at the mode's own speed."""
        dists = np.array([m.dist_m for m in car.prediction.bound_modes(car.mode_threshold)])
        d = dists.min(axis=0) if order == "ahead" else dists.max(axis=0)
        v = np.r_[car.speed_mps, np.maximum(-np.diff(d), 0.0) / self.dt_s]
        reached = d <= self._own(car)[0]
        if not reached.any():
            return
        length = self.cfg.car_length_m
        if order == "ahead":
            bound = car.p_cross_ego_m - d + length + self.merge_gap_m(v)
            np.maximum(lower, np.where(reached, bound, -np.inf), out=lower)
            return
        entry = car.p_cross_ego_m - self.stop_at(car)
        behind = np.maximum(entry, car.p_cross_ego_m - d - length - self.merge_gap_m(v))
        np.minimum(upper, np.where(reached, behind, entry), out=upper)

    def _follow_merges(self, j, cars, merging, lower, upper) -> None:
        """Follow car j among the merge cars: behind j, ahead of the merge cars j goes
        before, behind those that go before j (as at a crossing: _before_target)."""
        target = cars[j]
        for slot, car, order in merging:
            if order is None:
                ahead = slot != j and not self._before_target(car, target)
                order = "ahead" if ahead else "behind"
            self._merge_bound(car, order, lower, upper)


def _check_inputs(action, ego_position_m: float, cars: Sequence[CarPrediction | None]) -> None:
    """A clear ControllerError for an action, position or prediction the bounds cannot use."""
    if isinstance(action, bool) or not isinstance(action, int | np.integer):
        raise ControllerError(f"action must be an int in [0, {N_ACTIONS - 1}], got {action!r}")
    if not 0 <= action < N_ACTIONS:
        raise ControllerError(f"action {action} out of range: expected 0..{N_ACTIONS - 1}")
    if len(cars) != N_SLOTS:
        raise ControllerError(f"expected {N_SLOTS} car slots, got {len(cars)}")
    if not np.isfinite(ego_position_m):
        raise ControllerError(f"ego position must be finite, got {ego_position_m}")
    for slot, car in enumerate(cars):
        if car is None:
            continue
        vals = (car.p_cross_ego_m, car.dist_to_cross_m, car.speed_mps)
        if not all(np.isfinite(vals)) or car.speed_mps < 0:
            raise ControllerError(f"car slot {slot}: invalid prediction {car}")
