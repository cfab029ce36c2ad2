"""Is the MPC agent better than the SM agent? A paired comparison on the same test episodes.

Both agents of a `reproduce` folder are scored on the same held-out test episodes (seed set 7),
so their difference is read per episode rather than from two overlapping intervals. For each
scenario: the MPC minus SM difference in success and collision rate, with a 95 % interval from
a bootstrap that resamples the test episodes (shared by both agents: the pairing) and, for each
agent on its own, its seeds; and the episodes every seed of an agent fails, split into those
both agents fail and those only one does.

    python scripts/compare_agents.py --results results/protocol_v2 [--which final]

Writes `compare_agents.md` into the results folder and prints it.
"""

import argparse
from pathlib import Path

import numpy as np

from rlmpc_sumo.errors import ConfigError, RlmpcError
from rlmpc_sumo.reproduce import episode_outcomes, markdown_table, paired_difference

AGENTS = ("mpc", "sm")


def compare(results: Path, scenario: str, which: str, n: int = 2000) -> dict | None:
    """One scenario's row, or None when an agent has no evaluation."""
    mpc, sm = (episode_outcomes(results, c, scenario, which) for c in AGENTS)
    if mpc.empty or sm.empty:
        return None
    if not mpc.index.equals(sm.index):
        raise ConfigError(
            f"{scenario}: the MPC and SM evaluations are not the same test episodes; "
            "re-run `rlmpc-sumo reproduce` so both are scored on its test set"
        )
    row = {"scenario": scenario, "seeds (mpc, sm)": f"{mpc.shape[1]}, {sm.shape[1]}"}
    rng = np.random.default_rng(0)
    for name in ("success", "collision"):
        d, lo, hi = paired_difference(
            (mpc == name).to_numpy(float), (sm == name).to_numpy(float), n, rng
        )
        row[f"{name} mpc - sm"] = f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}]"
    mpc_fail, sm_fail = ((t != "success").all(axis=1) for t in (mpc, sm))
    row["failed by every seed: both"] = int((mpc_fail & sm_fail).sum())
    row["only mpc"] = int((mpc_fail & ~sm_fail).sum())
    row["only sm"] = int((sm_fail & ~mpc_fail).sum())
    row["test episodes"] = len(mpc)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, required=True, help="a `reproduce` output folder")
    ap.add_argument("--which", default="final", choices=("final", "best"))
    args = ap.parse_args()
    try:
        if not (args.results / "evals").is_dir():
            raise ConfigError(f"{args.results} has no evals/: give a `reproduce` output folder")
        rows = [r for s in ("single", "double") if (r := compare(args.results, s, args.which))]
        if not rows:
            raise ConfigError(f"{args.results}: no scenario has both MPC and SM evaluations")
    except RlmpcError as err:
        raise SystemExit(f"error: {err}") from None
    text = markdown_table(rows)
    (args.results / "compare_agents.md").write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
