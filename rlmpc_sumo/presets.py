"""Named presets of the env and learner configs: the project's defaults in one place.

- "default": what `rlmpc-sumo train` (and `reproduce`, `gym.make("rlmpc_sumo/Intersection-v0")`)
  runs unless told otherwise: the paper's setup plus the choices measured to be better
  (`chosen_env`, `chosen_dqn`, `chosen_net` say why each was made);
- "paper": the paper's literal setup, as `results/configs/paper_literal.toml` gives it: the
  dataclass defaults (`EnvConfig()`, `DQNConfig()`, `QNetConfig()`: the paper's values and the
  stand-ins for what it leaves open), except two settings it never reads.

Each preset is a function returning the dataclass (`env_config(preset)`, `dqn_config(preset)`,
`net_config(preset)`; the whole training run: `train.trainer.train_config(preset)`). This module
sits low in the layers: it reads only the config dataclasses of env/, control/ and agent/
(and builds the env for gymnasium's entry point, `make_env`).
"""

from collections.abc import Callable
from dataclasses import dataclass

from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.control.constraints import ConstraintConfig
from rlmpc_sumo.control.mpc import MPCConfig
from rlmpc_sumo.env.chosen import (
    chosen_constraints,
    chosen_episode,
    chosen_mpc,
    chosen_prediction,
    chosen_traffic,
)
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.env.observation import ObservationConfig
from rlmpc_sumo.env.safety import SafetyConfig
from rlmpc_sumo.errors import ConfigError

DEFAULT_PRESET = "default"


def chosen_dqn() -> DQNConfig:
    """The learner `train` and `reproduce` use by default: the "ttc3_gaps_lrdecay_e10000"
    variant of the SM ablation (docs/learner.md, results/ablations/): the stand-in learner with
    target syncs every 1,000 updates, 3-step targets and Adam's lr decayed 5e-4 -> 5e-5 over
    10,000 episodes (0.940 over 3 seeds against 0.917 at a constant lr). `DQNConfig()` itself
    keeps the stand-in values of the paper-literal learner (results/configs/paper_literal.toml)."""
    return DQNConfig(target_update_every=1000, n_step=3, lr_decay_episodes=10000, lr_end=5e-5)


def chosen_net() -> QNetConfig:
    """The paper's network, three of them: the ablation's "ttc3_gaps_lrdecay_ensemble3_e10000"
    variant trains three Q-networks on one replay and acts on their mean Q (SM single crossing,
    3 seeds x 10,000 episodes: 0.968 against 0.940 for one network; the MPC confirmation,
    results/confirm_mpc_ensemble: 0.961 against 0.937; docs/learner.md, seventh round).
    `QNetConfig()` itself
    keeps the paper's single network."""
    return QNetConfig(ensemble_size=3)


def chosen_env() -> EnvConfig:
    """The paper's env plus measured choices beyond it: the time-to-cross features on a 3 s
    scale (the ablation's "ttc3" variant: 0.871 over 3 seeds against 0.801 without them) and
    the conflict-order margins ("ttc3_gaps": 0.881 against 0.871; with the lr decay 0.940),
    and the safe MPC give way (held while a car may still be before its crossing, creep
    prediction, braking terminal condition: always give way collides in 9.3 % of the single
    crossing's test episodes instead of 22.7 %, results/give_way_study) with the braking rule
    "tangent" (the same outcomes as "grow", 0.5 % of the steps re-solved instead of 4.8 %:
    solve median 0.28 ms, p99 0.93 ms with random actions, scripts/bench/bench_env.py), in
    issue 46's feasible starts with cars that yield to each other, and the MPC's bounds from
    the intention predictor (protocol v4, chosen on its validation episodes)."""
    return EnvConfig(
        observation=ObservationConfig(time_to_cross=True, time_scale_s=3.0, conflict_gaps=True),
        constraints=chosen_constraints(),
        mpc=chosen_mpc(),
        episode=chosen_episode(),
        traffic=chosen_traffic(),
        prediction=chosen_prediction(),
    )


