"""One config path: presets, `--config`, the commands' options and `--set`, in that order of
precedence, for every command that runs something; gym.make builds the env `train` trains on."""

from pathlib import Path

import gymnasium as gym
import pytest

import rlmpc_sumo
from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.cli_config import parse_sets, parse_value, resolve
from rlmpc_sumo.config import load_toml, to_dict, with_overrides
from rlmpc_sumo.control.constraints import ConstraintConfig
from rlmpc_sumo.control.mpc import MPCConfig
from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.env.observation import ObservationConfig, n_features
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.presets import PRESETS, dqn_config, env_config, net_config
from rlmpc_sumo.sim.cosim import EpisodeConfig
from rlmpc_sumo.sim.traffic import TrafficConfig
from rlmpc_sumo.train.trainer import TrainConfig, resolved, train_config
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig

PAPER_TOML = Path(__file__).resolve().parents[2] / "results/configs/paper_literal.toml"


# --- presets ------------------------------------------------------------------------------
def old_default_train_config() -> TrainConfig:
    """TrainConfig as train/trainer.py assembled it before presets.py (chosen_env, chosen_dqn,
    chosen_net written out), with issue 46's feasible starts in protocol v3's distances and
    protocol v4's prediction (the intention model, raw windows)."""
    near = (45.0, 90.0)
    return TrainConfig(
        env=EnvConfig(
            observation=ObservationConfig(time_to_cross=True, time_scale_s=3.0, conflict_gaps=True),
            constraints=ConstraintConfig(give_way_until_passed=True, creep_speed_mps=3.0),
            mpc=MPCConfig(terminal_braking=True, braking_rule="tangent"),
            episode=EpisodeConfig(
                ego_spawn_distance_m=near,
                feasible_start=True,
                network_speed_limit=True,
                goal_after_junction_m=30.0,
            ),
            traffic=TrafficConfig(
                spawn_distance_m=near,
                feasible_start=True,
                see_each_other=True,
                sm=SlidingModeConfig(brake_envelope_mps2=2.5),
            ),
            prediction=PredictionConfig(model="intention", mode_threshold=0.1, delta=0.05),
        ),
        dqn=DQNConfig(target_update_every=1000, n_step=3, lr_decay_episodes=10000, lr_end=5e-5),
        net=QNetConfig(ensemble_size=3),
    )


def test_the_default_preset_is_the_old_explicit_construction():
    old = to_dict(old_default_train_config())
    assert to_dict(train_config("default")) == old
    assert to_dict(train_config()) == old
    assert to_dict(TrainConfig()) == old  # TrainConfig's defaults are the default preset's
    assert to_dict(ReproduceConfig().train) == old
    assert to_dict(env_config()) == old["env"] and to_dict(dqn_config()) == old["dqn"]
    assert to_dict(net_config()) == old["net"]


def test_the_paper_preset_is_the_paper_literal_file():
    file = load_toml(PAPER_TOML)
    assert to_dict(train_config("paper")) == to_dict(with_overrides(TrainConfig(), file["train"]))
    reproduction = with_overrides(ReproduceConfig(), file, str(PAPER_TOML))
    assert to_dict(ReproduceConfig(train=train_config("paper"))) == to_dict(reproduction)
    # the dataclass defaults, but for one setting only the default preset's choices read
    assert dqn_config("paper") == DQNConfig() and net_config("paper") == QNetConfig()
    paper = env_config("paper")
    assert paper.observation.time_scale_s == 3.0 and paper.mpc.braking_rule == "tangent"
    unread = {"observation": {"time_scale_s": 10.0}}
    assert to_dict(with_overrides(paper, unread)) == to_dict(EnvConfig())
    assert n_features(paper.observation) == 8 and n_features(env_config().observation) == 12


def test_presets_are_fresh_objects_and_an_unknown_one_is_named():
    assert set(PRESETS) == {"default", "paper"}
    a, b = env_config(), env_config()
    assert a == b and a is not b and a.observation is not b.observation
    with pytest.raises(ConfigError, match="unknown preset 'nope'; choose from default, paper"):
        train_config("nope")


