"""A reproduction's final MPC agents against the rules and every fixed action, paired on its
test episodes.

The rules ("take way unless masked", a random allowed action; safety.RULES) run behind the
reproduction's own safety layer (`deployed`: its mask and fallback, its predictor) on its test
episodes (seed set `test_seed`, `eval_episodes` of them); the fixed actions are its
`baselines/` (reproduce runs them, without the mask). Per scenario: each policy's rates with
two-level bootstrap intervals (seeds, then episodes), and the final agents (seeds pooled)
minus each policy, paired on the same episodes (the episodes resampled once for both), and
the median time to cross over the episodes both succeed in (where the records have it).

    rlmpc-sumo analyze rules --results results/own_tjunction_sumo --out results/own_tjunction_sumo

Resumable: a rule batch with all its episodes is kept. Writes OUT/rules/ and rules.md / .csv.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.compare import time_change
from rlmpc_sumo.analysis.mask import reproduce_config
from rlmpc_sumo.analysis.safety import RULES, run_rule_batch
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import baseline_name, run_name
from rlmpc_sumo.experiment.statistics import bootstrap_rate, outcome_matrix, paired_difference
from rlmpc_sumo.train.evaluate import deployed

PAIR_ON = ["episode", "seed"]  # one episode: its index in the seed set (n_cars counts the
# cars of SUMO's flows too, which depend on how long the episode lasts)
OUTCOMES = ("success", "collision", "timeout")
FIXED = ("take_way", "give_way", "follow_1", "follow_2", "follow_3", "follow_4")
BOOTSTRAP = 2000  # resamples per interval
AGENT = "MPC agent (final)"


def _agent_folders(results: Path, scenario: str, seeds) -> list[Path]:
    folders = [results / "evals" / f"{run_name('mpc', scenario, s)}_final" for s in seeds]
    return [f for f in folders if (f / "episodes.csv").is_file()]


def rule_folder(out: Path, scenario: str, rule: str) -> Path:
    return out / "rules" / baseline_name("mpc", scenario, RULES[rule])


def run_rules(results: Path, out: Path, show_progress: bool = True) -> None:
    """Each rule behind the reproduction's safety layer on its test episodes (resumable)."""
    cfg = reproduce_config(results)
    for scenario in cfg.scenarios:
        env, _ = deployed(replace(cfg.train, env=replace(cfg.train.env, scenario=scenario,
                                                         controller="mpc")))  # fmt: skip
        for rule, action in RULES.items():
            dest = rule_folder(out, scenario, rule)
            run_rule_batch(env, action, cfg.eval_episodes, cfg.test_seed, dest, show_progress)


def policies(results: Path, out: Path, scenario: str, seeds) -> dict[str, list[Path]]:
    """{policy: its folders}: the agents, the rules, the fixed actions found on disk."""
    found = {AGENT: _agent_folders(results, scenario, seeds)}
    found |= {rule: [rule_folder(out, scenario, rule)] for rule in RULES}
    for action in FIXED:
        folder = results / "baselines" / baseline_name("mpc", scenario, action)
        if (folder / "episodes.csv").is_file():
            found[f"always {action}"] = [folder]
    return found


def success_times(folders) -> pd.DataFrame | None:
    """(episodes x folders) the time to cross of each successful episode (NaN otherwise),
    indexed by PAIR_ON; None where a record has no time_to_cross_s."""
    columns = []
    for folder in folders:
        frame = pd.read_csv(Path(folder) / "episodes.csv")
        if "time_to_cross_s" not in frame:
            return None
        frame = frame.set_index(PAIR_ON)
        columns.append(frame["time_to_cross_s"].where(frame["outcome"] == "success"))
    return pd.concat(columns, axis=1)


def _time_row(agent_times, folders) -> dict:
    """The agents' median time to cross against the policy's (compare.time_change)."""
    times = success_times(folders)
    if agent_times is None or times is None:
        return {}
    return time_change(agent_times, times.loc[agent_times.index], BOOTSTRAP)


