"""The digest of `analyze learned` (analysis/learned.py): pure tables over its decisions and
outcomes frames, and learned.md.

(a) `action_mix`: each policy's share of each action. (b) `departures`: where take way is
allowed, how often each policy chooses something else, by the time-to-crossing gap to the
nearest car and by the distance to the next conflict zone. (c) `paired_outcomes` /
`outcome_crosstab`: the agent and the random rule on the same episodes (each seed's agent paired
with the one random episode), the episodes one wins and the other loses, and the paired
difference in success (and collision) rate with a 95 % bootstrap interval over the episodes and
the agent's seeds (experiment/statistics.py `paired_difference`). (d) `paired_time`: the median
over the pairs both finished of the agent's time to cross minus the random rule's.
"""

import numpy as np
import pandas as pd

from rlmpc_sumo.env.intersection_env import ACTION_NAMES
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.statistics import paired_difference

AGENT, RANDOM = "agent", "random"
OUTCOMES = ("success", "collision", "timeout")
BOOTSTRAP = 2000  # resamples per interval
GAP_BINS_S = (-np.inf, -4.0, -2.0, 0.0, 2.0, 4.0, np.inf)  # [s] car minus ego time to cross
ZONE_BINS_M = (-np.inf, 0.0, 10.0, 25.0, 50.0, np.inf)  # [m] ego front to the next zone
NO_CAR = "no car ahead"
AGENT_SHARES = ("not_take_way", "give_way", "follow", "follow_nearest")  # learned.md's (b)
SAME_TIME_S = 1e-6  # [s] two times to cross this close are the same simulation step


def before_crossing(decisions: pd.DataFrame) -> pd.DataFrame:
    """The decisions before the ego has left its last conflict zone (after it, nothing is
    left to yield to: the ego drives to its route's end whatever it chooses)."""
    return decisions[decisions["ego_to_zone_m"].notna()]


def action_mix(decisions: pd.DataFrame) -> pd.DataFrame:
    """Per scenario and policy: decisions, then the share of each action (columns ACTION_NAMES)."""
    counts = pd.crosstab([decisions["scenario"], decisions["policy"]], decisions["action"])
    counts = counts.reindex(columns=list(ACTION_NAMES), fill_value=0)
    shares = counts.div(counts.sum(axis=1), axis=0)
    shares.insert(0, "decisions", counts.sum(axis=1))
    return shares.reset_index()


