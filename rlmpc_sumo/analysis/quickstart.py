"""The main job's table: the brief agent it trained, the committed agent it re-evaluated, the
fixed action "always take way" and the paper, on the same held-out test episodes.

    rlmpc-sumo analyze quickstart --run runs/quickstart

Reads RUN/brief_eval/episodes.csv and RUN/committed_eval/episodes.csv (both `rlmpc-sumo
evaluate --seed 7`, the reproduction's test set, so episode k is the same episode everywhere),
and from the committed reproduction (--results: results/protocol_v4, or an older one such as
results/protocol_v3): the same agent's evaluation on all 300 test episodes and the take-way
baseline. Every rate of this run is on its first N test episodes (N = the evaluations'
length) and says so; the committed rates are on all 300. It also checks that the committed
agent's episodes re-ran exactly: the outcome and the decision sequence of each of the N
episodes equal the committed record's.
Writes nothing (main.sh saves the printout as RUN/table.md).
"""

import json
from pathlib import Path

import pandas as pd

from rlmpc_sumo.analysis.output import require_folder
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import PAPER

# the committed agent: the reproduction's MPC agent (single crossing, seed 1, final checkpoint)
# with the infeasible mask and the least-violation fallback; protocol v4 scored its agents with
# that layer (evals/), protocol v3 without it and then with it in a folder of its own
COMMITTED_EVALS = (
    "infeasible_mask_least_violation/evals/mpc_single_s1_final",  # protocol v3
    "evals/mpc_single_s1_final",  # protocol v4 on
)
TAKE_WAY = "baselines/mpc_single_take_way"
SAME_EPISODE = ["episode", "n_cars", "intentions", "outcome", "action_sequence"]


def _episodes(folder: Path) -> pd.DataFrame:
    path = folder / "episodes.csv"
    if not path.is_file():
        raise ConfigError(f"{path} not found: run the main job (bash scripts/main.sh) first")
    # as text: a sequence of follow actions alone ("1111") would read as a number
    return pd.read_csv(path, dtype={"action_sequence": str})


def _rates(frame: pd.DataFrame) -> str:
    """'0.980 / 0.020 / 0.000' (success / collision / timeout)."""
    return " / ".join(
        f"{(frame.outcome == o).mean():.3f}" for o in ("success", "collision", "timeout")
    )


def reproduced(mine: pd.DataFrame, committed: pd.DataFrame) -> int:
    """How many of `mine`'s episodes equal the committed record's (outcome and decisions)."""
    theirs = committed.set_index("episode").loc[mine["episode"]].reset_index()
    same = mine[SAME_EPISODE].astype(str).to_numpy() == theirs[SAME_EPISODE].astype(str).to_numpy()
    return int(same.all(axis=1).sum())


def analyse(run: Path, results: Path) -> tuple[str, bool]:
    """The markdown table of a main-job folder with the reproduction check, and whether every
    episode of the committed agent re-ran exactly."""
    require_folder(results, "the committed reproduction (results/protocol_v4)")
    evaluation = committed_eval(results)
    require_folder(results, "the committed reproduction", (f"{TAKE_WAY}/episodes.csv",))
    require_folder(run, "a main-job folder (bash scripts/main.sh)")
    brief, mine = _episodes(run / "brief_eval"), _episodes(run / "committed_eval")
    committed, take_way = _episodes(results / evaluation), _episodes(results / TAKE_WAY)
    n = len(mine)
    first = take_way[take_way.episode < n]
    trained = _trained_episodes(run)
    rows = [
        (
            f"brief MPC agent, trained here{_layer(run / 'brief_eval')}",
            f"{trained:,} episodes",
            _rates(brief),
            "-",
        ),  # fmt: skip
        (
            f"committed MPC agent{_prediction(results / evaluation)}{_layer(results / evaluation)}",
            f"{results.name.replace('_', ' ')}, seed 1, {_trained(results / evaluation)}",
            _rates(mine),
            _rates(committed),
        ),
        ("always take way (MPC ego)", "no learning", _rates(first), _rates(take_way)),
        (
            "the paper's MPC agent (Table I)",
            "its own test set",
            "-",
            f"{PAPER[('mpc', 'single')]['success_rate']:.3f} / - / -",
        ),
    ]
    head = (
        f"Single crossing, held-out test episodes (seed 7). Rates: success / collision / "
        f"timeout.\n\n| agent | training | first {n} test episodes, this run | all 300 test "
        "episodes, committed |\n|---|---|---|---|\n"
    )
    table = "".join(f"| {' | '.join(r)} |\n" for r in rows) + _env_note(run)
    same = reproduced(mine, committed)
    check = (
        f"\nThe committed agent re-ran {same} of its {n} episodes exactly as committed "
        f"(outcome and every decision; {results / evaluation}/episodes.csv)."
        + ("" if same == n else " MISMATCH: this machine or code does not reproduce the record.")
        + "\n"
    )
    return head + table + check, same == n


