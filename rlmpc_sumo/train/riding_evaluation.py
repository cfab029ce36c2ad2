"""Policy lag 1: an evaluation whose episodes ride along with the training rounds after it.

The trainer starts one at an evaluation's episode count with the weights learned so far; from
then on each round's pool run holds, after the round's rollouts, an equal share of its
episodes with those weights, until the round that ends at the next evaluation's episode count
(or the run's end). The workers thus evaluate while the learner learns. An episode is fully
determined by its seed and weights, so the results equal those of the evaluation run at once.
A checkpoint keeps its progress (`state_dict`: the episodes back so far, as much of them as the
records need, and the indices of those still to run), so checkpoints go on meanwhile.
"""

from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from rlmpc_sumo.rollout.episodes import EpisodeResult
from rlmpc_sumo.rollout.workers import Job

_NONE = np.empty(0)  # the replay arrays an evaluation's record does not need


@dataclass
class RidingEvaluation:
    """An evaluation in progress: its weights, its episodes still to run and those back."""

    at: int  # [episodes] the training episodes the evaluated weights learned from
    weights: dict  # those weights, for the workers
    state: dict  # the agent's state then, for best.pt
    jobs: list[Job]  # its episodes not yet given to the workers (greedy, then fixed actions)
    total: int  # all its episodes
    results: list[EpisodeResult] = field(default_factory=list)  # back so far, slimmed
    in_flight: list[Job] = field(default_factory=list)  # given with the round going on
    bar: tqdm | None = None  # its progress (made by the trainer when first shared)

    @property
    def complete(self) -> bool:
        return len(self.results) == self.total

    def take_share(self, rounds_left: int) -> list[Job]:
        """Its episodes for the next round: the rest in equal shares over `rounds_left`
        rounds (this one included)."""
        n = -(-len(self.jobs) // max(rounds_left, 1))
        self.in_flight, self.jobs = self.jobs[:n], self.jobs[n:]
        return self.in_flight

    def came_back(self, results: list[EpisodeResult]) -> None:
        """The results of the share given with the round that just came back."""
        self.results += [_slim(r) for r in results]
        self.in_flight = []

    def state_dict(self) -> dict:
        """Its progress, in plain types (a checkpoint loads with ``weights_only``)."""
        return {
            "at": self.at,
            "weights": self.weights,
            "state": self.state,
            "remaining": [job.index for job in self.in_flight + self.jobs],
            "total": self.total,
            "results": [_as_dict(r) for r in self.results],
        }

    @classmethod
    def from_state_dict(cls, saved: dict, jobs: list[Job]) -> "RidingEvaluation":
        """The evaluation `state_dict` saved; `jobs`: all its episodes, as made at its start."""
        by_index = {job.index: job for job in jobs}
        return cls(
            at=int(saved["at"]),
            weights=saved["weights"],
            state=saved["state"],
            jobs=[by_index[i] for i in saved["remaining"]],
            total=int(saved["total"]),
            results=[_from_dict(d) for d in saved["results"]],
        )


def _slim(r: EpisodeResult) -> EpisodeResult:
    """What an evaluation's record reads of an episode (evals.csv, eval_fixed_actions.csv)."""
    row = {"reward": float(r.episode_row["reward"]), "switches": r.episode_row["switches"]}
    return EpisodeResult(
        r.index, _NONE, _NONE, _NONE, _NONE, r.terminated, r.outcome, row, [], r.diagnostics
    )


def _as_dict(r: EpisodeResult) -> dict:
    return {
        "index": r.index,
        "terminated": r.terminated,
        "outcome": r.outcome,
        "episode_row": r.episode_row,
        "diagnostics": r.diagnostics,
    }


def _from_dict(d: dict) -> EpisodeResult:
    return EpisodeResult(
        d["index"], _NONE, _NONE, _NONE, _NONE, d["terminated"], d["outcome"],
        d["episode_row"], [], d["diagnostics"],
    )  # fmt: skip
