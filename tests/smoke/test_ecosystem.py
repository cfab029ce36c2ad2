"""The env as gymnasium and SB3 clients meet it: registration by `import rlmpc_sumo`, the
checkers on `gym.make(...)`, lazy SUMO start, unmasked actions and int8 masks."""

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import require_extra
from gymnasium.utils.env_checker import check_env

import rlmpc_sumo
from rlmpc_sumo.env.intersection_env import IntersectionEnv

ID = rlmpc_sumo.ENV_ID


def test_importing_the_package_registers_the_env_without_loading_sumo():
    code = (
        "import sys, gymnasium as gym, rlmpc_sumo\n"
        f"assert {ID!r} in gym.registry\n"
        "assert 'libsumo' not in sys.modules and 'torch' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    # the module:id form imports the package itself
    code = f"import gymnasium as gym\ngym.make('rlmpc_sumo:{ID}', controller='sm').close()\n"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("scenario", ["single", "double"])
def test_gymnasium_and_sb3_checkers_pass_on_gym_make(scenario):
    sb3_checker = require_extra("stable_baselines3.common.env_checker", "sb3")
    for seed in range(8):
        env = gym.make(ID, scenario=scenario, controller="sm")
        env.action_space.seed(seed)  # the checkers step with unmasked random actions
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no render modes" and similar advice
            check_env(env)  # default checks: builds and closes a second env from the spec
            sb3_checker.check_env(env.unwrapped, warn=False)
        env.close()
        env.close()  # idempotent


def test_sumo_starts_at_reset_and_close_releases_it():
    a = IntersectionEnv(scenario="single", controller="sm")
    b = IntersectionEnv(scenario="single", controller="sm")  # building holds nothing
    assert not a.sim.session.started and not b.sim.session.started
    a.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        b.reset(seed=0)  # libsumo is taken: b runs over TraCI
    assert b.sim.session.over_traci and not a.sim.session.over_traci
    b.close()
    a.close()
    b.reset(seed=0)  # libsumo is free again
    assert not b.sim.session.over_traci
    b.close()
    b.close()  # idempotent


def _unmasked_episode(env):
    obs, info = env.reset(seed=5)
    rows = []
    while True:
        mask = info["action_mask"]
        action = int(np.flatnonzero(mask == 0)[0]) if (mask == 0).any() else 1
        obs, reward, term, trunc, info = env.step(action)
        rows.append((action, reward, info["invalid_action"], env.stats.actions[-1]))
        if term or trunc:
            return rows


def test_a_masked_action_runs_take_way_with_a_penalty():
    env = IntersectionEnv(scenario="single", controller="sm", invalid_action="take_way")
    invalid = _unmasked_episode(env)
    env.close()
    ref = IntersectionEnv(scenario="single", controller="sm")
    obs, info = ref.reset(seed=5)
    ref_rewards = []
    for action, *_ in invalid:
        obs, reward, term, trunc, info = ref.step(0 if info["action_mask"][action] == 0 else action)
        ref_rewards.append(reward)
    ref.close()
    flagged = [r for r in invalid if r[2]]
    assert flagged, "the episode should have tried a follow of an empty slot"
    assert all(executed == 0 for _, _, _, executed in flagged)  # take way was executed
    penalty = ref.cfg.reward.invalid_action
    for (_, reward, was_invalid, _), ref_reward in zip(invalid, ref_rewards, strict=True):
        assert reward == pytest.approx(ref_reward + (penalty if was_invalid else 0.0))


def test_masks_are_int8_and_sample_with_gymnasium():
    env = IntersectionEnv(scenario="single", controller="sm")
    obs, info = env.reset(seed=2)
    mask = env.action_masks()
    assert mask.dtype == np.int8 and info["action_mask"].dtype == np.int8
    assert (mask == info["action_mask"]).all()
    env.action_space.seed(0)
    picks = {env.action_space.sample(mask=mask) for _ in range(200)}
    assert picks == set(np.flatnonzero(mask))
    env.close()


@pytest.mark.parametrize("algo", ["maskable_ppo", "dqn"])
def test_sb3_client_example_trains_and_evaluates(tmp_path, algo):
    require_extra("sb3_contrib", "sb3")
    import json

    import pandas as pd

    script = Path(__file__).resolve().parents[2] / "scripts" / "examples" / "train_sb3.py"
    out = tmp_path / algo
    args = ["--algo", algo, "--timesteps", "300", "--envs", "2", "--eval-episodes", "2"]
    args += ["--eval-every", "100"]
    subprocess.run([sys.executable, script, *args, "--out", out], check=True, cwd=tmp_path)
    summary = json.loads((out / "eval.json").read_text())
    assert (out / "model.zip").is_file() and (out / "run.json").is_file()
    assert summary["success"] + summary["collision"] + summary["timeout"] == pytest.approx(1.0)
    # Monitor: is_success per episode, as the env's outcome says
    monitor = pd.concat(pd.read_csv(f, skiprows=1) for f in (out / "monitor").glob("*.csv"))
    assert len(monitor) >= 300 // 75  # episodes of 45-90 m approach: about 15 s / 0.2 s
    assert (monitor["is_success"] == (monitor["outcome"] == "success")).all()
    # EvalCallback: one success per evaluation episode, its mean logged as eval/success_rate
    successes = np.load(out / "eval" / "evaluations.npz")["successes"]
    # (PPO rounds the 300 timesteps up to whole rollouts: 2 x 256)
    assert successes.shape[0] >= 300 // 100 and successes.shape[1] == 2
    assert set(successes.ravel()) <= {0.0, 1.0}
    progress = pd.read_csv(out / "progress.csv")
    logged = progress["eval/success_rate"].dropna().to_numpy()
    assert logged == pytest.approx(successes.mean(axis=1))
    assert progress["rollout/success_rate"].dropna().between(0, 1).all()


def _make_sm_env():
    return gym.make(ID, scenario="single", controller="sm")


def test_vector_envs_sync_and_async_give_the_same_episodes():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the second env runs over TraCI
        sync = gym.vector.SyncVectorEnv([_make_sm_env, _make_sm_env])
        s_obs, _ = sync.reset(seed=[3, 4])
        s_step = sync.step(np.array([1, 1]))
        sync.close()
    asyn = gym.vector.AsyncVectorEnv([_make_sm_env, _make_sm_env], context="spawn")
    a_obs, info = asyn.reset(seed=[3, 4])
    assert a_obs.shape == (2, 4, 12) and info["action_mask"].shape == (2, 6)  # train's env
    a_step = asyn.step(np.array([1, 1]))
    asyn.close()
    assert np.array_equal(s_obs, a_obs)
    assert np.array_equal(s_step[0], a_step[0]) and np.array_equal(s_step[1], a_step[1])
