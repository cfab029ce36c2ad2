"""Is the MPC agent better than the SM agent? A paired comparison on the same test episodes.

Both agents of a `reproduce` folder are scored on the same held-out test episodes (seed set 7),
so their difference is read per episode rather than from two overlapping intervals. For each
scenario: the MPC minus SM difference in success and collision rate, with a 95 % interval from
a bootstrap that resamples the test episodes (shared by both agents: the pairing) and, for each
agent on its own, its seeds; and the episodes every seed of an agent fails, split into those
both agents fail and those only one does.

With `--against FOLDER` (another `reproduce` folder scored on the same test episodes) it
compares each agent with itself instead: this folder's checkpoints minus FOLDER's, per agent
and scenario (e.g. what protocol v3 changed against protocol v2), and its median time to cross
over the episodes both succeed in, the change in % with a 95 % interval.

    rlmpc-sumo analyze compare --results results/protocol_v2 [--which final] [--out FOLDER]
    rlmpc-sumo analyze compare --results results/protocol_v3 --against results/protocol_v2

Reads each folder's evals/<run>_<which>/episodes.csv. Prints the markdown table; with `--out
FOLDER` also writes it as FOLDER/compare_agents.md (with `--against`:
compare_against_<its folder name>.md).
"""

import json
from pathlib import Path

import numpy as np

from rlmpc_sumo.analysis.output import require_folder
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.statistics import episode_outcomes, paired_difference
from rlmpc_sumo.experiment.summaries import markdown_table

AGENTS = ("mpc", "sm")


def compare(results: Path, scenario: str, which: str, n: int = 2000) -> dict | None:
    """One scenario's row, or None when an agent has no evaluation."""
    mpc, sm = (episode_outcomes(results, c, scenario, which) for c in AGENTS)
    if mpc.empty or sm.empty:
        return None
    _check_same_episodes(mpc, sm, f"{scenario}: the MPC and SM evaluations")
    row = {"scenario": scenario, "seeds (mpc, sm)": f"{mpc.shape[1]}, {sm.shape[1]}"}
    row.update(_differences(mpc, sm, "mpc - sm", n))
    mpc_fail, sm_fail = ((t != "success").all(axis=1) for t in (mpc, sm))
    row["failed by every seed: both"] = int((mpc_fail & sm_fail).sum())
    row["only mpc"] = int((mpc_fail & ~sm_fail).sum())
    row["only sm"] = int((sm_fail & ~mpc_fail).sum())
    row["test episodes"] = len(mpc)
    return row


def compare_against(
    results: Path, against: Path, agent: str, scenario: str, which: str, n: int = 2000
) -> dict | None:
    """One agent's row: its checkpoints in `results` minus those in `against`; None when
    either folder has no evaluation of it."""
    new, old = (episode_outcomes(folder, agent, scenario, which) for folder in (results, against))
    if new.empty or old.empty:
        return None
    _check_same_episodes(new, old, f"{agent} {scenario}: {results} and {against}")
    row = {"agent": agent.upper(), "scenario": scenario}
    row[f"seeds ({results.name}, {against.name})"] = f"{new.shape[1]}, {old.shape[1]}"
    for name, table in ((results.name, new), (against.name, old)):
        row[f"success {name}"] = f"{(table == 'success').to_numpy().mean():.3f}"
    row.update(_differences(new, old, "difference", n))
    times = [
        episode_outcomes(f, agent, scenario, which, "time_to_cross_s").where(t == "success")
        for f, t in ((results, new), (against, old))
    ]
    row.update(time_change(*times, n))
    row["test episodes"] = len(new)
    return row


def time_change(new, old, n: int) -> dict:
    """The median time to cross over the episodes both succeed in (each episode: its seeds'
    mean over their successes), new over old - 1 in %, with a 95 % interval resampling them."""
    a, b = new.mean(axis=1).to_numpy(), old.mean(axis=1).to_numpy()  # NaN: no seed succeeded
    both = ~(np.isnan(a) | np.isnan(b))
    a, b = a[both], b[both]
    if not len(a):
        return {"time to cross": "-"}
    rng = np.random.default_rng(0)
    draws = [rng.integers(len(a), size=len(a)) for _ in range(n)]
    ratios = [np.median(a[i]) / np.median(b[i]) - 1 for i in draws]
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    change = np.median(a) / np.median(b) - 1
    return {
        "median time to cross": f"{np.median(a):.2f} s vs {np.median(b):.2f} s",
        "time change": f"{100 * change:+.1f} % [{100 * lo:+.1f}, {100 * hi:+.1f}]",
    }


def _check_same_episodes(a, b, what: str) -> None:
    if not a.index.equals(b.index):
        raise ConfigError(
            f"{what} are not the same test episodes; re-run `rlmpc-sumo reproduce` so both are "
            "scored on its test set"
        )


def _differences(a, b, label: str, n: int) -> dict:
    """Success and collision rate of a minus b, paired on the episodes, with 95 % intervals."""
    rng = np.random.default_rng(0)
    out = {}
    for name in ("success", "collision"):
        d, lo, hi = paired_difference(
            (a == name).to_numpy(float), (b == name).to_numpy(float), n, rng
        )
        out[f"{name} {label}"] = f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}]"
    return out


def _scenarios(results: Path) -> tuple[str, ...]:
    """The scenarios a reproduction ran (its config.json; the paper's two if it has none)."""
    config = Path(results) / "config.json"
    if not config.is_file():
        return ("single", "double")
    return tuple(json.loads(config.read_text()).get("scenarios", ("single", "double")))


def analyse(
    results: Path, which: str = "final", against: Path | None = None
) -> tuple[str, dict[str, str]]:
    """The markdown table (MPC - SM per scenario; with `against`, each agent minus itself in
    `against`) and the file it makes ({name: text})."""
    for folder in (results, against):
        if folder is not None:
            require_folder(folder, "a `rlmpc-sumo reproduce` output folder", ("evals/",))
    scenarios = _scenarios(results)
    if against is None:
        rows = [r for s in scenarios if (r := compare(results, s, which))]
        name = "compare_agents.md"
    else:
        pairs = [(a, s) for s in scenarios for a in ("sm", "mpc")]
        rows = [r for a, s in pairs if (r := compare_against(results, against, a, s, which))]
        name = f"compare_against_{Path(against).resolve().name}.md"
    if not rows:
        raise ConfigError(f"{results}: nothing to compare (no agent evaluated in both)")
    text = markdown_table(rows)
    return text, {name: text}
