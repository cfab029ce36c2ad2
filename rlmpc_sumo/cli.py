"""The `rlmpc-sumo` command line. Every project error ends as one message and exit code 2."""

import errno
import sys
from pathlib import Path

import click

from rlmpc_sumo import __version__
from rlmpc_sumo.analysis.cli import analyze
from rlmpc_sumo.cli_config import config_options, options_given, resolve
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.scenario.ood_sets import TEST_SETS

# rollout processes per run: each holds a SUMO and a torch copy (~0.5 GB); beyond this a typo
# (--workers 1000) would spawn processes until memory runs out
MAX_WORKERS = 64
# DQNConfig.learning_starts of both presets, for the help (importing it would load torch)
LEARNING_STARTS = 5000


def tensorboard_option(where: str):
    """--tensorboard (a flag): TensorBoard scalars into `where` (record/scalars.py)."""
    return click.option(
        "--tensorboard",
        is_flag=True,
        default=False,  # TrainConfig.tensorboard, EvaluateConfig.tensorboard
        help=f"Also write TensorBoard scalars into {where} (the tensorboard extra: "
        'pip install -e ".[tensorboard]"); `tensorboard --logdir` on it shows them.',
    )


def _names(ctx, param, value):
    """'tripinfo, fcd' -> ("tripinfo", "fcd") (the command checks the names)."""
    return None if value is None else tuple(v.strip() for v in value.split(",") if v.strip())


def sumo_output_option(f):
    """--sumo-output NAMES: SUMO's own output files, one set per episode (SumoConfig.outputs)."""
    return click.option(
        "--sumo-output",
        "sumo_output",
        default=None,
        callback=_names,
        metavar="NAMES",
        help="Also SUMO's own output files, comma-separated from tripinfo, fcd, collision: one "
        "set per episode, OUT/sumo/episode_K.tripinfo.xml etc. (SumoConfig.outputs).",
    )(f)


def safety_layer_options(default: str):
    """--infeasible-mask/--no-infeasible-mask and --infeasible-fallback (EnvConfig), `default`
    where not given (evaluate, replay: each change from training announced)."""

    def decorate(f):
        f = click.option(
            "--infeasible-fallback",
            type=click.Choice(["all", "least_violation"]),  # intersection_env.INFEASIBLE_FALLBACKS
            default=None,
            help="With the infeasible mask, when every action is infeasible: allow them all, or "
            f"only the least_violation one (EnvConfig.infeasible_fallback). Default: {default}.",
        )(f)
        return click.option(
            "--infeasible-mask/--no-infeasible-mask",
            default=None,
            help="Also mask the actions whose MPC problem is infeasible (EnvConfig."
            f"infeasible_mask; MPC ego only). Default: {default}.",
        )(f)

    return decorate


# what `main` says on Ctrl-C: the running command's advice (set as it starts, `_on_interrupt`)
_INTERRUPT = {"advice": lambda: "interrupted"}


def _on_interrupt(advice) -> None:
    """`advice()`: the line `main` prints if this command is interrupted (read then, so it can
    look at what is on disk)."""
    _INTERRUPT["advice"] = advice


def _train_interrupted(out: Path) -> str:
    if (Path(out) / "checkpoints" / "latest.pt").is_file():
        return (
            "interrupted: finished episodes are on disk; continue the run with "
            f"`rlmpc-sumo train --out {out} --resume` (and the same options)"
        )
    return (
        "interrupted before the run's first checkpoint: there is nothing to continue from; "
        "re-run the same command (without --resume) to start it over"
    )


def _batch_interrupted(out: Path, what: str) -> str:
    return (
        f"interrupted: the finished episodes are in {out}/episodes.csv and trips.csv; {what} "
        "does not resume: re-run the command with a new --out for all of them"
    )


