"""Predict once per decision, read at every control step of it.

An intention prediction costs milliseconds (the belief over the history window and a rollout
per mode), an MPC step a fraction of one; so the env predicts the slot cars once per decision,
over the MPC horizon plus the decision's remaining control steps, and each control step reads
the same rollouts `age` steps on: the modes' distances from step `age`, their zone entry and
exit times from then (`zone_times` of the shifted distances: what a fresh prediction from the
predicted state would give) and the windows padded from those times as the calibration pads a
fresh one. The belief stays as it was at the decision. Between decisions the MPC therefore
believes the car moves as each mode's rollout said at the decision, with the decision's
probabilities: it does not see what the car did meanwhile (as constant velocity does, which
re-reads the car's distance and speed every step).
"""

import functools
import math
from dataclasses import dataclass

import numpy as np

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction.base import Mode, ZonePrediction
from rlmpc_sumo.prediction.calibration import padded


@dataclass(frozen=True)
class DecisionPrediction:
    """Every mode of the cars predicted at a decision, one row a mode (cars in order)."""

    dt_s: float  # [s] control step
    horizon_steps: int  # N: the steps a prediction read at any age covers (k = 0..N)
    car_of_row: np.ndarray  # (rows,) which car (index into the predicted list) a row is
    names: tuple[str, ...]  # (rows,) mode names
    probability: np.ndarray  # (rows,) the belief at the decision
    dist_m: np.ndarray  # (rows, N + ages) predicted distance to the crossing point
    enter_m: np.ndarray  # (rows,) zone: in it from dist <= enter_m ...
    clear_m: np.ndarray  # (rows,) ... until dist < -clear_m
    padding: np.ndarray | None  # (rows,) calibrated padding q per row; None: raw windows
    horizon_s: float = math.inf  # [s] the calibration's horizon (windows clipped to it)
    scale_offset_s: float = 0.5  # [s] the calibration's s0
    n_cars: int = 0

    def _zone_times(self, age: int):
        """`zone_times` of the distances from step `age` on (N + 1 steps), from the steps of
        the whole rollout: a car never reverses, so its steps in the zone are contiguous (the
        same numbers, tested; one pass at the decision instead of one per control step)."""
        k_in, k_out = self._zone_steps
        n = self.horizon_steps
        now_in = (k_in >= 0) & (k_in <= age) & ((k_out < 0) | (k_out > age))
        enters = (k_in > age) & (k_in - age <= n)
        e = np.where(now_in, 0, k_in - age)
        entry = np.where(now_in | enters, e * self.dt_s, math.inf)
        leaves = (now_in | enters) & (k_out >= 0) & (k_out - age <= n)
        exit_ = np.where(leaves, (k_out - age) * self.dt_s, math.inf)
        return entry, exit_

    @functools.cached_property
    def _zone_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows,) first step in the zone and first step out after it over the whole rollout
        (-1: none)."""
        d = self.dist_m
        inside = (d >= -self.clear_m[:, None]) & (d <= self.enter_m[:, None])
        k_in = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
        after = (d < -self.clear_m[:, None]) & (
            np.arange(d.shape[1]) >= np.maximum(k_in, 0)[:, None]
        )
        k_out = np.where(after.any(axis=1) & (k_in >= 0), after.argmax(axis=1), -1)
        return k_in, k_out

    @property
    def ages(self) -> int:
        """How many control steps the prediction can be read at (age 0 .. ages - 1)."""
        return self.dist_m.shape[1] - self.horizon_steps

    def at(self, age: int) -> list[ZonePrediction]:
        """The cars' predictions `age` control steps after the decision (k = 0..N from then)."""
        if not 0 <= age < self.ages:
            raise ConfigError(f"prediction read at age {age}; it was made for 0..{self.ages - 1}")
        d = self.dist_m[:, age : age + self.horizon_steps + 1]
        entry, exit_ = self._zone_times(age)
        lower, upper = entry, exit_
        if self.padding is not None:
            lower, upper = padded(entry, exit_, self.padding, self.horizon_s, self.scale_offset_s)
        # past its zone (never calibrated there), or not in it within the horizon: nothing. The
        # calibration would pad the latter to [H - q (s0 + H), inf): "it may come after all",
        # learnt from egos that went on; a give-way car waiting for an ego whose plan waits for
        # it then holds both for ever (docs/design.md "Prediction", "The MPC's bounds")
        gone = (d[:, 0] < -self.clear_m) | ~np.isfinite(entry)
        lower = np.where(gone, math.inf, lower)
        upper = np.where(gone, math.inf, upper)
        modes: list[list[Mode]] = [[] for _ in range(self.n_cars)]
        for r, car in enumerate(self.car_of_row):
            modes[car].append(
                Mode(self.names[r], float(self.probability[r]), d[r], float(entry[r]),
                     float(exit_[r]), float(lower[r]), float(upper[r]))
            )  # fmt: skip
        return [ZonePrediction(tuple(m)) for m in modes]


def predict_decision(
    predictor, histories, horizon_steps: int, ages: int, dt_s: float, ego_pass_s=None
):
    """The `DecisionPrediction` of `histories` (CarHistory each) for reading at ages
    0..ages - 1 over a horizon of `horizon_steps`; `ego_pass_s`: per history, when the ego
    will have passed that car's crossing [s] (e.g. from the MPC's plan), or None: the ego at
    constant speed (the predictors' assumption without a plan)."""
    if ages < 1:
        raise ConfigError(f"a decision prediction needs >= 1 age, got {ages}")
    steps = horizon_steps + ages - 1
    if hasattr(predictor, "predict_many"):
        preds = predictor.predict_many(histories, steps, dt_s, ego_pass_s) if histories else []
    else:
        passes = ego_pass_s or [None] * len(histories)
        preds = [
            predictor.predict(h, steps, dt_s, t) for h, t in zip(histories, passes, strict=True)
        ]
    rows = [
        (i, m, h) for i, (p, h) in enumerate(zip(preds, histories, strict=True)) for m in p.modes
    ]
    cal = getattr(predictor, "calibration", None)
    n1 = steps + 1
    return DecisionPrediction(
        dt_s,
        horizon_steps,
        np.array([i for i, _, _ in rows], dtype=int),
        tuple(m.name for _, m, _ in rows),
        np.array([m.probability for _, m, _ in rows]),
        np.array([m.dist_m for _, m, _ in rows]).reshape(len(rows), n1),
        np.array([h.zone_enter_m for _, _, h in rows]),
        np.array([h.zone_clear_m for _, _, h in rows]),
        None
        if cal is None
        else np.array([cal.padding(m.name, predictor.delta) for _, m, _ in rows]),
        math.inf if cal is None else cal.horizon_s,
        0.5 if cal is None else cal.scale_offset_s,
        len(histories),
    )
