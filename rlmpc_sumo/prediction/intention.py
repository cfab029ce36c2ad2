"""The intention-aware predictor: a belief over take way / give way / cautious from the car's
observed accelerations, and each mode's motion over the horizon.

Why a Bayes filter over a motion law, not a classifier on features: the three intentions differ
in one thing an observer sees, how the car accelerates given where it is, how fast it goes and
whether the ego has passed; a per-mode acceleration law says that directly, and the same law
then rolls the mode out over the horizon, so the belief and the predicted motion can never
disagree. The law is a generic speed-tracking model with a few physical parameters, fitted by
least squares on recorded labelled accelerations (fit.py), not the simulator's sliding-mode law:

    free driving (take way; any mode once the ego has passed):
        a = clip(k_free (v_wish - v), -b_max, a_max)
    approaching a target speed v_t at a point x ahead (give way: stop, v_t = 0, at stop_gap_m
    before the junction start, until the car is late_m past it, unless it stands there already;
    cautious: v_t = max(creep_min,
    creep_fraction v_wish) from slow_gap_m before the junction start on):
        v_ref = min(v_wish, v_t + approach_rate x+, sqrt(v_t^2 + 2 approach_brake x+))
        a = clip(-v d v_ref / dx + k_track (v_ref - v), -b_max, a_max)
    (the first term keeps a car on its reference as the reference falls), and always capped by
    following the car ahead: clip(k_gap (gap - follow_gap - follow_time v) + k_rel (v_lead - v))

with v_wish the highest speed seen (the car's wished speed is hidden), speeds kept >= 0 as the
simulator keeps them. The belief is a tempered Bayes filter over the history window: prior times
the product of Laplace likelihoods of each observed acceleration under each mode's law at the
state before it, raised to a fitted temperature (the samples of one car are not independent:
without it the belief is overconfident). Over the horizon the ego is assumed to pass this car's
crossing at constant speed, unless the caller gives when it will (its plan).
"""

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction.base import Mode, ZonePrediction, check_horizon, zone_times
from rlmpc_sumo.prediction.calibration import Calibration
from rlmpc_sumo.prediction.history import CarHistory
from rlmpc_sumo.prediction.rollout_kernel import STANDING_MPS
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M

INTENTIONS = ("take_way", "give_way", "cautious")
TAKE, GIVE, CAUTIOUS = 0, 1, 2
EGO_STILL_MPS = 0.1  # [m/s] an ego slower than this is not predicted to pass
OUTLIER_RANGE_MPS2 = 10.0  # [m/s^2] ... spread uniformly over +- this