_REPEAT_INTERRUPTED = (
    "interrupted: finished runs, evaluations and baselines are on disk; re-run the same "
    "command to continue (each run from its last checkpoint)"
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rlmpc-sumo")
def cli() -> None:
    """Learning when to drive in intersections: DQN decisions, MPC control, SUMO traffic."""


@cli.group()
def scenarios() -> None:
    """Scenario specs and their SUMO networks."""


@scenarios.command("generate")
@click.argument("specs", nargs=-1)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder to write into (default: next to each spec, in sumo_scenarios/).",
)
def scenarios_generate(specs: tuple[str, ...], out: Path | None) -> None:
    """Regenerate SUMO files for SPECS (names or .toml paths; default: all committed). A spec
    naming an existing network ([network] file = ...) is prepared: its routes, sumocfg and
    measured conflict zones."""
    from rlmpc_sumo.scenario.catalog import scenario_folder
    from rlmpc_sumo.scenario.geometry import read_geometry
    from rlmpc_sumo.scenario.network import generate_network
    from rlmpc_sumo.scenario.own_network import prepare_own_network
    from rlmpc_sumo.scenario.spec import NetworkScenarioSpec, available_scenarios, resolve_spec

    for name in specs or available_scenarios():
        spec = resolve_spec(name)
        folder = (out / spec.name) if out else scenario_folder(spec, name)
        if isinstance(spec, NetworkScenarioSpec):
            geo = prepare_own_network(spec, folder)
            _describe_own(spec, geo, folder)
            continue
        generate_network(spec, folder)
        geo = read_geometry(spec, folder)
        points = ", ".join(f"{c.p_cross_ego_m:.2f}" for c in geo.crossings)
        click.echo(f"{spec.name}: {folder} (crossing points on the ego route [m]: {points})")


def _describe_own(spec, geo, folder: Path) -> None:
    """What `scenarios generate` measured on an own network, one line per conflict zone."""
    click.echo(f"{spec.name}: {folder} (ego route {geo.ego_route_length_m:.1f} m)")
    for c in geo.crossings:
        if c.kind == "merge":
            click.echo(
                f"  crossing {c.index}: route {' '.join(c.route_edges)} joins the ego's lanes at "
                f"{c.p_cross_ego_m:.2f} m, a merge (zone from {c.p_cross_ego_m - c.ego_enter_m:.2f}"
                f" m of the ego's front; {c.p_cross_own_m:.2f} m along its own route)"
            )
            continue
        click.echo(
            f"  crossing {c.index}: route {' '.join(c.route_edges)} meets the ego at "
            f"{c.p_cross_ego_m:.2f} m (zone {c.p_cross_ego_m - c.ego_enter_m:.2f}-"
            f"{c.p_cross_ego_m + c.ego_clear_m:.2f} m of the ego's front; "
            f"{c.p_cross_own_m:.2f} m along its own route)"
        )
    if geo.traffic_lights:
        click.echo(
            f"  traffic lights {', '.join(geo.traffic_lights)}: switched off in every run "
            "(the junction runs unsignalised; the agent decides who goes first)"
        )


@scenarios.command("list")
def scenarios_list() -> None:
    """List the committed scenarios and the families (--scenario NAME takes either)."""
    from rlmpc_sumo.scenario.catalog import FAMILIES
    from rlmpc_sumo.scenario.spec import SCENARIO_DIR, available_scenarios, resolve_spec

    names = available_scenarios()
    width = max(map(len, [*names, *FAMILIES]))
    for name in names:
        click.echo(f"{name:{width}s} {resolve_spec(name).description}")
    for name, members in FAMILIES.items():
        click.echo(f"{name:{width}s} Family: one of {', '.join(members)}, drawn per episode.")
    examples = sorted((SCENARIO_DIR / "examples").glob("*.toml"))
    if examples:
        click.echo("Own-network examples (--scenario PATH; README, 'Your own intersection'):")
    for path in examples:
        shown = path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path
        click.echo(f"  {shown}  {resolve_spec(str(path)).description}")


