"""The fit file: the intention predictor's law and belief, both predictors' calibrations, how
they were made (fit.py writes it; `load_fit` reads it, without pandas or scipy)."""

import json
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction.calibration import Calibration
from rlmpc_sumo.prediction.intention import BeliefParams, MotionParams

DEFAULT_FIT = "default_fit.json"


@dataclass(frozen=True)
class Fit:
    """What the JSON holds: the law, the belief, the calibrations, how it was made."""

    motion: MotionParams
    belief: BeliefParams
    calibration: dict  # predictor name -> Calibration
    made: dict  # provenance: command, data, counts


def fit_to_dict(fit: Fit) -> dict:
    return {
        "made": fit.made,
        "motion": fit.motion.to_dict(),
        "belief": fit.belief.to_dict(),
        "calibration": {k: c.to_dict() for k, c in fit.calibration.items()},
    }


def write_fit(path: Path, fit: Fit) -> None:
    Path(path).write_text(json.dumps(fit_to_dict(fit), indent=1) + "\n")


def load_fit(path: str | Path | None = None) -> Fit:
    """The fit in `path`, or the packaged default; a clear ConfigError for a bad file."""
    if path is None:
        text = resources.files("rlmpc_sumo.prediction").joinpath("data", DEFAULT_FIT).read_text()
        where = f"the packaged {DEFAULT_FIT}"
    else:
        if not Path(path).is_file():
            raise ConfigError(
                f"prediction fit file {path} not found: give a JSON that fit.py wrote"
            )
        text, where = Path(path).read_text(), str(path)
    try:
        d = json.loads(text)
        motion = MotionParams(**d["motion"])
        b = d["belief"]
        belief = BeliefParams(
            tuple(b["prior"]), tuple(b["scale_mps2"]), float(b["temperature"]),
            float(b["outlier_share"]),
        )  # fmt: skip
        cal = {k: Calibration.from_dict(c) for k, c in d["calibration"].items()}
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        known = ", ".join(f.name for f in fields(Fit))
        raise ConfigError(f"{where} is not a prediction fit ({known}): {exc}") from None
    return Fit(motion, belief, cal, d.get("made", {}))