@dataclass(frozen=True)
class MotionParams:
    """The modes' acceleration law (module docstring); values from a fit (data/*.json)."""

    k_free: float = 1.0  # [1/s] gain towards the wished speed when driving freely
    a_max_mps2: float = 3.0  # [m/s^2] hardest acceleration
    b_max_mps2: float = 3.0  # [m/s^2] hardest braking
    stop_gap_m: float = 0.0  # [m] give way: stops this far before the junction start
    late_m: float = 0.5  # [m] give way: this far past its stop point it drives on
    slow_gap_m: float = 0.0  # [m] cautious: at its slow speed from this far before the junction
    creep_fraction: float = 0.5  # [-] cautious: slow speed = this fraction of the wished one ...
    creep_min_mps: float = 2.0  # [m/s] ... but never below this
    approach_rate: float = 1.0  # [1/s] approach: v_ref <= v_t + rate * distance to the point
    approach_brake_mps2: float = 3.0  # [m/s^2] approach: v_ref <= sqrt(v_t^2 + 2 b distance)
    k_track: float = 2.0  # [1/s] approach: gain towards v_ref
    follow_gap_m: float = 3.0  # [m] following: bumper gap wished at standstill ...
    follow_time_s: float = 1.5  # [s] ... plus this many seconds of own speed
    k_gap: float = 0.5  # [1/s^2] following: gain on the gap error
    k_rel: float = 1.0  # [1/s] following: gain on the leader's speed minus own

    def to_dict(self) -> dict:
        return {k: round(v, 6) for k, v in asdict(self).items()}

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def mode_accel(p: MotionParams, mode, d, v, v_wish, junction_start, passed, lead) -> np.ndarray:
    """[m/s^2] each row's commanded acceleration under its mode (arrays broadcast together;
    `mode` 0 take way, 1 give way, 2 cautious; `passed`: the ego has passed; `lead`: ([m] gap,
    [m/s] speed) of the car ahead, gap inf where there is none; None: no row has one): the
    mode's law, capped by following the car ahead."""
    mode, v, v_wish = np.asarray(mode), np.asarray(v, dtype=float), np.asarray(v_wish, float)
    free = np.clip(p.k_free * (v_wish - v), -p.b_max_mps2, p.a_max_mps2)
    give = mode == GIVE
    x = np.asarray(d) - np.asarray(junction_start) - np.where(give, p.stop_gap_m, p.slow_gap_m)
    v_t = np.where(give, 0.0, np.maximum(p.creep_min_mps, p.creep_fraction * v_wish))
    xp = np.maximum(x, 0.0)
    linear = v_t + p.approach_rate * xp
    braking = np.sqrt(v_t * v_t + 2.0 * p.approach_brake_mps2 * xp)
    v_ref = np.minimum(np.minimum(v_wish, linear), braking)
    # feed-forward: the reference speed falls as the car closes in (d v_ref / dt = -v d v_ref / dx)
    slope = np.where(
        linear <= braking, p.approach_rate, p.approach_brake_mps2 / np.maximum(braking, 0.1)
    )
    slope = np.where((x > 0) & (v_ref < v_wish), slope, 0.0)
    approach = np.clip(-slope * v + p.k_track * (v_ref - v), -p.b_max_mps2, p.a_max_mps2)
    waits = (x > -p.late_m) | (v < STANDING_MPS)  # a give-way car that stands waits anywhere
    holds = ~np.asarray(passed, bool) & ((give & waits) | (mode == CAUTIOUS))
    a = np.where(holds, approach, free)
    return a if lead is None else np.minimum(a, follow_accel(p, v, *lead))


def follow_accel(p: MotionParams, v, gap_m, lead_speed_mps) -> np.ndarray:
    """[m/s^2] the car-following cap (inf where no car is ahead)."""
    gap = np.asarray(gap_m, dtype=float)
    near = np.isfinite(gap)
    wanted = p.follow_gap_m + p.follow_time_s * np.asarray(v, dtype=float)
    err = np.where(near, gap, 0.0) - wanted
    a = p.k_gap * err + p.k_rel * (np.asarray(lead_speed_mps, dtype=float) - v)
    return np.where(near, np.clip(a, -p.b_max_mps2, p.a_max_mps2), np.inf)


def applied_accel(p: MotionParams, mode, d, v, v_wish, js, passed, lead, dt_s: float):
    """[m/s^2] the acceleration over one step as it shows: a car does not reverse."""
    a = mode_accel(p, mode, d, v, v_wish, js, passed, lead)
    return np.maximum(a, -np.asarray(v, dtype=float) / dt_s)


def rollout(p, mode, d0, v0, v_wish, js, pass_s, lead0, n_steps: int, dt_s: float):
    """[m] (batch, n_steps + 1) distances to the crossing point of each row's mode, semi-implicit
    Euler as the simulator steps; the ego counts as passed from `pass_s` [s] on (inf: never).
    `lead0`: ([m] gap, [m/s] speed) of the car ahead now (gap inf: none); it keeps its speed
    until the ego has passed, then drives freely towards this car's wished speed. Compiled
    (rollout_kernel.py): `rollout_numpy`'s numbers, one row at a time."""
    from rlmpc_sumo.prediction.rollout_kernel import rollout_rows

    d = np.array(d0, dtype=float, ndmin=1)
    shape = d.shape
    as_rows = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), shape))  # noqa: E731
    params = np.array([getattr(p, name) for name in MotionParams.names()], dtype=float)
    gap0, lead_v = lead0
    return rollout_rows(
        params, as_rows(mode), d, as_rows(v0), as_rows(v_wish), as_rows(js), as_rows(pass_s),
        as_rows(gap0), as_rows(lead_v), int(n_steps), float(dt_s),
    )  # fmt: skip


