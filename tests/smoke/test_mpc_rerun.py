"""Same-seed MPC runs repeat bit for bit in fresh processes whether numba's cache was cold (the
process finds the kernels uncompiled), warm (it loads them), or the one scripts/setup.sh made:
a process that compiled them itself ran other code, plans ~1e-9 m apart
(`mpc._load_compiled_kernels`)."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# `rlmpc-sumo simulate` of 3 double-crossing episodes under random actions (train's MPC: the
# braking rule "tangent"): feasible steps, infeasible ones (least violation, then the widened
# optimum) and tangent re-solves with cut rows. Prints a digest of every plan and each path's
# count.
RUN = """
import hashlib, json, sys
from collections import Counter
from rlmpc_sumo import cli
from rlmpc_sumo.control import mpc

digest, paths = hashlib.sha256(), Counter()
solve = mpc.MPCController.solve

def recorded(self, *args):
    r = solve(self, *args)
    for a in (r.jerks_mps3, r.positions_m, r.speeds_mps, r.accels_mps2):
        digest.update(a.tobytes())
    paths[r.phase, min(r.solves, 2)] += 1
    return r

mpc.MPCController.solve = recorded
sys.argv = ["rlmpc-sumo", "simulate", "--scenario", "double", "--ego", "mpc", "--action",
            "random", "--episodes", "3", "--seed", "2", "--out", sys.argv[1]]
try:
    cli.main()
except SystemExit as exc:  # the command's exit
    if exc.code:
        raise
print(json.dumps({"plans": digest.hexdigest(), "paths": [[*k, n] for k, n in paths.items()]}))
"""
TIMING = ("solve_ms_median", "solve_ms_p99", "solve_ms_max")  # wall times: differ every run


def _run(out: Path, cache: Path | None) -> dict:
    """The run in a fresh process, with numba's cache in `cache` (None: the default one)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["PYTHONPATH"] = str(ROOT)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    r = subprocess.run(
        [sys.executable, "-c", RUN, str(out)], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    with open(out / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    result["episodes"] = [{k: v for k, v in row.items() if k not in TIMING} for row in rows]
    for name in ("trips.csv", "config.json"):
        result[name] = (out / name).read_bytes()
    return result


def test_mpc_reruns_are_identical_after_a_cold_a_warm_and_the_default_cache(tmp_path):
    cache = tmp_path / "numba_cache"
    cache.mkdir()
    cold = _run(tmp_path / "cold", cache)
    kernels = [p.name for p in cache.rglob("*.nbi")]
    assert any(name.startswith("riccati_ipm.solve_ocp") for name in kernels), kernels  # compiled
    warm = _run(tmp_path / "warm", cache)
    default = _run(tmp_path / "default", None)
    paths = {(phase, solves) for phase, solves, _ in cold["paths"]}
    assert {("soft", 1), ("relaxed", 1), ("hard", 1), ("soft", 2)} <= paths  # every MPC path
    assert len(cold["episodes"]) == 3 and len(cold["trips.csv"]) > 0
    for other in (warm, default):
        assert other["plans"] == cold["plans"]  # every plan, bit for bit
        assert other["paths"] == cold["paths"]
        assert other["episodes"] == cold["episodes"]  # every column but the wall times
        assert other["trips.csv"] == cold["trips.csv"]
        assert other["config.json"] == cold["config.json"]
