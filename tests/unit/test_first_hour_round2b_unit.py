"""A new user's first hour, round two (issue 50, items 6-8 and 12), the parts without a
simulation: how many evaluation episodes a run comes with, one clear message per kind of bad
checkpoint, one intention colour table for every figure, figure names kept as given, folders
made, scenario did-you-mean, `evaluate --out FILE` refused before any note, the failures
report in natural order, CTR defined where printed, and a [network] file that is no SUMO
network said to be one."""

import io
import pickle
import zipfile
from dataclasses import replace

import matplotlib
import pandas as pd
import pytest
import torch

from rlmpc_sumo.agent.dqn import DQNAgent, read_checkpoint
from rlmpc_sumo.analysis import cli as analysis_cli
from rlmpc_sumo.analysis.failures import report
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.errors import CheckpointError, ScenarioError
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, resolve_spec
from rlmpc_sumo.train.evaluate import format_summary
from rlmpc_sumo.train.trainer import TrainConfig, evaluation_note, resolved
from rlmpc_sumo.view import curves, frame, space_time


# --- 6. the evaluation episodes a run comes with -------------------------------------------
def test_a_short_run_says_its_evaluations_outnumber_its_training_episodes():
    note = evaluation_note(TrainConfig(episodes=20))  # the run: 300 + 6 x 300
    assert note.startswith(
        "20 training episodes come with 2,100 evaluation episodes (105x as many): 1 evaluation "
        "x 300 greedy episodes + 6 fixed actions x 300 episodes once"
    )
    assert "--eval-episodes N" in note and '--eval-fixed-actions ""' in note
    bare = evaluation_note(TrainConfig(episodes=20, eval_fixed_actions=()))
    assert bare.startswith("20 training episodes come with 300 evaluation episodes (15x")
    # the protocol's run (34 x 300 + 1,800 = 12,000: 1.2x) and a default train (3x): no note
    assert evaluation_note(TrainConfig(episodes=10_000)) is None
    assert evaluation_note(TrainConfig(episodes=1000)) is None
    # a resumed run counts what is left: 200 more episodes, the fixed actions done
    resumed = evaluation_note(TrainConfig(episodes=300, eval_every=50), 100, fixed_done=True)
    assert resumed.startswith("200 training episodes (after 100) come with 1,200 evaluation")
    assert evaluation_note(TrainConfig(episodes=20), done=20) is None


# --- 7. bad checkpoints ---------------------------------------------------------------------
def _zip_without_torch() -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        z.writestr("notes.txt", "hello")
    return buffer.getvalue()