def rollout_numpy(p, mode, d0, v0, v_wish, js, pass_s, lead0, n_steps: int, dt_s: float):
    """`rollout` with numpy over all rows at once (the reference the kernel is tested on)."""
    d = np.array(d0, dtype=float, ndmin=1)
    v = np.array(v0, dtype=float, ndmin=1)
    mode, v_wish, js = (np.array(a, dtype=float) for a in np.broadcast_arrays(mode, v_wish, js))
    gap0, lead_v = (np.broadcast_to(np.asarray(x, dtype=float), d.shape) for x in lead0)
    has_lead = np.isfinite(gap0)
    lead_d = d - np.where(has_lead, gap0, 0.0) - CAR_LENGTH_M  # the leader's front distance
    lead_v = lead_v.copy()
    pass_s = np.asarray(pass_s, dtype=float)
    law = _Law(p, mode, v_wish, js)
    out = np.empty((len(d), n_steps + 1))
    out[:, 0] = d
    any_lead = bool(has_lead.any())
    for k in range(1, n_steps + 1):
        passed = (k - 1) * dt_s >= pass_s
        a = law.accel(d, v, passed)
        if any_lead:
            gap = np.where(has_lead, d - lead_d - CAR_LENGTH_M, np.inf)
            a = np.minimum(a, follow_accel(p, v, gap, lead_v))
            lead_a = np.where(
                passed, np.clip(p.k_free * (v_wish - lead_v), -p.b_max_mps2, p.a_max_mps2), 0.0
            )
            lead_v = np.maximum(lead_v + lead_a * dt_s, 0.0)
            lead_d = lead_d - lead_v * dt_s
        v = np.maximum(v + a * dt_s, 0.0)
        d = d - v * dt_s
        out[:, k] = d
    return out


class _Law:
    """`mode_accel` without the following cap, with what stays fixed over a rollout computed
    once (the same operations in the same order: the same numbers, tested)."""

    def __init__(self, p: MotionParams, mode, v_wish, js):
        give = mode == GIVE
        self.p, self.v_wish, self.js = p, v_wish, js
        self.gap = np.where(give, p.stop_gap_m, p.slow_gap_m)
        self.v_t = np.where(give, 0.0, np.maximum(p.creep_min_mps, p.creep_fraction * v_wish))
        self.v_t2 = self.v_t * self.v_t
        self.holding = give | (mode == CAUTIOUS)
        self.give = give
        self.late = np.where(give, -p.late_m, -np.inf)  # a cautious car holds at any x

    def accel(self, d, v, passed) -> np.ndarray:
        p, v_wish = self.p, self.v_wish
        lo, hi = -p.b_max_mps2, p.a_max_mps2
        free = np.minimum(np.maximum(p.k_free * (v_wish - v), lo), hi)
        x = d - self.js - self.gap
        xp = np.maximum(x, 0.0)
        linear = self.v_t + p.approach_rate * xp
        braking = np.sqrt(self.v_t2 + 2.0 * p.approach_brake_mps2 * xp)
        v_ref = np.minimum(np.minimum(v_wish, linear), braking)
        slope = np.where(
            linear <= braking, p.approach_rate, p.approach_brake_mps2 / np.maximum(braking, 0.1)
        )
        slope = np.where((x > 0) & (v_ref < v_wish), slope, 0.0)
        approach = np.minimum(np.maximum(-slope * v + p.k_track * (v_ref - v), lo), hi)
        holds = self.holding & ~passed & ((x > self.late) | (self.give & (v < STANDING_MPS)))
        return np.where(holds, approach, free)


def ego_pass_time(passed_now, ego_to_pass_m, ego_speed_mps) -> np.ndarray:
    """[s] from now until the ego has passed, at its constant speed (inf: it stands)."""
    to_go, speed = np.asarray(ego_to_pass_m, float), np.asarray(ego_speed_mps, float)
    moving = speed >= EGO_STILL_MPS
    t = np.where(moving, np.maximum(to_go, 0.0) / np.where(moving, speed, 1.0), math.inf)
    return np.where(np.asarray(passed_now, bool) | (to_go <= 0), 0.0, t)


