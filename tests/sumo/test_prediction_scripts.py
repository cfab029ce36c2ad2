"""The prediction layer's scripts on real SUMO episodes: the closed-loop study (its rows, the
infeasible-start column, the table), the fit script (a fit the package loads, with its record),
the env benchmark (a row per prediction and policy), and the constant-velocity digest (its
episodes those of the committed record)."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

from rlmpc_sumo.env.start_check import unstoppable_start
from rlmpc_sumo.prediction.fit_file import load_fit
from rlmpc_sumo.prediction.intention import IntentionPredictor

ROOT = Path(__file__).resolve().parents[2]
STUDIES = ROOT / "scripts" / "studies"


def _script(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_closed_loop_study_rows_infeasible_starts_and_table(tmp_path):
    study = _script(STUDIES / "prediction_closed_loop.py")

    out = tmp_path / "v3"
    study.main(["--scenario", "single", "--episodes", "4", "--env", "protocol_v3",
                "--variants", "constant_velocity,intention", "--out", str(out)])  # fmt: skip
    rows = pd.read_csv(out.with_suffix(".csv"))
    assert list(rows["variant"]) == ["constant_velocity"] * 4 + ["intention"] * 4
    assert set(rows["outcome"]) <= {"success", "collision", "timeout"}
    assert (rows["decisions"] > 1).all() and (rows["infeasible_all"] >= 0).all()
    # the start is the episode's, not the prediction's; and it is start_check's flag
    by = rows.pivot(index="episode", columns="variant", values="ego_start_infeasible")
    assert (by["constant_velocity"] == by["intention"]).all()
    env = study.IntersectionEnv(study.replace(study.ENVS["protocol_v3"](), scenario="single"))
    try:
        flags = []
        for k in range(4):
            env.reset(seed=study.episode_seed(9, k))
            flags.append(unstoppable_start(env)[0])
    finally:
        env.close()
    assert list(by["constant_velocity"]) == flags
    table = out.with_suffix(".md").read_text()
    assert table.count("\n| constant_velocity | ") == 1 and "| 1.00x |" in table
    assert "of them from an infeasible ego start" in table


def test_fit_script_writes_a_fit_the_package_loads(tmp_path):
    out = tmp_path / "fit.json"
    cmd = [sys.executable, str(STUDIES / "fit_prediction.py"), "--episodes", "3",
           "--cal-episodes", "3", "--scenarios", "single", "--out", str(out)]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    fit = load_fit(out)
    made = json.loads(out.read_text())["made"]
    assert made["fit"]["seed"] == 100 and made["calibration"]["seed"] == 200
    assert made["fit"]["one_step_rows"] > 1000 and made["calibration"]["samples"] > 100
    assert 3.0 < fit.motion.a_max_mps2 <= 5.5  # the simulated cars' comfortable bounds
    assert abs(sum(fit.belief.prior) - 1.0) < 1e-5
    modes = fit.calibration["intention"].modes
    assert set(modes) == {"take_way", "give_way", "cautious"}
    assert all(m.n > 0 for m in modes.values())
    IntentionPredictor(fit.motion, fit.belief)  # the predictor takes it


def test_env_benchmark_prints_a_row_per_prediction_and_policy():
    cmd = [sys.executable, "bench_env_prediction.py", "--episodes", "1", "--scenario", "single",
           "--policies", "random"]  # fmt: skip
    res = subprocess.run(cmd, check=True, capture_output=True, text=True,
                         cwd=ROOT / "scripts" / "bench")  # fmt: skip
    rows = [line.split() for line in res.stdout.splitlines() if " random " in line]
    assert [r[0] for r in rows] == ["constant_velocity", "intention", "intention_calibrated"]
    assert all(float(r[2].replace(",", "")) > 0 for r in rows)
    assert rows[0][-1] == "1.00x"


def test_constant_velocity_digest_replays_the_committed_episodes():
    episodes = 1  # of the record's 4 per configuration
    folder = ROOT / "results" / "prediction_closed_loop"
    res = subprocess.run([sys.executable, str(folder / "cv_digest.py"), str(ROOT), str(episodes)],
                         check=True, capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    now = json.loads(res.stdout)
    committed = json.loads((folder / "cv_digest_after.json").read_text())
    assert set(now) == set(committed)
    for key, record in now.items():
        assert record["episodes"] == committed[key]["episodes"][:episodes], key
