"""What does committing to an action cost? Greedy test episodes under an acting hysteresis.

The hysteresis (`DQNConfig.switch_margin`) keeps the previous action while its Q is within the
margin of the best allowed one; it changes acting only, so trained checkpoints are scored as
they are. For each margin: every checkpoint on the same test episodes (`rlmpc-sumo evaluate
--switch-margin M`), pooled success / collision / timeout with 95% intervals and the median
action switches per episode (issue 11's target: <= 2).

    python scripts/studies/hysteresis_study.py --out results/ablations/hysteresis \
        --margins 0,0.01,0.02,0.05 --seed 7 --episodes 300 \
        --checkpoints results/ablations/ttc3_gaps_lrdecay_e10000/runs/sm_single_s*/\
checkpoints/final.pt

Resumable: an evaluation folder with a summary.json is read, not re-run.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.errors import ConfigError, RlmpcError
from rlmpc_sumo.experiment.statistics import bootstrap_rate
from rlmpc_sumo.train.evaluate import evaluate


def run_name(checkpoint: Path) -> str:
    """runs/sm_single_s1/checkpoints/final.pt -> sm_single_s1_final."""
    return f"{checkpoint.parent.parent.name}_{checkpoint.stem}"


def evaluations(checkpoints, margins, out: Path, episodes: int, seed: int, workers: int):
    """Evaluate every (checkpoint, margin) not evaluated yet; return their episode tables."""
    frames = []
    for margin in margins:
        for ckpt in checkpoints:
            folder = out / f"{run_name(ckpt)}_m{margin:g}"
            if not (folder / "summary.json").exists():
                evaluate(ckpt, folder, None, episodes, seed, workers, switch_margin=margin)
            frame = pd.read_csv(folder / "episodes.csv")
            frames.append(frame.assign(margin=margin, run=run_name(ckpt)))
    return pd.concat(frames, ignore_index=True)


def table(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per margin: pooled rates, success with the 95% interval of the reproduce tables
    (two-level bootstrap: runs, then episodes), switches, per-run success."""
    rows = []
    for margin, group in episodes.groupby("margin", sort=True):
        runs = [g["outcome"].to_numpy() for _, g in group.groupby("run")]
        success = [(o == "success").astype(float) for o in runs]
        rate, lo, hi = bootstrap_rate(success, 2000, np.random.default_rng(0))
        per_run = [s.mean() for s in success]
        n_runs = len(runs)
        rows.append(
            {
                "margin": margin,
                "runs x episodes": f"{n_runs} x {len(group) // n_runs}",
                "success": rate,
                "success_lo": lo,
                "success_hi": hi,
                "collision": float((group["outcome"] == "collision").mean()),
                "timeout": float((group["outcome"] == "timeout").mean()),
                "switches_median": float(group["switches"].median()),
                "switches_mean": float(group["switches"].mean()),
                "success_per_run": " / ".join(f"{v:.3f}" for v in per_run),
            }
        )
    return pd.DataFrame(rows)


def markdown(tab: pd.DataFrame) -> str:
    lines = [
        "| margin | runs x episodes | success [95% CI] | collision | timeout | median switches "
        "| mean switches | success per run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in tab.itertuples(index=False):
        lines.append(
            f"| {r.margin:g} | {r[1]} | {r.success:.3f} [{r.success_lo:.3f}, {r.success_hi:.3f}] "
            f"| {r.collision:.3f} | {r.timeout:.3f} | {r.switches_median:g} "
            f"| {r.switches_mean:.2f} | {r.success_per_run} |"
        )
    return "\n".join(lines) + "\n"


def parse_margins(text: str) -> list[float]:
    try:
        margins = [float(m) for m in text.split(",") if m.strip()]
    except ValueError:
        raise ConfigError(f"--margins must be comma-separated numbers, got {text!r}") from None
    if not margins or min(margins) < 0:
        raise ConfigError(f"--margins needs at least one margin >= 0, got {text!r}")
    return margins


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--checkpoints", nargs="+", type=Path, required=True)
    ap.add_argument("--margins", default="0,0.01,0.02,0.05")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7, help="test episodes (7: the held-out set)")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    try:
        margins = parse_margins(args.margins)
        missing = [str(c) for c in args.checkpoints if not c.is_file()]
        if missing:
            raise ConfigError(f"checkpoint(s) not found: {', '.join(missing)}")
        eps = evaluations(
            args.checkpoints, margins, args.out, args.episodes, args.seed, args.workers
        )
    except RlmpcError as err:
        raise SystemExit(f"error: {err}") from None
    tab = table(eps)
    tab.to_csv(args.out / "table.csv", index=False)
    (args.out / "table.md").write_text(markdown(tab))
    print(markdown(tab))


if __name__ == "__main__":
    main()
