"""The car-track recorder and `rlmpc-sumo analyze prediction` on a few episodes: the rows are
the simulation's cars, the truth is read off the tracks, the batch scoring is `predict`'s, the
command writes its files and says what is wrong with bad input in one line."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.prediction import PredictionConfig, make_predictor
from rlmpc_sumo.prediction.batch import constant_velocity_times, intention_beliefs, intention_times
from rlmpc_sumo.prediction.dataset import build_samples
from rlmpc_sumo.presets import chosen_env
from rlmpc_sumo.rollout.car_tracks import record_tracks

EPISODES, SEED = 3, 5
N = 100


@pytest.fixture(scope="module")
def tracks() -> pd.DataFrame:
    return record_tracks(replace(chosen_env(), scenario="single"), EPISODES, SEED)


def test_tracks_are_the_cars_of_the_episodes(tracks):
    assert set(tracks["episode"]) == set(range(EPISODES))
    assert set(tracks["intention"]) <= {"take_way", "give_way", "cautious"}
    for _, car in tracks.groupby(["episode", "car"]):
        dt = np.diff(car["time_s"].to_numpy())
        speed = car["speed_mps"].to_numpy()
        # the recorded acceleration is the speed change over the step that ended at the row
        assert np.allclose(np.diff(speed) / dt, car["accel_mps2"].to_numpy()[1:], atol=1e-6)
        assert np.allclose(-np.diff(car["dist_m"].to_numpy()), speed[1:] * dt, atol=1e-6)
        entry = car["entry_s"].iloc[0]
        if np.isfinite(entry):
            at = car[car["time_s"] == entry]["dist_m"].iloc[0]
            before = car[car["time_s"] < entry]["dist_m"]
            assert at <= car["zone_enter_m"].iloc[0] < before.min()
    passed = tracks["ego_passed"].to_numpy()
    assert np.array_equal(passed, tracks["ego_to_pass_m"].to_numpy() < 0)


def test_batch_scoring_is_what_predict_gives(tracks):
    s = build_samples(tracks)
    pred = make_predictor(PredictionConfig(model="intention"))
    belief = intention_beliefs(pred, s)
    entry, exit_ = intention_times(pred, s, N)
    cv_entry, _ = constant_velocity_times(s, N)
    cv = make_predictor(PredictionConfig())
    for i in np.linspace(0, len(s) - 1, 25).astype(int):
        h = s.history(i)
        one = pred.predict(h, N, s.dt_s)
        assert np.allclose([m.probability for m in one.modes], belief[i], atol=1e-12)
        assert [m.entry_s for m in one.modes] == list(entry[i])
        assert [m.exit_s for m in one.modes] == list(exit_[i])
        assert cv.predict(h, N, s.dt_s).modes[0].entry_s == cv_entry[i]


def test_analyze_prediction_writes_its_tables_and_figure(tmp_path, rlmpc_main):
    out = tmp_path / "pred"
    run = rlmpc_main("analyze", "prediction", "--episodes", 4, "--seed", SEED, "--out", out)
    assert run.returncode == 0, run.stderr
    assert "coverage of the windows" in run.stdout and "belief" in run.stdout
    files = ("errors.csv", "coverage.csv", "belief.csv", "belief_distance.csv", "reliability.csv")
    for name in (*files, "prediction.png"):
        assert (out / name).stat().st_size > 0
    coverage = pd.read_csv(out / "coverage.csv")
    assert {"constant_velocity", "intention_true_mode", "intention_bound_modes"} <= set(
        coverage["predictor"]
    )
    assert coverage["coverage"].between(0, 1).all()
    belief = pd.read_csv(out / "belief.csv")
    assert belief.loc[belief["intention"] == "all", "n"].iloc[0] > 0


@pytest.mark.parametrize(
    "args, message",
    [(("--delta", "1.5"), "delta must be in (0, 1)"),
     (("--scenario", "nowhere"), "nowhere"),
     (("--fit", "missing.json"), "not found")],
)  # fmt: skip
def test_analyze_prediction_bad_input_is_one_line(args, message, rlmpc_main, tmp_path):
    run = rlmpc_main("analyze", "prediction", "--episodes", 1, *args, cwd=tmp_path)
    assert run.returncode == 2
    assert message in run.stderr and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr
