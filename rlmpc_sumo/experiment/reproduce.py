"""`rlmpc-sumo reproduce`: the paper's comparison (Table I, Fig. 6) with our own runs.

For controller in (sm, mpc), scenario in (single, double) and each seed: train (resuming an
unfinished run), then evaluate the final and the best checkpoint on one fixed set of greedy
test episodes (seed 7, different from the seed set 2019 the training evaluations use to pick
best.pt, so the best checkpoint is not scored on the episodes that selected it). From those:
- table.csv / table.md: success, collision, timeout rate and CTR per controller and scenario,
  with 95% intervals from a two-level bootstrap (seeds, then episodes within seeds), and the
  paper's figures beside them;
- curves.png: evaluation success rate against training episodes, mean and min-max over seeds;
- convergence.csv: episodes to convergence per run = the first evaluation whose success rate is
  within `tolerance` (1 point) of the run's final plateau (mean of its last 3 evaluations);
- dcross.csv: success rate per d_cross for the double crossing (the paper does not give it).
Every step skips what is already on disk, so an interrupted reproduction resumes run by run.
"""

import json
import shutil
import sys
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from rlmpc_sumo.agent.dqn import read_checkpoint  # noqa: E402
from rlmpc_sumo.config import differences, from_dict, to_dict  # noqa: E402
from rlmpc_sumo.control.mpc import check_braking_rule  # noqa: E402
from rlmpc_sumo.env.intersection_env import ACTION_NAMES  # noqa: E402
from rlmpc_sumo.errors import ConfigError  # noqa: E402
from rlmpc_sumo.rollout.simulate import run_action_batch  # noqa: E402
from rlmpc_sumo.rundir import write_run_info  # noqa: E402
from rlmpc_sumo.scenario.catalog import load_scenarios  # noqa: E402
from rlmpc_sumo.train.evaluate import evaluate, trained_episodes  # noqa: E402
from rlmpc_sumo.train.trainer import TrainConfig, train  # noqa: E402

PAPER = {  # Tram et al. 2019, Table I
    ("sm", "single"): {"success_rate": 0.961, "ctr": 0.72},
    ("sm", "double"): {"success_rate": 0.909, "ctr": 0.93},
    ("mpc", "single"): {"success_rate": 0.973, "ctr": 0.45},
    ("mpc", "double"): {"success_rate": 0.952, "ctr": 0.76},
}
PAPER_CONVERGENCE = {"sm": 4e4, "mpc": 1e4}  # episodes (paper, Fig. 6 text)


@dataclass
class ReproduceConfig:
    """The whole comparison."""

    seeds: tuple[int, ...] = (1, 2, 3)  # training seeds per controller and scenario
    episodes: int = 10_000  # training episodes per run
    eval_episodes: int = 300  # greedy episodes per final/best evaluation (paper protocol)
    eval_seed: int = 2019  # fixed seed set of the evaluations during training (selects best.pt)
    test_seed: int = 7  # a different fixed seed set for the final/best evaluation: best.pt was
    # chosen on the eval_seed set, so scoring it there again would be biased upwards
    workers: int = 0  # rollout processes per run; 0 = one per core
    controllers: tuple[str, ...] = ("sm", "mpc")  # agents compared
    scenarios: tuple[str, ...] = ("single", "double")  # double: d_cross drawn per episode
    baseline_actions: tuple[str, ...] = ACTION_NAMES  # fixed-action policies scored on the
    # same test episodes: what the DQN must beat; all six give the hindsight ceiling
    convergence_tolerance: float = 0.01  # within 1 point of the final plateau
    bootstrap_samples: int = 2000  # resamples for the intervals
    train: TrainConfig = field(default_factory=TrainConfig)  # everything else of a run


def run_name(controller: str, scenario: str, seed: int) -> str:
    return f"{controller}_{scenario}_s{seed}"