@scenarios.command("check")
@click.argument("spec")
@click.option("--episodes", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True)
@click.option(
    "--controller",
    type=click.Choice(["mpc", "sm"]),
    default="mpc",
    show_default=True,
    help="Ego controller (sm: faster, a rougher ceiling).",
)
@config_options("CheckConfig", "[env] with its tables", "env.traffic.max_cars=2")
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Also keep the report (check.md, check.json, run.json) and each fixed action's "
    "episodes (actions/ACTION/episodes.csv) here.",
)
@click.pass_context
def scenarios_check(ctx, spec, config_file, sets, out, **options) -> None:
    """Before training: run every fixed action on the same sampled episodes of SPEC (a name,
    family or .toml path) in the default preset's env and print the hindsight ceiling,
    'give way' collisions and their times, background collisions, spawn ranges and conflict
    zones. Exit 1 when the scenario is degenerate (ceiling < 0.9, or 'give way' collides in the
    first 2 s of more than 2 % of the episodes)."""
    import tempfile

    from rlmpc_sumo.rollout.scenario_check import CheckConfig, report_lines, run_check

    given = options_given(ctx, {"spec": spec, **options}, CHECK_OPTIONS)
    cfg, _ = resolve(CheckConfig(), config_file, given, sets)
    with tempfile.TemporaryDirectory(prefix="rlmpc_check_") as tmp:
        summary = run_check(cfg, out if out is not None else Path(tmp) / "check")
    for line in report_lines(summary):
        click.echo(line)
    if out is not None:
        click.echo(f"wrote {out}/check.md, check.json and actions/*/episodes.csv")
    if summary["degenerate"]:
        ctx.exit(1)


# command-line option -> its place in CheckConfig
CHECK_OPTIONS = {
    "spec": ("scenario",),
    "episodes": ("episodes",),
    "seed": ("seed",),
    "controller": ("env", "controller"),
}


@cli.command()
@click.option(
    "--scenario",
    default="single",
    show_default=True,
    help="Scenario name, family ('double') or .toml path.",
)
@click.option("--episodes", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True)
@click.option(
    "--ego",
    "ego_policy",
    default="constant_speed",
    show_default=True,
    help="Scripted profile (constant_speed, constant_accel, stop) or controller (mpc, sm).",
)
@click.option(
    "--action",
    default="random",
    show_default=True,
    help="For --ego mpc|sm: take_way, give_way, follow_1..follow_4 or random.",
)
@sumo_output_option
@config_options("SimulateConfig", "[sumo], [traffic], [episode] tables", "traffic.max_cars=2")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Run folder.")
@click.pass_context
def simulate(ctx, config_file, sets, out: Path, **options) -> None:
    """Headless batch simulation; writes episodes.csv and trips.csv into OUT."""
    from rlmpc_sumo.rollout.simulate import SimulateConfig
    from rlmpc_sumo.rollout.simulate import simulate as run

    _on_interrupt(lambda: _batch_interrupted(out, "a simulation batch"))
    given = options_given(ctx, options, SIMULATE_OPTIONS)
    cfg, _ = resolve(SimulateConfig(), config_file, given, sets)
    counts = run(cfg, out)
    click.echo(
        f"wrote {out}/episodes.csv and trips.csv: {sum(counts.values())} episode"
        f"{'s' * (sum(counts.values()) != 1)}, {counts['success']} succeeded, "
        f"{counts['collision']} collided, {counts['timeout']} timed out"
    )


# command-line option -> its place in SimulateConfig
SIMULATE_OPTIONS = {
    "scenario": ("scenario",),
    "episodes": ("episodes",),
    "seed": ("seed",),
    "ego_policy": ("ego_policy",),
    "action": ("action",),
    "sumo_output": ("sumo", "outputs"),
}


