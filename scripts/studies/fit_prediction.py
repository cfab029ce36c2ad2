"""Fit the intention predictor and calibrate both predictors: the packaged default_fit.json.

Records the background cars' tracks (rlmpc_sumo/rollout/car_tracks.py: the default env, the
MPC ego under a random allowed action per decision) on training seeds for the fit and on other
seeds for the calibration, then fits (rlmpc_sumo/prediction/fit.py) and writes the JSON:

    python scripts/studies/fit_prediction.py --episodes 150 --cal-episodes 150 \
        --out rlmpc_sumo/prediction/data/default_fit.json

Seeds: fit 100, calibration 200 (evaluation: the validation set 2019 and the test set 7 are
left alone, `rlmpc-sumo analyze prediction --seed 7`).
"""

import argparse
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

from rlmpc_sumo.prediction.dataset import build_samples
from rlmpc_sumo.prediction.fit import (
    Fit,
    accel_rows,
    calibrate_both,
    fit_belief,
    fit_motion,
    write_fit,
)
from rlmpc_sumo.prediction.intention import IntentionPredictor
from rlmpc_sumo.presets import chosen_env
from rlmpc_sumo.rollout.car_tracks import record_tracks

SCENARIOS = ("single", "double", "sumo_scenarios/examples/tjunction_left.toml")
EPISODE_STRIDE = 1_000_000  # episode numbers of scenario k start at k * this (unique keys)


def tracks_of(scenarios, episodes: int, seed: int) -> pd.DataFrame:
    frames = []
    for k, scenario in enumerate(scenarios):
        df = record_tracks(replace(chosen_env(), scenario=scenario), episodes, seed)
        df["episode"] += k * EPISODE_STRIDE
        frames.append(df)
        print(f"  {scenario}: {len(df)} rows", file=sys.stderr, flush=True)
    return pd.concat(frames, ignore_index=True)


def revision() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=150, help="fit episodes per scenario")
    ap.add_argument("--cal-episodes", type=int, default=150, help="calibration episodes each")
    ap.add_argument("--seed", type=int, default=100, help="fit seed set")
    ap.add_argument("--cal-seed", type=int, default=200, help="calibration seed set")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--scale-offset-s", type=float, default=0.5, help="s0 of the scores")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    t0 = time.time()
    print("recording the fit episodes", file=sys.stderr)
    train_tracks = tracks_of(args.scenarios, args.episodes, args.seed)
    train = build_samples(train_tracks)
    rows = accel_rows(train_tracks)
    motion = fit_motion(rows, train.dt_s)
    belief = fit_belief(motion, rows, train)
    print("recording the calibration episodes", file=sys.stderr)
    cal = build_samples(tracks_of(args.scenarios, args.cal_episodes, args.cal_seed))
    horizon = chosen_env().mpc.horizon
    calibration = calibrate_both(
        IntentionPredictor(motion, belief), cal, horizon, args.scale_offset_s
    )
    made = {
        "by": "python scripts/studies/fit_prediction.py " + " ".join(sys.argv[1:]),
        "revision": revision(),
        "env": "the default preset (chosen_env), MPC ego, a random allowed action per decision",
        "scenarios": list(args.scenarios),
        "fit": {"seed": args.seed, "episodes_per_scenario": args.episodes,
                "one_step_rows": len(rows), "samples": len(train)},
        "calibration": {"seed": args.cal_seed, "episodes_per_scenario": args.cal_episodes,
                        "samples": len(cal), "horizon_steps": horizon},
        "wall_s": round(time.time() - t0, 1),
    }  # fmt: skip
    write_fit(args.out, Fit(motion, belief, calibration, made))
    print(f"wrote {args.out} in {time.time() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
