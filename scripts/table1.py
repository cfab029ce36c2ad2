"""Table I of a reproduction beside the paper's, with the infeasible mask's rows: one markdown
table from a results folder's committed CSVs (README, "How the results compare with the paper").

    python scripts/table1.py --results results/protocol_v3 [--out FILE]

Rows per scenario: the SM and MPC agents (`rlmpc-sumo reproduce`'s table.csv, final checkpoints
pooled over the seeds, and convergence.csv), then, where `scripts/mask_study.py` has run, the
same MPC checkpoints with the infeasible mask (infeasible_mask/table_final.csv), with the
least-violation fallback (infeasible_mask_least_violation/), the agents trained with the mask
(`--trained-with-mask`), and the policies without a DQN that use the mask with the same fallback
(take way unless masked; random among the allowed actions). Nothing is recomputed: each cell is
copied from the CSV that the named command wrote, so the table changes only with them.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

FALLBACKS = {  # mask_study's folder per fallback, and how its rows are labelled here
    "infeasible_mask": "",
    "infeasible_mask_least_violation": " + least-violation fallback",
}
MASK_ROWS = {  # mask_study's agent name -> the label here (before the fallback's suffix)
    "MPC + infeasible mask": "MPC + infeasible mask (evaluation only)",
    "MPC trained with the mask": "MPC trained with the mask",
    "take way (else give way), masked": "no DQN: take way unless masked, then give way",
    "random, masked": "no DQN: random among the allowed actions",
}


def _ci(row, key: str) -> str:
    value = row.get(key, np.nan)
    if pd.isna(value):
        return "-"
    return f"{value:.3f} [{row[key + '_lo']:.3f}, {row[key + '_hi']:.3f}]"


def _rate(row, key: str) -> str:
    value = row.get(key, np.nan)
    return "-" if pd.isna(value) else f"{value:.3f}"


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
        for r in tab[tab["scenario"] == scenario].to_dict("records"):
            paper[r["controller"]] = (r["paper_success_rate"], r["paper_ctr"])
            out.append(_row(r, r["controller"].upper(), scenario, paper[r["controller"]], n_test))
            out[-1]["ceiling"] = _rate(r, "ceiling")
            out[-1]["convergence"] = _convergence(conv, r["controller"], scenario)
        for folder, suffix in FALLBACKS.items():
            if folder not in masked:
                continue
            frame = masked[folder]
            for name, label in MASK_ROWS.items():
                for r in frame[(frame["agent"] == name) & (frame["scenario"] == scenario)].to_dict(
                    "records"
                ):
                    paper_values = paper.get("mpc", (np.nan, np.nan))
                    if label.startswith("no DQN"):
                        paper_values = (np.nan, np.nan)
                    out.append(_row(r, label + suffix, scenario, paper_values, n_test))
                    out[-1]["convergence"] = (
                        "the same checkpoints" if name == "MPC + infeasible mask" else "-"
                    )
    return out


def _row(r: dict, agent: str, scenario: str, paper: tuple, n_test: int) -> dict:
    seeds = r.get("seeds", np.nan)
    return {
        "agent": agent,
        "scenario": scenario,
        "success": _ci(r, "success_rate"),
        "paper": _rate({"v": paper[0]}, "v"),
        "collision": _ci(r, "collision_rate"),
        "timeout": _rate(r, "timeout_rate"),
        "ctr": _rate(r, "ctr"),
        "paper_ctr": "-" if pd.isna(paper[1]) else f"{paper[1]:.2f}",
        "ceiling": "-",
        "convergence": "-",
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, required=True, help="a `reproduce` folder")
    ap.add_argument("--out", type=Path, help="write the table here (default: print it)")
    args = ap.parse_args()
    if not (args.results / "table.csv").exists():
        raise SystemExit(
            f"{args.results}/table.csv not found: make it first with `rlmpc-sumo reproduce "
            f"--out {args.results} --summary-only`"
        )
    text = markdown(rows(args.results))
    if args.out:
        args.out.write_text(text)
    else:
        print(text, end="")


if __name__ == "__main__":
    main()
