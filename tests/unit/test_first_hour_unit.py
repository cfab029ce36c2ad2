"""A new user's first hour (issue 37), the parts without a simulation: the notes of a run too
short to learn, config keys' did-you-mean, strict summary.json, the figures' labels, the
tables' paper column, scenario listing and hints, and the Ctrl-C advice."""

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rlmpc_sumo import cli as cli_mod
from rlmpc_sumo.config import from_dict, load_toml, with_overrides
from rlmpc_sumo.errors import CheckpointError, ConfigError, ScenarioError
from rlmpc_sumo.experiment import runners, summaries
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.rundir import strict_json
from rlmpc_sumo.scenario import geometry
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, available_scenarios, resolve_spec
from rlmpc_sumo.train.evaluate import format_summary
from rlmpc_sumo.train.trainer import TrainConfig, Trainer, short_run_note
from rlmpc_sumo.view import curves

ROOT = Path(__file__).resolve().parents[2]


def _strict_loads(text: str):
    """json.loads as a strict reader: NaN and Infinity are errors."""

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


# --- 1. a short run says it will not learn ------------------------------------------------
def test_a_run_too_short_for_learning_starts_says_so_and_what_to_change():
    cfg = replace(TrainConfig(), episodes=30)  # the command: learning_starts 5,000
    note = short_run_note(cfg)
    assert "30 training episodes collect about 450 transitions" in note
    assert "5,000 (dqn.learning_starts)" in note and "make no learner update" in note
    assert "likely" not in note  # 30 timeouts (127 decisions each) stay under 5,000 too
    assert "--learning-starts" in note and "--episodes" in note
    assert "about 334 episodes in all" in note
    # 120 episodes might still reach it with long episodes: said as likely
    assert "likely make no learner update" in short_run_note(replace(cfg, episodes=120))
    assert short_run_note(replace(cfg, episodes=1000)) is None  # the default run learns
    low = replace(cfg, dqn=replace(cfg.dqn, learning_starts=200))
    assert short_run_note(low) is None
    # resumed: the episodes left, beside the transitions already stored
    assert short_run_note(replace(cfg, episodes=400), done=300, stored=4600) is None
    later = short_run_note(replace(cfg, episodes=310), done=300, stored=3000)
    assert later.startswith("10 training episodes (after 300) collect about 150")
    # fewer steps per decision: more decisions per episode
    fine = replace(cfg, env=replace(cfg.env, decision_steps=3), episodes=200)
    assert short_run_note(fine) is None and short_run_note(replace(cfg, episodes=200))


def test_reproduce_and_sweep_say_it_once_up_front(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runners, "run_tasks", lambda *a, **k: None)
    monkeypatch.setattr(runners, "summarise", lambda cfg, out: {})
    monkeypatch.setattr(runners, "summarise_sweep", lambda configs, out: None)
    for episodes in (20, 120):  # the issue: identical tables for both
        cfg = ReproduceConfig(episodes=episodes, controllers=("sm",), scenarios=("single",))
        runners.reproduce(cfg, tmp_path / f"r{episodes}")
        err = capsys.readouterr().err
        assert err.count("note: ") == 1 and f"{episodes} training episodes" in err
        assert "--set train.dqn.learning_starts=N" in err and "the same tables" in err
    long = ReproduceConfig(episodes=1000, controllers=("sm",), scenarios=("single",))
    runners.reproduce(long, tmp_path / "long")
    assert "note:" not in capsys.readouterr().err
    runners.sweep({"short": cfg, "long": long}, tmp_path / "sweep")
    err = capsys.readouterr().err
    assert "variant short, each run: 120 training episodes" in err and "variant long" not in err


def test_resume_before_the_first_checkpoint_says_to_re_run(tmp_path):
    cfg = replace(TrainConfig(), episodes=5, workers=1)
    Trainer(cfg, tmp_path / "r", show_progress=False)  # started: config.json, no checkpoint
    with pytest.raises(CheckpointError, match="re-run the command without --resume"):
        Trainer(cfg, tmp_path / "r", resume=True, show_progress=False)
    with pytest.raises(CheckpointError, match="was the run started with --out"):
        Trainer(cfg, tmp_path / "never", resume=True, show_progress=False)


# --- 4. the Ctrl-C advice of each command -------------------------------------------------
def test_ctrl_c_advice_fits_the_command_and_the_folder(tmp_path):
    assert "without --resume" in cli_mod._train_interrupted(tmp_path)
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "latest.pt").write_bytes(b"")
    advice = cli_mod._train_interrupted(tmp_path)
    assert advice.startswith("interrupted: finished episodes are on disk")
    assert f"rlmpc-sumo train --out {tmp_path} --resume" in advice
    batch = cli_mod._batch_interrupted(tmp_path, "a simulation batch")
    assert "--resume" not in batch and "new --out" in batch and "episodes.csv" in batch
    assert "re-run the same command" in cli_mod._REPEAT_INTERRUPTED


