"""Table I of a reproduction beside the paper's, with the infeasible mask's rows: one markdown
table from a results folder's committed CSVs (README, "How the results compare with the paper").

    rlmpc-sumo analyze table1 --results results/protocol_v3 [--out FOLDER]

Reads: `rlmpc-sumo reproduce`'s table.csv (final checkpoints pooled over the seeds),
convergence.csv and config.json, and where `rlmpc-sumo analyze mask` has run, the same MPC
checkpoints with the infeasible mask (infeasible_mask/table_final.csv), with the
least-violation fallback (infeasible_mask_least_violation/), the agents trained with the mask
(`--trained-with-mask`), and the policies without a DQN that use the mask with the same fallback
(take way unless masked; random among the allowed actions). Nothing is recomputed: each cell is
copied from the CSV that the named command wrote, so the table changes only with them.

Prints the table; with `--out FOLDER` also writes it as FOLDER/table1_full.md.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.output import require_folder
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.summaries import format_ci, format_number

OUTPUT = "table1_full.md"

FALLBACKS = {  # the mask study's folder per fallback, and how its rows are labelled here
    "infeasible_mask": "",
    "infeasible_mask_least_violation": " + least-violation fallback",
}
MASK_ROWS = {  # the mask study's agent name -> the label here (before the fallback's suffix)
    "MPC + infeasible mask": "MPC + infeasible mask (evaluation only)",
    "MPC trained with the mask": "MPC trained with the mask",
    "take way (else give way), masked": "no DQN: take way unless masked, then give way",
    "random, masked": "no DQN: random among the allowed actions",
}


def _convergence(conv: pd.DataFrame, controller: str, scenario: str) -> str:
    """Median [range] of the seeds' episodes to convergence, and the paper's where it has one."""
    mine = conv[(conv["controller"] == controller) & (conv["scenario"] == scenario)]
    steps = mine["episodes_to_convergence"].dropna()
    if not len(steps):
        return "-"
    text = f"{steps.median():,.0f} [{steps.min():,.0f}-{steps.max():,.0f}]"
    paper = mine["paper_episodes_to_convergence"].dropna()
    return text + (f" (paper {paper.iloc[0]:,.0f})" if len(paper) and scenario == "single" else "")


def rows(results: Path) -> list[dict]:
    """One dict per table row, in table order (scenario, then agent)."""
    tab = pd.read_csv(results / "table.csv")
    tab = tab[tab["checkpoint"] == "final"]
    conv_path = results / "convergence.csv"
    conv_columns = ["controller", "scenario", "episodes_to_convergence"]
    conv = pd.read_csv(conv_path) if conv_path.exists() else pd.DataFrame(columns=conv_columns)
    if "paper_episodes_to_convergence" not in conv:
        conv["paper_episodes_to_convergence"] = np.nan
    n_test = json.loads((results / "config.json").read_text())["eval_episodes"]
    masked = {
        folder: pd.read_csv(results / folder / "table_final.csv")
        for folder in FALLBACKS
        if (results / folder / "table_final.csv").exists()
    }
    out = []
    for scenario in ("single", "double"):
        paper = {}
        for _, r in tab[tab["scenario"] == scenario].iterrows():
            paper[r.controller] = (r.paper_success_rate, r.paper_ctr)
            conv_text = _convergence(conv, r.controller, scenario)
            out.append(_row(r, r.controller.upper(), paper[r.controller], n_test, conv_text))
            out[-1]["ceiling"] = format_number(r.ceiling)
        for folder, suffix in FALLBACKS.items():
            frame = masked.get(folder, pd.DataFrame(columns=["agent", "scenario"]))
            for name, label in MASK_ROWS.items():
                mine = frame[(frame["agent"] == name) & (frame["scenario"] == scenario)]
                is_agent = not label.startswith("no DQN")  # the baselines have no paper value
                paper_values = paper.get("mpc", (np.nan, np.nan)) if is_agent else (np.nan,) * 2
                same = "the same checkpoints" if name == "MPC + infeasible mask" else "-"
                for _, r in mine.iterrows():
                    out.append(_row(r, label + suffix, paper_values, n_test, same))
    return out


def _row(r: pd.Series, agent: str, paper: tuple, n_test: int, convergence: str) -> dict:
    seeds = r.get("seeds", np.nan)
    return {
        "agent": agent,
        "scenario": r.scenario,
        "success": format_ci(r, "success_rate"),
        "paper": format_number(paper[0]),
        "collision": format_ci(r, "collision_rate"),
        "timeout": format_number(r.timeout_rate),
        "ctr": format_number(r.ctr),
        "paper_ctr": format_number(paper[1], 2),
        "ceiling": "-",
        "convergence": convergence,
        "runs": f"1 policy x {n_test}" if pd.isna(seeds) else f"{int(seeds)} x {n_test}",
    }


def markdown(table_rows: list[dict]) -> str:
    head = (
        "| agent | scenario | success [95% CI] | paper | collision [95% CI] | timeout | CTR | "
        "paper CTR | ceiling | episodes to convergence, median [range] | seeds x test episodes |\n"
        + "|---" * 11
        + "|\n"
    )
    keys = ("agent", "scenario", "success", "paper", "collision", "timeout", "ctr", "paper_ctr")
    keys += ("ceiling", "convergence", "runs")
    return head + "".join("| " + " | ".join(r[k] for k in keys) + " |\n" for r in table_rows)


def analyse(results: Path) -> tuple[str, dict[str, str]]:
    """The table's markdown, and the file it makes ({OUTPUT: text})."""
    require_folder(results, "a `rlmpc-sumo reproduce` folder")
    _require_reproduction(results)
    for name in ("table.csv", "config.json"):
        if not (results / name).is_file():
            raise ConfigError(
                f"{results}/{name} not found: make it first with `rlmpc-sumo reproduce "
                f"--out {results} --summary-only`"
            )
    text = markdown(rows(results))
    return text, {OUTPUT: text}


def _require_reproduction(results: Path) -> None:
    """A ConfigError for a folder that another command made (its config.json is no
    ReproduceConfig): `--summary-only` cannot make its tables."""
    path = results / "config.json"
    if not path.is_file() or "seeds" in json.loads(path.read_text()):
        return  # a reproduction's, or none: the missing files are named next
    train_run = (results / "train_episodes.csv").is_file()
    what = "a `rlmpc-sumo train` run" if train_run else "another command's output"
    raise ConfigError(
        f"{results} is not a reproduce output folder: it is {what} (its config.json has no "
        "seeds); give the --out folder of `rlmpc-sumo reproduce`"
    )
