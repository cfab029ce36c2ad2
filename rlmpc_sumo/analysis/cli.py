"""`rlmpc-sumo analyze ...`: one subcommand per analysis module of this package (added to the
main command line in rlmpc_sumo/cli.py). The modules are imported when their command runs."""

import sys
from pathlib import Path

import click

from rlmpc_sumo.errors import ConfigError

# rollout processes for the mask study's evaluations (as rlmpc_sumo.cli.MAX_WORKERS, which
# imports this module)
MAX_WORKERS = 64


def results_option(what: str = "A `rlmpc-sumo reproduce` output folder."):
    return click.option(
        "--results",
        type=click.Path(path_type=Path),
        required=True,
        metavar="FOLDER",
        help=what,
    )


def _folder_option(name: str, help_text: str):
    return click.option(
        name, type=click.Path(path_type=Path), default=None, metavar="FOLDER", help=help_text
    )


def out_option(files: str):
    return _folder_option(
        "--out", f"Also write {files} into this folder (created if missing). Default: print only."
    )


def study_out_option(contents: str):
    """--out of a study that runs its evaluations there (needed)."""
    return _folder_option("--out", f"(Needed.) The study folder: {contents}.")


def workers_option(default: int):
    return click.option(
        "--workers",
        type=click.IntRange(min=1, max=MAX_WORKERS),
        default=default,
        show_default=True,
        help="Rollout processes per evaluation.",
    )


force_option = click.option(
    "--force",
    is_flag=True,
    help="Overwrite files in --out whose content would change (without it: refused, and "
    "nothing is written).",
)
which_option = click.option(
    "--which",
    type=click.Choice(["final", "best"]),
    default="final",
    show_default=True,
    help="Which checkpoints' evaluations.",
)
seed_set_option = click.option(
    "--seed-set",
    type=click.Choice(["test", "validation"]),
    default="test",
    show_default=True,
    help="The reproduction's test episodes (test_seed: what results are reported on) or its "
    "validation ones (eval_seed: what a choice is made on).",
)


