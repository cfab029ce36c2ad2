"""`rlmpc-sumo replay`: re-simulate one evaluation episode and draw it.

Episode K of an evaluation with seed S (`rlmpc-sumo evaluate --seed S`, or a reproduction's
test set, seed 7) is re-run exactly: the same env config (the checkpoint's, with the same
--scenario / --controller overrides), the same episode seed `episode_seed(S, K)` and the same
greedy policy code (`rollout.workers.AgentPolicy`). Without a checkpoint, `--ego` and
`--action` replay a fixed action as `rlmpc-sumo simulate` / the reproduction baselines run it.
Writes OUT/episode.gif (one frame before each decision and one of the end state),
OUT/space_time.png (view/space_time.py), OUT/episode.csv (the per-step trace,
view/trace.py) and OUT/summary.json (the episode's row of episodes.csv).
"""

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.presets import DEFAULT_PRESET, env_config
from rlmpc_sumo.rollout.episodes import FixedPolicy, episode_rng, episode_seed, run_episode
from rlmpc_sumo.rollout.simulate import with_output_dir
from rlmpc_sumo.rollout.workers import AgentPolicy, Job
from rlmpc_sumo.rundir import prepare_run_dir, relative_path, strict_json, write_run_info
from rlmpc_sumo.sim.sumo_session import check_outputs
from rlmpc_sumo.train.evaluate import deployed, evaluation_configs, load_policy
from rlmpc_sumo.view.render_modes import has_display
from rlmpc_sumo.view.space_time import draw_space_time
from rlmpc_sumo.view.trace import TRACE_COLUMNS


@dataclass
class ReplayConfig:
    """What `rlmpc-sumo replay` re-runs: episode `episode` of the evaluation with seed `seed`,
    in `env` (a checkpoint's, or for a fixed action a preset's), drawn at `fps`."""

    seed: int = 2019  # the evaluation's seed (a reproduction's test set: 7)
    episode: int = 0  # episode index within that evaluation
    action: str | None = None  # without a checkpoint: the fixed action replayed
    fps: float = 5.0  # GIF frames (decisions) per second
    env: EnvConfig = field(default_factory=env_config)  # the env the episode runs in


def replay_config(checkpoint: Path | None = None, preset: str | None = None) -> ReplayConfig:
    """The ReplayConfig before the command's overrides: the checkpoint's env, or the preset's
    (for a fixed action)."""
    if checkpoint is None:
        return ReplayConfig(env=env_config(preset or DEFAULT_PRESET))
    if preset is not None:
        raise ConfigError(
            "--preset chooses the env of a fixed-action replay; a checkpoint replays in its own "
            "(leave out --preset, or change a setting with --set env.KEY=VALUE)"
        )
    return ReplayConfig(env=deployed(load_policy(Path(checkpoint))[1])[0])


def _setup(checkpoint, scenario, controller, action, seed, episode, env):
    """(env config, policy factory, policy name) for the replayed episode."""
    if checkpoint is not None:
        if action is not None:
            raise ConfigError("--action replays a fixed action; leave out --checkpoint")
        agent, train_cfg = load_policy(Path(checkpoint))
        scored_env, scored_dqn = deployed(train_cfg)  # its safety layer: the mask, the gate
        env_cfg, agent.cfg = evaluation_configs(  # as evaluate: each change from training said
            train_cfg, scenario, controller, None, None, None, env or scored_env, scored_dqn,
            doing="replaying",
        )  # fmt: skip
        job = Job(episode, episode_seed(seed, episode), 0.0, "dqn_greedy", seed)
        return env_cfg, lambda: AgentPolicy(agent, job), "dqn_greedy"
    if controller is None or action is None:
        raise ConfigError("give --checkpoint, or --ego (mpc or sm) and --action")
    base = env or env_config()
    env_cfg = replace(base, scenario=scenario or base.scenario, controller=controller)
    policy = FixedPolicy(action, episode_rng(seed, episode))  # validates the action name
    return env_cfg, lambda: policy, f"{controller}:{action}"


def replay(
    out: Path,
    seed: int,
    episode: int,
    checkpoint: Path | None = None,
    scenario: str | None = None,
    controller: str | None = None,
    action: str | None = None,
    gui: bool = False,
    hide_intentions: bool = False,
    fps: float = 5.0,
    env: EnvConfig | None = None,
    show_progress: bool = True,
) -> dict:
    """Replay the episode into `out`; `env` replaces the checkpoint's env (or, for a fixed
    action, the default preset's); `scenario` and `controller` override it. `show_progress`:
    a counter of the decisions on stderr, then the figure being written."""
    from PIL import Image

    if episode < 0 or seed < 0:
        raise ConfigError("--seed and --episode must be >= 0")
    if fps <= 0:
        raise ConfigError(f"--fps must be > 0, got {fps}")
    if gui and not has_display():
        raise ConfigError(
            "--gui needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); leave it "
            "out to write the GIF and the space-time diagram instead"
        )
    env_cfg, make_policy, name = _setup(
        checkpoint, scenario, controller, action, seed, episode, env
    )
    if gui:
        env_cfg = replace(env_cfg, sumo=replace(env_cfg.sumo, gui=True, backend="traci"))
    check_outputs(env_cfg.sumo.outputs)  # before the folder is made
    env_cfg = replace(env_cfg, sumo=with_output_dir(env_cfg.sumo, out))
    out = prepare_run_dir(Path(out))
    info = {
        "checkpoint": None if checkpoint is None else relative_path(checkpoint),
        "episode": episode,
        "action": action,
        "env": env_cfg,
    }
    write_run_info(out, json.loads(json.dumps(info, default=_as_dict)), seed)
    env = IntersectionEnv(env_cfg, render_mode="rgb_array")
    env.trace, env.show_intentions = [], not hide_intentions
    frames = []
    # the episode's length is not known ahead: a counter, not a bar (seconds per decision)
    bar = tqdm(desc="replaying", unit=" decisions", disable=not show_progress)
    try:
        inner = make_policy()

        def policy(obs, mask):
            frames.append(env.render())
            bar.update()
            return inner(obs, mask)

        result = run_episode(env, policy, episode, episode_seed(seed, episode), name, seed)
        frames.append(env.render())
        trace = pd.DataFrame(env.trace, columns=TRACE_COLUMNS)
        trace.to_csv(out / "episode.csv", index=False)
        label = f"{env.scenario_spec.name}, {name}, seed {seed} episode {episode}"
        bar.set_postfix_str("drawing space_time.png")
        draw_space_time(trace, env, label, out / "space_time.png")
        bar.set_postfix_str("writing episode.gif")
        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            out / "episode.gif",
            save_all=True,
            append_images=images[1:],
            duration=int(1000 / fps),
            loop=0,
        )
    finally:
        env.close()
        bar.close()
    row = dict(result.episode_row)
    (out / "summary.json").write_text(strict_json(row, indent=2, default=str) + "\n")
    return row


def _as_dict(obj):
    import dataclasses

    return dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else str(obj)