# --- 5. figures ---------------------------------------------------------------------------
@pytest.fixture
def drawn(monkeypatch):
    """The figures drawn (kept instead of closed)."""
    figures = []
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig))
    yield figures
    monkeypatch.undo()
    for fig in figures:
        plt.close(fig)


def _evals(after: list[int], success: list[float], n: int = 20) -> pd.DataFrame:
    k = len(after)
    return pd.DataFrame(
        {
            "after_episodes": after,
            "n_episodes": [n] * k,
            "success_rate": success,
            "success_rate_lo": [max(0.0, s - 0.1) for s in success],
            "success_rate_hi": [min(1.0, s + 0.1) for s in success],
            "q_last_success": np.linspace(0.5, 0.9, k),
            "q_last_collision": np.linspace(0.4, -0.5, k),
            "q_last_timeout": [np.nan] * k,
            "action_gap_median": [0.1] * k,
            "switches_mean": [2.0] * k,
            "switches_median": [1.0] * k,
            "lost_to_fixed": [np.nan] + [0.2] * (k - 1),  # none before the fixed actions ran
            "fixed_ceiling": [np.nan] + [0.9] * (k - 1),
        }
    )


def test_curve_png_has_readable_legends_shared_x_and_whole_episode_ticks(tmp_path, drawn):
    run = tmp_path / "run"
    run.mkdir()
    _evals([0, 7, 14, 21], [0.2, 0.5, 0.6, 0.7]).to_csv(run / "evals.csv", index=False)
    curves.plot_training_curves([run], tmp_path / "c.png")
    (fig,) = [f for f in drawn if isinstance(f, matplotlib.figure.Figure)]
    axes = fig.axes
    labels = [t.get_text() for ax in axes[1:] for t in ax.get_legend().get_texts()]
    assert "ending in success" in labels and "ending in collision" in labels
    assert "lost, a fixed action wins" in labels and "some fixed action wins (ceiling)" in labels
    assert not any("_" in label for label in labels)  # no raw column names
    q_lines = {line.get_label(): line for line in axes[1].lines if line.get_label()[0] != "_"}
    success, collision = q_lines["ending in success"], q_lines["ending in collision"]
    assert (success.get_marker(), success.get_linestyle()) != (
        collision.get_marker(),
        collision.get_linestyle(),
    )
    assert success.get_marker() != collision.get_marker()
    assert len({ax.get_xlim() for ax in axes}) == 1  # the hindsight panel too
    ticks = axes[0].get_xticks()
    assert len(ticks) and all(float(t).is_integer() for t in ticks)


def test_sweep_curves_say_the_evaluation_size_and_keep_low_points(tmp_path, drawn, monkeypatch):
    low, high = _evals([0, 5, 10], [0.1, 0.3, 0.5]), _evals([0, 5, 10], [0.6, 0.8, 0.9])
    frames = {"low": [low], "high": [high]}
    monkeypatch.setattr(summaries, "variant_evals", lambda cfg, folder: frames[folder.name])
    for name in frames:
        (tmp_path / name).mkdir()
    configs = {name: ReproduceConfig() for name in frames}
    summaries.sweep_curves(configs, tmp_path)
    (fig,) = [f for f in drawn if isinstance(f, matplotlib.figure.Figure)]
    ax = fig.axes[0]
    assert "20 evaluation episodes" in ax.get_ylabel() and "100" not in ax.get_ylabel()
    assert "seed 2019" in ax.get_ylabel()
    assert ax.get_ylim()[0] <= 0.1  # the lowest point is drawn
    assert all(float(t).is_integer() for t in ax.get_xticks())
    drawn.clear()
    frames.pop("low")
    summaries.sweep_curves({"high": configs["high"]}, tmp_path)
    (fig,) = [f for f in drawn if isinstance(f, matplotlib.figure.Figure)]
    assert fig.axes[0].get_ylim() == (0.4, 1.0)  # as before when every point is above 0.4


def test_the_reproduction_curves_say_they_are_the_training_evaluations(
    tmp_path, drawn, monkeypatch
):
    cfg = ReproduceConfig(controllers=("sm",), scenarios=("single",), seeds=(1,))
    run = tmp_path / "runs" / "sm_single_s1"
    run.mkdir(parents=True)
    _evals([0, 3, 6], [0.2, 0.4, 0.5], n=30).to_csv(run / "evals.csv", index=False)
    monkeypatch.setattr(summaries, "finished_seeds", lambda cfg, out, c, s: [1])
    summaries.curves(cfg, tmp_path)
    (fig,) = [f for f in drawn if isinstance(f, matplotlib.figure.Figure)]
    title = fig.get_suptitle()
    assert "during training (seed 2019" in title and "not the test episodes (seed 7)" in title
    assert "30 evaluation episodes" in fig.axes[0].get_ylabel()
    assert all(float(t).is_integer() for t in fig.axes[0].get_xticks())