@cli.command()
@click.option(
    "--scenario",
    default="single",
    show_default=True,
    help="Scenario name, family ('double': d_cross drawn per episode) or .toml path.",
)
@click.option("--controller", type=click.Choice(["mpc", "sm"]), default="mpc", show_default=True)
@click.option(
    "--episodes",
    type=click.IntRange(min=1),
    default=1000,
    show_default=True,
    help="Training episodes in total (with --resume too: the run's total, not more to add).",
)
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True)
@click.option(
    "--workers",
    type=click.IntRange(min=0, max=MAX_WORKERS),
    default=0,
    show_default=True,
    help="Rollout processes (0: one per CPU core).",
)
@click.option(
    "--eval-every",
    type=click.IntRange(min=1),
    default=300,
    show_default=True,
    help="Training episodes between evaluations (and one at the end).",
)
@click.option(
    "--eval-episodes",
    type=click.IntRange(min=1),
    default=300,
    show_default=True,
    help="Greedy episodes per evaluation; the first also runs each --eval-fixed-actions "
    "action on them once.",
)
@click.option(
    "--decision-steps",
    type=click.IntRange(min=1),
    default=6,
    show_default=True,
    help="SUMO steps (33 ms) per DQN decision.",
)
@click.option(
    "--epsilon-decay-episodes",
    type=click.IntRange(min=1),
    default=None,
    help="Episodes over which epsilon falls to its final value (default: config).",
)
@click.option(
    "--learning-starts",
    type=click.IntRange(min=0),
    default=None,
    help="Transitions in the replay before learning starts (default: the preset's, "
    f"{LEARNING_STARTS:,}; at ~15 a training episode, learning starts after ~"
    f"{LEARNING_STARTS // 15:,} episodes).",
)
@click.option(
    "--eval-fixed-actions",
    default=None,
    help="Comma-separated fixed actions run once on the evaluation episodes for the hindsight "
    "diagnostics ('' = none; default: all six).",
)
@tensorboard_option("the run folder")
@config_options("TrainConfig", "[dqn], [env], [net] tables", "dqn.lr=1e-4", preset=True)
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Run folder.")
@click.option("--resume", is_flag=True, help="Continue the run in OUT from its latest checkpoint.")
@click.pass_context
def train(ctx, config_file, preset, sets, out, resume, **options) -> None:
    """Train a DQN decision policy headless; writes a run folder with CSVs and checkpoints."""

    from rlmpc_sumo.presets import DEFAULT_PRESET
    from rlmpc_sumo.train.trainer import load_run_config, resolved, train_config, with_free_settings
    from rlmpc_sumo.train.trainer import train as run

    _on_interrupt(lambda: _train_interrupted(out))
    if options["eval_fixed_actions"] is not None:
        names = options["eval_fixed_actions"].split(",")
        options["eval_fixed_actions"] = [n.strip() for n in names if n.strip()]
    saved = load_run_config(out) if resume else None
    base = saved if saved is not None and preset is None else train_config(preset or DEFAULT_PRESET)
    given = options_given(ctx, options, TRAIN_OPTIONS)
    cfg, _ = resolve(base, config_file, given, sets)
    if saved is not None:  # only the episodes and settings that change no result may change
        _refuse_changes_on_resume(saved, resolved(with_free_settings(cfg, saved)), out)
    trainer = run(cfg, out, resume=resume)
    click.echo(_last_evaluation(out, untrained=trainer.agent.n_updates == 0))
    files = [
        name
        for name in ("train_episodes.csv", "evals.csv", "eval_fixed_actions.csv", "timing.json")
        if (out / name).is_file()
    ]
    ckpts = [p.name for p in sorted((out / "checkpoints").glob("*.pt"))]
    done = f"{out} (complete, unchanged)" if trainer.complete else f"wrote {out}"
    click.echo(f"{done}: {', '.join(files)}; checkpoints/ {', '.join(ckpts)}")


def _last_evaluation(out: Path, untrained: bool) -> str:
    """The run's result: its last evaluation's rates (evals.csv), as `evaluate` names them."""
    import pandas as pd

    e = pd.read_csv(Path(out) / "evals.csv").iloc[-1]
    line = (
        f"last evaluation, after {int(e.after_episodes):,} training episodes "
        f"({int(e.n_episodes):,} greedy episodes): success rate {e.success_rate:.3f} "
        f"[{e.success_rate_lo:.3f}, {e.success_rate_hi:.3f}], collision rate "
        f"{e.collision_rate:.3f}, timeout rate {e.timeout_rate:.3f}"
    )
    return line + ("; the network is untrained (no learner update)" if untrained else "")