@dataclass(frozen=True)
class BeliefParams:
    """The tempered Bayes filter over the three intentions."""

    prior: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)  # [-] take, give, cautious
    scale_mps2: tuple[float, float, float] = (0.3, 0.3, 0.3)  # [m/s^2] Laplace scale per mode
    temperature: float = 0.1  # [-] exponent of the likelihood product
    outlier_share: float = 0.05  # [-] share of accelerations no mode's law explains (spread
    # uniformly over +- OUTLIER_RANGE_MPS2)

    def to_dict(self) -> dict:
        return {
            "prior": [round(x, 6) for x in self.prior],
            "scale_mps2": [round(x, 6) for x in self.scale_mps2],
            "temperature": round(self.temperature, 6),
            "outlier_share": round(self.outlier_share, 6),
        }


def row_loglik(b: BeliefParams, observed_mps2, predicted_mps2) -> np.ndarray:
    """(rows, 3) log-likelihood of each observed acceleration under each mode: a Laplace
    density around the mode's law, mixed with a uniform one over +-OUTLIER_RANGE_MPS2 (what
    the law does not model, a yield to another route, must not rule a mode out)."""
    scale = np.asarray(b.scale_mps2)
    r = np.abs(np.asarray(observed_mps2)[:, None] - predicted_mps2)
    laplace = np.exp(-r / scale) / (2.0 * scale)
    eps = b.outlier_share
    return np.log((1.0 - eps) * laplace + eps / (2.0 * OUTLIER_RANGE_MPS2))


def posterior(b: BeliefParams, loglik_sum: np.ndarray) -> np.ndarray:
    """(rows, 3) belief from each row's summed log-likelihoods (tempered, with the prior)."""
    z = np.log(np.asarray(b.prior)) + b.temperature * np.atleast_2d(loglik_sum)
    z -= z.max(axis=1, keepdims=True)
    w = np.exp(z)
    return w / w.sum(axis=1, keepdims=True)


def window_loglik(p: MotionParams, b: BeliefParams, w: dict, dt_s: float) -> np.ndarray:
    """(samples, 3) summed log-likelihood of each window's accelerations: sample j's under each
    mode's law at sample j - 1's state. `w`: (samples, W) arrays "dist_m", "speed_mps",
    "accel_mps2", "ego_passed", "lead_gap_m", "lead_speed_mps", "valid" (False: before the car
    was first seen) and (samples,) arrays "v_wish_mps", "junction_start_m"."""
    prev = {k: w[k][:, :-1] for k in ("dist_m", "speed_mps", "ego_passed", "lead_gap_m")}
    lead = (prev["lead_gap_m"], w["lead_speed_mps"][:, :-1])
    v_wish, js = w["v_wish_mps"][:, None], w["junction_start_m"][:, None]
    ok = (w["valid"][:, :-1] & w["valid"][:, 1:]).ravel()
    observed = w["accel_mps2"][:, 1:].ravel()
    pred = np.stack(
        [
            applied_accel(
                p,
                m,
                prev["dist_m"],
                prev["speed_mps"],
                v_wish,
                js,
                prev["ego_passed"],
                lead,
                dt_s,
            ).ravel()
            for m in range(3)
        ],
        axis=1,
    )
    rows = np.where(ok[:, None], row_loglik(b, observed, pred), 0.0)
    return rows.reshape(len(w["v_wish_mps"]), -1, 3).sum(axis=1)


def wished_speed(history: CarHistory) -> float:
    """[m/s] the speed the car is taken to wish: the highest seen."""
    return max(history.max_speed_mps, float(history.speed_mps.max()))


def history_window(h: CarHistory) -> dict:
    """`window_loglik`'s input for one history."""
    names = ("dist_m", "speed_mps", "accel_mps2", "ego_passed", "lead_gap_m", "lead_speed_mps")
    w = {k: getattr(h, k)[None, :] for k in names}
    w["valid"] = np.ones((1, len(h)), dtype=bool)
    w["v_wish_mps"] = np.array([wished_speed(h)])
    w["junction_start_m"] = np.array([h.junction_start_m])
    return w


