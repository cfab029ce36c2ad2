"""The reproduction's configs and tables without running it: the committed configs still
describe their results, a folder refuses other settings, the tables from hand-made episodes
(tests/smoke/test_reproduce.py runs a tiny reproduction)."""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.config import to_dict
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig, prepare_reproduction
from rlmpc_sumo.experiment.protocol import check_same_config as _check_same_config
from rlmpc_sumo.experiment.runners import reproduce as run_all
from rlmpc_sumo.experiment.summaries import table
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.train.trainer import TrainConfig


def test_reproduce_refuses_to_mix_settings_into_an_existing_folder(tmp_path):
    out = tmp_path / "rep"
    out.mkdir()
    cfg = ReproduceConfig(seeds=(1,), controllers=("sm",), scenarios=("single",))
    (out / "config.json").write_text(json.dumps(to_dict(cfg)))
    (out / "baselines" / "sm_single_take_way").mkdir(parents=True)
    (out / "baselines" / "sm_single_take_way" / "episodes.csv").write_text("episode\n0\n")
    changed = replace(cfg, train=replace(cfg.train, dqn=replace(cfg.train.dqn, n_step=5)))
    with pytest.raises(ConfigError, match=r"train\.dqn\.n_step: 3 -> 5\)"):
        run_all(changed, out, show_progress=False)
    assert not (out / "runs").exists()
    with pytest.raises(ConfigError, match=r"seeds: \[1\] -> \[2\]"):  # a seed swapped, not added
        _check_same_config(replace(cfg, seeds=(2,)), out)
    _check_same_config(replace(cfg, seeds=(1, 2), episodes=50), out)  # seeds added, episodes grow
    # a process priority changes no result
    _check_same_config(replace(cfg, train=replace(cfg.train, worker_niceness=0)), out)


def test_a_failed_command_leaves_nothing_that_blocks_the_corrected_one(tmp_path):
    from rlmpc_sumo.errors import ScenarioError
    from rlmpc_sumo.experiment.protocol import prepare_reproduction

    cfg = ReproduceConfig(seeds=(1,), controllers=("sm",), scenarios=("single",))
    with pytest.raises(ScenarioError, match="unknown scenario 'nosuch'"):
        prepare_reproduction(replace(cfg, scenarios=("nosuch",)), tmp_path / "rep")
    assert not (tmp_path / "rep").exists()
    # a folder whose command failed after writing its config but before any result
    (tmp_path / "rep" / "runs").mkdir(parents=True)
    stale = replace(cfg, eval_episodes=1)
    (tmp_path / "rep" / "config.json").write_text(json.dumps(to_dict(stale)))
    prepare_reproduction(cfg, tmp_path / "rep")  # accepted: the new settings replace it
    saved = json.loads((tmp_path / "rep" / "config.json").read_text())
    assert saved["eval_episodes"] == cfg.eval_episodes == 300


def test_command_line_defaults_are_the_config_defaults():
    from rlmpc_sumo.cli import REPRODUCE_OPTIONS, TRAIN_OPTIONS, cli

    for command, places, cfg in (
        ("train", TRAIN_OPTIONS, TrainConfig()),
        ("reproduce", REPRODUCE_OPTIONS, ReproduceConfig()),
    ):
        params = {p.name: p for p in cli.commands[command].params}
        for name, path in places.items():
            value = to_dict(cfg)
            for key in path:
                value = value[key]
            default = params[name].default
            if default is None:  # documented as "default: config"
                continue
            if isinstance(value, (list, tuple)):
                default = [type(value[0])(v) for v in str(default).split(",")]
                value = list(value)
            assert default == value, (command, name)


def test_table_lists_only_finished_baselines(tmp_path):
    cfg = ReproduceConfig(controllers=("sm",), scenarios=("single",), eval_episodes=3)
    for action, outcomes in (("take_way", ["success"] * 3), ("give_way", ["timeout"] * 2)):
        folder = tmp_path / "baselines" / f"sm_single_{action}"
        folder.mkdir(parents=True)
        frame = pd.DataFrame({"episode": range(len(outcomes)), "outcome": outcomes})
        frame.to_csv(folder / "episodes.csv", index=False)
    tab = table(cfg, tmp_path)
    assert tab["checkpoint"].tolist() == ["always take_way"]  # give way: 2 of 3 episodes so far
    assert tab["success_rate"].iloc[0] == 1.0
    assert np.isnan(tab["ceiling"].iloc[0])  # no ceiling before every baseline has finished