# --- 6. promised messages -----------------------------------------------------------------
def test_an_unsupported_figure_suffix_is_one_message_exit_2(tmp_path):
    with pytest.raises(ConfigError, match=r"cannot write \.jpgg figures.*\.png"):
        curves.png_path(tmp_path / "i.jpgg")
    assert curves.png_path(tmp_path / "i") == tmp_path / "i"  # written as PNG under that name
    assert curves.png_path(tmp_path / "i.PDF") == tmp_path / "i.PDF"
    for args in (["intentions"], ["curve", str(tmp_path)]):
        r = subprocess.run(
            [sys.executable, "-m", "rlmpc_sumo.cli", "plot", *args, "--out", tmp_path / "i.jpgg"],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert r.stderr.count("\n") == 1 and "cannot write .jpgg figures" in r.stderr
    assert not list(tmp_path.glob("i*"))


def test_summary_json_writes_nan_as_null_and_its_readers_take_it():
    summary = {"ctr": float("nan"), "ctr_lo": np.float64("nan"), "d": [1.5, float("inf")]}
    summary |= {"success_rate": 0.5, "n": np.int64(3), "nested": {"x": float("nan")}}
    text = strict_json(summary, indent=2, default=str)
    data = _strict_loads(text)
    assert data["ctr"] is None and data["ctr_lo"] is None and data["d"] == [1.5, None]
    assert data["nested"] == {"x": None} and data["success_rate"] == 0.5 and data["n"] == "3"
    # the same text as before for finite values
    finite = {"a": 0.1 + 0.2, "b": np.float64(5.7090000000000005), "c": "s"}
    assert strict_json(finite, indent=2) == json.dumps(finite, indent=2)
    # evaluate's printout of a summary read back from its file
    saved = {
        "n_episodes": 2,
        "scenario": "single",
        "controller": "mpc",
        "switches_median": 1.0,
        "switches_mean": 1.0,
    }
    for name in ("success_rate", "collision_rate", "timeout_rate"):
        saved |= {name: 0.5, f"{name}_lo": 0.1, f"{name}_hi": 0.9}
    saved |= {"ctr": None, "ctr_lo": None, "ctr_hi": None}
    assert "no episode collided or timed out" in format_summary(_strict_loads(strict_json(saved)))


# --- 7. smaller ---------------------------------------------------------------------------
def test_baseline_rows_have_no_paper_figures_and_agent_rows_are_unchanged():
    results = ROOT / "results" / "protocol_v3"
    saved = from_dict(ReproduceConfig, json.loads((results / "config.json").read_text()))
    cfg = replace(saved, controllers=("sm",), scenarios=("single",))
    tab = summaries.table(cfg, results)
    agents, fixed = tab[tab["seeds"] > 0], tab[tab["seeds"] == 0]
    assert len(agents) == 2 and len(fixed) == 6
    assert (agents["paper_success_rate"] == 0.961).all() and (agents["paper_ctr"] == 0.72).all()
    assert fixed["paper_success_rate"].isna().all() and fixed["paper_ctr"].isna().all()
    new = summaries.table_markdown(tab).splitlines()
    committed = (results / "table.md").read_text().splitlines()
    rows = [line for line in committed if "| sm | single |" in line]
    assert new[:2] == committed[:2] and len(new) == 2 + len(rows)
    for line, old in zip(new[2:], rows, strict=True):
        if "| always " in old:  # only the two paper cells change, to "-"
            cells, old_cells = line.split(" | "), old.split(" | ")
            assert cells[4] == "-" and cells[8] == "-"
            assert [c for i, c in enumerate(cells) if i not in (4, 8)] == [
                c for i, c in enumerate(old_cells) if i not in (4, 8)
            ]
        else:
            assert line == old  # byte-identical


def test_unknown_keys_of_a_config_file_get_a_did_you_mean(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['episods'\]; did you mean episodes"):
        from_dict(TrainConfig, {"episods": 3}, "c.toml")
    path = tmp_path / "c.toml"
    path.write_text("[dqn]\nlrx = 1e-4\n")
    with pytest.raises(ConfigError, match=r"c\.toml: dqn: unknown key\(s\) \['lrx'\]; did you "):
        with_overrides(TrainConfig(), load_toml(path), str(path))
    with pytest.raises(ConfigError, match=r"did you mean episodes for episods, seed for sed\?"):
        from_dict(TrainConfig, {"episods": 3, "sed": 1})
    with pytest.raises(ConfigError, match=r"\['zzz'\]; TrainConfig keys: episodes, seed, "):
        from_dict(TrainConfig, {"zzz": 1})
    r = subprocess.run(
        [sys.executable, "-m", "rlmpc_sumo.cli", "train", "--config", path, "--out", "x"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "did you mean lr?" in r.stderr and not (tmp_path / "x").exists()


def test_scenarios_list_in_natural_order_with_the_family():
    names = available_scenarios()
    assert names.index("double_d4") < names.index("double_d8") < names.index("double_d12")
    assert names[-2:] == ["single", "triple_d12"]
    lines = CliRunner().invoke(cli_mod.cli, ["scenarios", "list"]).output.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Own-network examples"))
    out, examples = lines[:at], lines[at + 1 :]
    assert [line.split()[0].split("/")[-1] for line in examples] == [
        "fourway_2lane.toml",
        "ramp_merge.toml",
        "skewed_60.toml",
        "tjunction_left.toml",
        "tjunction_right.toml",
    ]
    listed = [line.split()[0] for line in out]
    assert listed == [*names, "double", "double_between"]
    assert "double_d4, double_d8, double_d12, double_d25, double_d30, double_d40" in out[-2]
    assert out[-1].endswith("Family: one of double_d6, double_d18, double_d35, drawn per episode.")
    assert len({line.index(" Family") for line in out[-2:]}) == 1  # one column for all names


def test_the_stale_network_hint_names_a_users_spec_by_its_path(tmp_path, monkeypatch):
    committed = resolve_spec("single")
    hint = geometry._generate_hint(committed, SCENARIO_DIR / "single")
    assert hint == "run `rlmpc-sumo scenarios generate single`"
    (tmp_path / "specs").mkdir()
    mine = replace(committed, name="mine")
    monkeypatch.chdir(tmp_path)
    hint = geometry._generate_hint(mine, (tmp_path / "specs" / "mine").resolve())
    assert hint == "run `rlmpc-sumo scenarios generate specs/mine.toml`"
    spec = tmp_path / "specs" / "fresh.toml"
    spec.write_text("name = 'fresh'\n[[crossing]]\noffset_m = 0\n")
    from rlmpc_sumo.scenario.catalog import load_scenario

    with pytest.raises(ScenarioError, match=r"scenarios generate specs/fresh\.toml`"):
        load_scenario(str(spec))


PARALLEL_CTRL_C = """
import glob, multiprocessing, os, signal, sys, threading, time
from rlmpc_sumo.experiment import runners

def slow(task, show_progress=False):  # a task that would run for a while
    open(f"started_{task}", "w").close()
    time.sleep(60)
    return str(task)

def ctrl_c_once_two_tasks_run():  # a loaded machine may take seconds to start them
    # as a terminal's Ctrl-C reaches a one-threaded command: this helper thread must not be the
    # one the process-directed signal is delivered to
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    while len(glob.glob("started_*")) < 2:
        time.sleep(0.05)
    global t0
    t0 = time.time()
    os.kill(os.getpid(), signal.SIGINT)

runners.execute = slow
signal.signal(signal.SIGINT, signal.default_int_handler)  # a background parent may ignore it
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # and a launcher block it
threading.Thread(target=ctrl_c_once_two_tasks_run, daemon=True).start()
try:
    runners.run_tasks([1, 2, 3, 4], parallel=2)
except KeyboardInterrupt:
    alive = len(multiprocessing.active_children())
    print(f"stopped after {time.time() - t0:.0f} s; alive: {alive}")
"""


def test_ctrl_c_stops_a_parallel_reproduction_now(tmp_path):
    """Before: the task processes got the Ctrl-C, failed, and the pool ran every queued task
    (whole training runs) before the command could end."""
    r = subprocess.run(
        [sys.executable, "-c", PARALLEL_CTRL_C],
        capture_output=True,
        text=True,
        timeout=50,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    seconds, alive = r.stdout.split("stopped after ")[1].split(" s; alive: ")
    assert int(seconds) < 10 and int(alive) == 0


def test_the_help_gives_the_presets_learning_starts():
    from rlmpc_sumo.presets import dqn_config
    from rlmpc_sumo.train import trainer

    assert cli_mod.LEARNING_STARTS == dqn_config("default").learning_starts
    assert cli_mod.LEARNING_STARTS == dqn_config("paper").learning_starts
    assert trainer.TYPICAL_DECISIONS_PER_EPISODE == 15  # the help's "~15 a training episode"
    text = CliRunner().invoke(cli_mod.cli, ["train", "--help"]).output
    assert "5,000; at ~15 a training episode" in " ".join(text.split())
