"""Study: the MPC's p_crash against an independent feasibility solver (issue 38).

Records the MPC problems of the default env (`chosen_env`: braking rule "tangent"; double
crossing, uniformly random allowed actions, one episode per seed), with the driving
controller's answers (p_crash, solves, undecided) and the decision each belongs to; re-solves
a recorded sequence in order with the code on PYTHONPATH (one controller per speed reference,
reset at each episode, as the env does); and solves each problem with
``tests/p_crash_reference.py`` (g*: the least largest bound violation with the shortest stop
itself, scipy HiGHS and Kelley cuts to 1e-9 m). ``report`` compares them: p_crash = 1 where g*
<= 0 (a plan meets every bound: a false p_crash), p_crash = 0 where g* > 1 cm, and per 1,000
decisions the decisions with a false p_crash.

    python scripts/studies/p_crash_check.py record --seeds 0:60 --out runs/p_crash/after_rec.npz
    python scripts/studies/p_crash_check.py resolve --problems REC.npz --out RES.npz
    python scripts/studies/p_crash_check.py reference --problems REC.npz --out REF.npz
    python scripts/studies/p_crash_check.py report --problems REC.npz --reference REF.npz \\
        --resolved before=RES_BEFORE.npz --resolved after=RES_AFTER.npz

``record`` and ``resolve`` run the code on PYTHONPATH, so the code before a change runs them
from a checkout of it (results/p_crash_fix/COMMAND.md); ``reference`` and ``report`` read no
MPC code.
"""

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
BAND_M = 0.01  # [m] the boundary band: p_crash may go either way for |g*| <= this
FEAS_TOL_M = 1e-6  # [m] MPCConfig.feasibility_tol_m: g* <= this is a plan that meets the bounds


def _env_config(scenario: str):
    from rlmpc_sumo.train.trainer import chosen_env

    return replace(chosen_env(), scenario=scenario, controller="mpc")


def record(seeds: range, scenario: str, out: Path) -> None:
    """Every driving MPC solve of one random-action episode per seed, with its answer."""
    from rlmpc_sumo.control import mpc as mpc_module
    from rlmpc_sumo.env import IntersectionEnv

    rows, where = [], [0, 0]  # (episode, decision) of the solves now
    solve = mpc_module.MPCController.solve

    def recording_solve(self, x0, lower, upper):
        va = self._terminal_va or (np.nan, np.nan)  # the first tangent's point (prior plan end)
        infeasible = self._last_infeasible
        r = solve(self, x0, lower, upper)
        rows.append(
            (np.array(x0, float), np.array(lower), np.array(upper), self.v_ref_mps, *where,
             r.p_crash, r.solves, bool(getattr(r, "undecided", False)), r.fallback,
             r.solve_time_s, np.array(va, float), infeasible)
        )  # fmt: skip
        return r

    mpc_module.MPCController.solve = recording_solve
    decisions = []
    t0 = time.perf_counter()
    try:
        env = IntersectionEnv(_env_config(scenario))
        rng = np.random.default_rng(0)
        for ep, seed in enumerate(seeds):
            where[:] = [ep, -1]
            _, info = env.reset(seed=seed)
            done, k = False, 0
            while not done:
                where[1] = k
                action = int(rng.choice(np.flatnonzero(info["action_mask"])))
                _, _, term, trunc, info = env.step(action)
                done, k = term or trunc, k + 1
            decisions.append(k)
        env.close()
    finally:
        mpc_module.MPCController.solve = solve
    cols = list(zip(*rows, strict=True))
    names = ("x0", "lower", "upper", "v_ref", "episode", "decision")
    names += ("p_crash", "solves", "undecided", "fallback", "solve_time_s", "prior_va")
    names += ("last_infeasible",)
    arr = {k: np.array(v) for k, v in zip(names, cols, strict=True)}
    np.savez_compressed(out, **arr, decisions=np.array(decisions), seeds=np.array(list(seeds)))
    print(
        f"{len(rows)} problems, {sum(decisions)} decisions, {len(decisions)} episodes in "
        f"{time.perf_counter() - t0:.0f} s -> {out}"
    )


def resolve(problems: Path, out: Path) -> None:
    """The recorded sequence re-solved in order by the code on PYTHONPATH."""
    from rlmpc_sumo.control.mpc import MPCController

    rec = np.load(problems)
    cfg = _env_config("double").mpc
    ctrls: dict[float, MPCController] = {}
    res = {k: [] for k in ("p_crash", "solves", "undecided", "fallback", "solve_time_s")}
    jerks = []
    last_ep = None
    for i in range(len(rec["x0"])):
        v_ref = float(rec["v_ref"][i])
        ctrl = ctrls.setdefault(v_ref, MPCController(cfg, v_ref))
        if rec["episode"][i] != last_ep:
            for c in ctrls.values():
                c.reset()
            last_ep = rec["episode"][i]
        r = ctrl.solve(rec["x0"][i], rec["lower"][i], rec["upper"][i])
        for k in res:
            res[k].append(getattr(r, k, False))
        jerks.append(r.jerks_mps3)
    np.savez_compressed(out, **{k: np.array(v) for k, v in res.items()}, jerks=np.array(jerks))
    print(f"{len(jerks)} problems re-solved -> {out}")


def _key(x0, lower, upper) -> bytes:
    return x0.tobytes() + lower.tobytes() + upper.tobytes()


