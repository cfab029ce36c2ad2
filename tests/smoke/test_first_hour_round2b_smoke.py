"""A new user's first hour, round two (issue 50, items 4-6), as typed: `train` ends with its
last evaluation's rates, and says up front when its evaluations outnumber its training
episodes by far; `evaluate` of a checkpoint `train` called untrained says so; `--resume` with
fewer --episodes than the run has is refused before anything is rewritten, and with as many
says the run is complete. One tiny run (2 SM episodes, 1 worker) serves all of them."""

import re
from pathlib import Path

import pandas as pd
import pytest

pytestmark = pytest.mark.xdist_group("first_hour_round2b")
TRAIN = ["train", "--controller", "sm", "--workers", "1", "--episodes", "2"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, rlmpc_main):
    """(folder, the train command's CompletedProcess): 2 training episodes, 2 greedy evaluation
    episodes and the six fixed actions on them once (12 episodes)."""
    here = tmp_path_factory.mktemp("tiny")
    r = rlmpc_main(*TRAIN, "--eval-episodes", "2", "--out", "r", cwd=here)
    assert r.returncode == 0, r.stderr[-2000:]
    return here, r


def _files(folder: Path) -> dict:
    """Every file of a run folder -> (its bytes, its modification time)."""
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


def test_train_ends_with_the_last_evaluations_rates(tiny):
    here, r = tiny
    last = pd.read_csv(here / "r" / "evals.csv").iloc[-1]
    *_, result, files = r.stdout.strip().splitlines()
    found = re.search(
        r"last evaluation, after 2 training episodes \(2 greedy episodes\): success rate "
        r"([\d.]+) \[([\d.]+), ([\d.]+)\], collision rate ([\d.]+), timeout rate ([\d.]+)",
        result,
    )
    assert found, result
    numbers = [float(x) for x in found.groups()]
    columns = ["success_rate", "success_rate_lo", "success_rate_hi"]
    expected = [last[c] for c in [*columns, "collision_rate", "timeout_rate"]]
    assert numbers == pytest.approx(expected, abs=5e-4)
    assert "untrained" in result  # 2 episodes never reach learning_starts
    assert files.startswith("wrote r: ") and "checkpoints/ best.pt, final.pt, latest.pt" in files


def test_train_says_when_its_evaluations_outnumber_its_training_by_far(tiny):
    _, r = tiny
    err = r.stderr.replace("\r", "\n")
    before = err.partition("training:")[0]  # up front, before the bar
    assert (
        "note: 2 training episodes come with 14 evaluation episodes (7x as many): 1 evaluation "
        "x 2 greedy episodes + 6 fixed actions x 2 episodes once" in before
    )
    assert "--eval-episodes" in before and '--eval-fixed-actions ""' in before


def test_evaluate_warns_of_a_checkpoint_train_called_untrained(tiny, rlmpc_main):
    here, _ = tiny
    args = ["--episodes", "1", "--workers", "1", "--out", "e"]
    r = rlmpc_main("evaluate", "--checkpoint", "r/checkpoints/final.pt", *args, cwd=here)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (
        "note: r/checkpoints/final.pt holds an untrained network: its run made no learner "
        "update in its 2 training episodes" in r.stderr
    )


def test_resume_with_fewer_episodes_than_done_is_refused_and_rewrites_nothing(tiny, rlmpc_main):
    here, _ = tiny
    before = _files(here / "r")
    r = rlmpc_main(*TRAIN[:-1], "1", "--eval-episodes", "2", "--resume", "--out", "r", cwd=here)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "error: r already has 2 training episodes; --episodes is the total" in r.stderr
    assert "Traceback" not in r.stderr and _files(here / "r") == before


def test_resume_with_as_many_episodes_as_done_says_complete_and_rewrites_nothing(tiny, rlmpc_main):
    here, _ = tiny
    before = _files(here / "r")
    r = rlmpc_main(*TRAIN, "--eval-episodes", "2", "--resume", "--out", "r", cwd=here)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "note: r is complete: its 2 training episodes and their evaluation are done" in r.stderr
    assert "training:" not in r.stderr  # no bar: nothing ran
    assert _files(here / "r") == before
    assert "last evaluation, after 2 training episodes" in r.stdout
