"""Shared fixtures, and the tiers. libsumo holds one simulation per process: every fixture closes
its session.

The tests are in three folders, each a marker of the same name (set here, by folder), so that
`pytest -m unit` runs the fast tier alone:
- tests/unit/: no SUMO process and no training run (the MPC, braking, constraints, configs,
  networks, the replay buffer, analyses on hand-made or committed CSVs, run records);
- tests/sumo/: a SUMO simulation, no training run (co-simulation, traffic, scenarios, the env,
  controllers in the loop, simulate, replay, studies on real episodes);
- tests/smoke/: end to end (training runs, evaluate, reproduce, sweep, the command line, faults,
  packaging, the SB3 ecosystem, the scripts that train).
A test file outside these folders is marked smoke. `slow` (long versions of smoke tests) stays
deselected by pyproject's addopts in every tier; `pytest -m slow` runs those.

The tests of an optional extra (sb3, ray, tensorboard) import it with `require_extra`: they
skip where it is not installed, and fail under CI=true (.ci/run), where a green suite must
mean they ran.
"""

import contextlib
import importlib
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.sim.cosim import CoSimulation

TESTS = Path(__file__).resolve().parent
TIERS = ("unit", "sumo", "smoke")
# tests/mpc_reference.py is imported as `mpc_reference` by the tiers' tests (and by
# scripts/make_mpc_fixture.py, which puts tests/ on sys.path itself)
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))


def require_extra(module: str, extra: str | None = None):
    """`pytest.importorskip(module)`, except under CI=true, where a missing extra fails the
    test instead of skipping it (scripts/test.sh installs every extra). `extra`: the
    pyproject extra that provides the module (default: its top-level package)."""
    if os.environ.get("CI") != "true":
        return pytest.importorskip(module)
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        error = exc  # failed below, outside the handler: one message, no chained traceback
    name = extra or module.split(".")[0]
    pytest.fail(
        f"CI=true and {module!r} does not import ({error}): install the [{name}] extra "
        "(scripts/test.sh installs them all); outside CI the test would skip",
        pytrace=False,
    )


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        path = Path(item.path).resolve()
        folder = path.relative_to(TESTS).parts[0] if path.is_relative_to(TESTS) else ""
        item.add_marker(folder if folder in TIERS else "smoke")


@pytest.fixture(scope="session")
def rlmpc_main():
    """`rlmpc-sumo ARGS` run in this process, as the console script runs it (`cli.main`, its
    exit code, its stdout and stderr) -> a CompletedProcess like subprocess.run's. It spares
    the ~3 s of a fresh interpreter's imports per call; an exception that main() does not turn
    into a message fails the test with its traceback. The tests of the process itself (the
    entry point, Ctrl-C, a file-size limit, a wheel) run real subprocesses."""
    from rlmpc_sumo.cli import main

    def run(*args, cwd=None) -> subprocess.CompletedProcess:
        argv = ["rlmpc-sumo", *map(str, args)]
        out, err = io.StringIO(), io.StringIO()
        saved, here = sys.argv, os.getcwd()
        code = 0
        try:
            sys.argv = argv
            if cwd is not None:
                os.chdir(cwd)
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                main()  # always ends in sys.exit
        except SystemExit as end:
            code = end.code if isinstance(end.code, int) else int(end.code is not None)
        finally:
            sys.argv = saved
            os.chdir(here)
        return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())

    return run


@pytest.fixture
def make_sim():
    """Factory for a CoSimulation on a committed scenario, closed after the test."""
    sims = []

    def factory(name: str = "single", **kwargs) -> CoSimulation:
        _, geometry = load_scenario(name)
        sim = CoSimulation(geometry, **kwargs)
        sims.append(sim)
        return sim

    yield factory
    for sim in sims:
        sim.close()


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def v3_single_run(tmp_path) -> Path:
    """A reproduction folder in tmp_path/v3 holding protocol v3's config and its mpc_single_s1
    final checkpoint (what the studies that run committed agents are tested on)."""
    import shutil

    v3 = TESTS.parent / "results" / "protocol_v3"
    results = tmp_path / "v3"
    ckpt = results / "runs/mpc_single_s1/checkpoints/final.pt"
    ckpt.parent.mkdir(parents=True)
    shutil.copy(v3 / "runs/mpc_single_s1/checkpoints/final.pt", ckpt)
    shutil.copy(v3 / "config.json", results / "config.json")
    return results
