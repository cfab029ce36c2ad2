"""The main job's table (`rlmpc-sumo analyze quickstart`) on hand-made main-job folders built
from the committed protocol-v3 records: its rates, and its check that the committed agent's
episodes re-ran exactly."""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from rlmpc_sumo.analysis import quickstart
from rlmpc_sumo.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results" / "protocol_v3"


def _main_job(folder: Path, n: int) -> pd.DataFrame:
    """A main-job folder whose committed-agent evaluation is the committed record's first n
    episodes and whose brief agent is the take-way baseline's."""
    committed = pd.read_csv(RESULTS / quickstart.COMMITTED_EVALS[0] / "episodes.csv").head(n)
    for name, frame in (
        ("committed_eval", committed),
        ("brief_eval", pd.read_csv(RESULTS / quickstart.TAKE_WAY / "episodes.csv").head(n)),
        ("train", pd.DataFrame({"episode": range(7)})),
    ):
        (folder / name).mkdir(parents=True)
        frame.to_csv(folder / name / ("train_episodes.csv" if name == "train" else "episodes.csv"))
    return committed


def test_the_table_reports_each_agent_on_the_same_episodes_and_the_exact_rerun(tmp_path):
    committed = _main_job(tmp_path, 20)
    text, reproduced = quickstart.analyse(tmp_path, RESULTS)
    assert reproduced and "re-ran 20 of its 20 episodes exactly" in text
    rows = {line.split(" | ")[0].strip("| "): line for line in text.splitlines() if "|" in line}
    success = (committed.outcome == "success").mean()
    assert (
        f"| {success:.3f} / "
        in rows["committed MPC agent + infeasible mask + least-violation fallback"]
    )
    assert (
        "| 0.990 / 0.007 / 0.003 |"
        in rows["committed MPC agent + infeasible mask + least-violation fallback"]
    )
    assert "| 7 episodes |" in rows["brief MPC agent, trained here"]  # no summary: no layer
    summary = '{"infeasible_mask": true, "infeasible_fallback": "least_violation"}'
    (tmp_path / "brief_eval" / "summary.json").write_text(summary)
    text, _ = quickstart.analyse(tmp_path, RESULTS)
    layer = "brief MPC agent, trained here + infeasible mask + least-violation fallback |"
    assert layer in text  # the layer its checkpoint is scored with (TrainConfig.safety)
    assert "0.820 / 0.180 / 0.000 |" in rows["always take way (MPC ego)"]  # all 300, committed
    assert "0.973" in rows["the paper's MPC agent (Table I)"]


def test_a_changed_decision_fails_the_check_and_the_command(tmp_path):
    committed = _main_job(tmp_path, 10)
    path = tmp_path / "committed_eval" / "episodes.csv"
    changed = committed.copy()
    changed.loc[3, "action_sequence"] += "T"  # one more decision than committed
    changed.to_csv(path)
    text, reproduced = quickstart.analyse(tmp_path, RESULTS)
    assert not reproduced and "re-ran 9 of its 10" in text and "MISMATCH" in text
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "rlmpc_sumo.cli",
            "analyze",
            "quickstart",
            "--run",
            str(tmp_path),
            "--results",
            str(RESULTS),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 1 and "MISMATCH" in run.stdout


def test_a_missing_main_job_is_one_clear_message(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        quickstart.analyse(tmp_path / "nope", RESULTS)
    (tmp_path / "brief_eval").mkdir()
    with pytest.raises(ConfigError, match="run the main job"):
        quickstart.analyse(tmp_path, RESULTS)


def test_decision_sequences_are_compared_as_text(tmp_path):
    """A record whose sequences are all digits ("1111": follow car 1) reads as a number; with an
    episode of no decision beside it (empty: NaN) the column is float and "1111" != "1111.0"."""
    row = {"n_cars": 1, "intentions": "give_way", "outcome": "success"}
    committed = pd.DataFrame([{"episode": 0, **row, "action_sequence": "1111"},
                              {"episode": 1, **row, "action_sequence": ""}])  # fmt: skip
    mine = committed.iloc[:1]
    for name, frame in (("committed", committed), ("mine", mine)):
        (tmp_path / name).mkdir()
        frame.to_csv(tmp_path / name / "episodes.csv", index=False)
    read = [quickstart._episodes(tmp_path / name) for name in ("mine", "committed")]
    assert quickstart.reproduced(*read) == 1


def test_the_table_says_when_the_brief_agent_ran_in_another_env(tmp_path):
    """The brief agent trains in the default env (feasible starts), the committed agent ran in
    protocol v3's: the same seed is not the same episode, and the table says so."""
    _main_job(tmp_path, 5)
    text, _ = quickstart.analyse(tmp_path, RESULTS)
    assert "different episode" not in text  # no config.json: the same (older) env for both
    (tmp_path / "brief_eval" / "config.json").write_text(
        '{"env": {"episode": {"feasible_start": true}}}'
    )
    text, _ = quickstart.analyse(tmp_path, RESULTS)
    assert "The brief agent ran in the default env (feasible starts), the committed" in text
    assert "in protocol v3's env, the env each was trained in" in text


V4 = ROOT / "results" / "protocol_v4"


def test_the_main_jobs_protocol_v4_agent_is_named_with_its_prediction_and_env(tmp_path):
    """The main job's committed agent (protocol v4: intention prediction, trained and scored
    with the mask in the default env): the row names its prediction and protocol, its rates on
    all 300 committed test episodes, and the brief agent (default env) shares its episodes."""
    committed = pd.read_csv(V4 / quickstart.COMMITTED_EVALS[1] / "episodes.csv").head(12)
    for name, frame in (("committed_eval", committed), ("brief_eval", committed)):
        (tmp_path / name).mkdir()
        frame.to_csv(tmp_path / name / "episodes.csv")
        (tmp_path / name / "config.json").write_text(
            '{"env": {"episode": {"feasible_start": true}}}'
        )
    (tmp_path / "train").mkdir()
    pd.DataFrame({"episode": range(3)}).to_csv(tmp_path / "train" / "train_episodes.csv")
    text, reproduced = quickstart.analyse(tmp_path, V4)
    assert reproduced and "re-ran 12 of its 12 episodes exactly" in text
    label = (
        "committed MPC agent (intention prediction) + infeasible mask + least-violation fallback"
    )
    row = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
    assert "| protocol v4, seed 1, 10,000 episodes |" in row
    assert row.endswith("| 1.000 / 0.000 / 0.000 |")  # 300 of 300 committed
    assert "different episode" not in text  # the same env: the same episodes


def test_a_results_folder_without_the_agents_evaluation_is_one_clear_message(tmp_path):
    with pytest.raises(ConfigError, match="no evaluation of the MPC agent"):
        quickstart.analyse(tmp_path, tmp_path)