# command-line option -> its place in TrainConfig
TRAIN_OPTIONS = {
    "scenario": ("env", "scenario"),
    "controller": ("env", "controller"),
    "decision_steps": ("env", "decision_steps"),
    "episodes": ("episodes",),
    "seed": ("seed",),
    "workers": ("workers",),
    "eval_every": ("eval_every",),
    "eval_episodes": ("eval_episodes",),
    "epsilon_decay_episodes": ("dqn", "epsilon_decay_episodes"),
    "learning_starts": ("dqn", "learning_starts"),
    "eval_fixed_actions": ("eval_fixed_actions",),
    "tensorboard": ("tensorboard",),
}


def _refuse_changes_on_resume(saved, wanted, out: Path) -> None:
    """--resume continues a run as configured: only --episodes (and --tensorboard, an output
    setting, and worker_niceness, a process priority) may change."""
    from rlmpc_sumo.config import differences, to_dict

    changed = differences(to_dict(saved), to_dict(wanted))
    if changed:
        raise click.UsageError(
            f"--resume continues {out} with its saved settings, and only --episodes may "
            f"change (and --tensorboard, --set worker_niceness); these options would change it: "
            f"{'; '.join(changed)}. Drop them, or train into a new --out folder."
        )


@cli.command()
@click.option("--checkpoint", type=click.Path(path_type=Path), required=True)
@click.option("--scenario", default=None, help="Default: the scenario it was trained on.")
@click.option(
    "--controller",
    type=click.Choice(["mpc", "sm"]),
    default=None,
    help="Default: the controller it was trained with.",
)
@click.option("--episodes", type=click.IntRange(min=1), default=300, show_default=True)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=2019,
    show_default=True,
    help="Evaluation seed set (2019 is the training runs' evaluation set).",
)
@click.option(
    "--workers", type=click.IntRange(min=0, max=MAX_WORKERS), default=0, show_default=True
)
@click.option(
    "--switch-margin",
    type=click.FloatRange(min=0.0),
    default=None,
    help="Act with this hysteresis margin (DQNConfig.switch_margin). Default: the checkpoint's.",
)
@safety_layer_options("the checkpoint's")
@click.option(
    "--gate-threshold",
    type=click.FloatRange(min=0.0),
    default=None,
    help="The uncertainty gate: replace a greedy action on which the Q-ensemble's members "
    "disagree more than this (DQNConfig.gate_threshold, gate_measure; 0: off). Default: the "
    "checkpoint's.",
)
@click.option(
    "--test-set",
    type=click.Choice(list(TEST_SETS)),
    default=None,
    help="Evaluate on a named out-of-distribution test set: the traffic or the scenario "
    "changed, the agent not (scenario/ood_sets.py). Default: in_distribution.",
)
@click.option(
    "--decisions",
    is_flag=True,
    default=False,
    help="Also write decisions.csv: per decision the allowed actions, each action's mean Q "
    "and the members' standard deviation, the action and whether the gate fired.",
)
@tensorboard_option("OUT (per episode, and the rates and diagnostics at the checkpoint's episodes)")
@sumo_output_option
@config_options(
    "EvaluateConfig (episodes, seed, workers, and the checkpoint's env and dqn)",
    "[env], [dqn] tables",
    "env.observation.sight_range_m=80",
)
@click.option("--out", type=click.Path(path_type=Path), required=True)
@click.pass_context
def evaluate(ctx, checkpoint, config_file, sets, out, **options) -> None:
    """Greedy evaluation of a checkpoint; writes episodes.csv, trips.csv, summary.json.
    Its env and learner are the checkpoint's, with the command's overrides (each announced)."""
    from rlmpc_sumo.train.evaluate import checkpoint_evaluation, format_summary
    from rlmpc_sumo.train.evaluate import evaluate as run

    _on_interrupt(lambda: _batch_interrupted(out, "an evaluation"))
    given = options_given(ctx, options, EVALUATE_OPTIONS)
    cfg, _ = resolve(checkpoint_evaluation(checkpoint), config_file, given, sets)
    summary = run(
        checkpoint,
        out,
        episodes=cfg.episodes,
        seed=cfg.seed,
        workers=cfg.workers,
        env=cfg.env,
        dqn=cfg.dqn,
        tensorboard=cfg.tensorboard,
        decisions=cfg.decisions,
        test_set=cfg.test_set,
    )
    click.echo(format_summary(summary))


