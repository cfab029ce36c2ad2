"""`analyze rules`'s table on hand-made episodes: the policies found, rates, and the agents'
paired differences with intervals."""

import json

import pandas as pd
import pytest

from rlmpc_sumo.analysis import rules
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig

N = 40


def _write(folder, outcomes, seed=7):
    folder.mkdir(parents=True)
    frame = pd.DataFrame({"episode": range(N), "seed": seed, "outcome": outcomes})
    frame.to_csv(folder / "episodes.csv", index=False)


@pytest.fixture
def results(tmp_path):
    cfg = ReproduceConfig(seeds=(1, 2), scenarios=("single",), eval_episodes=N)
    (tmp_path / "config.json").write_text(json.dumps(to_dict(cfg)))
    good = ["success"] * N
    _write(tmp_path / "evals/mpc_single_s1_final", good)
    _write(tmp_path / "evals/mpc_single_s2_final", good[:-2] + ["collision"] * 2)
    _write(tmp_path / "baselines/mpc_single_take_way", ["success"] * 20 + ["collision"] * 20)
    _write(tmp_path / "rules/mpc_single_take_way", good)
    _write(tmp_path / "rules/mpc_single_random", good[:-1] + ["timeout"])
    return tmp_path


def test_the_agents_are_paired_with_every_rule_and_fixed_action_on_disk(results):
    tab = rules.table(results, results).set_index("policy")
    assert list(tab.index) == [rules.AGENT, *rules.RULES, "always take_way"]
    assert tab.loc[rules.AGENT, "seeds"] == 2
    assert tab.loc[rules.AGENT, "success_rate"] == pytest.approx(78 / 80)
    fixed = tab.loc["always take_way"]
    assert fixed.agent_success_minus == pytest.approx(78 / 80 - 0.5)
    assert fixed.agent_success_lo > 0.3  # far from 0
    rule = tab.loc["take way unless masked"]
    assert rule.agent_success_minus == pytest.approx(-2 / 80)
    assert rule.agent_success_lo < 0 and rule.agent_success_hi <= 0
    text = rules.markdown(tab.reset_index())
    assert "| always take_way | 1 | 0.500 [" in text and "(clear of 0)" in text


def test_other_episodes_than_the_agents_are_refused(results):
    (results / "baselines/mpc_single_take_way/episodes.csv").unlink()
    (results / "baselines/mpc_single_take_way").rmdir()
    _write(results / "baselines/mpc_single_take_way", ["success"] * N, seed=2019)
    with pytest.raises(ConfigError, match="not the agents' test episodes"):
        rules.table(results, results)


def test_the_time_to_cross_is_compared_over_the_episodes_both_succeed_in(results):
    """The agents cross in 4 s, the rule in 5 s where it succeeds: -20 %; the episode the rule
    times out in does not count; records without times leave the columns empty."""
    for name, seconds in (("evals/mpc_single_s1_final", 4.0), ("evals/mpc_single_s2_final", 4.0),
                          ("rules/mpc_single_random", 5.0)):  # fmt: skip
        path = results / name / "episodes.csv"
        frame = pd.read_csv(path)
        frame["time_to_cross_s"] = seconds
        frame.loc[frame.index[: N // 2], "time_to_cross_s"] += 1.0 if "rules" in name else 0.0
        frame.to_csv(path, index=False)
    tab = rules.table(results, results).set_index("policy")
    rule = tab.loc["random allowed action"]
    assert rule["median time to cross"] == "4.00 s vs 6.00 s"  # 39 pairs: 20 at 6 s, 19 at 5 s
    assert rule["time change"].startswith("-33.3 % [")
    assert pd.isna(tab.loc["take way unless masked"].get("time change"))  # no times recorded
    text = rules.markdown(tab.reset_index())
    assert "| 4.00 s vs 6.00 s | -33.3 % [" in text
