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
