"""Prediction of the crossing cars' zone occupancy (below control/: it imports neither control/
nor env/, sim/ or agent/). `make_predictor(PredictionConfig)` gives the configured predictor;
history.py the input, base.py the interface, constant_velocity.py and intention.py the
predictors, calibration.py the conformal windows, fit.py / dataset.py / batch.py the offline
fitting (docs/design.md "Prediction")."""

from rlmpc_sumo.prediction.base import PredictionConfig, Predictor


def make_predictor(cfg: PredictionConfig, fit=None) -> Predictor:
    """The predictor `cfg.model` names; calibrated windows from the fit when `cfg.calibrated`
    (constant velocity without calibration reads no file: today's prediction)."""
    from rlmpc_sumo.prediction.constant_velocity import NAME, ConstantVelocityPredictor

    if cfg.model == NAME and not cfg.calibrated:
        return ConstantVelocityPredictor()
    from rlmpc_sumo.prediction.fit_file import load_fit
    from rlmpc_sumo.prediction.intention import IntentionPredictor

    fit = fit or load_fit(cfg.fit_file)
    if cfg.model == NAME:
        return ConstantVelocityPredictor(fit.calibration[NAME], cfg.delta)
    cal = fit.calibration["intention"] if cfg.calibrated else None
    return IntentionPredictor(fit.motion, fit.belief, cal, cfg.delta)
