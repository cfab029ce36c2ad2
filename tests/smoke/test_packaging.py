"""A normal (non-editable) install finds its scenarios: build the wheel, install it into a fresh
virtualenv outside the repository and simulate from there."""

import subprocess
import sys
import sysconfig
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[2]


def test_wheel_install_outside_the_repo_finds_the_scenarios(tmp_path):
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        pip + ["wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(REPO)],
        check=True,
    )
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # the dependencies come from this environment (a plain path entry: its .pth files, and so
    # the editable install of the checkout, are not processed)
    (Path(site) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    wheel = next(wheels.glob("rlmpc_sumo-*.whl"))
    subprocess.run(pip + ["--python", str(py), "install", "--no-deps", str(wheel)], check=True)

    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run(
        [py, "-c", "import rlmpc_sumo; print(rlmpc_sumo.__file__)"],
        cwd=work,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert where.startswith(site)  # the installed copy, not the checkout
    cli = venv / "bin" / "rlmpc-sumo"
    args = ["simulate", "--scenario", "single", "--episodes", "2", "--out", "sim"]
    subprocess.run([cli, *args], cwd=work, check=True, capture_output=True)
    episodes = pd.read_csv(work / "sim" / "episodes.csv")
    assert len(episodes) == 2 and set(episodes.scenario) == {"single"}
