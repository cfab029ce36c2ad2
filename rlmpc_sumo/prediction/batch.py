"""The predictors over many samples at once (vectorised; the same arithmetic as `predict`)."""

import numpy as np

from rlmpc_sumo.prediction.base import zone_times
from rlmpc_sumo.prediction.constant_velocity import constant_velocity_dist
from rlmpc_sumo.prediction.dataset import Samples
from rlmpc_sumo.prediction.intention import (
    IntentionPredictor,
    ego_pass_time,
    posterior,
    rollout,
    window_loglik,
)


def loglik_input(s: Samples) -> dict:
    w = dict(s.windows)
    w["v_wish_mps"], w["junction_start_m"] = s.v_wish_mps, s.junction_start_m
    return w


def constant_velocity_times(s: Samples, n_steps: int):
    """([s], [s]) (samples,) zone entry and exit times at constant velocity."""
    d, v = s.now
    dist = constant_velocity_dist(d[:, None], v[:, None], n_steps, s.dt_s)
    return zone_times(dist, s.dt_s, s.zone_enter_m[:, None], s.zone_clear_m[:, None])


def intention_beliefs(pred: IntentionPredictor, s: Samples) -> np.ndarray:
    """(samples, 3) belief over take way, give way, cautious."""
    loglik = window_loglik(pred.motion, pred.belief_params, loglik_input(s), s.dt_s)
    return posterior(pred.belief_params, loglik)


def intention_times(pred: IntentionPredictor, s: Samples, n_steps: int, modes=(0, 1, 2)):
    """([s], [s]) (samples, modes) each mode's zone entry and exit times."""
    d, v = s.now
    w = s.windows
    pass_s = ego_pass_time(
        w["ego_passed"][:, -1], w["ego_to_pass_m"][:, -1], w["ego_speed_mps"][:, -1]
    )
    n, m = len(s), len(modes)
    rep = lambda a: np.repeat(a, m)  # noqa: E731  (sample-major, then mode)
    dist = rollout(
        pred.motion, np.tile(np.asarray(modes), n), rep(d), rep(v), rep(s.v_wish_mps),
        rep(s.junction_start_m), rep(pass_s),
        (rep(w["lead_gap_m"][:, -1]), rep(w["lead_speed_mps"][:, -1])), n_steps, s.dt_s,
    )  # fmt: skip
    entry, exit_ = zone_times(
        dist, s.dt_s, rep(s.zone_enter_m)[:, None], rep(s.zone_clear_m)[:, None]
    )
    return entry.reshape(n, m), exit_.reshape(n, m)
