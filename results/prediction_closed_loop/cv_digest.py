"""Digest of every MPC plan, mask, observation and reward of a few masked episodes (infeasible
mask, least-violation fallback) under random allowed actions, in the default preset's env and
protocol v3's, single and double crossing, at constant velocity (the default preset's prediction
when this ran; since protocol v4 it is the intention model, so "default" pins constant velocity).
Run at two revisions: equal digests = byte-identical episodes.

    PYTHONPATH=<checkout> python results/prediction_closed_loop/cv_digest.py <checkout> 4

(<checkout> also gives results/configs/protocol_v3.toml; run it twice at a fresh checkout: a
process that compiled the MPC's numba kernels itself plans ~1e-9 m apart, mpc.py.)"""

import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.control import mpc
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.train.trainer import chosen_env

ROOT = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(".")
EPISODES = int(sys.argv[2]) if len(sys.argv) > 2 else 4
digest = hashlib.sha256()
solve = mpc.MPCController.solve


def recorded(self, *args):
    r = solve(self, *args)
    for a in (r.jerks_mps3, r.positions_m, r.speeds_mps, r.accels_mps2):
        digest.update(a.tobytes())
    return r


mpc.MPCController.solve = recorded


def masked(cfg, s):
    return replace(cfg, scenario=s, infeasible_mask=True, infeasible_fallback="least_violation")


envs = {
    "default": lambda s: masked(replace(chosen_env(), prediction=PredictionConfig()), s),
    "protocol_v3": lambda s: masked(
        with_env_of(EnvConfig(), ROOT / "results/configs/protocol_v3.toml"), s
    ),
}
out = {}
for name, make in envs.items():
    for scen in ("single", "double"):
        digest = hashlib.sha256()
        env = IntersectionEnv(make(scen))
        rng = np.random.default_rng(3)
        rec = []
        for ep in range(EPISODES):
            obs, info = env.reset(seed=1000 + ep)
            while True:
                m = info["action_mask"]
                digest.update(m.tobytes())
                digest.update(obs.tobytes())
                a = int(rng.choice(np.flatnonzero(m)))
                obs, r, term, trunc, info = env.step(a)
                digest.update(np.float64(r).tobytes())
                if term or trunc:
                    break
            rec.append((info["outcome"], round(info["time_s"], 6), env.stats.infeasible_all))
        env.close()
        out[f"{name}/{scen}"] = {"plans": digest.hexdigest()[:16], "episodes": rec}
print(json.dumps(out, indent=1))
