"""Record MPC problems from the env and store them with independent reference answers.

Drives the env (double crossing, MPC ego) with random allowed actions and with always take way,
records every QP the controller is given (state, bounds, speed reference), and solves each with
the independent clarabel formulation of ``tests/mpc_reference.py``: the least total violation
(LP), hence feasibility (least <= ``feasibility_tol_m``), the hard optimum when feasible, and
when infeasible the optimum with every bound widened by the reference's own per-step violation
plus ``relax_margin_m`` (as the controller does). Keeps every problem where the soft QP's
optimum uses slack although the hard problem is feasible (the weight-too-small cases), every
infeasible one with a least violation under 1 cm, and a seeded sample of the others.

    python scripts/make_mpc_fixture.py --out tests/data/mpc_fixture.npz
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "scripts" / "bench")]
from bench_mpc import record_env_problems  # noqa: E402
from mpc_reference import clarabel_solve  # noqa: E402

from rlmpc_sumo.control.mpc import MPCConfig  # noqa: E402


def reference(cfg: MPCConfig, x0, lo, up, v_ref) -> dict:
    least, slacks = clarabel_solve(x0, lo, up, v_ref, "feasibility", cfg)
    feasible = bool(least <= cfg.feasibility_tol_m)
    soft, soft_slacks = clarabel_solve(x0, lo, up, v_ref, "soft", cfg)
    widen = np.r_[0.0, slacks + (0.0 if feasible else cfg.relax_margin_m)]
    cost = clarabel_solve(x0, lo - widen, up + widen, v_ref, "hard", cfg)[0]
    return {
        "least_violation": least,
        "feasible": feasible,
        "soft_uses_slack": bool(feasible and soft_slacks.max() > cfg.feasibility_tol_m),
        "widen": widen,
        "cost": cost,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="tests/data/mpc_fixture.npz")
    ap.add_argument("--episodes", type=int, default=8, help="per policy")
    ap.add_argument("--per-class", type=int, default=150, help="sampled feasible / infeasible")
    ap.add_argument("--seed", type=int, default=0)
    opt = ap.parse_args()
    cfg = MPCConfig()
    problems = record_env_problems(opt.episodes, opt.seed)
    refs = [reference(cfg, *p) for p in problems]
    hard_cases = [i for i, r in enumerate(refs) if r["soft_uses_slack"]]
    near = [i for i, r in enumerate(refs) if not r["feasible"] and r["least_violation"] < 0.01]
    rng = np.random.default_rng(opt.seed)
    keep = set(hard_cases) | set(near)
    for feasible in (True, False):
        pool = [i for i, r in enumerate(refs) if r["feasible"] == feasible and i not in keep]
        keep |= set(rng.choice(pool, min(opt.per_class, len(pool)), replace=False).tolist())
    keep = sorted(keep)
    arr = {
        "x0": np.array([problems[i][0] for i in keep]),
        "lower": np.array([problems[i][1] for i in keep]),
        "upper": np.array([problems[i][2] for i in keep]),
        "v_ref": np.array([problems[i][3] for i in keep]),
    }
    for key in ("least_violation", "feasible", "soft_uses_slack", "widen", "cost"):
        arr[key] = np.array([refs[i][key] for i in keep])
    np.savez_compressed(opt.out, **arr)
    n_feas = int(arr["feasible"].sum())
    print(
        f"{len(problems)} problems recorded; kept {len(keep)}: {n_feas} feasible "
        f"({len(hard_cases)} where the soft optimum uses slack), {len(keep) - n_feas} infeasible "
        f"({len(near)} with a least violation under 1 cm) -> {opt.out}"
    )


if __name__ == "__main__":
    main()