def _torch_bytes(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def _flipped(good: bytes) -> bytes:
    bad = bytearray(good)
    at = len(bad) // 2  # inside the network's weights
    bad[at : at + 64] = bytes(64)
    return bytes(bad)


CASES = {  # name -> (the file's bytes from a good checkpoint's, what the message must say)
    "empty": (lambda good: b"", "the file is empty (0 bytes)"),
    "truncated": (lambda good: good[: len(good) // 2], "the file is cut short or corrupt"),
    "flipped": (_flipped, "fails its checksum"),
    "html": (
        lambda good: b"<!DOCTYPE html>\n<html><head><title>x.pt</title></head></html>\n",
        "not a torch checkpoint file: it is an HTML page",
    ),
    "pickle": (lambda good: pickle.dumps({"a": 1}), "not a torch checkpoint file"),
    "zip": (lambda good: _zip_without_torch(), "a zip archive, but not a torch checkpoint"),
    "module": (
        lambda good: _torch_bytes(torch.nn.Linear(2, 2)),
        "a torch file, but not an rlmpc-sumo checkpoint: it holds torch.nn.modules.linear.Linear",
    ),
    "dict": (
        lambda good: _torch_bytes({"weights": torch.zeros(3)}),
        "a torch file, but not an rlmpc-sumo checkpoint",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_kind_of_bad_checkpoint_is_one_clear_message(tmp_path, case):
    good = tmp_path / "good.pt"
    DQNAgent(seed=0).save(good)
    make, expected = CASES[case]
    bad = tmp_path / f"{case}.pt"
    bad.write_bytes(make(good.read_bytes()))
    with pytest.raises(CheckpointError) as err:
        read_checkpoint(bad)
    message = str(err.value)
    assert message.startswith(f"checkpoint {bad}: ") and expected in message, message
    for torch_words in ("weights_only", "torch.load", "Error:", "miniz", "PyTorch"):
        assert torch_words not in message, message  # no advice of torch's, no cut sentence
    assert message.endswith((")", ".")) and len(message) < 400, message


def test_a_bad_checkpoint_is_one_line_of_evaluate(tmp_path, rlmpc_main):
    (tmp_path / "e.pt").write_bytes(b"")
    r = rlmpc_main("evaluate", "--checkpoint", "e.pt", "--out", "x", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("error: checkpoint e.pt: the file is empty (0 bytes)")
    assert not (tmp_path / "x").exists()


# --- 8. one colour per intention, in every figure -------------------------------------------
def test_every_figure_takes_the_intention_colours_from_one_table(tmp_path, monkeypatch):
    from rlmpc_sumo.view import colours

    assert frame.INTENTION_COLOURS is colours.INTENTION_COLOURS  # the GIF's frames
    assert space_time.INTENTION_COLOURS is colours.INTENTION_COLOURS  # space_time.png
    drawn = []
    monkeypatch.setattr(curves.plt, "close", drawn.append)
    for table in (dict(colours.INTENTION_COLOURS), {"take_way": "k", "give_way": "y",
                                                     "cautious": "m"}):  # fmt: skip
        for name, colour in table.items():
            monkeypatch.setitem(colours.INTENTION_COLOURS, name, colour)
        curves.plot_intentions(tmp_path / "i.png")
        lines = {line.get_label(): line.get_color() for line in drawn.pop().axes[0].lines}
        for name, colour in table.items():
            if name == "sumo":  # a car SUMO drives: no scripted profile to plot
                continue
            got = matplotlib.colors.to_rgb(lines[name.replace("_", " ")])
            assert got == matplotlib.colors.to_rgb(colour), name


# --- 12. smaller ----------------------------------------------------------------------------
def test_a_figure_is_written_under_the_name_given(tmp_path, rlmpc_main):
    r = rlmpc_main("plot", "intentions", "--out", "afile", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]  # not afile.png
    assert (tmp_path / "afile").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert r.stdout.strip() == "wrote afile (PNG: the name has no suffix to choose a format)"
    r = rlmpc_main("plot", "intentions", "--out", "f.pdf", cwd=tmp_path)
    assert r.stdout.strip() == "wrote f.pdf" and (tmp_path / "f.pdf").read_bytes()[:4] == b"%PDF"


def test_plot_makes_a_missing_folder_as_analyze_does(tmp_path, rlmpc_main):
    r = rlmpc_main("plot", "intentions", "--out", "new/sub/c.png", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "new" / "sub" / "c.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(("typed", "meant"), [("doubel", "double"), ("singel", "single")])
def test_a_misspelled_scenario_gets_a_did_you_mean(typed, meant):
    with pytest.raises(ScenarioError, match=f"unknown scenario '{typed}'; did you mean '{meant}'?"):
        resolve_spec(typed)


def test_evaluate_refuses_an_out_file_before_any_note(tmp_path, rlmpc_main):
    cfg = resolved(TrainConfig(env=replace(env_config(), controller="sm")))
    extra = {"train_config": to_dict(cfg), "next_episode": 0}  # untrained: a note is due
    DQNAgent(cfg.dqn, cfg.net, seed=0).save(tmp_path / "c.pt", extra)
    (tmp_path / "taken").write_text("a file")
    r = rlmpc_main("evaluate", "--checkpoint", "c.pt", "--scenario", "double", "--out", "taken",
                   cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "note:" not in r.stderr, r.stderr
    assert r.stderr.strip() == "error: --out taken is a file, not a folder; choose another --out"


def test_the_failures_report_lists_the_scenarios_in_natural_order(tmp_path):
    folder = tmp_path / "evals" / "mpc_double_s1_final"
    folder.mkdir(parents=True)
    scenarios = ["double_d30", "double_d4", "double_d12"]
    pd.DataFrame({
        "episode": range(3), "outcome": ["success", "collision", "timeout"],
        "scenario": scenarios, "intentions": ["take_way", "cautious", "give_way"],
        "d_cross_m": [30.0, 4.0, 12.0], "n_cars": [1, 2, 3],
    }).to_csv(folder / "episodes.csv", index=False)  # fmt: skip
    pd.DataFrame({
        "episode": [0, 1, 2, 1], "role": ["ego", "ego", "ego", "background"],
        "crossing": [0, 0, 0, 0], "spawn_speed_mps": [10.0, 12.0, 14.0, 9.0],
        "spawn_distance_m": [40.0, 50.0, 60.0, 30.0],
        "outcome": ["success", "collision", "timeout", "collision"],
        "intention": ["", "", "", "cautious"],
    }).to_csv(folder / "trips.csv", index=False)  # fmt: skip
    table = report(tmp_path).split("== outcome shares by can_stop")[0]
    at = [table.index(name) for name in ("double_d4", "double_d12", "double_d30")]
    assert at == sorted(at), table


def test_ctr_is_defined_where_it_is_printed(capsys):
    summary = {"n_episodes": 4, "scenario": "single", "controller": "mpc",
               "switches_median": 1.0, "switches_mean": 1.0}  # fmt: skip
    for name, rate in (("success_rate", 0.5), ("collision_rate", 0.25), ("timeout_rate", 0.25)):
        summary |= {name: rate, f"{name}_lo": 0.1, f"{name}_hi": 0.9}
    summary |= {"ctr": 0.5, "ctr_lo": 0.1, "ctr_hi": 0.9}
    definition = "CTR = collisions / (collisions + timeouts)"
    assert definition in format_summary(summary)
    analysis_cli._emit("| agent | CTR |\n|---|---|\n| x | 0.5 |\n", {}, None, False)
    printed = capsys.readouterr()
    assert definition in printed.err and "CTR =" not in printed.out  # stdout: the table alone


def test_a_network_file_that_is_no_sumo_network_is_said_to_be_none(tmp_path):
    spec = (SCENARIO_DIR / "examples" / "skewed_60.toml").read_text()
    (tmp_path / "skewed_60.toml").write_text(spec)
    page = "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>x</title>"
    for text, what in ((page, "its first element is <html>"), ("hello", "it is not XML")):
        (tmp_path / "skewed_60.net.xml").write_text(text)
        with pytest.raises(ScenarioError) as err:
            resolve_spec(str(tmp_path / "skewed_60.toml"))
        message = str(err.value)
        assert "'skewed_60.net.xml' is not a SUMO network" in message and what in message
        assert "edge" not in message, message
