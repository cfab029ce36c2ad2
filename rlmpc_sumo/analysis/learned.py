"""What the DQN learned (issue 49, item 4): the final MPC checkpoints of a reproduction folder and
a random allowed action on the same test episodes, decision by decision.

Both act behind the default safety layer (the infeasible mask with the least-violation
fallback, `safety.MASK`): the agent greedy, as `rescore` scores it; the random rule with its own
seeded draw per episode (`FixedPolicy("random", episode_rng(test_seed, k))`, as `rescore` and
`safety` run it), so its episodes are those of the committed rule batches. The random rule does
not depend on a training seed: it runs once per scenario and is paired with every seed's agent.

At each decision the recorder keeps what was chosen, what was allowed, and a few state features
read from the simulation (`decision_features`). The tables and learned.md come from
analysis/learned_digest.py.

    rlmpc-sumo analyze learned --results results/protocol_v3 --out results/learned_v3

Resumable: a unit (a scenario's random rule, or one seed's agent) with all its episodes in
runs/<unit>/outcomes.csv is kept; an unfinished one starts over. Writes outcomes.csv,
decisions.csv.gz, learned.md, config.json and run.json into --out.
"""

import gzip
import io
import multiprocessing as mp
import shutil
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from rlmpc_sumo.analysis.learned_digest import markdown
from rlmpc_sumo.analysis.mask import reproduce_config
from rlmpc_sumo.analysis.safety import MASK, agents
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.env.intersection_env import ACTION_NAMES
from rlmpc_sumo.env.observation import MIN_SPEED_MPS, car_slots
from rlmpc_sumo.errors import ConfigError, announce
from rlmpc_sumo.experiment.protocol import run_name
from rlmpc_sumo.rollout.episodes import (
    ACTION_LETTERS,
    FixedPolicy,
    episode_rng,
    episode_seed,
    run_episode,
)
from rlmpc_sumo.rollout.uncertainty import no_agent_columns
from rlmpc_sumo.rundir import relative_path, write_run_info

AGENT, RANDOM = "agent", "random"  # the two policies (the `policy` column)
CHUNK = 10  # episodes per task: the progress bar's step and a worker's share of a unit
DECISION_COLUMNS = [
    "scenario", "policy", "seed", "episode", "decision", "time_s", "action", "allowed",
    "ego_speed_mps", "ego_to_zone_m", "cars_ahead", "car_slot", "car_intention", "car_dist_m",
    "car_speed_mps", "car_ttc_s", "ego_ttc_s", "ttc_gap_s",
]  # fmt: skip
OUTCOME_COLUMNS = [
    "scenario", "policy", "seed", "episode", "n_cars", "intentions", "outcome",
    "time_to_cross_s", "episode_time_s", "n_decisions", "action_sequence", "infeasible_all",
]  # fmt: skip


@dataclass(frozen=True)
class Unit:
    """One policy's episodes in one scenario: a seed's agent, or the random rule (seed None)."""

    scenario: str
    policy: str  # AGENT or RANDOM
    seed: int | None  # the agent's training seed
    folder: Path  # runs/<name> under --out
    checkpoint: Path | None  # the agent's final.pt

    @property
    def name(self) -> str:
        return self.folder.name


def plan(results: Path, out: Path) -> list[Unit]:
    """Per scenario with a final MPC checkpoint: the random rule, then each seed's agent."""
    cfg = reproduce_config(results)
    found = {(s, seed) for c, s, seed in agents(results) if c == "mpc"}
    if not found:
        raise ConfigError(
            f"{results}: no runs/mpc_<scenario>_s<seed>/checkpoints/final.pt; give a "
            "`rlmpc-sumo reproduce` folder with finished MPC runs"
        )
    wanted = [(s, seed) for s in cfg.scenarios for seed in cfg.seeds]
    missing = [run_name("mpc", s, seed) for s, seed in wanted if (s, seed) not in found]
    if missing:
        announce(f"{results}: no final checkpoint for {', '.join(missing)}; scored without them")
    units = []
    for scenario in [s for s in cfg.scenarios if any(f[0] == s for f in found)]:
        units.append(Unit(scenario, RANDOM, None, out / "runs" / f"mpc_{scenario}_random", None))
        for seed in sorted(seed for s, seed in found if s == scenario):
            name = run_name("mpc", scenario, seed)
            ckpt = results / "runs" / name / "checkpoints" / "final.pt"
            units.append(Unit(scenario, AGENT, seed, out / "runs" / name, ckpt))
    return units


def env_config(results: Path, unit: Unit):
    """The env the unit acts in, with the default safety layer (as `rescore` builds it)."""
    if unit.policy == RANDOM:
        env = reproduce_config(results).train.env
        return replace(env, scenario=unit.scenario, controller="mpc", **MASK)
    from rlmpc_sumo.train.evaluate import deployed, load_policy

    env, _ = deployed(load_policy(unit.checkpoint)[1])
    return replace(env, **MASK)


# --- state features at a decision ----------------------------------------------------------