def _finished(run: Path, episodes: int) -> bool:
    """final.pt is written once a run has trained and evaluated all its episodes; it is small
    and committed, so a finished run is recognised without its (uncommitted) latest.pt."""
    path = run / "checkpoints" / "final.pt"
    if not path.is_file():
        return False
    extra = read_checkpoint(path)["extra"]
    return extra.get("next_episode") == episodes and extra.get("last_eval_at") == episodes


def prepare_reproduction(cfg: ReproduceConfig, out: Path) -> None:
    """Refuse a folder made with other settings; write config.json and run.json."""
    out = Path(out)
    for scenario in cfg.scenarios:  # an unknown scenario fails here, before any file exists
        load_scenarios(scenario)
    if "mpc" in cfg.controllers:  # a retired braking rule, before any run starts
        check_braking_rule(cfg.train.env.mpc)
    _check_same_config(cfg, out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    write_run_info(out, cfg, cfg.seeds[0])


def run_all(
    cfg: ReproduceConfig,
    out: Path,
    show_progress: bool = True,
    backend: str = "local",
    parallel: int = 1,
    address: str | None = None,
) -> dict:
    """Every run and baseline of the protocol (as `sweep.py` tasks), then the tables."""
    from rlmpc_sumo.experiment.sweep import reproduction_tasks, run_tasks

    out = Path(out)
    prepare_reproduction(cfg, out)
    # seed-major order: an unfinished reproduction already compares every cell on some seeds
    run_tasks(reproduction_tasks(cfg, out), backend, parallel, address, show_progress)
    return summarise(cfg, out)


def _holds_results(out: Path) -> bool:
    """Whether any run, evaluation or baseline of the folder has written a file."""
    return any(
        p.is_file() for sub in ("runs", "evals", "baselines") for p in (out / sub).rglob("*")
    )


_MPC_ONLY = ("train.env.mpc.", "train.env.constraints.")  # settings only the MPC ego reads


def _check_same_config(cfg: ReproduceConfig, out: Path) -> None:
    """Resuming into a results folder made with other settings would mix two experiments;
    only the number of episodes may grow (runs then continue from their checkpoints) and
    seeds may be added (the runs of the earlier seeds are kept)."""
    path = out / "config.json"
    if not path.is_file() or not _holds_results(out):
        return  # a folder whose command failed before any result: the new settings replace it
    # keys this version added take their defaults, as the older version behaved
    saved = from_dict(ReproduceConfig, json.loads(path.read_text()), str(path))
    plain = lambda c: json.loads(json.dumps(to_dict(c)))  # noqa: E731 (tuples -> lists)
    seeds = cfg.seeds if set(saved.seeds) <= set(cfg.seeds) else saved.seeds
    changed = differences(plain(replace(saved, episodes=cfg.episodes, seeds=seeds)), plain(cfg))
    if "mpc" not in cfg.controllers + saved.controllers:  # unused settings change nothing
        changed = [c for c in changed if not c.startswith(_MPC_ONLY)]
    if changed:
        raise ConfigError(
            f"{out} holds a reproduction with other settings ({'; '.join(changed[:3])}); "
            "re-run it with its own options (see its config.json) or choose a new --out"
        )


def _train_one(cfg, out, controller, scenario, seed, show_progress) -> None:
    run = out / "runs" / run_name(controller, scenario, seed)
    tcfg = replace(
        cfg.train,
        episodes=cfg.episodes,
        seed=seed,
        workers=cfg.workers,
        eval_seed=cfg.eval_seed,
        env=replace(cfg.train.env, scenario=scenario, controller=controller),
    )
    if _finished(run, cfg.episodes):
        return
    resume = (run / "checkpoints" / "latest.pt").is_file()
    if not resume and (run / "checkpoints" / "final.pt").is_file():
        raise ConfigError(
            f"{run} finished with fewer episodes than {cfg.episodes}; extending it needs its "
            "checkpoints/latest.pt (with the replay), which is not here; choose a new --out"
        )
    if not resume and run.exists():  # started but never checkpointed: start over
        shutil.rmtree(run)
    train(tcfg, run, resume=resume, show_progress=show_progress)


def _evaluate_one(cfg, out, controller, scenario, seed, which, show_progress) -> None:
    name = run_name(controller, scenario, seed)
    dest = out / "evals" / f"{name}_{which}"
    ckpt = out / "runs" / name / "checkpoints" / f"{which}.pt"
    summary = dest / "summary.json"
    if summary.is_file():  # done, unless the run has trained on since (then score it again)
        if not ckpt.is_file():
            # best.pt is only ever replaced, never removed: a missing one (lost with an
            # uncommitted folder) is the one this evaluation scored, so keep the score
            print(f"note: {ckpt} is missing; keeping its evaluation in {dest}", file=sys.stderr)
            return
        if json.loads(summary.read_text()).get("trained_episodes") == trained_episodes(ckpt):
            return
    if dest.exists():
        shutil.rmtree(dest)
    evaluate(
        ckpt,
        dest,
        scenario,
        cfg.eval_episodes,
        cfg.test_seed,
        cfg.workers,
        show_progress=show_progress,
    )


def _baseline_one(cfg, out, controller, scenario, action, show_progress) -> None:
    dest = out / "baselines" / f"{controller}_{scenario}_{action}"
    done = dest / "episodes.csv"
    if done.is_file() and len(pd.read_csv(done)) == cfg.eval_episodes:
        return
    if dest.exists():
        shutil.rmtree(dest)
    env = replace(cfg.train.env, scenario=scenario, controller=controller)
    info = {"env": to_dict(env), "action": action, "episodes": cfg.eval_episodes}
    run_action_batch(env, action, cfg.eval_episodes, cfg.test_seed, dest, info, show_progress)


# --- summaries ------------------------------------------------------------------------------
def bootstrap_rate(per_seed: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple:
    """Mean rate and 95% interval, resampling seeds then episodes within each seed."""
    means = []
    for _ in range(n):
        picks = rng.integers(len(per_seed), size=len(per_seed))
        vals = [per_seed[i][rng.integers(len(per_seed[i]), size=len(per_seed[i]))] for i in picks]
        means.append(np.mean(np.concatenate(vals)))
    pooled = float(np.mean(np.concatenate(per_seed)))
    return pooled, float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


SAME_EPISODE_COLUMNS = ("episode", "n_cars", "intentions")  # what makes two rows one episode


def episode_outcomes(results: Path, controller: str, scenario: str, which: str) -> pd.DataFrame:
    """(test episodes x seeds) outcomes of one agent's `which` checkpoints; no seed: empty."""
    columns = {}
    for folder in sorted(
        (results / "evals").glob(f"{run_name(controller, scenario, '*')}_{which}")
    ):
        frame = pd.read_csv(folder / "episodes.csv").set_index(list(SAME_EPISODE_COLUMNS))
        seed = folder.name.removesuffix(f"_{which}").rsplit("_s", 1)[1]
        columns[int(seed)] = frame["outcome"]
    if not columns:
        return pd.DataFrame()
    table = pd.DataFrame(columns)
    if table.isna().any().any():
        raise ConfigError(
            f"{controller} {scenario}: the seeds' evaluations are not the same episodes"
        )
    return table


def paired_difference(a: np.ndarray, b: np.ndarray, n: int, rng: np.random.Generator) -> tuple:
    """Mean of a minus mean of b, with a 95 % interval. ``a``, ``b``: (episodes x seeds) 0/1
    arrays over the same episodes; each draw resamples the episodes once for both, then each
    array's seeds."""
    diffs = np.empty(n)
    for i in range(n):
        rows = rng.integers(a.shape[0], size=a.shape[0])
        seeds_a = rng.integers(a.shape[1], size=a.shape[1])
        seeds_b = rng.integers(b.shape[1], size=b.shape[1])
        diffs[i] = a[rows][:, seeds_a].mean() - b[rows][:, seeds_b].mean()
    return float(a.mean() - b.mean()), *np.percentile(diffs, [2.5, 97.5]).tolist()


def load_evals(out: Path, controller: str, scenario: str, seeds, which: str) -> list:
    frames = []
    for seed in seeds:
        path = out / "evals" / f"{run_name(controller, scenario, seed)}_{which}" / "episodes.csv"
        if path.is_file():
            frames.append(pd.read_csv(path))
    return frames


def outcome_rates(frames: list, n: int, rng: np.random.Generator) -> dict:
    """Outcome rates and CTR with two-level bootstrap intervals over `frames` (one per seed)."""
    row = {}
    for name in ("success", "collision", "timeout"):
        per_seed = [(f.outcome == name).to_numpy(float) for f in frames]
        rate = f"{name}_rate"
        row[rate], row[f"{rate}_lo"], row[f"{rate}_hi"] = bootstrap_rate(per_seed, n, rng)
    fails = [f[f.outcome != "success"] for f in frames]
    per_seed = [(f.outcome == "collision").to_numpy(float) for f in fails if len(f)]
    if per_seed:
        row["ctr"], row["ctr_lo"], row["ctr_hi"] = bootstrap_rate(per_seed, n, rng)
    return row


def hindsight_ceiling(cfg: ReproduceConfig, out: Path, controller: str, scenario: str) -> float:
    """Share of the test episodes that at least one fixed-action baseline solves (nan until
    every baseline has all its episodes)."""
    solved = None
    for action in cfg.baseline_actions:
        path = out / "baselines" / f"{controller}_{scenario}_{action}" / "episodes.csv"
        if not path.is_file() or len(frame := pd.read_csv(path)) != cfg.eval_episodes:
            return np.nan
        won = (frame.sort_values("episode")["outcome"] == "success").to_numpy()
        solved = won if solved is None else solved | won
    return float(solved.mean()) if solved is not None else np.nan


def _switches_median(frames: list) -> float:
    """Median action switches per episode (nan for evaluations older than the column)."""
    if not frames or any("switches" not in f for f in frames):
        return np.nan
    return float(pd.concat([f["switches"] for f in frames]).median())


def table(cfg: ReproduceConfig, out: Path) -> pd.DataFrame:
    """One row per controller, scenario and checkpoint (final, best), then the fixed-action
    baselines (checkpoint 'always <action>', seeds = 0: no training behind them). Every row
    carries the hindsight ceiling of its cell (the share of test episodes some fixed action
    solves) and its success as a fraction of it."""
    rows = []
    for controller in cfg.controllers:
        for scenario in cfg.scenarios:
            cells = [
                (which, len(frames), frames)
                for which in ("final", "best")
                if (frames := load_evals(out, controller, scenario, cfg.seeds, which))
            ]
            for action in cfg.baseline_actions:
                path = out / "baselines" / f"{controller}_{scenario}_{action}" / "episodes.csv"
                if path.is_file() and len(frame := pd.read_csv(path)) == cfg.eval_episodes:
                    cells.append((f"always {action}", 0, [frame]))  # unfinished ones wait
            paper = PAPER.get((controller, scenario), {})
            ceiling = hindsight_ceiling(cfg, out, controller, scenario)
            for which, seeds, frames in cells:
                # one stream per row: a row's interval does not move when other rows appear
                rng = np.random.default_rng(zlib.crc32(f"{controller}/{scenario}/{which}".encode()))
                rates = outcome_rates(frames, cfg.bootstrap_samples, rng)
                rows.append(
                    {
                        "controller": controller,
                        "scenario": scenario,
                        "checkpoint": which,
                        "seeds": seeds,
                        "episodes": sum(len(f) for f in frames),
                        **rates,
                        "ceiling": ceiling,
                        # no test episode solvable by a fixed action: the ratio is undefined
                        "success_of_ceiling": rates["success_rate"] / ceiling
                        if ceiling > 0
                        else np.nan,
                        "switches_median": _switches_median(frames),
                        "paper_success_rate": paper.get("success_rate", np.nan),
                        "paper_ctr": paper.get("ctr", np.nan),
                    }
                )
    return pd.DataFrame(rows)


CONVERGENCE_COLUMNS = [
    "controller",
    "scenario",
    "seed",
    "plateau_success_rate",
    "episodes_to_convergence",
    "paper_episodes_to_convergence",
]


def _finished_seeds(cfg: ReproduceConfig, out: Path, controller: str, scenario: str) -> list:
    """Seeds whose run has trained all its episodes: an unfinished run has no plateau yet."""
    return [
        seed
        for seed in cfg.seeds
        if _finished(out / "runs" / run_name(controller, scenario, seed), cfg.episodes)
    ]


def convergence(cfg: ReproduceConfig, out: Path) -> pd.DataFrame:
    rows = []
    for controller in cfg.controllers:
        for scenario in cfg.scenarios:
            for seed in _finished_seeds(cfg, out, controller, scenario):
                ev = pd.read_csv(out / "runs" / run_name(controller, scenario, seed) / "evals.csv")
                plateau = float(ev["success_rate"].tail(3).mean())
                hit = ev[ev["success_rate"] >= plateau - cfg.convergence_tolerance]
                rows.append(
                    {
                        "controller": controller,
                        "scenario": scenario,
                        "seed": seed,
                        "plateau_success_rate": plateau,
                        "episodes_to_convergence": int(hit["after_episodes"].iloc[0]),
                        "paper_episodes_to_convergence": PAPER_CONVERGENCE[controller]
                        if scenario == "single"
                        else np.nan,
                    }
                )
    return pd.DataFrame(rows, columns=CONVERGENCE_COLUMNS)


def dcross(cfg: ReproduceConfig, out: Path) -> pd.DataFrame:
    rows = []
    for controller in cfg.controllers:
        frames = load_evals(out, controller, "double", cfg.seeds, "final")
        if not frames:
            continue
        allf = pd.concat(frames)
        for d, grp in allf.groupby("d_cross_m"):
            rows.append(
                {
                    "controller": controller,
                    "d_cross_m": d,
                    "episodes": len(grp),
                    "success_rate": float((grp.outcome == "success").mean()),
                    "collision_rate": float((grp.outcome == "collision").mean()),
                    "timeout_rate": float((grp.outcome == "timeout").mean()),
                }
            )
    return pd.DataFrame(rows)


def curves(cfg: ReproduceConfig, out: Path) -> Path:
    fig, axes = plt.subplots(
        1, len(cfg.scenarios), figsize=(5 * len(cfg.scenarios), 3.5), squeeze=False
    )
    for ax, scenario in zip(axes[0], cfg.scenarios, strict=True):
        for controller in cfg.controllers:
            seeds = _finished_seeds(cfg, out, controller, scenario)
            if not seeds:
                continue
            runs = [out / "runs" / run_name(controller, scenario, s) for s in seeds]
            evs = [pd.read_csv(r / "evals.csv").set_index("after_episodes") for r in runs]
            frame = pd.concat([ev["success_rate"] for ev in evs], axis=1)
            x = frame.index.to_numpy()
            label = f"{controller.upper()} agent ({len(seeds)} seed{'s' * (len(seeds) > 1)})"
            ax.plot(x, frame.mean(axis=1), marker="o", label=label)
            ax.fill_between(x, frame.min(axis=1), frame.max(axis=1), alpha=0.2)
        ax.set(
            title=f"{scenario} crossing",
            xlabel="training episodes",
            ylabel="success rate",
            ylim=(0, 1.02),
        )
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
        else:
            ax.text(0.5, 0.5, "no finished runs yet", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _markdown(tab: pd.DataFrame) -> str:
    lead = ["variant"] if "variant" in tab else []
    lines = [
        "| "
        + " | ".join(lead)
        + " | " * bool(lead)
        + "controller | scenario | checkpoint | success [95% CI] | paper | collision | "
        "timeout | CTR [95% CI] | paper CTR | ceiling | success / ceiling | median switches | "
        "seeds x episodes |",
        "|---" * (13 + len(lead)) + "|",
    ]
    for _, r in tab.iterrows():
        lines.append(
            "| "
            + "".join(f"{r[k]} | " for k in lead)
            + f"{r.controller} | {r.scenario} | {r.checkpoint} | {format_ci(r, 'success_rate')} | "
            f"{r.paper_success_rate:.3f} | {r.collision_rate:.3f} | {r.timeout_rate:.3f} | "
            f"{format_ci(r, 'ctr')} | {r.paper_ctr:.2f} | "
            f"{format_number(r.ceiling)} | {format_number(r.success_of_ceiling)} | "
            f"{format_number(r.switches_median, 1)} | "
            f"{r.seeds if r.seeds else 'fixed'} x {r.episodes // max(r.seeds, 1)} |"
        )
    return "\n".join(lines) + "\n"


def table1_markdown(tab: pd.DataFrame, conv: pd.DataFrame) -> str:
    """The paper's Table I (success rate and CTR per agent and scenario) beside ours: final
    checkpoints pooled over the seeds, every rate with its 95% interval, the hindsight
    ceiling, and the episodes to convergence (median of the seeds, their range; the paper
    reports them for the single crossing)."""
    head = (
        "| agent | scenario | success [95% CI] | paper | collision [95% CI] | "
        "timeout [95% CI] | CTR [95% CI] | paper CTR | ceiling | episodes to convergence "
        "(median [range]) | paper | seeds x test episodes |\n" + "|---" * 12 + "|\n"
    )
    rows = []
    for r in tab[tab["checkpoint"] == "final"].itertuples(index=False):
        mine = conv[(conv["controller"] == r.controller) & (conv["scenario"] == r.scenario)]
        steps = mine["episodes_to_convergence"]
        conv_text = (
            f"{steps.median():,.0f} [{steps.min():,}-{steps.max():,}]" if len(steps) else "-"
        )
        paper_conv = PAPER_CONVERGENCE[r.controller] if r.scenario == "single" else np.nan
        rows.append(
            f"| {r.controller.upper()} | {r.scenario} | {format_ci(r, 'success_rate')} | "
            f"{format_number(r.paper_success_rate)} | {format_ci(r, 'collision_rate')} | "
            f"{format_ci(r, 'timeout_rate')} | {format_ci(r, 'ctr')} | "
            f"{format_number(r.paper_ctr, 2)} | "
            f"{format_number(r.ceiling)} | {conv_text} | "
            f"{'-' if pd.isna(paper_conv) else f'{paper_conv:,.0f}'} | "
            f"{r.seeds} x {r.episodes // max(r.seeds, 1)} |"
        )
    return head + "\n".join(rows) + "\n" if rows else "no final evaluations yet\n"


def markdown_table(rows: list[dict]) -> str:
    """A markdown table of same-keyed dicts, the keys as its header."""
    frame = pd.DataFrame(rows)
    head = "| " + " | ".join(frame.columns) + " |\n|" + "---|" * len(frame.columns) + "\n"
    return head + "".join("| " + " | ".join(map(str, r)) + " |\n" for r in frame.to_numpy())


def format_ci(row, name: str) -> str:
    """``value [lo, hi]`` of a table row's rate (a named tuple or a Series); "-" if absent."""
    value = getattr(row, name, np.nan)
    if pd.isna(value):
        return "-"
    return f"{value:.3f} [{getattr(row, name + '_lo'):.3f}, {getattr(row, name + '_hi'):.3f}]"


def format_number(value: float, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals; "-" if absent."""
    return "-" if pd.isna(value) else f"{value:.{digits}f}"


def summarise(cfg: ReproduceConfig, out: Path) -> dict:
    out = Path(out)
    tab = table(cfg, out)
    tab.to_csv(out / "table.csv", index=False, float_format="%.4f")
    (out / "table.md").write_text(_markdown(tab) if len(tab) else "no evaluations yet\n")
    conv = convergence(cfg, out)
    conv.to_csv(out / "convergence.csv", index=False)
    (out / "table1.md").write_text(
        table1_markdown(tab, conv) if len(tab) else "no evaluations yet\n"
    )
    dcross(cfg, out).to_csv(out / "dcross.csv", index=False, float_format="%.4f")
    curves(cfg, out)
    result = {"rows": len(tab)}
    (out / "reproduce_summary.json").write_text(json.dumps(result) + "\n")
    return result