def paper_env() -> EnvConfig:
    """The paper's env (`EnvConfig()`: 8 features per car slot, a terminal timeout, the
    constant-velocity give way, the stop point p_N + v_N / c), as results/configs/
    paper_literal.toml gives it: that file switches the default preset's choices off, so the
    two settings only they read keep the default preset's values (`time_scale_s` 3 s, read only
    with the time-to-cross features or conflict margins; `braking_rule` "tangent", read only
    with `terminal_braking`): neither changes a paper run."""
    return EnvConfig(
        timeout_terminal=True,
        observation=ObservationConfig(time_to_cross=False, time_scale_s=3.0, conflict_gaps=False),
        constraints=ConstraintConfig(give_way_until_passed=False, creep_speed_mps=0.0),
        mpc=MPCConfig(terminal_braking=False, braking_rule="tangent"),
    )


def chosen_safety() -> SafetyConfig:
    """The layer a trained agent is scored with (env/safety.py), chosen by the safety study
    (results/safety/, docs/results.md "Safety you can quantify"): the infeasible mask with the
    least-violation fallback (protocol v3's MPC agents 0.991 / 0.980 with it, 0.960 / 0.920
    without); no uncertainty gate: at every threshold tried it did not beat the mask alone on
    the validation episodes (single crossing: all 600 succeed either way; double: 583 of 600
    with the mask alone, at most 582 with the gate)."""
    return SafetyConfig(infeasible_mask=True, infeasible_fallback="least_violation")


@dataclass(frozen=True)
class Preset:
    """How a preset builds each config."""

    env: Callable[[], EnvConfig]
    dqn: Callable[[], DQNConfig]
    net: Callable[[], QNetConfig]
    description: str
    safety: Callable[[], SafetyConfig] = SafetyConfig  # the layer it is scored with


PRESETS = {
    "default": Preset(
        chosen_env,
        chosen_dqn,
        chosen_net,
        "what `train` runs by default: the paper plus the measured choices (docs/learner.md)",
        chosen_safety,
    ),
    "paper": Preset(
        paper_env,
        DQNConfig,
        QNetConfig,
        "the paper's literal setup (results/configs/paper_literal.toml)",
    ),
}


def get_preset(name: str = DEFAULT_PRESET) -> Preset:
    """The preset called `name`; an unknown name is a ConfigError listing the known ones."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return PRESETS[name]


def env_config(name: str = DEFAULT_PRESET) -> EnvConfig:
    """The EnvConfig of preset `name`."""
    return get_preset(name).env()


def dqn_config(name: str = DEFAULT_PRESET) -> DQNConfig:
    """The DQNConfig of preset `name`."""
    return get_preset(name).dqn()


def net_config(name: str = DEFAULT_PRESET) -> QNetConfig:
    """The QNetConfig of preset `name` (its n_features follows the observation at training)."""
    return get_preset(name).net()


def safety_config(name: str = DEFAULT_PRESET) -> SafetyConfig:
    """The SafetyConfig of preset `name`: how its trained agents are scored."""
    return get_preset(name).safety()


def make_env(
    preset: str = DEFAULT_PRESET,
    config: EnvConfig | None = None,
    render_mode: str | None = None,
    **overrides,
) -> IntersectionEnv:
    """gymnasium's entry point of ``rlmpc_sumo/Intersection-v0``: the env of `preset` (or of
    `config`) with keyword overrides, nested ones as dicts or dataclasses::

        gym.make(ENV_ID)  # the env `rlmpc-sumo train` trains on
        gym.make(ENV_ID, preset="paper", scenario="double", observation={"time_to_cross": True})
    """
    base = config if config is not None else env_config(preset)
    return IntersectionEnv(base, render_mode=render_mode, **overrides)


make_env.metadata = IntersectionEnv.metadata  # what gym.make reads of an entry point