# command-line option -> its place in EvaluateConfig
EVALUATE_OPTIONS = {
    "scenario": ("env", "scenario"),
    "controller": ("env", "controller"),
    "episodes": ("episodes",),
    "seed": ("seed",),
    "workers": ("workers",),
    "switch_margin": ("dqn", "switch_margin"),
    "gate_threshold": ("dqn", "gate_threshold"),
    "infeasible_mask": ("env", "infeasible_mask"),
    "infeasible_fallback": ("env", "infeasible_fallback"),
    "test_set": ("test_set",),
    "decisions": ("decisions",),
    "tensorboard": ("tensorboard",),
    "sumo_output": ("env", "sumo", "outputs"),
}


@cli.command()
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Results folder.")
@click.option("--seeds", default="1,2,3", show_default=True, help="Comma-separated seeds.")
@click.option(
    "--episodes",
    type=click.IntRange(min=1),
    default=10_000,
    show_default=True,
    help="Training episodes per run.",
)
@click.option("--eval-every", type=click.IntRange(min=1), default=300, show_default=True)
@click.option("--eval-episodes", type=click.IntRange(min=1), default=300, show_default=True)
@click.option(
    "--workers", type=click.IntRange(min=0, max=MAX_WORKERS), default=0, show_default=True
)
@click.option("--controllers", default="sm,mpc", show_default=True)
@click.option("--scenarios", default="single,double", show_default=True)
@click.option("--epsilon-decay-episodes", type=click.IntRange(min=1), default=None)
@tensorboard_option("each run's and evaluation's folder")
@config_options(
    "ReproduceConfig", "[train.dqn], [train.env] tables", "train.dqn.lr=1e-4", preset=True
)
@click.option("--summary-only", is_flag=True, help="Only rebuild the tables and the figure.")
@click.option(
    "--backend",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="Where the runs go: local processes, or Ray tasks (the [ray] extra).",
)
@click.option("--address", default=None, help="Ray cluster address (default: a local one).")
@click.option(
    "--parallel",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Local backend: runs side by side (each with --workers rollout workers).",
)
@click.pass_context
def reproduce(
    ctx, out, config_file, preset, sets, summary_only, backend, address, parallel, **options
) -> None:
    """Train and evaluate SM and MPC agents on single and double crossings (paper, Table I).
    Re-running the same command resumes: finished runs and evaluations are skipped."""
    from rlmpc_sumo.errors import ConfigError
    from rlmpc_sumo.experiment.protocol import ReproduceConfig
    from rlmpc_sumo.experiment.runners import reproduce as run_all
    from rlmpc_sumo.experiment.summaries import summarise
    from rlmpc_sumo.presets import DEFAULT_PRESET
    from rlmpc_sumo.train.metrics import CTR_MEANING
    from rlmpc_sumo.train.trainer import train_config

    _on_interrupt(lambda: _REPEAT_INTERRUPTED)
    for name in ("seeds", "controllers", "scenarios"):
        options[name] = [v.strip() for v in options[name].split(",") if v.strip()]
    try:
        options["seeds"] = [int(s) for s in options["seeds"]]
    except ValueError:
        raise ConfigError(
            f"--seeds must be comma-separated integers, got {options['seeds']}"
        ) from None
    if not options["seeds"] or min(options["seeds"]) < 0:
        raise ConfigError("--seeds needs at least one seed, each >= 0 (e.g. --seeds 1,2,3)")
    given = options_given(ctx, options, REPRODUCE_OPTIONS)
    if "eval_episodes" in given:  # the same number for the training evaluations
        given.setdefault("train", {})["eval_episodes"] = given["eval_episodes"]
    base = ReproduceConfig(train=train_config(preset or DEFAULT_PRESET))
    cfg, _ = resolve(base, config_file, given, sets)
    for c in cfg.controllers:
        if c not in ("sm", "mpc"):
            raise ConfigError(f"unknown controller {c!r} in --controllers; use sm and/or mpc")
    if summary_only:
        summarise(cfg, out)
    else:
        run_all(cfg, out, backend=backend, parallel=parallel, address=address)
    click.echo(f"wrote {out}/table.md, table.csv, curves.png, convergence.csv, dcross.csv")
    click.echo((Path(out) / "table.md").read_text())
    click.echo(CTR_MEANING)