def _bin(values: pd.Series, edges, unit: str) -> pd.Series:
    """Interval labels ("[-2, 0) s"); nan values (a gap without a car): NO_CAR."""
    labels = [_label(lo, hi, unit) for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    binned = pd.cut(values, list(edges), right=False, labels=labels)
    return binned.cat.add_categories([NO_CAR]).fillna(NO_CAR)


def _label(lo: float, hi: float, unit: str) -> str:
    if np.isinf(lo):
        return f"< {hi:g} {unit}"
    if np.isinf(hi):
        return f">= {lo:g} {unit}"
    return f"[{lo:g}, {hi:g}) {unit}"


def departures(decisions: pd.DataFrame, feature: str, edges, unit: str) -> pd.DataFrame:
    """Decisions with take way and another action allowed (a choice), binned by `feature`: per
    scenario, bin and policy, their number and the share that chose give way, a follow action,
    following the nearest car (`decision_features`), anything but take way."""
    allowed = decisions["allowed"]
    d = decisions[allowed.str.contains("T", regex=False) & allowed.str.len().gt(1)].copy()
    d["bin"] = _bin(d[feature], edges, unit)
    d["not_take_way"] = d["action"].ne("take_way")
    d["give_way"] = d["action"].eq("give_way")
    d["follow"] = d["action"].str.startswith("follow")
    nearest = "follow_" + d["car_slot"].fillna(0).astype(int).astype(str)  # 0: no car ahead
    d["follow_nearest"] = d["action"].eq(nearest)
    grouped = d.groupby(["scenario", "bin", "policy"], observed=True, sort=True)
    table = grouped.agg(
        decisions=("action", "size"),
        not_take_way=("not_take_way", "mean"),
        give_way=("give_way", "mean"),
        follow=("follow", "mean"),
        follow_nearest=("follow_nearest", "mean"),
    )
    return table.reset_index()


def _pairs(
    outcomes: pd.DataFrame, scenario: str, column: str = "outcome"
) -> tuple[pd.DataFrame, pd.Series]:
    """(episodes x the agent's seeds) `column` and the random rule's per episode, one scenario;
    the agent's seeds and the rule must have run the same episodes."""
    o = outcomes[outcomes["scenario"] == scenario]
    rows = o[o["policy"] == AGENT]
    agent = rows.pivot(index="episode", columns="seed", values=column)  # raises on duplicates
    rule = o[o["policy"] == RANDOM].set_index("episode")[column].sort_index()
    complete = rows.groupby("seed")["episode"].nunique().eq(len(agent)).all()
    if not complete or not agent.index.equals(rule.index):
        raise ConfigError(f"{scenario}: the agent's seeds and the random rule ran other episodes")
    return agent, rule


def paired_outcomes(outcomes: pd.DataFrame) -> pd.DataFrame:
    """Per scenario: the (episode, seed) pairs, those only the agent or only the rule
    succeeded in, both or neither, the success and collision rates and the agent minus the rule
    with 95 % bootstrap intervals (episodes resampled once for both, then the agent's seeds)."""
    rows = []
    for scenario in outcomes["scenario"].drop_duplicates():
        agent, rule = _pairs(outcomes, scenario)
        a = agent.eq("success").to_numpy()
        b = rule.eq("success").to_numpy()[:, None]
        row = {"scenario": scenario, "seeds": agent.shape[1], "episodes": agent.shape[0]}
        row |= {"pairs": a.size, "agent_only": int((a & ~b).sum()),
                "random_only": int((~a & b).sum()), "both": int((a & b).sum()),
                "neither": int((~a & ~b).sum())}  # fmt: skip
        for outcome in ("success", "collision"):
            x = agent.eq(outcome).to_numpy(float)
            y = rule.eq(outcome).to_numpy(float)[:, None]
            d, lo, hi = paired_difference(x, y, BOOTSTRAP, np.random.default_rng(0))
            row |= {f"agent_{outcome}": x.mean(), f"random_{outcome}": y.mean(),
                    f"{outcome}_diff": d, f"{outcome}_diff_lo": lo,
                    f"{outcome}_diff_hi": hi}  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows)


def outcome_crosstab(outcomes: pd.DataFrame, scenario: str) -> pd.DataFrame:
    """(agent outcome x random outcome) counts of one scenario's (episode, seed) pairs."""
    agent, rule = _pairs(outcomes, scenario)
    both = pd.DataFrame(
        {"agent": agent.to_numpy().ravel(), "random": np.repeat(rule.to_numpy(), agent.shape[1])}
    )
    table = pd.crosstab(both["agent"], both["random"])
    return table.reindex(index=list(OUTCOMES), columns=list(OUTCOMES), fill_value=0)


def discordant(outcomes: pd.DataFrame, scenario: str, agent_won: bool) -> str:
    """The test episodes only the agent (`agent_won`) or only the rule succeeded in, each with
    the agent's seeds concerned: "12 (s1, s3), 40 (s2)"; "none"."""
    agent, rule = _pairs(outcomes, scenario)
    a, b = agent.eq("success"), rule.eq("success")
    won = a.apply(lambda col: col & ~b) if agent_won else a.apply(lambda col: ~col & b)
    items = [
        f"{k} ({', '.join(f's{seed:g}' for seed in won.columns[won.loc[k]])})"
        for k in won.index[won.any(axis=1)]
    ]
    return ", ".join(items) or "none"


def paired_statistic(
    a: np.ndarray, b: np.ndarray, n: int, rng: np.random.Generator, statistic=np.median
) -> tuple:
    """`statistic` (median, mean) of a - b over the entries where both are finite, with a 95 %
    interval. `a` (episodes x seeds), `b` (episodes x 1): each draw resamples the episodes once
    for both, then a's seeds (as `paired_difference`)."""

    def of(x: np.ndarray) -> float:
        x = x[np.isfinite(x)]
        return float(statistic(x)) if x.size else np.nan

    d = a - b
    draws = np.empty(n)
    for i in range(n):
        rows = rng.integers(a.shape[0], size=a.shape[0])
        draws[i] = of(d[rows][:, rng.integers(a.shape[1], size=a.shape[1])])
    return of(d), *np.nanpercentile(draws, [2.5, 97.5]).tolist()