class AnalysisGroup(click.Group):
    """A missing input file (an evaluation without its episodes.csv, ...) is one message."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except FileNotFoundError as exc:
            raise ConfigError(
                f"{exc.filename} not found: the folder lacks a file this analysis reads (an "
                "unfinished run or evaluation?)"
            ) from None


@click.group(cls=AnalysisGroup)
def analyze() -> None:
    """Analyses of finished results folders: tables and reports from their CSVs.

    Each reads the folder given with --results and prints its result; failures, baselines
    and memory only print. The others write files only with --out FOLDER, into FOLDER
    (created if missing; mask and safety also run their missing evaluations there): a file
    already there with the same content is left alone, one whose content would change is
    refused (nothing is written) unless --force is given. So a committed table is re-made
    with --out naming its results folder, and is never rewritten by default.
    """


def _emit(text: str, files: dict[str, str], out: Path | None, force: bool) -> None:
    """Print `text`; with `out`, write `files` there and name them on stderr. stdout is the
    table alone (the committed file's bytes); a CTR column's definition goes to stderr."""
    from rlmpc_sumo.analysis.output import write_files

    if out is not None:
        written = write_files(out, files, force)
        for name in files:
            state = "wrote" if out / name in written else "unchanged"
            click.echo(f"{state} {out / name}", err=True)
    click.echo(text, nl=False)
    if "CTR" in text:
        from rlmpc_sumo.train.metrics import CTR_MEANING

        click.echo(CTR_MEANING, err=True)


@analyze.command(short_help="Table I beside the paper's, with the mask's rows.")
@results_option()
@out_option("table1_full.md")
@force_option
def table1(results: Path, out: Path | None, force: bool) -> None:
    """Table I of a reproduction beside the paper's, with the infeasible mask's rows, each
    cell copied from the CSV that made it (table.csv, convergence.csv and the mask study's
    infeasible_mask*/table_final.csv)."""
    from rlmpc_sumo.analysis import table1 as analysis

    _emit(*analysis.analyse(results), out, force)


@analyze.command(short_help="MPC against SM (or against --against), paired.")
@results_option()
@which_option
@click.option(
    "--against",
    type=click.Path(path_type=Path),
    default=None,
    metavar="FOLDER",
    help="Another `reproduce` folder on the same test episodes: each agent minus itself there.",
)
@out_option("compare_agents.md (with --against: compare_against_<its name>.md)")
@force_option
def compare(results: Path, which: str, against: Path | None, out: Path | None, force) -> None:
    """MPC minus SM success and collision rate, paired on the same test episodes (bootstrap
    over the episodes and each agent's seeds), and the episodes every seed fails. With
    --against: each agent's checkpoints here minus those in the other folder."""
    from rlmpc_sumo.analysis import compare as analysis

    _emit(*analysis.analyse(results, which, against), out, force)


@analyze.command("learning-speed", short_help="Learning curves read at fixed budgets.")
@results_option()
@click.option(
    "--budgets",
    default="500,1000,2000,5000",
    show_default=True,
    help="Training episodes, comma-separated.",
)
@out_option("learning_speed.md and learning_speed.csv")
@force_option
def learning_speed(results: Path, budgets: str, out: Path | None, force: bool) -> None:
    """Success of the training evaluations after each budget of episodes, and their mean up
    to the last, per scenario and agent, pooled over the finished seeds, and MPC minus SM."""
    from rlmpc_sumo.analysis import learning_speed as analysis

    _emit(*analysis.analyse(results, analysis.parse_budgets(budgets)), out, force)


@analyze.command(short_help="Failure rates by situation (prints).")
@results_option()
@click.option(
    "--which",
    type=click.Choice(["final", "best", "baselines"]),
    default="final",
    show_default=True,
    help="The checkpoints' evaluations, or the fixed-action baselines.",
)
def failures(results: Path, which: str) -> None:
    """Outcome shares by spawn distance and speed, number of cars, take-way car present and
    d_cross, and the intention of the car hit. Writes nothing."""
    from rlmpc_sumo.analysis import failures as analysis

    click.echo(analysis.report(results, which), nl=False)


@analyze.command(short_help="Policies' actions and wins against fixed ones (prints).")
@results_option()
def baselines(results: Path) -> None:
    """Per evaluation: the share of each action, switches per episode, and the test episodes
    won and lost against each fixed-action baseline. Writes nothing."""
    from rlmpc_sumo.analysis import baselines as analysis

    click.echo(analysis.report(results), nl=False)


@analyze.command(short_help="Memory growth of training runs (prints).")
@click.option(
    "--results",
    "runs",
    type=click.Path(path_type=Path),
    metavar="RUN",
    multiple=True,
    required=True,
    help="A training run folder (with memory.csv); repeat for several. Only read.",
)
@click.option(
    "--warmup",
    type=click.IntRange(min=0),
    default=None,
    help="Episodes to skip (default: 2 x the run's replay capacity).",
)
def memory(runs: tuple[Path, ...], warmup: int | None) -> None:
    """Learner and worker RSS after warm-up per run: start, end, range, growth. Writes
    nothing."""
    from rlmpc_sumo.analysis import memory as analysis

    click.echo(analysis.table(list(runs), warmup), nl=False)


@analyze.command(short_help="The infeasible mask study (runs evaluations).")
@click.option(
    "--results",
    type=click.Path(path_type=Path),
    required=True,
    metavar="FOLDER",
    help="A `rlmpc-sumo reproduce` output folder: its MPC checkpoints are scored with the "
    "mask. Written to only when --out names it.",
)
@which_option
@click.option(
    "--workers",
    type=click.IntRange(min=0, max=MAX_WORKERS),
    default=1,
    show_default=True,
    help="Rollout processes per evaluation (0: one per CPU core).",
)
@click.option("--no-baselines", is_flag=True, help="Skip the baselines without a DQN.")
@click.option(
    "--fallback",
    type=click.Choice(["all", "least_violation"]),
    default="all",
    show_default=True,
    help="EnvConfig.infeasible_fallback; not 'all': the study folder is "
    "infeasible_mask_<fallback>/.",
)
@click.option(
    "--trained-with-mask",
    type=click.Path(path_type=Path),
    default=None,
    metavar="FOLDER",
    help="A `reproduce` folder of MPC agents trained with the mask, on the same test "
    "episodes (only read).",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    metavar="FOLDER",
    help="Run the missing evaluations and baselines into FOLDER/infeasible_mask[_<fallback>]/ "
    "(those --results has are copied there first, unless FOLDER is --results) and write the "
    "tables there. Default: print the tables from what is on disk; write nothing.",
)
@force_option
def mask(results, which, workers, no_baselines, fallback, trained_with_mask, out, force) -> None:
    """Score every MPC checkpoint with the infeasible mask on the test episodes, beside the
    same checkpoints without it, the SM agent and the baselines without a DQN, with paired
    differences (table_<which>.md / .csv, dcross_<which>.csv)."""
    from rlmpc_sumo.analysis import mask as analysis
    from rlmpc_sumo.analysis.output import require_folder

    require_folder(results, "a `rlmpc-sumo reproduce` output folder")
    text, files = analysis.study(
        results, which, workers, fallback, trained_with_mask, not no_baselines, out
    )
    _emit(text, files, out, force)


@analyze.command(short_help="Safety layers in and out of distribution (runs evaluations).")
@results_option("A `rlmpc-sumo reproduce` output folder with final checkpoints (only read).")
@study_out_option(
    "its evaluations (validation/, test/, rules/; the missing ones are run, the finished "
    "kept), thresholds.json and the tables"
)
@workers_option(2)
@click.option(
    "--validation-episodes", type=click.IntRange(min=1), default=200, show_default=True,
    help="Per seed and gate threshold (validation seed 2019).",
)  # fmt: skip
@click.option(
    "--test-episodes", type=click.IntRange(min=1), default=300, show_default=True,
    help="Per seed, in distribution (the reproduction's test seed).",
)  # fmt: skip
@click.option(
    "--ood-episodes", type=click.IntRange(min=1), default=100, show_default=True,
    help="Per seed and out-of-distribution test set.",
)  # fmt: skip
@force_option
def safety(results, out, workers, validation_episodes, test_episodes, ood_episodes, force):
    """The final checkpoints behind no safety layer, the infeasible mask, and the mask with the
    uncertainty gate (its threshold chosen per scenario on validation episodes), on the
    in-distribution test episodes and the out-of-distribution test sets, beside the rules
    "take way unless masked" and a random allowed action (safety.md, safety.csv,
    tradeoff.csv, paired.csv)."""
    from rlmpc_sumo.analysis import safety as analysis
    from rlmpc_sumo.analysis.output import require_folder

    require_folder(results, "a `rlmpc-sumo reproduce` output folder", ("config.json",))
    if out is None:
        raise ConfigError("give --out FOLDER: the study's evaluations are run and kept there")
    cfg = analysis.StudyConfig(validation_episodes, test_episodes, ood_episodes, workers)
    text, files = analysis.study(results, out, cfg)
    _emit(text, files, out, force)


@analyze.command(short_help="The main job's table (brief and committed agent).")
@click.option(
    "--run",
    type=click.Path(path_type=Path),
    default=Path("runs/quickstart"),
    show_default=True,
    metavar="FOLDER",
    help="The main job's output folder (bash scripts/main.sh).",
)
@results_option("The committed reproduction the agent comes from.")
def quickstart(run: Path, results: Path) -> None:
    """The brief agent the main job trained and the committed MPC agent of --results (single
    crossing, seed 1, with the infeasible mask and the least-violation fallback) on the same
    test episodes, beside always take way and the paper; checks that the committed agent's
    episodes re-ran exactly (exit code 1 if not)."""
    from rlmpc_sumo.analysis import quickstart as analysis

    text, reproduced = analysis.analyse(run, results)
    click.echo(text, nl=False)
    if not reproduced:
        sys.exit(1)


@analyze.command(short_help="Constant velocity against intention prediction (runs).")
@click.option(
    "--scenario", default="single", show_default=True,
    help="Scenario name, family (double) or an own network's .toml spec.",
)  # fmt: skip
@click.option("--episodes", type=click.IntRange(min=1), default=100, show_default=True)
@click.option(
    "--seed", type=int, default=7, show_default=True,
    help="Episode seed set (7: the test set, 2019: validation; the fit used 100, its "
    "calibration 200).",
)  # fmt: skip
@click.option(
    "--fit", "fit_file", type=click.Path(path_type=Path), default=None, metavar="JSON",
    help="Fitted parameters and calibration (default: the packaged default_fit.json).",
)  # fmt: skip
@click.option("--delta", type=float, default=0.05, show_default=True, help="Miscoverage.")
@click.option(
    "--threshold", type=float, default=0.1, show_default=True,
    help="A mode binds once its probability reaches this.",
)  # fmt: skip
@out_option(
    "summary.txt, prediction.png and CSVs (errors, coverage, belief, belief_distance, reliability)"
)
@force_option
def prediction(scenario, episodes, seed, fit_file, delta, threshold, out, force) -> None:
    """Record the cars of held-out episodes of the default env (the MPC ego, a random allowed
    action per decision) and score both predictors: zone entry/exit time error against the
    look-ahead (median, p95), coverage of the calibrated windows against 1 - delta per
    intention and horizon bucket, the belief's accuracy, Brier score and reliability. The
    rate of decisions with every action infeasible needs the predictor in the MPC: not here."""
    from rlmpc_sumo.analysis import prediction as analysis
    from rlmpc_sumo.prediction import PredictionConfig

    cfg = PredictionConfig(
        model="intention", delta=delta, mode_threshold=threshold,
        fit_file=None if fit_file is None else str(fit_file),
    )  # fmt: skip
    text, files, png = analysis.analyse(scenario, episodes, seed, cfg)
    _emit(text, files, out, force)
    if out is not None:
        click.echo(f"wrote {analysis.write_figure(out, png, force)}", err=True)


@analyze.command(short_help="Agents and rules under each prediction (runs them).")
@results_option("A `rlmpc-sumo reproduce` output folder with final MPC checkpoints (only read).")
@study_out_option(
    "<prediction>/agents/, <prediction>/rules/ (the missing evaluations are run, the finished "
    "kept) and the tables"
)
@click.option(
    "--predictions",
    default="constant_velocity,intention,intention_calibrated",
    show_default=True,
    help="Comma-separated; constant_velocity (what the others are paired against) must be one.",
)
@click.option(
    "--episodes", type=click.IntRange(min=1), default=None,
    help="Test episodes per seed. Default: the reproduction's eval_episodes (300).",
)  # fmt: skip
@workers_option(1)
@seed_set_option
@force_option
def rescore(results, out, predictions, episodes, workers, seed_set, force) -> None:
    """The final MPC checkpoints with the default safety layer (the infeasible mask, the
    least-violation fallback) and the rules "take way unless masked" and a random allowed
    action, on the test (or validation) episodes under each prediction (EnvConfig.prediction),
    paired against constant velocity (rescore.md, rescore.csv, paired.csv). No retraining."""
    from rlmpc_sumo.analysis import rescore as analysis
    from rlmpc_sumo.analysis.output import require_folder

    require_folder(results, "a `rlmpc-sumo reproduce` output folder", ("config.json",))
    if out is None:
        raise ConfigError("give --out FOLDER: the study's evaluations are run and kept there")
    chosen = tuple(p.strip() for p in predictions.split(",") if p.strip())
    text, files = analysis.study(results, out, chosen, episodes, workers, seed_set=seed_set)
    _emit(text, files, out, force)


@analyze.command("sumo-drivers", short_help="Agents and rules among SUMO's drivers (runs them).")
@results_option("A `rlmpc-sumo reproduce` output folder with final checkpoints (only read).")
@_folder_option(
    "--safety",
    "(Needed.) Its safety study (`rlmpc-sumo analyze safety`): the in-distribution episodes "
    "each evaluation is paired with (only read).",
)
@study_out_option(
    "its evaluations (test/, rules/; the missing ones are run, the finished kept) and the tables"
)
@click.option(
    "--episodes", type=click.IntRange(min=1), default=100, show_default=True,
    help="Test episodes per seed and test set (the first of the safety study's).",
)  # fmt: skip
@workers_option(1)
@force_option
def sumo_drivers(results, safety, out, episodes, workers, force) -> None:
    """The final checkpoints (MPC with the infeasible mask and the least-violation fallback, SM
    as trained) and the rules "take way unless masked" and a random allowed action among SUMO's
    own drivers (the test sets sumo_drivers and sumo_impatient), paired with the same episodes
    under the scripted cars (sumo_drivers.md, sumo_drivers.csv). No retraining."""
    from rlmpc_sumo.analysis import sumo_drivers as analysis
    from rlmpc_sumo.analysis.output import require_folder

    require_folder(results, "a `rlmpc-sumo reproduce` output folder", ("config.json",))
    if out is None or safety is None:
        raise ConfigError(
            "give --safety FOLDER and --out FOLDER (the study runs its evaluations there)"
        )
    text, files = analysis.study(results, safety, out, episodes, workers)
    _emit(text, files, out, force)


@analyze.command(short_help="Agent against a random allowed action (runs them).")
@results_option("A `rlmpc-sumo reproduce` output folder with final MPC checkpoints (only read).")
@study_out_option(
    "runs/ (one folder per scenario's random rule and seed's agent; the missing ones are run, "
    "the finished kept), the tables and the record of the command"
)
@click.option(
    "--episodes", type=click.IntRange(min=1), default=None,
    help="Test episodes per seed. Default: the reproduction's eval_episodes (300).",
)  # fmt: skip
@workers_option(1)
@force_option
def learned(results, out, episodes, workers, force) -> None:
    """The final MPC checkpoints (greedy) and a random allowed action, both with the default
    safety layer, on the same test episodes: per decision the action, the allowed set and the
    state (decisions.csv.gz), per episode the outcome (outcomes.csv), and learned.md (action
    mix, where the agent leaves take way, paired outcomes and time to cross)."""
    from rlmpc_sumo.analysis import learned as analysis
    from rlmpc_sumo.analysis.output import require_folder

    require_folder(results, "a `rlmpc-sumo reproduce` output folder", ("config.json",))
    if out is None:
        raise ConfigError("give --out FOLDER: the episodes are run and kept there")
    text, files, decisions = analysis.study(results, out, episodes, workers)
    _emit(text, files, out, force)
    state = (
        "wrote" if analysis.write_bytes(out / "decisions.csv.gz", decisions, force) else "unchanged"
    )
    click.echo(f"{state} {out / 'decisions.csv.gz'}", err=True)


@analyze.command(short_help="Agents against rules and fixed actions (runs the rules).")
@results_option("A `rlmpc-sumo reproduce` output folder with final MPC evaluations (only read).")
@study_out_option("rules/ (the rule batches; the missing ones are run, the finished kept), tables")
@force_option
def rules(results, out, force) -> None:
    """The final MPC agents against "take way unless masked", a random allowed action (behind
    the reproduction's safety layer) and every fixed action, paired on its test episodes
    (rules.md, rules.csv)."""
    from rlmpc_sumo.analysis import rules as analysis
    from rlmpc_sumo.analysis.output import require_folder

    require_folder(results, "a `rlmpc-sumo reproduce` output folder", ("config.json",))
    if out is None:
        raise ConfigError("give --out FOLDER: the rule batches are run and kept there")
    text, files = analysis.study(results, out)
    _emit(text, files, out, force)


@analyze.command(short_help="Agents scored in another reproduction's world (runs them).")
@results_option("A `rlmpc-sumo reproduce` output folder with final checkpoints (only read).")
@_folder_option(
    "--env-of",
    "(Needed.) Another reproduction folder: its world (SUMO, traffic, episodes), test seed set "
    "and test episodes are used (only read).",
)
@study_out_option(
    "evals/ (one evaluation per final checkpoint; the missing ones are run, the finished "
    "kept), config.json and transfer.md"
)
@click.option(
    "--episodes", type=click.IntRange(min=1), default=None,
    help="Test episodes per checkpoint. Default: those of --env-of (its eval_episodes).",
)  # fmt: skip
@workers_option(1)
@seed_set_option
@force_option
def transfer(results, env_of, out, episodes, workers, seed_set, force) -> None:
    """The final checkpoints of --results (MPC behind the infeasible mask with the
    least-violation fallback, SM as trained), each with its own observation, controller and
    prediction, on the test episodes of --env-of: OUT then pairs with --env-of in `analyze
    compare --results ENV_OF --against OUT`."""
    from rlmpc_sumo.analysis import transfer as analysis
    from rlmpc_sumo.analysis.output import require_folder

    what = "a `rlmpc-sumo reproduce` output folder"
    require_folder(results, what, ("config.json",))
    if env_of is None:
        raise ConfigError("give --env-of FOLDER: the reproduction whose episodes are used")
    require_folder(env_of, what, ("config.json",))
    if out is None:
        raise ConfigError("give --out FOLDER: the evaluations are run and kept there")
    text, files = analysis.study(results, env_of, out, episodes, workers, seed_set=seed_set)
    _emit(text, files, out, force)