def test_table_reports_the_hindsight_ceiling_and_success_as_its_fraction(tmp_path):
    cfg = ReproduceConfig(
        controllers=("sm",),
        scenarios=("single",),
        eval_episodes=4,
        seeds=(1,),
        baseline_actions=("take_way", "give_way"),
    )
    outcomes = {
        "baselines/sm_single_take_way": ["success", "collision", "collision", "collision"],
        "baselines/sm_single_give_way": ["timeout", "success", "collision", "timeout"],
        "evals/sm_single_s1_final": ["success", "success", "collision", "timeout"],
    }
    for folder, outs in outcomes.items():
        (tmp_path / folder).mkdir(parents=True)
        frame = pd.DataFrame({"episode": range(4), "outcome": outs, "switches": [0, 1, 3, 5]})
        frame.to_csv(tmp_path / folder / "episodes.csv", index=False)
    tab = table(cfg, tmp_path).set_index("checkpoint")
    assert (tab["ceiling"] == 0.5).all()  # episodes 0 and 1 have a winning fixed action
    assert tab.loc["final", "success_of_ceiling"] == pytest.approx(1.0)
    assert tab.loc["always take_way", "success_of_ceiling"] == pytest.approx(0.5)
    assert tab.loc["final", "switches_median"] == 2.0


def test_the_committed_protocol_config_resolves():
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides

    path = Path(__file__).resolve().parents[2] / "results/configs/protocol_e10000.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    assert (cfg.episodes, cfg.seeds, cfg.eval_episodes) == (10_000, (1, 2, 3), 300)
    assert cfg.train.env.episode.spawn_measured_from == "route_start"
    assert cfg.train.env.traffic.spawn_measured_from == "route_start"
    assert (cfg.train.dqn.n_step, cfg.train.dqn.target_update_every) == (3, 1000)
    # it still describes what results/full_e10000 ran (a resume there would be accepted)
    _check_same_config(cfg, path.parents[1] / "full_e10000")


def test_the_paper_literal_config_is_the_stand_in_learner_and_the_default_is_not():
    from pathlib import Path

    from rlmpc_sumo.agent.dqn import DQNConfig
    from rlmpc_sumo.agent.network import QNetConfig
    from rlmpc_sumo.config import load_toml, with_overrides

    path = Path(__file__).resolve().parents[2] / "results/configs/paper_literal.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    assert cfg.train.dqn == DQNConfig() and cfg.train.net == QNetConfig()  # stand-in values
    obs, env = cfg.train.env.observation, cfg.train.env
    assert not obs.time_to_cross and not obs.conflict_gaps  # the paper's features
    assert not env.constraints.give_way_until_passed and env.constraints.creep_speed_mps == 0
    assert not env.mpc.terminal_braking  # the paper's give way and stop point
    chosen = ReproduceConfig().train  # the "ttc3_gaps_lrdecay_e10000" variant
    assert chosen.dqn.replay == "uniform" and not chosen.net.dueling
    assert chosen.net.ensemble_size == 3 and cfg.train.net.ensemble_size == 1
    assert chosen.dqn.n_step == 3 and chosen.dqn.target_update_every == 1000
    assert chosen.dqn.lr_decay_episodes == 10000 and chosen.dqn.lr_end == 5e-5
    assert chosen.env.observation.time_to_cross and chosen.env.observation.time_scale_s == 3.0
    assert chosen.env.observation.conflict_gaps
    assert chosen.env.constraints.give_way_until_passed and chosen.env.mpc.terminal_braking


def test_the_mpc_confirmation_config_uses_the_chosen_learner():
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides
    from rlmpc_sumo.train.trainer import chosen_dqn, chosen_env, chosen_net

    path = Path(__file__).resolve().parents[2] / "results/configs/confirm_mpc_single.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    assert cfg.controllers == ("mpc",) and cfg.scenarios == ("single",) and len(cfg.seeds) == 3
    # the learner chosen when it ran ("ttc3"): today's default without the lr decay and margins
    ttc3 = replace(chosen_dqn(), lr_decay_episodes=0)
    assert replace(cfg.train.dqn, epsilon_decay_episodes=5000) == ttc3
    observation = replace(chosen_env().observation, conflict_gaps=False)
    assert cfg.train.env == replace(
        chosen_env(), episode=cfg.train.env.episode, traffic=cfg.train.env.traffic,
        mpc=cfg.train.env.mpc, constraints=cfg.train.env.constraints, observation=observation,
        prediction=PredictionConfig(),  # constant velocity, as run
    )  # fmt: skip
    # the MPC as it ran then (OSQP, the slack rule): the folder's runs resume with it
    assert (cfg.train.env.mpc.backend, cfg.train.env.mpc.p_crash_rule) == ("osqp", "slack")
    _check_same_config(cfg, path.parents[1] / "confirm_mpc_single")
    assert cfg.train.net == replace(chosen_net(), ensemble_size=1)  # one network, as run


@pytest.mark.parametrize(
    "config, folder", [("mpc_exact_e10000", "mpc_exact_e10000"), ("protocol_v2", "protocol_v2")]
)
def test_committed_run_configs_still_describe_their_results(config, folder, tmp_path):
    """A later default (e.g. mpc.braking_rule) must not make a committed run unresumable;
    a retired rule (protocol v2's MPC runs: "fixed_point") does, with the commit that ran it."""
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides

    results = Path(__file__).resolve().parents[2] / "results"
    path = results / "configs" / f"{config}.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    _check_same_config(cfg, results / folder)
    if cfg.train.env.mpc.terminal_braking:
        with pytest.raises(ConfigError, match="'fixed_point' .*retired.*git checkout 71f6c18"):
            prepare_reproduction(cfg, tmp_path)
    else:  # the rule it records was never used
        prepare_reproduction(cfg, tmp_path)