def paired_time(outcomes: pd.DataFrame) -> pd.DataFrame:
    """Per scenario: over the pairs both succeeded in, the median time to cross of each, the
    pairs the agent crossed earlier, later and at the same step, and the median and the mean of
    the agent's minus the rule's with 95 % bootstrap intervals [s]."""
    timed = outcomes.assign(  # a failed episode has no time to pair
        time_to_cross_s=outcomes["time_to_cross_s"].where(outcomes["outcome"].eq("success"))
    )
    rows = []
    for scenario in outcomes["scenario"].drop_duplicates():
        agent, rule = _pairs(timed, scenario, "time_to_cross_s")
        a = agent.to_numpy(float)
        b = np.broadcast_to(rule.to_numpy(float)[:, None], a.shape)
        both = np.isfinite(a) & np.isfinite(b)
        d = (a - b)[both]
        row = {"scenario": scenario, "pairs_both_success": int(both.sum()),
               "agent_median_s": float(np.median(a[both])) if both.any() else np.nan,
               "random_median_s": float(np.median(b[both])) if both.any() else np.nan,
               "agent_earlier": int((d < -SAME_TIME_S).sum()),
               "agent_later": int((d > SAME_TIME_S).sum()),
               "same_time": int((np.abs(d) <= SAME_TIME_S).sum())}  # fmt: skip
        for name, statistic in (("median", np.median), ("mean", np.mean)):
            rng = np.random.default_rng(0)
            v, lo, hi = paired_statistic(a, b[:, :1], BOOTSTRAP, rng, statistic)
            row |= {f"{name}_diff_s": v, f"{name}_diff_lo_s": lo, f"{name}_diff_hi_s": hi}
        rows.append(row)
    return pd.DataFrame(rows)


def _pct(v: float) -> str:
    return f"{100 * v:.1f}"


def _interval(r, name: str) -> str:
    return f"{100 * r[name]:+.1f} [{100 * r[name + '_lo']:+.1f}, {100 * r[name + '_hi']:+.1f}]"


def _mix_lines(mix: pd.DataFrame) -> list[str]:
    lines = ["| policy | decisions | " + " | ".join(ACTION_NAMES) + " |"]
    lines.append("|---" * (len(ACTION_NAMES) + 2) + "|")
    for _, r in mix.iterrows():
        shares = " | ".join(_pct(r[a]) for a in ACTION_NAMES)
        lines.append(f"| {r['policy']} | {r['decisions']} | {shares} |")
    return lines


def _departure_lines(table: pd.DataFrame, what: str) -> list[str]:
    lines = [f"| {what} | agent decisions | agent: not take way % | agent: give way % | "
             "agent: follow % | agent: follow the nearest car % | random decisions | "
             "random: not take way % |", "|---" * 8 + "|"]  # fmt: skip
    for b, group in table.groupby("bin", observed=True, sort=True):
        by = group.set_index("policy")
        cells = []
        for policy, shares in ((AGENT, AGENT_SHARES), (RANDOM, ("not_take_way",))):
            if policy not in by.index:
                cells += ["-"] * (1 + len(shares))
                continue
            r = by.loc[policy]
            cells += [str(r["decisions"])] + [_pct(r[c]) for c in shares]
        lines.append(f"| {b} | " + " | ".join(cells) + " |")
    return lines


def _crosstab_lines(table: pd.DataFrame) -> list[str]:
    lines = ["| agent \\ random | " + " | ".join(table.columns) + " |", "|---" * 4 + "|"]
    for outcome, r in table.iterrows():
        lines.append(f"| {outcome} | " + " | ".join(str(v) for v in r) + " |")
    return lines


def _time_line(t) -> str:
    return (
        f"(d) Time to cross over the {t['pairs_both_success']} pairs both succeeded in: median "
        f"{t['agent_median_s']:.2f} s (agent) vs {t['random_median_s']:.2f} s (random); the agent "
        f"crossed earlier in {t['agent_earlier']}, later in {t['agent_later']}, at the same "
        f"step in {t['same_time']}. Agent minus random: median {_seconds(t, 'median')}, mean "
        f"{_seconds(t, 'mean')}."
    )