def _ttc(distance_m: float, speed_mps: float) -> float:
    """[s] time to cover `distance_m` (0 once there) at the current speed (at least 0.1 m/s)."""
    return max(distance_m, 0.0) / max(speed_mps, MIN_SPEED_MPS)


def decision_features(sim) -> dict:
    """What the ego faces at a decision: its speed, its front's distance to the entry of the next
    conflict zone it has not left (nan once past all), and the nearest crossing car (the one
    closest to its crossing point among those in a zone the ego has not passed and that have not
    cleared it): slot (the j of follow j), true intention (hidden from the agent), distance and
    speed, times to the crossing point (car and ego, at current speeds) and their gap
    (car minus ego: > 0, the ego would get there first)."""
    ego = sim.ego.state
    crossings = sim.geometry.crossings
    ahead = next((c for c in crossings if not sim.ego_passed(c.index)), None)
    zone = np.nan if ahead is None else ahead.p_cross_ego_m - ahead.ego_enter_m - ego.position_m
    row = {"ego_speed_mps": ego.speed_mps, "ego_to_zone_m": zone}
    cars = [
        (j, car)
        for j, car in enumerate(car_slots(sim))
        if car is not None
        and not sim.ego_passed(car.crossing.index)
        and car.dist_to_cross_m + car.crossing.own_clear_m > 0
    ]
    row["cars_ahead"] = len(cars)
    if not cars:
        return row | dict.fromkeys(DECISION_COLUMNS[11:], np.nan)
    j, car = min(cars, key=lambda jc: jc[1].dist_to_cross_m)
    car_ttc = _ttc(car.dist_to_cross_m, car.speed_mps)
    ego_ttc = _ttc(car.crossing.p_cross_ego_m - ego.position_m, ego.speed_mps)
    return row | {
        "car_slot": j + 1, "car_intention": car.intention.value,
        "car_dist_m": car.dist_to_cross_m, "car_speed_mps": car.speed_mps,
        "car_ttc_s": car_ttc, "ego_ttc_s": ego_ttc, "ttc_gap_s": car_ttc - ego_ttc,
    }  # fmt: skip


class Recorder:
    """Wraps a `policy(obs, mask)`: one row per decision (`decision_features`, the action, the
    allowed set as action_sequence's letters: T take way, G give way, 1-4 follow car j)."""

    def __init__(self, env, policy):
        self.env, self.policy, self.rows = env, policy, []

    def __call__(self, obs, mask) -> int:
        action = self.policy(obs, mask)
        row = {"decision": len(self.rows), "time_s": self.env.sim.time_s}
        row["action"] = ACTION_NAMES[action]
        row["allowed"] = "".join(ACTION_LETTERS[a] for a in np.flatnonzero(mask))
        self.rows.append(row | decision_features(self.env.sim))
        return action

    def episode_columns(self) -> dict:
        inner = getattr(self.policy, "episode_columns", None)
        return inner() if inner else no_agent_columns()


# --- running (one worker process per task: libsumo holds one simulation per process) -------

_WORKER: dict = {}  # the process's env and acting agent, reused by its next task


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)  # as the rollout workers act (the committed evaluations)


def _env(env_cfg):
    from rlmpc_sumo.env.intersection_env import IntersectionEnv

    key = repr(to_dict(env_cfg))
    if _WORKER.get("env_key") != key:
        if "env" in _WORKER:
            _WORKER["env"].close()
        _WORKER["env"], _WORKER["env_key"] = IntersectionEnv(env_cfg), key
    return _WORKER["env"]


def _agent(checkpoint: Path):
    """An acting copy of the checkpoint's network, built as a rollout worker builds it."""
    if _WORKER.get("agent_key") != checkpoint:
        from rlmpc_sumo.agent.dqn import DQNAgent
        from rlmpc_sumo.train.evaluate import deployed, load_policy

        trained, train_cfg = load_policy(checkpoint)
        acting = DQNAgent(deployed(train_cfg)[1], train_cfg.net, seed=0)
        acting.set_weights(trained.get_weights())
        _WORKER["agent"], _WORKER["agent_key"] = acting, checkpoint
    return _WORKER["agent"]


def run_chunk(unit: Unit, env_cfg, test_seed: int, episodes: list[int]) -> list[tuple]:
    """(outcome row, decision rows) of each of `episodes` (test episode k: seed
    episode_seed(test_seed, k), as an evaluation's)."""
    from rlmpc_sumo.rollout.workers import AgentPolicy, Job

    env = _env(env_cfg)
    results = []
    for k in episodes:
        seed = episode_seed(test_seed, k)
        if unit.policy == RANDOM:
            inner = FixedPolicy("random", episode_rng(test_seed, k))
        else:
            job = Job(k, seed, 0.0, "dqn_greedy", test_seed)
            inner = AgentPolicy(_agent(unit.checkpoint), job)
        recorder = Recorder(env, inner)
        r = run_episode(env, recorder, k, seed, unit.policy, test_seed)
        key = {"scenario": unit.scenario, "policy": unit.policy, "seed": unit.seed, "episode": k}
        outcome = key | {c: r.episode_row[c] for c in OUTCOME_COLUMNS[4:]}
        results.append((outcome, [key | row for row in recorder.rows]))
    return results