@cli.command()
@click.option(
    "--config",
    "config_file",
    type=click.Path(path_type=Path),
    required=True,
    help="Sweep file: [common], [variants.NAME] and/or [grid] tables.",
)
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Results folder.")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--address", default=None, help="Ray cluster address (default: a local one).")
@click.option(
    "--parallel",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Local backend: runs side by side.",
)
@click.option("--variants", default="", help="Comma-separated subset of the variants, in order.")
@click.option("--summary-only", is_flag=True, help="Only rebuild the tables and the figures.")
@tensorboard_option("each run's and evaluation's folder (train.tensorboard of every variant)")
@config_options(
    "ReproduceConfig (of every variant)", "", "episodes=600", preset=True, config_file=False
)
def sweep(
    config_file, out, backend, address, parallel, variants, summary_only, tensorboard, preset, sets
):
    """Run every variant x seed of a sweep file as independent tasks; one table across them.
    Re-running the same command resumes: finished runs and evaluations are skipped.
    Precedence: --preset < the file's [common] < its variant's table < --set."""
    from rlmpc_sumo.experiment.protocol import ReproduceConfig
    from rlmpc_sumo.experiment.runners import sweep as run
    from rlmpc_sumo.experiment.summaries import summarise_sweep
    from rlmpc_sumo.experiment.variants import select_variants, variant_configs
    from rlmpc_sumo.presets import DEFAULT_PRESET
    from rlmpc_sumo.train.metrics import CTR_MEANING
    from rlmpc_sumo.train.trainer import train_config

    _on_interrupt(lambda: _REPEAT_INTERRUPTED)
    base = ReproduceConfig(train=train_config(preset or DEFAULT_PRESET))
    configs = variant_configs(config_file, base)
    if tensorboard:  # before the --set items, which win over every other option
        sets = ("train.tensorboard=true", *sets)
    configs = {name: resolve(cfg, sets=sets)[0] for name, cfg in configs.items()}
    chosen = select_variants(configs, variants, config_file)
    if summary_only:
        summarise_sweep(chosen, out)
    else:
        run(chosen, out, backend, parallel, address)
    click.echo((out / "table.md").read_text())
    click.echo(CTR_MEANING)


# command-line option -> its place in ReproduceConfig
REPRODUCE_OPTIONS = {
    "seeds": ("seeds",),
    "episodes": ("episodes",),
    "eval_episodes": ("eval_episodes",),
    "eval_every": ("train", "eval_every"),
    "workers": ("workers",),
    "controllers": ("controllers",),
    "scenarios": ("scenarios",),
    "epsilon_decay_episodes": ("train", "dqn", "epsilon_decay_episodes"),
    "tensorboard": ("train", "tensorboard"),
}


@cli.group()
def plot() -> None:
    """Figures."""


@plot.command("intentions")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="PNG file.")
def plot_intentions(out: Path) -> None:
    """Speed profiles of the three background intentions approaching a crossing."""
    from rlmpc_sumo.view.curves import plot_intentions as draw

    click.echo(_wrote_figure(draw(out)))


@plot.command("curve")
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="PNG file.")
def plot_curve(run_dirs, out: Path) -> None:
    """Evaluation success rate against training episodes for one or several runs."""
    from rlmpc_sumo.view.curves import plot_training_curves

    click.echo(_wrote_figure(plot_training_curves(list(run_dirs), out)))


