"""Rollout workers: one process per worker (libsumo holds one simulation per process), each
with its own env and an acting copy of the Q-network. The learner sends jobs with the latest
weights and gets finished episodes back, in job order, so results do not depend on timing.

A worker that dies (killed, SUMO crashing the process, or a libsumo error) is replaced by a
fresh one and its episode is run again: an episode is fully determined by its seed and the
weights, so the run's results are those of an uninterrupted run. `WorkerPool.restarts` counts
the replacements. Workers ignore Ctrl-C from their first instruction on (they start with
SIGINT ignored, so not even their imports see it): the learner handles it (and saves what is
finished), and a worker whose learner has gone ends without a word.

`WorkerPool.start` runs the same `run` in a thread and returns at once (`PendingRun`): the
learner updates meanwhile (the trainer's policy lag); the pool serves one run at a time.
"""

import multiprocessing as mp
import multiprocessing.connection as mp_connection
import multiprocessing.resource_tracker as mp_resource_tracker
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.rollout.diagnostics import episode_diagnostics
from rlmpc_sumo.rollout.episodes import FixedPolicy, run_episode
from rlmpc_sumo.rollout.uncertainty import Decision, agent_columns, decision_rows


@dataclass
class Job:
    """Run one episode."""

    index: int  # episode index (training) or evaluation episode index
    seed: int  # env reset seed
    epsilon: float  # exploration rate; 0 = greedy
    policy_name: str  # written to the records
    base_seed: int  # the run's seed, written to the records
    fixed_action: str = ""  # run this fixed action (simulate's rule) instead of the agent
    diagnose: bool = False  # record Q-values for the learning diagnostics (greedy episodes)
    record_decisions: bool = False  # return one row per decision (`decision_rows`)


class AgentPolicy:
    """The DQN's `policy(obs, mask) -> action` for one job's episode (fresh LSTM state; the
    exploration draws come from the job's seed, so an episode is the same wherever it runs).
    Keeps each decision (`decisions`): the agent's mean and members' Q, the mask, the action
    and whether the uncertainty gate fired."""

    def __init__(self, agent, job: Job):
        self.agent, self.epsilon = agent, job.epsilon
        self.rng = np.random.default_rng([job.seed, 7])
        self.decisions: list[Decision] = []
        agent.reset_episode()

    def __call__(self, obs, mask) -> int:
        action = self.agent.act(obs, mask, self.epsilon, self.rng)
        a = self.agent
        self.decisions.append(Decision(a.last_q, a.last_member_q, mask, action, a.last_gated))
        return action

    def episode_columns(self) -> dict:
        """The episode's uncertainty columns (`rollout.episodes.AGENT_COLUMNS`)."""
        return agent_columns(self.decisions)


def _run_job(env, agent, job: Job):
    if job.fixed_action:
        policy = FixedPolicy(job.fixed_action, np.random.default_rng(0))
        return run_episode(env, policy, job.index, job.seed, job.policy_name, job.base_seed)
    policy = AgentPolicy(agent, job)
    result = run_episode(env, policy, job.index, job.seed, job.policy_name, job.base_seed)
    if job.diagnose:
        d = policy.decisions
        result.diagnostics = episode_diagnostics(
            [x.q for x in d], [x.mask for x in d], [x.action for x in d]
        )
    if job.record_decisions:
        result.decision_rows = decision_rows(job.index, policy.decisions)
    return result


def error_kind(exc: Exception) -> str:
    """ "user" (a project error: its message), "sumo" (SUMO failed inside the worker: the
    learner starts a new worker and re-runs the episode) or "bug" (with its traceback)."""
    if isinstance(exc, RlmpcError):
        return "user"
    if type(exc).__module__.split(".")[0] in ("libsumo", "traci"):
        return "sumo"
    return "bug"


MAX_TRIES_PER_JOB = 3  # a job whose worker dies this often is an error, not bad luck


# what a worker's pipe raises once the learner process has gone
PARENT_GONE = (EOFError, BrokenPipeError, ConnectionResetError)