# --- gym.make -----------------------------------------------------------------------------
def test_gym_make_builds_the_env_train_trains_on():
    env = gym.make(rlmpc_sumo.ENV_ID)
    try:
        trained = resolved(TrainConfig())
        assert env.unwrapped.cfg == trained.env
        assert env.observation_space.shape == (4, trained.net.n_features) == (4, 12)
    finally:
        env.close()
    env = gym.make(rlmpc_sumo.ENV_ID, preset="paper")
    try:
        assert env.unwrapped.cfg == train_config("paper").env
        assert env.observation_space.shape == (4, 8)
    finally:
        env.close()


def test_gym_make_keywords_override_with_nested_dicts_or_dataclasses():
    env = gym.make(rlmpc_sumo.ENV_ID, scenario="double", controller="sm")
    assert (env.unwrapped.cfg.scenario, env.unwrapped.cfg.controller) == ("double", "sm")
    assert env.unwrapped.cfg.observation == env_config().observation  # the rest: the preset's
    env.close()
    env = gym.make(rlmpc_sumo.ENV_ID, preset="paper", observation={"time_to_cross": True})
    cfg = env.unwrapped.cfg
    assert cfg.observation.time_to_cross and not cfg.observation.conflict_gaps
    assert env.observation_space.shape == (4, 10)
    env.close()
    env = gym.make(rlmpc_sumo.ENV_ID, observation=ObservationConfig(), controller="sm")
    assert env.unwrapped.cfg.observation == ObservationConfig()
    assert env.observation_space.shape == (4, 8)
    env.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"observation": {"time_to_cros": 1}}, r"observation: unknown key\(s\) \['time_to_cros'\]"),
        ({"scenari": "double"}, r"unknown key\(s\) \['scenari'\]"),
        ({"observation": {"time_to_cross": "yes"}}, "observation.time_to_cross: expected true"),
    ],
)  # fmt: skip
def test_gym_make_bad_keywords_are_a_config_error_naming_the_key(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        gym.make(rlmpc_sumo.ENV_ID, **kwargs)


# --- --set parsing and precedence ---------------------------------------------------------
@pytest.mark.parametrize(
    "text, value",
    [
        ("3", 3),
        ("1e-4", 1e-4),
        ("-0.5", -0.5),
        ("true", True),
        ("false", False),
        ('["take_way", "give_way"]', ["take_way", "give_way"]),
        ("[1, 2]", [1, 2]),
        ('"two words"', "two words"),
        ("double", "double"),  # not TOML: the string itself
        ("results/x.toml", "results/x.toml"),
        ("", ""),
        ("{time_to_cross = true}", {"time_to_cross": True}),
        ("1\nother = 2", "1\nother = 2"),  # one value, never a second key
    ],
)
def test_set_values_are_toml_else_strings(text, value):
    assert parse_value(text) == value and type(parse_value(text)) is type(value)


def test_set_items_nest_by_dotted_key_and_a_later_one_wins():
    sets = parse_sets(
        [
            "dqn.lr=1e-4",
            "env.observation.time_to_cross=false",
            "env.scenario=double",
            'eval_fixed_actions=["take_way"]',
            "dqn.lr=2e-4",
            " seed = 7 ",
        ]
    )
    assert sets == {
        "dqn": {"lr": 2e-4},
        "env": {"observation": {"time_to_cross": False}, "scenario": "double"},
        "eval_fixed_actions": ["take_way"],
        "seed": 7,
    }
    cfg, _ = resolve(
        TrainConfig(), sets=["dqn.n_step=1", "env.observation={conflict_gaps = false}"]
    )
    assert cfg.dqn.n_step == 1 and not cfg.env.observation.conflict_gaps
    assert cfg.env.observation.time_to_cross  # an inline table merges into the preset's
    for bad in ("dqn.lr", "=3", "dqn..lr=3", ".lr=3"):
        with pytest.raises(ConfigError, match="expected KEY=VALUE"):
            parse_sets([bad])


def test_precedence_preset_file_options_set(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("episodes = 5\nseed = 4\n[dqn]\nn_step = 2\ngamma = 0.9\nlr = 1e-3\n")
    given = {"episodes": 7, "dqn": {"gamma": 0.95, "lr": 2e-3}}  # the command's options
    cfg, merged = resolve(train_config("paper"), toml, given, ["dqn.lr=3e-3"])
    assert cfg.dqn.target_update_every == 5000 and cfg.dqn.n_step == 2  # preset < file
    assert cfg.seed == 4 and cfg.episodes == 7 and cfg.dqn.gamma == 0.95  # file < options
    assert cfg.dqn.lr == 3e-3  # options < --set
    assert cfg.env == env_config("paper")  # untouched: the preset's
    assert merged == {"episodes": 7, "seed": 4, "dqn": {"n_step": 2, "gamma": 0.95, "lr": 3e-3}}


@pytest.mark.parametrize(
    "sets, message",
    [
        (["dqn.lrx=1"], "--set dqn.lrx: unknown key of dqn (DQNConfig); did you mean lr?"),
        (["env.observation.ttc=1"], "--set env.observation.ttc: unknown key of env.observation"),
        (["bogus=1"], "--set bogus: unknown key of TrainConfig; keys: episodes, seed,"),
        (["dqn.lr=fast"], "--set: dqn.lr: expected a number, got 'fast'"),
        (["env.decision_steps=true"], "--set: env.decision_steps: expected an integer"),
        (["dqn=3"], "--set: dqn: expected a mapping"),
    ],
)
def test_unknown_keys_and_bad_values_name_the_key(sets, message):
    with pytest.raises(ConfigError) as err:
        resolve(TrainConfig(), sets=sets)
    assert message in str(err.value)


def test_the_option_tables_name_real_keys_and_their_defaults_are_the_configs():
    from rlmpc_sumo import cli as cli_mod
    from rlmpc_sumo.episode_replay import ReplayConfig
    from rlmpc_sumo.rollout.simulate import SimulateConfig
    from rlmpc_sumo.train.evaluate import EvaluateConfig

    for command, table, cfg in (
        ("train", cli_mod.TRAIN_OPTIONS, TrainConfig()),
        ("reproduce", cli_mod.REPRODUCE_OPTIONS, ReproduceConfig()),
        ("simulate", cli_mod.SIMULATE_OPTIONS, SimulateConfig()),
        ("evaluate", cli_mod.EVALUATE_OPTIONS, EvaluateConfig()),
        ("replay", cli_mod.REPLAY_OPTIONS, ReplayConfig()),
    ):
        params = {p.name: p for p in cli_mod.cli.commands[command].params}
        assert {"config_file", "sets"} <= set(params), command
        for name, path in table.items():
            value = to_dict(cfg)
            for key in path:
                value = value[key]  # a KeyError: the table names a key the config lacks
            default = params[name].default
            if default is None or isinstance(value, (list, tuple)):
                continue  # "default: the checkpoint's / config"; lists: test_reproduce
            assert default == value, (command, name)
    for command in ("train", "reproduce", "replay", "sweep"):
        assert "preset" in {p.name for p in cli_mod.cli.commands[command].params}
    assert "sets" in {p.name for p in cli_mod.cli.commands["sweep"].params}


def test_a_sweep_takes_a_preset_under_its_file_and_set_over_it(tmp_path):
    from rlmpc_sumo.experiment.variants import variant_configs

    spec = tmp_path / "s.toml"
    spec.write_text(
        "[common.train.dqn]\nn_step = 2\n[variants.a]\n[variants.b.train.dqn]\nn_step = 4\n"
    )
    base = ReproduceConfig(train=train_config("paper"))
    configs = variant_configs(spec, base)
    assert [c.train.dqn.n_step for c in configs.values()] == [2, 4]
    assert all(c.train.net.ensemble_size == 1 for c in configs.values())  # the paper's
    assert variant_configs(spec)["a"].train.net.ensemble_size == 3  # the default preset's
    over = {n: resolve(c, sets=["train.dqn.n_step=5"])[0] for n, c in configs.items()}
    assert [c.train.dqn.n_step for c in over.values()] == [5, 5]
