"""Benchmark: MPC solve time per backend on the same recorded problems, with the ratio.

Records the QPs the controller is given while the env runs (double crossing, MPC ego, ``ipm``
backend; uniformly random allowed actions and always take way, ``--episodes`` each), then solves
that same sequence with a fresh controller per backend, in order (so OSQP's warm start sees
the closed-loop sequence). Reports per backend and problem class (p_crash = 0 / 1) the median,
p99 and max of ``MPCResult.solve_time_s`` (every solver call of the step, the plan checks
included), the share of each phase, the fallbacks, and the per-problem time ratio to the
default backend measured in the same run.

    python scripts/bench/bench_mpc.py --episodes 8 [--env default]

``--env paper`` (the default of this script) is the paper's MPC (its give way, the stop point);
``--env default`` the MPC of `train` / `reproduce` (the safe give way, the braking terminal
condition with the rule "tangent"), recorded and solved with its own settings.
"""

import argparse
from dataclasses import replace

import numpy as np

from rlmpc_sumo.control import mpc as mpc_module
from rlmpc_sumo.control.mpc import BACKENDS, MPCConfig, MPCController
from rlmpc_sumo.env import EnvConfig, IntersectionEnv
from rlmpc_sumo.train.trainer import chosen_env

PHASES = ("soft", "hard", "relaxed", "feasibility", "fallback")


def env_config(env: str, scenario: str) -> EnvConfig:
    """ "paper": the paper's MPC ego; "default": the `train` / `reproduce` one."""
    if env == "default":
        return replace(chosen_env(), scenario=scenario, controller="mpc")
    return EnvConfig(scenario=scenario, controller="mpc")


def record_env_problems(
    episodes: int, seed: int, scenario: str = "double", env: str = "paper"
) -> list[tuple]:
    """(x0, lower, upper, v_ref) of every MPC solve in ``episodes`` env episodes per policy."""
    problems = []
    solve = mpc_module.MPCController.solve

    def recording_solve(self, x0, lower, upper):
        problems.append((np.array(x0, float), np.array(lower), np.array(upper), self.v_ref_mps))
        return solve(self, x0, lower, upper)

    mpc_module.MPCController.solve = recording_solve
    try:
        for policy in ("random", "take_way"):
            env = IntersectionEnv(env_config(env, scenario))
            rng = np.random.default_rng(seed)
            for ep in range(episodes):
                _, info = env.reset(seed=seed + ep)
                done = False
                while not done:
                    allowed = np.flatnonzero(info["action_mask"])
                    action = int(rng.choice(allowed)) if policy == "random" else 0
                    _, _, term, trunc, info = env.step(action)
                    done = term or trunc
            env.close()
    finally:
        mpc_module.MPCController.solve = solve
    return problems


def solve_all(backend: str, problems: list[tuple], mpc: MPCConfig | None = None) -> list:
    """The problems in order through one controller per speed reference (as in the env)."""
    cfg = replace(mpc or MPCConfig(), backend=backend)
    ctrls: dict[float, MPCController] = {}
    out = []
    for x0, lo, up, v_ref in problems:
        ctrl = ctrls.setdefault(v_ref, MPCController(cfg, v_ref))
        out.append(ctrl.solve(x0, lo, up))
    return out


def pct(a, q) -> float:
    return float(np.percentile(a, q)) * 1e3 if len(a) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=8, help="env episodes per action policy")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="double")
    ap.add_argument("--env", choices=("paper", "default"), default="paper")
    opt = ap.parse_args()
    problems = record_env_problems(opt.episodes, opt.seed, opt.scenario, opt.env)
    mpc = env_config(opt.env, opt.scenario).mpc
    solve_all(BACKENDS[0], problems[:50], mpc)  # load the compiled kernels before timing
    results = {b: solve_all(b, problems, mpc) for b in BACKENDS}
    print(
        f"{len(problems)} problems from {opt.scenario} ({opt.env} MPC), "
        f"{opt.episodes} episodes x 2 policies"
    )
    head = f"{'backend':<8}{'problems':<14}{'count':>6}{'median ms':>11}{'p99 ms':>9}{'max ms':>9}"
    print(head + "".join(f"{p:>9}" for p in PHASES[:4]))
    for backend, res in results.items():
        for name, crash in (("all", None), ("p_crash = 0", 0.0), ("p_crash = 1", 1.0)):
            sel = [r for r in res if not r.fallback and (crash is None or r.p_crash == crash)]
            t = [r.solve_time_s for r in sel]
            share = [sum(r.phase == p for r in sel) / max(len(sel), 1) for p in PHASES[:4]]
            print(
                f"{backend:<8}{name:<14}{len(t):>6}{pct(t, 50):>11.3f}{pct(t, 99):>9.3f}"
                f"{pct(t, 100):>9.3f}" + "".join(f"{s:>9.1%}" for s in share)
            )
        print(f"{backend:<8}fallbacks: {sum(r.fallback for r in res)} of {len(res)}")
    base = BACKENDS[0]
    for backend in BACKENDS[1:]:
        ratio = [
            a.solve_time_s / b.solve_time_s
            for a, b in zip(results[backend], results[base], strict=True)
        ]
        same = sum(
            a.p_crash == b.p_crash for a, b in zip(results[backend], results[base], strict=True)
        )
        print(
            f"{backend} / {base} solve time per problem: median {np.median(ratio):.2f}x, "
            f"p99 {np.percentile(ratio, 99):.2f}x; same p_crash on {same} of {len(problems)}"
        )


if __name__ == "__main__":
    main()