def table(results: Path, out: Path) -> pd.DataFrame:
    """Per scenario and policy: rates with intervals and the agents' paired differences."""
    cfg = reproduce_config(results)
    rows = []
    for scenario in cfg.scenarios:
        found = policies(results, out, scenario, cfg.seeds)
        if not found[AGENT]:
            raise ConfigError(f"{results}/evals: no final MPC evaluation of {scenario!r}")
        agent = {o: outcome_matrix(found[AGENT], o, PAIR_ON) for o in OUTCOMES}
        agent_times = success_times(found[AGENT])
        for name, folders in found.items():
            row = {"scenario": scenario, "policy": name, "seeds": len(folders)}
            for outcome in OUTCOMES:
                m = outcome_matrix(folders, outcome, PAIR_ON)
                rate, lo, hi = bootstrap_rate(
                    [m[c].to_numpy() for c in m.columns], BOOTSTRAP, np.random.default_rng(0)
                )
                row |= {f"{outcome}_rate": rate, f"{outcome}_lo": lo, f"{outcome}_hi": hi}
                if name == AGENT or outcome == "timeout":
                    continue
                a = agent[outcome]
                if not a.index.equals(m.index):
                    raise ConfigError(f"{folders[0]}: not the agents' test episodes")
                diff = paired_difference(
                    a.to_numpy(), m.to_numpy(), BOOTSTRAP, np.random.default_rng(0)
                )
                row |= dict(zip((f"agent_{outcome}_minus", f"agent_{outcome}_lo",
                                 f"agent_{outcome}_hi"), diff, strict=True))  # fmt: skip
            if name != AGENT:
                row |= _time_row(agent_times, folders)
            rows.append(row)
    return pd.DataFrame(rows)


def _cell(r, name: str) -> str:
    return f"{r[f'{name}_rate']:.3f} [{r[f'{name}_lo']:.3f}, {r[f'{name}_hi']:.3f}]"


def _paired(r, name: str) -> str:
    if pd.isna(r.get(f"agent_{name}_minus")):
        return "-"
    lo, hi = r[f"agent_{name}_lo"], r[f"agent_{name}_hi"]
    clear = " (clear of 0)" if lo > 0 or hi < 0 else ""
    return f"{r[f'agent_{name}_minus']:+.3f} [{lo:+.3f}, {hi:+.3f}]{clear}"


def _text(r, name: str) -> str:
    value = r.get(name)
    return "-" if value is None or pd.isna(value) else str(value)


def markdown(tab: pd.DataFrame) -> str:
    lines = [
        "# The final MPC agents against the rules and the fixed actions",
        "",
        "The same test episodes; rates with two-level bootstrap 95 % intervals; 'agent minus': "
        "the final agents (seeds pooled) minus the policy, paired on the episodes. The rules "
        "run behind the reproduction's safety layer, the fixed actions without it. Time to "
        "cross: the agents' median against the policy's over the episodes both succeed in "
        "(each episode: the agents' mean over the seeds that succeed), with the change in %.",
        "",
    ]
    for scenario, group in tab.groupby("scenario", sort=False):
        lines += [f"## {scenario}", ""]
        lines.append(
            "| policy | seeds | success | collision | timeout | agent minus: success | "
            "agent minus: collision | time to cross: agent vs policy | time change |"
        )
        lines.append("|---" * 9 + "|")
        for _, r in group.iterrows():
            lines.append(
                f"| {r.policy} | {r.seeds} | {_cell(r, 'success')} | {_cell(r, 'collision')} "
                f"| {_cell(r, 'timeout')} | {_paired(r, 'success')} | {_paired(r, 'collision')} "
                f"| {_text(r, 'median time to cross')} | {_text(r, 'time change')} |"
            )
        lines.append("")
    return "\n".join(lines)


def study(results: Path, out: Path, show_progress: bool = True) -> tuple[str, dict[str, str]]:
    """Run the missing rule batches into `out`, then the tables ({name: text})."""
    run_rules(results, out, show_progress)
    tab = table(results, out)
    text = markdown(tab)
    return text, {"rules.md": text, "rules.csv": tab.to_csv(index=False, float_format="%.5f")}