@cli.command()
@click.option(
    "--checkpoint",
    type=click.Path(path_type=Path),
    default=None,
    help="Replay this policy's greedy episode (else --ego and --action).",
)
@click.option("--scenario", default=None, help="Default: the checkpoint's (or single).")
@click.option(
    "--ego",
    "controller",
    type=click.Choice(["mpc", "sm"]),
    default=None,
    help="Ego controller. Default: the checkpoint's.",
)
@click.option(
    "--action",
    default=None,
    help="Without --checkpoint: a fixed action (take_way, give_way, follow_1..4, random).",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=2019,
    show_default=True,
    help="The evaluation's seed (rlmpc-sumo evaluate --seed; a reproduction's test set: 7).",
)
@click.option(
    "--episode",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Episode index within that evaluation.",
)
@click.option("--gui", is_flag=True, help="Run the episode in sumo-gui (needs a display).")
@click.option("--hide-intentions", is_flag=True, help="Draw background cars in grey.")
@safety_layer_options("the checkpoint's (without one, the preset's)")
@click.option(
    "--fps",
    type=click.FloatRange(min=0.1),
    default=5.0,
    show_default=True,
    help="GIF frames (decisions) per second.",
)
@sumo_output_option
@config_options(
    "ReplayConfig (seed, episode, action, fps, and the env)",
    "[env] tables",
    "env.observation.sight_range_m=80",
    preset=True,
)
@click.option("--out", type=click.Path(path_type=Path), required=True)
@click.pass_context
def replay(
    ctx, checkpoint, gui, hide_intentions, config_file, preset, sets, out, **options
) -> None:
    """Re-simulate one evaluation episode: episode.gif, space_time.png, episode.csv.
    The env is the checkpoint's, or without one the preset's, with the command's overrides."""
    from rlmpc_sumo.episode_replay import replay as run
    from rlmpc_sumo.episode_replay import replay_config

    given = options_given(ctx, options, REPLAY_OPTIONS)
    cfg, overrides = resolve(replay_config(checkpoint, preset), config_file, given, sets)
    chosen = "controller" in overrides.get("env", {})  # no default ego without a checkpoint
    row = run(
        out,
        cfg.seed,
        cfg.episode,
        checkpoint,
        None,
        cfg.env.controller if chosen else None,
        cfg.action,
        gui,
        hide_intentions,
        cfg.fps,
        env=cfg.env,
    )
    episode, seed = cfg.episode, cfg.seed
    click.echo(
        f"episode {episode} (seed {seed}): {row['outcome']} after {row['episode_time_s']:.2f} s, "
        f"actions {row['action_sequence']}; wrote {out}/episode.gif, space_time.png, episode.csv"
    )


# command-line option -> its place in ReplayConfig
REPLAY_OPTIONS = {
    "scenario": ("env", "scenario"),
    "controller": ("env", "controller"),
    "action": ("action",),
    "seed": ("seed",),
    "episode": ("episode",),
    "fps": ("fps",),
    "infeasible_mask": ("env", "infeasible_mask"),
    "infeasible_fallback": ("env", "infeasible_fallback"),
    "sumo_output": ("env", "sumo", "outputs"),
}
cli.add_command(analyze)


def _wrote_figure(path: Path) -> str:
    """`wrote PATH`, with the format when the name does not say it."""
    return f"wrote {path}" + (
        "" if path.suffix else " (PNG: the name has no suffix to choose a format)"
    )


# errors of writing results: the user can fix them (free space, permissions)
OUTPUT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM}


def main() -> None:
    """Entry point: usage errors as click prints them, project errors as one line, exit 2."""
    try:
        code = cli.main(standalone_mode=False)
    except click.ClickException as exc:  # bad option or value
        exc.show()
        sys.exit(exc.exit_code)
    except RlmpcError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except OSError as exc:
        if exc.errno not in OUTPUT_ERRNOS:
            raise
        click.echo(
            f"error: cannot write {exc.filename or 'the output'}: {exc.strerror} (disk full, "
            "a file size limit, or a folder made read-only?). Every finished episode is on "
            "disk; fix it, then re-run (a training run resumes with `rlmpc-sumo train --out "
            "DIR --resume`, a reproduction or sweep with the same command)",
            err=True,
        )
        sys.exit(2)
    except (KeyboardInterrupt, click.exceptions.Abort):
        click.echo(_INTERRUPT["advice"](), err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
