"""A new user's first hour, round two (issue 50), the parts without a simulation: help texts
that name only the options a command has, analyze table1 on a folder that is not a
reproduction's, and simulate's MPC settings, which are train's by default."""

import os
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from rlmpc_sumo import cli as cli_mod
from rlmpc_sumo.cli_config import resolve
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.presets import env_config

ROOT = Path(__file__).resolve().parents[2]


def _help(command: str) -> str:
    return " ".join(CliRunner().invoke(cli_mod.cli, [command, "--help"]).output.split())


def test_the_help_names_preset_only_where_the_command_has_it():
    """Before: simulate's and evaluate's --config said "it wins over --preset"."""
    for command in ("simulate", "evaluate"):
        assert "--preset" not in _help(command), command
        assert "TOML file of" in _help(command)  # the --config help is still there
    for command in ("train", "replay", "reproduce"):
        text = _help(command)
        assert "it wins over --preset" in text and "--preset NAME" in text, command


def test_table1_on_a_training_run_says_it_is_no_reproduce_folder(rlmpc_main):
    """Before: a train run's folder was told to run `reproduce --summary-only` into it."""
    run = ROOT / "results" / "protocol_v3" / "runs" / "mpc_single_s1"  # a train run's folder
    r = rlmpc_main("analyze", "table1", "--results", run)
    assert r.returncode == 2 and r.stdout == ""
    assert f"{run} is not a reproduce output folder" in r.stderr
    assert "`rlmpc-sumo train` run" in r.stderr and "--summary-only" not in r.stderr


def test_table1_of_a_reproduction_without_its_tables_still_says_summary_only(tmp_path, rlmpc_main):
    (tmp_path / "config.json").write_text((ROOT / "results/protocol_v3/config.json").read_text())
    r = rlmpc_main("analyze", "table1", "--results", tmp_path)
    assert r.returncode == 2 and "--summary-only" in r.stderr
    assert "table.csv not found" in r.stderr


def test_simulate_takes_the_mpc_and_constraint_settings_of_train():
    """Before: SimulateConfig had no mpc or constraints (an unknown key), and the MPC ego ran
    EnvConfig()'s, not the ones `train` runs by default."""
    from rlmpc_sumo.rollout.simulate import SimulateConfig, simulation_env

    trained = env_config()  # the default preset's: what train runs
    cfg = SimulateConfig(ego_policy="mpc")
    assert cfg.mpc == trained.mpc and cfg.constraints == trained.constraints
    assert "mpc" in to_dict(cfg) and "constraints" in to_dict(cfg)  # config.json records them
    sets = ("constraints.give_way_until_passed=false", "mpc.horizon=20")
    cfg, _ = resolve(cfg, sets=sets)
    env = simulation_env(cfg)
    assert env.constraints.give_way_until_passed is False and env.mpc.horizon == 20
    assert env.constraints.creep_speed_mps == trained.constraints.creep_speed_mps
    assert env.mpc.terminal_braking is True and env.mpc.braking_rule == "tangent"


CTRL_C_WHILE_A_WORKER_STARTS = """
import multiprocessing as mp, os, signal, threading, time
from multiprocessing import resource_tracker

start_tracker = resource_tracker._resource_tracker.ensure_running

def ctrl_c_as_it_starts():  # the first spawned process starts the tracker, which unblocks SIGINT
    start_tracker()
    os.kill(os.getpid(), signal.SIGINT)  # as a terminal's Ctrl-C: to the process, not a thread

def child():  # exit 0 if it began with SIGINT blocked (a Ctrl-C to the group waits for it)
    os._exit(0 if signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []) else 3)

if __name__ == "__main__":  # not in the spawned child, which imports this file
    from rlmpc_sumo.rollout.workers import sigint_ignored_by_children

    signal.signal(signal.SIGINT, signal.default_int_handler)  # a background parent may ignore it
    resource_tracker._resource_tracker.ensure_running = ctrl_c_as_it_starts
    # a thread that does not block SIGINT (torch's, numba's, tqdm's: a CLI has some)
    threading.Thread(target=time.sleep, args=(3,), daemon=True).start()
    try:
        with sigint_ignored_by_children():
            proc = mp.get_context("spawn").Process(target=child)
            proc.start()
        time.sleep(1)
        said = "lost"
    except KeyboardInterrupt:
        said = "arrived"
    proc.join()
    print(said, proc.exitcode)
"""


def test_a_ctrl_c_while_the_first_worker_starts_arrives(tmp_path):
    """Before: sigint_ignored_by_children blocked SIGINT in the main thread with SIGINT
    ignored, so a Ctrl-C meanwhile went to another thread (the kernel gives a process's signal
    to one that does not block it) and was dropped, as it was once multiprocessing's resource
    tracker, started with the first spawned process, unblocked it: `train` ran to its end
    (exit 0 instead of 130, the first-hour Ctrl-C tests)."""
    script = tmp_path / "ctrl_c.py"  # a file: spawn re-imports the main module
    script.write_text(CTRL_C_WHILE_A_WORKER_STARTS)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, script], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and r.stdout == "arrived 0\n", r.stdout + r.stderr[-2000:]
