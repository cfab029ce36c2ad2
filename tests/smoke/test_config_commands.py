"""The one config path end to end: `train`, `evaluate`, `simulate` and every command taking
a preset, `--config` and `--set` in that order, each command run in this process (the
`rlmpc_main` fixture; tests/unit/test_config_path.py has the resolution itself)."""

import json

import pandas as pd
import pytest


# --- commands end to end ------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, rlmpc_main):
    """A 2-episode SM run through `train --preset paper --config ... --set ...`."""
    folder = tmp_path_factory.mktemp("tiny")
    (folder / "c.toml").write_text(
        'episodes = 5\n[dqn]\nn_step = 2\ngamma = 0.9\n[env]\ncontroller = "mpc"\n'
        'scenario = "double"\n'
    )
    r = rlmpc_main(
        "train", "--preset", "paper", "--config", "c.toml", "--controller", "sm",
        "--episodes", "2", "--eval-every", "2", "--eval-episodes", "1", "--workers", "1",
        "--eval-fixed-actions", "", "--set", "dqn.gamma=0.97",
        "--out", "run", cwd=folder,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return folder


@pytest.mark.xdist_group("tiny_run")
def test_train_resolves_preset_file_options_and_set_in_order(tiny_run):
    saved = json.loads((tiny_run / "run" / "config.json").read_text())
    assert saved["dqn"]["target_update_every"] == 5000  # the paper preset
    assert saved["dqn"]["n_step"] == 2 and saved["env"]["scenario"] == "double"  # the file
    assert saved["episodes"] == 2 and saved["env"]["controller"] == "sm"  # options beat it
    assert saved["dqn"]["gamma"] == 0.97  # --set beats the file
    assert saved["net"]["ensemble_size"] == 1 and saved["net"]["n_features"] == 8
    assert len(pd.read_csv(tiny_run / "run" / "train_episodes.csv")) == 2


@pytest.mark.xdist_group("tiny_run")
def test_evaluate_set_overrides_the_checkpoints_config_and_says_so(tiny_run, rlmpc_main):
    r = rlmpc_main(
        "evaluate", "--checkpoint", "run/checkpoints/final.pt", "--workers", "1",
        "--episodes", "3", "--set", "episodes=2", "--set", "env.scenario=single",
        "--set", "dqn.switch_margin=0.05", "--out", "ev", cwd=tiny_run,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "evaluating with scenario single; the checkpoint was trained with double" in r.stderr
    assert "evaluating with switch margin 0.05; the checkpoint was trained with 0.0" in r.stderr
    summary = json.loads((tiny_run / "ev" / "summary.json").read_text())
    assert summary["n_episodes"] == 2 and summary["scenario"] == "single"  # --set beats --episodes
    assert summary["switch_margin"] == 0.05 and summary["controller"] == "sm"  # the checkpoint's
    saved = json.loads((tiny_run / "ev" / "config.json").read_text())
    assert saved["env"]["observation"]["time_to_cross"] is False  # the checkpoint's env
    assert len(pd.read_csv(tiny_run / "ev" / "episodes.csv")) == 2
    # a file too, and an observation the network cannot read is refused before any file
    (tiny_run / "e.toml").write_text("[env.observation]\ntime_to_cross = true\n")
    r = rlmpc_main("evaluate", "--checkpoint", "run/checkpoints/final.pt", "--config", "e.toml",
              "--out", "ev2", cwd=tiny_run)  # fmt: skip
    assert r.returncode == 2 and "reads 8 features per car" in r.stderr, r.stderr
    assert not (tiny_run / "ev2").exists()


def test_simulate_takes_a_config_file_and_set(tmp_path, rlmpc_main):
    (tmp_path / "s.toml").write_text(
        'scenario = "double_d8"\nepisodes = 5\nseed = 2\n[traffic]\nmax_cars = 2\n'
    )
    r = rlmpc_main("simulate", "--config", "s.toml", "--episodes", "3", "--set", "seed=6",
              "--out", "sim", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    saved = json.loads((tmp_path / "sim" / "config.json").read_text())
    assert (saved["scenario"], saved["episodes"], saved["seed"]) == ("double_d8", 3, 6)
    assert saved["traffic"]["max_cars"] == 2
    episodes = pd.read_csv(tmp_path / "sim" / "episodes.csv")
    assert len(episodes) == 3 and episodes["n_cars"].max() <= 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "--set", "dqn.lrx=1"], "--set dqn.lrx: unknown key of dqn (DQNConfig)"),
        (["train", "--preset", "nope"], "unknown preset 'nope'"),
        (["simulate", "--set", "trafic.max_cars=2"], "--set trafic: unknown key of Simulate"),
        (["reproduce", "--set", "train.dqn.lr=fast"], "--set: train.dqn.lr: expected a number"),
        (["replay", "--ego", "sm", "--action", "take_way", "--set", "env.sceanrio=single"],
         "--set env.sceanrio: unknown key of env (EnvConfig); did you mean scenario?"),
        (["sweep", "--config", "sweep.toml", "--set", "episode=3"],
         "--set episode: unknown key of ReproduceConfig; did you mean episodes"),
    ],
)  # fmt: skip
def test_every_command_names_a_bad_key_in_one_message(tmp_path, args, message, rlmpc_main):
    (tmp_path / "sweep.toml").write_text("[variants.a]\n")
    r = rlmpc_main(*args, "--out", "x", cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x").exists()
