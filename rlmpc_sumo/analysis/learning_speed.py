"""Does the MPC agent learn faster? The learning curves read at fixed training budgets.

The paper's third claim is faster convergence with the MPC (1e4 against 4e4 episodes, single
crossing). `convergence.csv` (reproduce) gives the first evaluation within 1 point of a run's
plateau, which 300-episode evaluations move by thousands of episodes. This reads the curves at
fixed budgets instead: per scenario and agent, the success rate of the training evaluations
after B episodes (and the mean of the evaluations up to the last budget, an area under the
curve), pooled over the finished seeds, and MPC minus SM. The 95 % intervals come from a
parametric two-level bootstrap (resample the seeds, then each evaluation's successes as
binomial(n, rate)): evals.csv keeps rates, not episodes, so the two agents are not paired.

    rlmpc-sumo analyze learning-speed --results results/protocol_v3 [--budgets 500,1000,2000,5000]

Reads config.json (the runs' episodes) and runs/<run>/evals.csv. Prints the markdown table;
with `--out FOLDER` also writes it as FOLDER/learning_speed.md and FOLDER/learning_speed.csv.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.output import require_folder
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import run_name
from rlmpc_sumo.experiment.summaries import markdown_table

AGENTS = ("sm", "mpc")


def finished_curves(results: Path, agent: str, scenario: str, episodes: int) -> list:
    """evals.csv of each run of the agent that evaluated after all its `episodes`."""
    curves = []
    for path in sorted((results / "runs").glob(f"{run_name(agent, scenario, '*')}/evals.csv")):
        ev = pd.read_csv(path)
        if not ev.empty and ev["after_episodes"].max() == episodes:
            curves.append(ev.set_index("after_episodes"))
    return curves


def draws(curves: list, budget: int | None, last: int, n: int, rng) -> tuple[float, np.ndarray]:
    """The pooled success at `budget` (None: the mean of the evaluations up to `last`) and `n`
    bootstrap draws of it."""

    def at(ev: pd.DataFrame) -> pd.DataFrame:
        if budget is None:
            return ev.loc[:last]
        if budget not in ev.index:
            raise ConfigError(f"no training evaluation after {budget} episodes: choose budgets "
                              f"among {', '.join(map(str, ev.index))}")  # fmt: skip
        return ev.loc[[budget]]

    picked = [at(ev) for ev in curves]
    rates = [p["success_rate"].to_numpy() for p in picked]
    sizes = [p["n_episodes"].to_numpy() for p in picked]
    out = np.empty(n)
    for i in range(n):
        seeds = rng.integers(len(picked), size=len(picked))
        out[i] = np.mean([np.mean(rng.binomial(sizes[s], rates[s]) / sizes[s]) for s in seeds])
    return float(np.mean([r.mean() for r in rates])), out


def rows(results: Path, budgets: list[int], n: int = 2000) -> list[dict]:
    episodes = json.loads((results / "config.json").read_text())["episodes"]
    rng = np.random.default_rng(0)
    table = []
    for scenario in ("single", "double"):
        curves = {a: finished_curves(results, a, scenario, episodes) for a in AGENTS}
        if not all(curves.values()):
            continue
        for budget in [*budgets, None]:
            row = {"scenario": scenario, "after episodes": _label(budget, budgets[-1])}
            point, sample = {}, {}
            for agent in AGENTS:
                point[agent], sample[agent] = draws(curves[agent], budget, budgets[-1], n, rng)
                lo, hi = np.percentile(sample[agent], [2.5, 97.5])
                row[f"{agent.upper()} success"] = f"{point[agent]:.3f} [{lo:.3f}, {hi:.3f}]"
            diff = sample["mpc"] - sample["sm"]
            lo, hi = np.percentile(diff, [2.5, 97.5])
            row["MPC - SM"] = f"{point['mpc'] - point['sm']:+.3f} [{lo:+.3f}, {hi:+.3f}]"
            row["seeds (sm, mpc)"] = f"{len(curves['sm'])}, {len(curves['mpc'])}"
            table.append(row)
    return table


def _label(budget: int | None, last: int) -> str:
    return f"{budget:,}" if budget is not None else f"mean of the evaluations up to {last:,}"


def parse_budgets(text: str) -> list[int]:
    """'500,1000' -> [500, 1000] (sorted)."""
    try:
        return sorted(int(b) for b in text.split(","))
    except ValueError:
        raise ConfigError(f"--budgets must be integers like 500,1000, got {text}") from None


def analyse(results: Path, budgets: list[int]) -> tuple[str, dict[str, str]]:
    """The markdown table and the files it makes (learning_speed.md and .csv)."""
    require_folder(results, "a `reproduce` output folder", ("config.json",))
    table = rows(results, budgets)
    if not table:
        raise ConfigError(f"{results}: no scenario has finished MPC and SM runs")
    text = markdown_table(table)
    csv = pd.DataFrame(table).to_csv(index=False)
    return text, {"learning_speed.csv": csv, "learning_speed.md": text}