class IntentionPredictor:
    """Belief over the three intentions and each one's rolled-out motion (module docstring)."""

    name = "intention"

    def __init__(
        self,
        motion: MotionParams,
        belief: BeliefParams,
        calibration: Calibration | None = None,
        delta: float = 0.05,
    ):
        self.motion, self.belief_params = motion, belief
        self.calibration, self.delta = calibration, delta

    def belief(self, history: CarHistory) -> np.ndarray:
        """(3,) P(take way), P(give way), P(cautious) given the history."""
        loglik = window_loglik(
            self.motion, self.belief_params, history_window(history), history.dt_s
        )
        return posterior(self.belief_params, loglik)[0]

    def predict(
        self, history: CarHistory, horizon_steps: int, dt_s: float, ego_pass_s=None
    ) -> ZonePrediction:
        return self.predict_many([history], horizon_steps, dt_s, [ego_pass_s])[0]

    def predict_many(
        self, histories, horizon_steps: int, dt_s: float, ego_pass_s=None
    ) -> list[ZonePrediction]:
        """`predict` for several cars in one rollout (an MPC step's slots: faster than one
        call per car); `ego_pass_s`: None or one value (or None) per history."""
        check_horizon(horizon_steps, dt_s)
        for h in histories:
            if not isinstance(h, CarHistory):
                raise ConfigError(f"predict takes a CarHistory, got {type(h).__name__}")
        passes = [None] * len(histories) if ego_pass_s is None else list(ego_pass_s)
        rows = [_rollout_inputs(h, t) for h, t in zip(histories, passes, strict=True)]
        cols = [np.repeat(np.array(c, dtype=float), 3) for c in zip(*rows, strict=True)]
        d, v, v_wish, js, pass_s, gap, lead_v = cols
        modes = np.tile(np.arange(3), len(histories))
        dist = rollout(
            self.motion, modes, d, v, v_wish, js, pass_s, (gap, lead_v), horizon_steps, dt_s
        )
        beliefs = self.beliefs(histories)
        out = []
        for i, h in enumerate(histories):
            out.append(self._prediction(h, dist[3 * i : 3 * i + 3], dt_s, beliefs[i]))
        return out

    def beliefs(self, histories) -> np.ndarray:
        """(histories, 3) `belief` of each, in one likelihood pass (the shorter windows padded
        in front and masked out, as the offline batch does: batch.intention_beliefs)."""
        if len(histories) <= 1:
            return np.array([self.belief(h) for h in histories]).reshape(-1, 3)
        width = max(len(h) for h in histories)
        ws = [history_window(h) for h in histories]
        w = {}
        for k in ws[0]:
            if k in ("v_wish_mps", "junction_start_m"):
                w[k] = np.concatenate([x[k] for x in ws])
            else:
                fill = False if k == "valid" else None  # the padding is not seen
                w[k] = np.concatenate([_pad_front(x[k], width, fill) for x in ws])
        loglik = window_loglik(self.motion, self.belief_params, w, histories[0].dt_s)
        return posterior(self.belief_params, loglik)

    def _prediction(
        self, history: CarHistory, dist: np.ndarray, dt_s: float, probs: np.ndarray
    ) -> ZonePrediction:
        entry, exit_ = zone_times(dist, dt_s, history.zone_enter_m, history.zone_clear_m)
        modes = []
        for m, name in enumerate(INTENTIONS):
            lower, upper = entry[m], exit_[m]
            if self.calibration is not None:
                lower, upper = self.calibration.window(name, entry[m], exit_[m], self.delta)
            modes.append(
                Mode(name, float(probs[m]), dist[m], float(entry[m]), float(exit_[m]), lower, upper)
            )
        return ZonePrediction(tuple(modes))


def _pad_front(a: np.ndarray, width: int, fill=None) -> np.ndarray:
    """(1, W) -> (1, width): `fill` (None: the first sample repeated) in front."""
    n = width - a.shape[1]
    if n == 0:
        return a
    pad = np.repeat(a[:, :1], n, axis=1) if fill is None else np.full((1, n), fill, a.dtype)
    return np.concatenate([pad, a], axis=1)


def _rollout_inputs(h: CarHistory, ego_pass_s) -> tuple:
    """(d, v, v_wish, junction start, ego pass time, lead gap, lead speed) of one history."""
    if ego_pass_s is None:
        ego_pass_s = float(
            ego_pass_time(h.ego_passed[-1], h.ego_to_pass_m[-1], h.ego_speed_mps[-1])
        )
    d, v = h.now
    return (d, v, wished_speed(h), h.junction_start_m, ego_pass_s, h.lead_gap_m[-1],
            h.lead_speed_mps[-1])  # fmt: skip