def _done(unit: Unit, episodes: int) -> bool:
    path = unit.folder / "outcomes.csv"
    return path.is_file() and len(pd.read_csv(path)) == episodes


def _write_unit(unit: Unit, env_cfg, test_seed: int, rows: list[tuple], episodes: int) -> None:
    """The unit's folder: config.json and run.json (command, seed, git revision), then its
    decisions and, last (what marks it done), its outcomes."""
    shutil.rmtree(unit.folder, ignore_errors=True)
    unit.folder.mkdir(parents=True)
    info = {"env": to_dict(env_cfg), "policy": unit.policy, "episodes": episodes}
    info["checkpoint"] = None if unit.checkpoint is None else relative_path(unit.checkpoint)
    write_run_info(unit.folder, info, test_seed)
    rows = sorted(rows, key=lambda r: r[0]["episode"])
    decisions = pd.DataFrame([d for _, ds in rows for d in ds], columns=DECISION_COLUMNS)
    (unit.folder / "decisions.csv.gz").write_bytes(gzip_csv(decisions))
    outcomes = pd.DataFrame([o for o, _ in rows], columns=OUTCOME_COLUMNS)
    outcomes.to_csv(unit.folder / "outcomes.csv", index=False, float_format="%.4f")


def run(results: Path, units: list[Unit], episodes: int, workers: int, show_progress: bool):
    """Run the units that are not done, `CHUNK` episodes a task over `workers` processes."""
    test_seed = reproduce_config(results).test_seed
    todo = [u for u in units if not _done(u, episodes)]
    if not todo:
        return
    configs = {u: env_config(results, u) for u in todo}
    chunks = [list(range(i, min(i + CHUNK, episodes))) for i in range(0, episodes, CHUNK)]
    rows: dict[Unit, list] = {u: [] for u in todo}
    left = {u: len(chunks) for u in todo}
    context = mp.get_context("spawn")  # no inherited libsumo or torch thread state
    with (
        ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker) as pool,
        tqdm(total=len(todo) * episodes, unit="ep", disable=not show_progress) as bar,
    ):
        futures = {
            pool.submit(run_chunk, u, configs[u], test_seed, c): (u, len(c))
            for u in todo
            for c in chunks
        }
        for future in as_completed(futures):
            unit, n = futures[future]
            rows[unit] += future.result()
            left[unit] -= 1
            if not left[unit]:
                _write_unit(unit, configs[unit], test_seed, rows.pop(unit), episodes)
            bar.update(n)


# --- outputs ---------------------------------------------------------------------------------


def gzip_csv(frame: pd.DataFrame) -> bytes:
    """The frame as CSV, gzipped without a timestamp (the same rows give the same bytes)."""
    text = frame.to_csv(index=False, float_format="%.3f")
    buffer = io.BytesIO()
    with gzip.GzipFile(fileobj=buffer, mode="wb", mtime=0) as f:
        f.write(text.encode())
    return buffer.getvalue()


def collect(units: list[Unit]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(decisions, outcomes) of all units, in plan order."""
    decisions = [pd.read_csv(u.folder / "decisions.csv.gz") for u in units]
    outcomes = [pd.read_csv(u.folder / "outcomes.csv") for u in units]
    frames = pd.concat(decisions, ignore_index=True), pd.concat(outcomes, ignore_index=True)
    for f in frames:
        f["seed"] = f["seed"].astype("Int64")  # the random rule has none
    return frames


def write_bytes(path: Path, data: bytes, force: bool) -> bool:
    """`data` at `path` as `output.write_files` writes text: refused where other content is
    there (unless `force`), left alone where the same. True if written."""
    if path.is_file() and path.read_bytes() == data:
        return False
    if path.exists() and not force:
        raise ConfigError(
            f"{path} already exists with other content: pass --force to overwrite, or "
            "choose another --out"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return True


def study(
    results: Path, out: Path, episodes: int | None = None, workers: int = 1,
    show_progress: bool = True,
) -> tuple[str, dict[str, str], bytes]:  # fmt: skip
    """Run what is missing into `out`/runs; returns (learned.md, {name: text} of the tables,
    decisions.csv.gz's bytes). Records the command (config.json, run.json) in `out`."""
    cfg = reproduce_config(results)
    n = episodes or cfg.eval_episodes
    units = plan(results, out)
    run(results, units, n, workers, show_progress)
    decisions, outcomes = collect(units)
    text = markdown(decisions, outcomes, n, cfg.test_seed)
    record = {"results": relative_path(results), "episodes": n, "test_seed": cfg.test_seed,
              "safety": MASK, "units": [u.name for u in units]}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    write_run_info(out, record, cfg.test_seed)
    files = {"outcomes.csv": outcomes.to_csv(index=False, float_format="%.4f"), "learned.md": text}
    return text, files, gzip_csv(decisions)