def committed_eval(results: Path) -> str:
    """The committed agent's evaluation in `results` (a path inside it), or a clear error."""
    for evaluation in COMMITTED_EVALS:
        if (results / evaluation / "episodes.csv").is_file():
            return evaluation
    raise ConfigError(
        f"{results} holds no evaluation of the MPC agent (single crossing, seed 1) with the "
        f"infeasible mask: none of {', '.join(COMMITTED_EVALS)}; give a committed "
        "reproduction, e.g. --results results/protocol_v4"
    )


def _summary(evaluation: Path) -> dict:
    path = evaluation / "summary.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def _env(evaluation: Path) -> dict:
    """The env an evaluation ran in, as its config.json records it ({} for older records)."""
    path = evaluation / "config.json"
    return json.loads(path.read_text()).get("env", {}) if path.is_file() else {}


def _trained(evaluation: Path) -> str:
    """'10,000 episodes': how long the committed agent trained (its summary.json)."""
    episodes = _summary(evaluation).get("trained_episodes")
    return f"{episodes:,} episodes" if episodes else "its full run"


def _prediction(evaluation: Path) -> str:
    """' (intention prediction)' where the evaluation's MPC predicted beyond constant velocity
    (config.json; older records: constant velocity)."""
    model = _env(evaluation).get("prediction", {}).get("model", "constant_velocity")
    return "" if model == "constant_velocity" else f" ({model.replace('_', ' ')} prediction)"


def _feasible_starts(evaluation: Path) -> bool:
    """Did the evaluation's env have feasible starts (config.json; older records: no)?"""
    return bool(_env(evaluation).get("episode", {}).get("feasible_start", False))


def _env_note(run: Path) -> str:
    """A line under the table where the brief agent and the committed agent ran in different
    envs: then the same seed is not the same episode for both."""
    brief, committed = (_feasible_starts(run / n) for n in ("brief_eval", "committed_eval"))
    if brief == committed:
        return ""
    names = {True: "the default env (feasible starts)", False: "protocol v3's env"}
    return (
        f"\nThe brief agent ran in {names[brief]}, the committed agent and always take way in "
        f"{names[committed]}, the env each was trained in: the same seed there is a different "
        'episode (docs/design.md, "Where episodes start").\n'
    )


def _layer(evaluation: Path) -> str:
    """The safety layer an evaluation ran with, as the table names it ("" for none)."""
    s = _summary(evaluation)
    parts = ["infeasible mask"] if s.get("infeasible_mask") else []
    if s.get("infeasible_fallback", "all") != "all":
        parts.append(f"{s['infeasible_fallback'].replace('_', '-')} fallback")
    if s.get("gate_threshold", 0) > 0:
        parts.append(f"uncertainty gate {s['gate_threshold']:g}")
    return "".join(f" + {p}" for p in parts)


def _trained_episodes(run: Path) -> int:
    path = run / "train" / "train_episodes.csv"
    if not path.is_file():
        raise ConfigError(f"{path} not found: run the main job (bash scripts/main.sh) first")
    return len(pd.read_csv(path))