def test_table1_puts_each_rate_with_its_interval_beside_the_paper():
    from rlmpc_sumo.experiment.summaries import table1_markdown

    row = {"controller": "mpc", "scenario": "single", "checkpoint": "final", "seeds": 3}
    row |= {"episodes": 900, "ceiling": 0.99, "paper_success_rate": 0.973, "paper_ctr": 0.45}
    for name, (v, lo, hi) in {
        "success_rate": (0.95, 0.93, 0.97),
        "collision_rate": (0.04, 0.02, 0.06),
        "timeout_rate": (0.01, 0.0, 0.02),
        "ctr": (0.8, 0.6, 1.0),
    }.items():
        row |= {name: v, f"{name}_lo": lo, f"{name}_hi": hi}
    best = row | {"checkpoint": "best", "success_rate": 0.5}
    conv = pd.DataFrame(
        {
            "controller": ["mpc"] * 3,
            "scenario": ["single"] * 3,
            "episodes_to_convergence": [6000, 7500, 9000],
        }
    )
    text = table1_markdown(pd.DataFrame([row, best]), conv)
    lines = text.strip().splitlines()
    assert len(lines) == 3  # header, rule, the final checkpoint only
    assert lines[2] == (
        "| MPC | single | 0.950 [0.930, 0.970] | 0.973 | 0.040 [0.020, 0.060] | "
        "0.010 [0.000, 0.020] | 0.800 [0.600, 1.000] | 0.45 | 0.990 | 7,500 [6,000-9,000] | "
        "10,000 | 3 x 300 |"
    )


def test_the_switch_cost_mpc_confirmation_config_resolves(tmp_path):
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides

    path = Path(__file__).resolve().parents[2] / "results/configs/confirm_mpc_switch.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    env = cfg.train.env
    assert (cfg.controllers, cfg.scenarios, cfg.episodes) == (("mpc",), ("single",), 10_000)
    assert env.reward.switch_cost == 0.02 and env.observation.previous_action
    assert env.mpc.terminal_braking and env.mpc.braking_rule == "grow"  # as run: retired
    with pytest.raises(ConfigError, match="'grow' .*retired.*git checkout 71f6c18"):
        prepare_reproduction(cfg, tmp_path)


def test_the_ensemble_mpc_confirmation_config_resolves(tmp_path):
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides

    path = Path(__file__).resolve().parents[2] / "results/configs/confirm_mpc_ensemble.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    env = cfg.train.env
    assert (cfg.controllers, cfg.scenarios, cfg.episodes) == (("mpc",), ("single",), 10_000)
    assert cfg.train.net.ensemble_size == 3 and env.reward.switch_cost == 0.0
    assert env.observation.time_to_cross and env.observation.conflict_gaps  # the default learner
    assert env.mpc.terminal_braking and env.mpc.braking_rule == "grow"  # as run: retired
    with pytest.raises(ConfigError, match="'grow' .*retired.*git checkout 71f6c18"):
        prepare_reproduction(cfg, tmp_path)


def test_the_protocol_v3_config_pins_the_ensemble_learner_and_the_safe_give_way():
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides

    path = Path(__file__).resolve().parents[2] / "results/configs/protocol_v3.toml"
    cfg = with_overrides(ReproduceConfig(), load_toml(path), str(path))
    train, env = cfg.train, cfg.train.env
    assert set(cfg.controllers) == {"sm", "mpc"} and set(cfg.scenarios) == {"single", "double"}
    assert (cfg.seeds, cfg.episodes, train.eval_every, train.eval_episodes) == (
        (1, 2, 3),
        10_000,
        500,
        300,
    )
    assert train.net.ensemble_size == 3 and env.reward.switch_cost == 0.0
    assert env.observation.time_to_cross and env.observation.conflict_gaps
    assert env.mpc.terminal_braking and env.mpc.braking_rule == "tangent"
    assert train.dqn.lr_end == 5e-5 and train.dqn.epsilon_decay_episodes == 5000


def test_the_mask_confirmation_differs_from_protocol_v3_by_the_mask_only():
    from dataclasses import replace
    from pathlib import Path

    from rlmpc_sumo.config import load_toml, with_overrides

    configs = Path(__file__).resolve().parents[2] / "results/configs"
    v3, mask = (
        with_overrides(ReproduceConfig(), load_toml(configs / f"{n}.toml"), n)
        for n in ("protocol_v3", "confirm_mpc_mask")
    )
    assert mask.train.env.infeasible_mask and not v3.train.env.infeasible_mask
    assert (mask.controllers, mask.scenarios) == (("mpc",), ("double",))
    same_env = replace(mask.train.env, infeasible_mask=False)
    assert replace(mask.train, env=same_env) == v3.train
    assert replace(mask, train=v3.train, controllers=v3.controllers, scenarios=v3.scenarios) == v3