@contextmanager
def sigint_ignored_by_children():
    """Processes started inside begin with SIGINT blocked (the mask is inherited through fork
    and exec), so a Ctrl-C while they import is no traceback (each then ignores it: SIG_IGN
    drops the pending one); this process's own Ctrl-C is held back meanwhile and raised
    right after. Not SIG_IGN here: the kernel gives a Ctrl-C to any thread that does not block
    it (torch's, numba's), which would drop it."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers are the main thread's (a worker pool inside a thread)
        return
    # multiprocessing's resource tracker, started with the first spawned process, unblocks
    # SIGINT as it starts: started here, it cannot unblock it for the processes started inside
    mp_resource_tracker.ensure_running()
    held = []  # a Ctrl-C that another thread took meanwhile
    old_handler = signal.signal(signal.SIGINT, lambda *_: held.append(True))
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old_handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)  # one held here arrives now
        if held:
            signal.raise_signal(signal.SIGINT)


def _worker_main(conn, env_cfg, dqn_cfg, net_cfg, niceness: int = 0) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the learner's to handle
    torch.set_num_threads(1)
    if niceness:
        os.nice(niceness)
    from rlmpc_sumo.agent.dqn import DQNAgent
    from rlmpc_sumo.env.intersection_env import IntersectionEnv

    env = None
    try:
        env = IntersectionEnv(env_cfg)
        agent = DQNAgent(dqn_cfg, net_cfg, seed=0)
        conn.send(("ready", None))
        while True:
            msg, payload = conn.recv()
            if msg == "close":
                break
            if msg == "weights":
                agent.set_weights(payload)
                continue
            conn.send(("done", [_run_job(env, agent, job) for job in payload]))
    except PARENT_GONE:  # the learner ended (Ctrl-C, an error): nobody to answer
        pass
    except Exception as exc:  # forwarded to the learner, which raises it there
        try:
            conn.send(("error", (error_kind(exc), str(exc), traceback.format_exc())))
        except PARENT_GONE:
            pass
    finally:
        if env is not None:
            env.close()
    # a spawned process would now finalise its interpreter (torch's teardown: about 1 s per
    # worker at every pool close); nothing of it is needed once SUMO is closed
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


class WorkerDied(RlmpcError):
    """A rollout worker process ended without an answer (killed, or crashed inside SUMO)."""

    def __init__(self, why: str = "a rollout worker died unexpectedly (see its output above)"):
        super().__init__(why)


class WorkerPool:
    """N worker processes; `run(weights, jobs)` spreads jobs and returns results in order.
    `niceness`: added to each worker's niceness (`os.nice`), so that a learner working beside
    them (the trainer's policy lag 1) keeps its core; it changes no result."""

    def __init__(self, n_workers: int, env_cfg, dqn_cfg, net_cfg, niceness: int = 0):
        self._ctx = mp.get_context("spawn")  # no inherited libsumo or torch thread state
        self._args = (env_cfg, dqn_cfg, net_cfg, niceness)
        self._conns, self._procs = [], []
        self.restarts = 0  # workers replaced after dying
        self._closing = False  # set when the workers are being ended: none is replaced then
        self._pending: PendingRun | None = None  # the run going on in a thread (`start`)
        try:  # all start at once (each imports torch and starts SUMO: seconds), then report
            for _ in range(max(1, n_workers)):
                self._launch_worker()
            for conn in self._conns:
                self._receive(conn)
        except BaseException:  # Ctrl-C or an error while they start: none is left behind
            self._terminate()
            raise

    def _start_worker(self, slot: int) -> None:
        """Start a worker in `slot`, replacing a dead one, and wait until it is ready."""
        self._launch_worker(slot)
        self._receive(self._conns[slot])

    def _launch_worker(self, slot: int | None = None) -> None:
        """Start a worker process (appended, or in `slot`); it says "ready" once set up."""
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_worker_main, args=(child, *self._args), daemon=True)
        with sigint_ignored_by_children():  # a Ctrl-C meanwhile arrives once it is listed
            proc.start()
            if slot is None:
                self._conns.append(parent)
                self._procs.append(proc)
            else:
                self._conns[slot], self._procs[slot] = parent, proc
        child.close()  # only the worker holds it: its death then reads as EOF here

    @property
    def size(self) -> int:
        return len(self._conns)

    @property
    def pids(self) -> list[int]:
        return [proc.pid for proc in self._procs]

    def run(self, weights, jobs: list[Job], on_result: Callable[[], object] | None = None) -> list:
        """Run jobs on whichever worker is free; all jobs of a call use the same weights and
        each episode is fully determined by its own seed, so the assignment of jobs to
        workers does not change any result (results are returned in index order).
        `on_result()` is called as each episode comes back (a progress bar's update)."""
        for conn in list(self._conns):  # new weights first, then one job at a time
            self._send(conn, ("weights", weights), weights)
        pending = list(reversed(jobs))
        running: dict = {}  # conn -> the job it runs
        tries: dict[int, int] = {}
        results = []
        while pending or running:
            for conn in list(self._conns):
                if conn not in running and pending:
                    job = pending.pop()
                    if self._send(conn, ("run", [job]), weights):
                        running[conn] = job
                    else:
                        pending.append(job)
            if not running:  # every send found its worker dead (replaced): send again
                continue
            for conn in mp_connection.wait(list(running)):
                job = running.pop(conn)
                try:
                    done = self._receive(conn)
                except WorkerDied as died:
                    tries[job.index] = tries.get(job.index, 0) + 1
                    if tries[job.index] >= MAX_TRIES_PER_JOB:
                        raise RlmpcError(
                            f"episode {job.index} (seed {job.seed}) killed its rollout worker "
                            f"{MAX_TRIES_PER_JOB} times; the last time: {died}"
                        ) from None
                    self._replace(conn, weights)
                    pending.append(job)  # run it again, first
                    continue
                results.extend(done)
                if on_result is not None:
                    for _ in done:
                        on_result()
        return sorted(results, key=lambda r: r.index)

    def start(
        self, weights, jobs: list[Job], on_result: Callable[[], object] | None = None
    ) -> "PendingRun":
        """`run` in a thread: returns at once; `PendingRun.result()` waits for the results.
        The pool serves one run at a time: the previous one's results must have been taken."""
        if self._pending is not None and not self._pending.taken:
            raise RuntimeError("WorkerPool.start: the previous run's results were not taken")
        self._pending = PendingRun(self, weights, jobs, on_result)
        return self._pending

    def _send(self, conn, message, weights) -> bool:
        """Send to a worker; one found dead is replaced (False: the message was not sent)."""
        try:
            conn.send(message)
            return True
        except (BrokenPipeError, ConnectionResetError, OSError):
            self._replace(conn, weights)
            return False

    def _replace(self, dead_conn, weights) -> None:
        if self._closing:  # ended on purpose (Ctrl-C, an error in the learner): no new worker
            raise WorkerDied("the rollout workers were ended")
        slot = self._conns.index(dead_conn)
        self._procs[slot].join(timeout=5)
        self._start_worker(slot)
        self._conns[slot].send(("weights", weights))
        self.restarts += 1

    def _receive(self, conn):
        try:
            msg, payload = conn.recv()
        except (EOFError, ConnectionResetError):
            raise WorkerDied() from None
        if msg == "error":
            kind, text, trace = payload
            if kind == "sumo":
                raise WorkerDied(f"SUMO failed in a rollout worker: {text}")
            raise RlmpcError(text if kind == "user" else f"rollout worker failed:\n{trace}")
        return payload

    def _terminate(self) -> None:
        """End every worker now (SIGTERM: no traceback, whatever it was doing)."""
        self._closing = True
        for proc in self._procs:
            if proc.is_alive():
                proc.terminate()
        for proc in self._procs:
            proc.join(timeout=5)

    def close(self) -> None:
        self._closing = True
        if self._pending is not None and not self._pending.taken:
            self._terminate_quietly()  # an error in the learner left a run going: end it now
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (OSError, BrokenPipeError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()

    def _terminate_quietly(self) -> None:
        """Ctrl-C, or an error in the learner while a run goes on (policy lag 1): end the
        workers now. A worker ended while it still fetches a pipe end from
        this process makes multiprocessing's resource-sharer thread print a traceback (EOFError,
        ConnectionResetError) that says nothing the interrupt message does not: it is held back
        until that thread has stopped."""
        from multiprocessing import resource_sharer

        hook, sys.excepthook = sys.excepthook, lambda *exc: None
        try:
            self._terminate()
            resource_sharer.stop(timeout=2)
        finally:
            sys.excepthook = hook

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
            self._terminate_quietly()  # mid-episode workers would only answer after it
        else:
            self.close()


class PendingRun:
    """A `WorkerPool.run` going on in a thread (`WorkerPool.start`). The thread mostly waits
    on the workers' pipes, so the learner's updates in the main thread go on meanwhile."""

    def __init__(self, pool: WorkerPool, weights, jobs: list[Job], on_result=None):
        self.taken = False
        self._results: list | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(
            target=self._work, args=(pool, weights, jobs, on_result), daemon=True
        )
        self._thread.start()

    def _work(self, pool: WorkerPool, weights, jobs: list[Job], on_result) -> None:
        try:
            self._results = pool.run(weights, jobs, on_result)
        except BaseException as exc:  # raised where the results are taken
            self._error = exc

    def result(self) -> list:
        """Wait for the run; its results in index order (or the error it raised)."""
        while self._thread.is_alive():  # in steps: a Ctrl-C meanwhile is not held back
            self._thread.join(timeout=0.1)
        self.taken = True
        if self._error is not None:
            raise self._error
        return self._results
