"""scripts/studies/infeasible_starts.py: the default env has no start without a stop, protocol
v3's env has them, and a flagged ego start really cannot stop (the shortest stop, by hand)."""

import importlib.util
from dataclasses import replace
from pathlib import Path

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.rollout.episodes import episode_seed

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location(
    "infeasible_starts", ROOT / "scripts/studies/infeasible_starts.py"
)
study = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study)


def test_the_default_env_has_none_and_protocol_v3s_env_has_many(capsys):
    v3 = with_env_of(env_config(), ROOT / "results/configs/protocol_v3.toml")
    assert study.count(replace(env_config(), scenario="single"), 7, 30)["either"] == 0
    old = study.count(replace(v3, scenario="single"), 7, 30)
    assert old["ego"] >= 3 and old["cars"] >= 3 and old["either"] <= 30
    study.main(["--config", str(ROOT / "results/configs/protocol_v3.toml"), "--episodes", "30"])
    assert f"for either in {old['either']} " in capsys.readouterr().out


def test_a_flagged_ego_start_cannot_stop_before_the_zone():
    v3 = replace(with_env_of(env_config(), ROOT / "results/configs/protocol_v3.toml"),
                 scenario="single", controller="sm")  # fmt: skip
    env = IntersectionEnv(v3)
    try:
        for i in range(40):
            env.reset(seed=episode_seed(7, i))
            if study.infeasible(env)[0]:
                break
        ego = env.sim.ego.state
        room = 100.0 - 1.0 - ego.position_m  # crossing point 100 m, zone from 1 m before it
        v, t1 = ego.speed_mps, 0.5  # 0.5 s ramp to -5 m/s^2 at 10 m/s^3, then -5, line at 2.5
        need = v * t1 - 10 * t1**3 / 6 + ((v - 1.25) ** 2 - 2.5**2) / 10 + 1.25
        assert need > room
    finally:
        env.close()
