"""A new user's first hour, round two (issue 50), the parts that run SUMO: replay says what
it changes of a checkpoint's settings as evaluate does and takes the same safety options,
simulate --ego mpc records the MPC it ran, and gymnasium's check_env prints no stray line."""

import json
import warnings
from dataclasses import replace
from pathlib import Path

import pytest

from rlmpc_sumo.episode_replay import replay
from rlmpc_sumo.errors import SimulationError
from rlmpc_sumo.train.evaluate import deployed, evaluation_configs, load_policy

ROOT = Path(__file__).resolve().parents[2]
# trained with the mask off and scored with it (its safety layer: mask and least-violation)
CHECKPOINT = ROOT / "results/own_tjunction/runs/mpc_tjunction_left_s1/checkpoints/final.pt"
MASK_NOTES = [  # in evaluate's order (its keys sorted)
    "note: replaying with fallback least_violation; the checkpoint was trained with all",
    "note: replaying with infeasible mask True; the checkpoint was trained with False",
]


def _notes(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("note: replaying")]


def test_the_checkpoint_is_one_trained_without_the_mask_and_scored_with_it():
    train_cfg = load_policy(CHECKPOINT)[1]
    assert train_cfg.env.controller == "mpc" and not train_cfg.env.infeasible_mask
    assert train_cfg.safety.infeasible_mask and train_cfg.safety.infeasible_fallback != "all"


def test_replay_announces_the_safety_layer_it_adds(tmp_path, capfd, monkeypatch):
    """Before: replay ran the checkpoint with its safety layer's mask and fallback (config.json
    said so) and printed nothing; evaluate announced the same change."""
    import rlmpc_sumo.episode_replay as mod

    monkeypatch.setattr(mod, "run_episode", _stop_before_the_episode)
    with pytest.raises(SimulationError, match=STOPPED):  # the settings are the test
        replay(tmp_path / "r", seed=2019, episode=0, checkpoint=CHECKPOINT, show_progress=False)
    assert _notes(capfd.readouterr().err) == MASK_NOTES
    env = json.loads((tmp_path / "r" / "config.json").read_text())["env"]
    assert env["infeasible_mask"] is True and env["infeasible_fallback"] == "least_violation"


def test_replay_takes_no_infeasible_mask_as_evaluate_does(tmp_path, rlmpc_main, monkeypatch):
    """Before: no such option. With it the checkpoint replays as it was trained: no note."""
    import rlmpc_sumo.episode_replay as mod

    monkeypatch.setattr(mod, "run_episode", _stop_before_the_episode)
    for flag, notes in (("--no-infeasible-mask", []), ("--infeasible-mask", MASK_NOTES)):
        out = tmp_path / flag
        r = rlmpc_main("replay", "--checkpoint", CHECKPOINT, flag, "--out", out)
        assert r.returncode == 2 and STOPPED in r.stderr, r.stderr
        assert _notes(r.stderr) == notes, flag
        env = json.loads((out / "config.json").read_text())["env"]
        assert env["infeasible_mask"] is (flag == "--infeasible-mask"), flag
        assert env["infeasible_fallback"] == (
            "all" if flag.startswith("--no") else "least_violation"
        )
    r = rlmpc_main("evaluate", "--help")
    assert "--infeasible-mask / --no-infeasible-mask" in r.stdout


def test_no_infeasible_mask_also_drops_the_safety_layers_fallback():
    """Before: `evaluate --no-infeasible-mask` on this checkpoint ended in "infeasible_fallback
    = 'least_violation' needs infeasible_mask = true": the fallback its safety layer adds
    stayed (only one it was trained with was turned back to "all")."""
    train_cfg = load_policy(CHECKPOINT)[1]
    env, dqn = deployed(train_cfg)
    off = replace(env, infeasible_mask=False)  # what --no-infeasible-mask makes of it
    env_cfg, _ = evaluation_configs(train_cfg, None, None, None, None, None, off, dqn)
    assert (env_cfg.infeasible_mask, env_cfg.infeasible_fallback) == (False, "all")


STOPPED = "stopped before the episode by the test"


def _stop_before_the_episode(*args, **kwargs):
    raise SimulationError(STOPPED)  # an error the command ends with, its notes printed


def test_simulate_mpc_records_the_mpc_it_ran(tmp_path, rlmpc_main):
    """Before: --set constraints.give_way_until_passed=... was an unknown key of SimulateConfig
    and config.json recorded no mpc or constraints."""
    r = rlmpc_main(
        "simulate", "--ego", "mpc", "--action", "give_way", "--episodes", 1,
        "--set", "constraints.give_way_until_passed=false", "--out", tmp_path / "s",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    cfg = json.loads((tmp_path / "s" / "config.json").read_text())
    assert cfg["constraints"]["give_way_until_passed"] is False
    assert cfg["constraints"]["creep_speed_mps"] == 3.0  # train's default kept
    assert cfg["mpc"]["terminal_braking"] is True and cfg["mpc"]["braking_rule"] == "tangent"


def test_check_env_prints_no_stray_line(capfd, monkeypatch):
    """gymnasium's check_env makes a second env (one per render mode, env.spec.make) while the
    first holds libsumo: it runs over TraCI, with the one RuntimeWarning that says so. Before:
    traci's own " Retrying in 1 seconds" on stdout too."""
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import rlmpc_sumo
    from rlmpc_sumo.sim.sumo_session import SumoSession

    # the warning is said once per process: another test of this worker may have said it
    monkeypatch.setattr(SumoSession, "_warned", False)
    env = gym.make(rlmpc_sumo.ENV_ID, scenario="single", controller="sm")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
    finally:
        env.close()
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "runs over TraCI" in messages[0]