def _seconds(t, name: str) -> str:
    v, lo, hi = (t[f"{name}_diff{k}_s"] for k in ("", "_lo", "_hi"))
    return f"{v:+.2f} s [{lo:+.2f}, {hi:+.2f}]"


def summary_line(p, t) -> str:
    """One sentence per scenario: what learning adds over a random allowed action."""
    return (
        f"{p['scenario']}: success {_pct(p['agent_success'])} % (agent) vs "
        f"{_pct(p['random_success'])} % (random), paired difference "
        f"{_interval(p, 'success_diff')} pp; collisions {_interval(p, 'collision_diff')} pp; "
        f"time to cross (both succeeded) {_seconds(t, 'mean')} mean, the agent earlier in "
        f"{t['agent_earlier']} and later in {t['agent_later']} of {t['pairs_both_success']} "
        "pairs."
    )


def markdown(decisions: pd.DataFrame, outcomes: pd.DataFrame, episodes: int, seed: int) -> str:
    """learned.md: a summary per scenario, then (a) to (d) for each."""
    before = before_crossing(decisions)
    mix = action_mix(before)
    gap = departures(before, "ttc_gap_s", GAP_BINS_S, "s")
    zone = departures(before, "ego_to_zone_m", ZONE_BINS_M, "m")
    paired = paired_outcomes(outcomes).set_index("scenario", drop=False)
    timed = paired_time(outcomes).set_index("scenario", drop=False)
    scenarios = list(outcomes["scenario"].drop_duplicates())
    lines = [
        "# What the DQN learned: the agent against a random allowed action", "",
        f"The final MPC checkpoints (greedy) and a random allowed action, both behind the default "
        f"safety layer (the infeasible mask, least-violation fallback), on the same {episodes} "
        f"test episodes per seed (seed set {seed}); the random rule's episodes are paired with "
        "each seed's agent. Intervals: 95 % bootstrap over the episodes and the agent's seeds. "
        "(a) and (b) count the decisions before the ego has left its last conflict zone "
        f"({len(before)} of {len(decisions)}; after it the choice changes nothing). "
        "Made by `rlmpc-sumo analyze learned` (run.json: the command and revision).", "",
        "## Summary", "",
    ]  # fmt: skip
    lines += [f"- {summary_line(paired.loc[s], timed.loc[s])}" for s in scenarios]
    for s in scenarios:
        p = paired.loc[s]
        lines += ["", f"## {s} ({p['seeds']} seeds x {p['episodes']} episodes)", ""]
        lines += ["(a) Action mix, % of decisions:", ""]
        lines += _mix_lines(mix[mix["scenario"] == s])
        lines += ["", "(b) Decisions where take way and another action were allowed: how often "
                  "each policy chose "
                  "something else, by the time-to-crossing gap to the nearest car (car minus "
                  "ego at current speeds; > 0: the ego would reach the crossing point first):",
                  ""]  # fmt: skip
        lines += _departure_lines(gap[gap["scenario"] == s], "gap")
        lines += ["", "... and by the ego front's distance to the next conflict zone (< 0: in "
                  "it):", ""]  # fmt: skip
        lines += _departure_lines(zone[zone["scenario"] == s], "distance")
        lines += ["", f"(c) Outcomes on the same episodes ({p['pairs']} episode-seed pairs): the "
                  f"agent alone succeeded in {p['agent_only']}, the random rule alone in "
                  f"{p['random_only']}, both in {p['both']}, neither in {p['neither']}. Success "
                  f"{_pct(p['agent_success'])} % vs {_pct(p['random_success'])} %, agent minus "
                  f"random {_interval(p, 'success_diff')} pp; collisions "
                  f"{_pct(p['agent_collision'])} % vs {_pct(p['random_collision'])} %, "
                  f"{_interval(p, 'collision_diff')} pp. Pairs by outcome:", ""]  # fmt: skip
        lines += _crosstab_lines(outcome_crosstab(outcomes, s))
        won, lost = discordant(outcomes, s, True), discordant(outcomes, s, False)
        lines += ["", f"Episodes (seeds) the agent alone succeeded in: {won}; the random rule "
                  f"alone: {lost}."]  # fmt: skip
        lines += ["", _time_line(timed.loc[s])]
    return "\n".join(lines) + "\n"
