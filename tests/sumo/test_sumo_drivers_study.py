"""`analyze sumo-drivers` for real on one committed checkpoint: its evaluations are SUMO's
drivers' episodes of the safety study's spawns, the table pairs them with the scripted ones,
and a second call runs nothing."""

import io
import shutil
from pathlib import Path

import pandas as pd
import pytest

from rlmpc_sumo.analysis import sumo_drivers
from rlmpc_sumo.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
SAFETY = REPO / "results" / "safety"


def _copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    (shutil.copytree if src.is_dir() else shutil.copy)(src, dst)


@pytest.fixture
def folders(tmp_path, v3_single_run):
    """A reproduction with one MPC run (protocol v3's mpc_single_s1) and its safety study."""
    results, safety = v3_single_run, tmp_path / "safety"
    _copy(SAFETY / "test/in_distribution/mpc_single_s1_mask",
          safety / "test/in_distribution/mpc_single_s1_mask")  # fmt: skip
    for rule in ("take_way", "random"):
        _copy(SAFETY / f"rules/mpc_single_{rule}", safety / f"rules/mpc_single_{rule}")
    return results, safety


def test_the_study_pairs_sumos_drivers_with_the_scripted_cars_and_resumes(folders, tmp_path):
    results, safety = folders
    out = tmp_path / "study"
    text, files = sumo_drivers.study(results, safety, out, episodes=3, show_progress=False)
    table = pd.read_csv(io.StringIO(files["sumo_drivers.csv"]))
    assert len(table) == 2 * 3  # 2 sets x (the MPC agent, 2 rules)
    mpc = out / "test" / "sumo_drivers" / "mpc_single_s1_mask" / "episodes.csv"
    ep = pd.read_csv(mpc)
    assert len(ep) == 3 and set(ep["intentions"].str.split(";").explode()) == {"sumo"}
    scripted = pd.read_csv(safety / "test/in_distribution/mpc_single_s1_mask/episodes.csv")
    assert ep["n_cars"].tolist() == scripted["n_cars"].head(3).tolist()  # the same spawns
    row = table[(table.agent == "MPC + mask") & (table.test_set == "sumo_drivers")].iloc[0]
    change = (ep.outcome == "success").mean() - (scripted.outcome.head(3) == "success").mean()
    assert row.success_vs_scripted == pytest.approx(change, abs=1e-5)
    assert 0 <= row.success_lo <= row.success_rate <= row.success_hi <= 1
    assert "## sumo_impatient" in text and "| single | MPC + mask | 1 |" in text
    stamp = mpc.stat().st_mtime_ns
    sumo_drivers.study(results, safety, out, episodes=3, show_progress=False)
    assert mpc.stat().st_mtime_ns == stamp  # kept, not run again


def test_a_folder_that_is_no_safety_study_is_refused(folders, tmp_path):
    results, _ = folders
    with pytest.raises(ConfigError, match="not a safety study folder"):
        sumo_drivers.study(results, tmp_path / "nothing", tmp_path / "out", episodes=1)