def reference(problems: Path, out: Path, like: list[Path] | None = None) -> None:
    """g* (and its lower and upper bounds) of every recorded problem; ``like`` = (recording,
    its reference): the answers of problems that recording has too are copied."""
    sys.path.insert(0, str(ROOT / "tests"))
    from p_crash_reference import least_max_violation

    rec = {k: v for k, v in np.load(problems).items()}
    cfg = _env_config("double").mpc
    known = {}
    if like:
        other, ref = dict(np.load(like[0])), dict(np.load(like[1]))
        for i in range(len(other["x0"])):
            key = _key(other["x0"][i], other["lower"][i], other["upper"][i])
            known[key] = (ref["g"][i], ref["lb"][i], ref["ub"][i])
    g, lb, ub = [], [], []
    t0 = time.perf_counter()
    for i in range(len(rec["x0"])):
        key = _key(rec["x0"][i], rec["lower"][i], rec["upper"][i])
        r = known.get(key)
        if r is None:
            r = least_max_violation(cfg, rec["x0"][i], rec["lower"][i], rec["upper"][i])
            r = (r[0], r[2], r[3])
        g.append(r[0])
        lb.append(r[1])
        ub.append(r[2])
    np.savez_compressed(out, g=np.array(g), lb=np.array(lb), ub=np.array(ub))
    print(f"{len(g)} problems in {time.perf_counter() - t0:.0f} s -> {out}")


def compare(g: np.ndarray, p_crash: np.ndarray) -> dict:
    """Counts of p_crash against g*."""
    p = np.asarray(p_crash) > 0
    return {
        "problems": int(len(g)),
        "infeasible_ref": int(np.sum(g > FEAS_TOL_M)),
        "p_crash": int(p.sum()),
        "false_p_crash": int(np.sum(p & (g <= FEAS_TOL_M))),  # a plan meets every bound
        "false_p_crash_outside_band": int(np.sum(p & (g < -BAND_M))),
        "missed_outside_band": int(np.sum(~p & (g > BAND_M))),
    }


def per_decision(rec, g, p_crash) -> dict:
    """Decisions with a p_crash step, and with a false one, per 1,000 decisions."""
    n_dec = int(np.sum(rec["decisions"]))
    ep, dec = rec["episode"], rec["decision"]
    p = np.asarray(p_crash) > 0
    key = ep * 10_000 + dec
    crash = np.unique(key[p])
    false = np.unique(key[p & (g <= FEAS_TOL_M)])
    return {
        "decisions": n_dec,
        "p_crash_per_1000": 1e3 * len(crash) / n_dec,
        "false_p_crash_per_1000": 1e3 * len(false) / n_dec,
    }


def report(problems: Path, ref: Path, resolved: list[str]) -> None:
    rec, g = np.load(problems), np.load(ref)["g"]
    print(f"{len(g)} problems from {len(rec['decisions'])} episodes ({problems.name})")
    n_band = int(np.sum(np.abs(g) <= BAND_M))
    print(f"reference: {int(np.sum(g > FEAS_TOL_M))} infeasible, {n_band} within +-1 cm of it")
    runs = [("recorded", dict(rec))] + [
        (s.split("=")[0], dict(np.load(s.split("=", 1)[1]))) for s in resolved
    ]
    for name, r in runs:
        c = compare(g, r["p_crash"])
        d = per_decision(rec, g, r["p_crash"])
        und = int(np.sum(r["undecided"])) if "undecided" in r else 0
        t = np.asarray(r["solve_time_s"]) * 1e3
        print(
            f"{name:>9}: {c} undecided {und}, solves > 1: {int(np.sum(r['solves'] > 1))}, "
            f"max solves {int(np.max(r['solves']))}; per 1,000 decisions: p_crash "
            f"{d['p_crash_per_1000']:.2f}, false {d['false_p_crash_per_1000']:.2f}; solve median "
            f"{np.median(t):.3f} ms, p99 {np.percentile(t, 99):.3f} ms"
        )
    if len(runs) >= 3:
        a, b = runs[1][1], runs[2][1]
        same = [np.array_equal(x, y) for x, y in zip(a["jerks"], b["jerks"], strict=True)]
        one = np.asarray(a["solves"]) == 1
        print(
            f"{runs[1][0]} vs {runs[2][0]}: bit-identical plans on {sum(same)} of {len(same)} "
            f"problems ({int(np.sum(np.asarray(same)[one]))} of {int(one.sum())} solved once "
            f"by {runs[1][0]}); same p_crash on "
            f"{int(np.sum(np.asarray(a['p_crash']) == np.asarray(b['p_crash'])))}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--seeds", default="0:60", help="first:stop episode seeds")
    r.add_argument("--scenario", default="double")
    r.add_argument("--out", type=Path, required=True)
    s = sub.add_parser("resolve")
    s.add_argument("--problems", type=Path, required=True)
    s.add_argument("--out", type=Path, required=True)
    f = sub.add_parser("reference")
    f.add_argument("--problems", type=Path, required=True)
    f.add_argument("--out", type=Path, required=True)
    f.add_argument("--like", type=Path, nargs=2, help="RECORDING REFERENCE to copy answers from")
    p = sub.add_parser("report")
    p.add_argument("--problems", type=Path, required=True)
    p.add_argument("--reference", type=Path, required=True)
    p.add_argument("--resolved", action="append", default=[], help="NAME=FILE, repeatable")
    opt = ap.parse_args()
    if opt.cmd == "record":
        a, b = (int(x) for x in opt.seeds.split(":"))
        record(range(a, b), opt.scenario, opt.out)
    elif opt.cmd == "resolve":
        resolve(opt.problems, opt.out)
    elif opt.cmd == "reference":
        reference(opt.problems, opt.out, opt.like)
    else:
        report(opt.problems, opt.reference, opt.resolved)


if __name__ == "__main__":
    main()
