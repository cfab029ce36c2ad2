"""The README's results table and its sentence on what learning adds are the committed tables'
numbers (results/protocol_v3): every cell copied, none typed in, and the rules without a DQN
with the same least-violation fallback as the agent they are set against (issue 50)."""

import re
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results" / "protocol_v3"
FALLBACK = " + least-violation fallback"
# README row -> its row in table1_full.md (`rlmpc-sumo analyze table1`), or in table.md
TABLE1_ROWS = {
    "SM agent": "SM",
    "MPC agent": "MPC",
    "MPC agent + infeasible mask" + FALLBACK: "MPC + infeasible mask (evaluation only)" + FALLBACK,
    "no DQN: take way unless masked, then give way" + FALLBACK: "no DQN: take way unless masked, "
    "then give way" + FALLBACK,
    "no DQN: random among the allowed actions" + FALLBACK: "no DQN: random among the allowed "
    "actions" + FALLBACK,
}
FIXED_ROWS = {"always take way (MPC ego)": ("mpc", "always take_way")}
SIGNED_CI = r"[+-]\d\.\d{3} \[[+-]\d\.\d{3}, [+-]\d\.\d{3}\]"


def _markdown(text: str) -> list[list[str]]:
    """The rows of the markdown tables in `text` (header and separator rows left out)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()]
    rows = [r for r in rows if len(r) > 1 and not set(r[0]) <= {"-"}]
    return [r for r in rows if r[0] not in ("agent", "controller")]


def _results_section() -> str:
    text = (ROOT / "README.md").read_text()
    return text.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]


def test_the_readme_results_table_is_the_committed_tables():
    table1 = {(r[0], r[1]): r for r in _markdown((RESULTS / "table1_full.md").read_text())}
    fixed = {(r[0], r[1], r[2]): r for r in _markdown((RESULTS / "table.md").read_text())}
    readme = _markdown(_results_section())
    assert [r[0] for r in readme] == [*TABLE1_ROWS, *FIXED_ROWS]  # no row unaccounted for
    for label, *cells in readme:  # single crossing, paper, double crossing, paper
        for scenario, cell, paper in (("single", *cells[:2]), ("double", *cells[2:])):
            if label in TABLE1_ROWS:
                row = table1[(TABLE1_ROWS[label], scenario)]
                expected = (row[2], row[3])  # success [95% CI], paper
            else:
                controller, checkpoint = FIXED_ROWS[label]
                row = fixed[(controller, scenario, checkpoint)]
                expected = (row[3], row[4])
            assert (cell.replace("**", ""), paper) == expected, (label, scenario)


def test_the_rules_without_a_dqn_have_the_agents_fallback():
    """Before: the agent with the fallback against the rule without it (0.977 / 0.967, the rule
    with it 0.977 / 0.943), and the strongest rule (random among the allowed actions with the
    fallback, 0.993 on the single crossing) left out."""
    labels = [r[0] for r in _markdown(_results_section())]
    agent = [x for x in labels if x.startswith("MPC agent + infeasible mask")]
    rules = [x for x in labels if x.startswith("no DQN")]
    assert agent and all(x.endswith(FALLBACK) for x in agent)
    assert len(rules) == 2 and all(x.endswith(FALLBACK) for x in rules)
    assert any("random among the allowed actions" in x for x in rules)


def test_what_learning_adds_is_the_paired_differences_of_the_mask_study():
    """The sentence under the table: the agent minus random among the allowed actions and
    minus the rule, single then double crossing, as the mask study paired them."""
    study = pd.read_csv(RESULTS / "infeasible_mask_least_violation" / "table_final.csv")
    agent = study[study["agent"] == "MPC + infeasible mask"].set_index("scenario")
    expected = []
    for scenario in ("single", "double"):
        for col in ("success_minus_random", "success_minus_rule"):
            r = agent.loc[scenario]
            expected.append(f"{r[col]:+.3f} [{r[col + '_lo']:+.3f}, {r[col + '_hi']:+.3f}]")
    sentence = [p for p in _results_section().split("\n\n") if "learned decision adds" in p]
    assert len(sentence) == 1
    assert re.findall(SIGNED_CI, sentence[0]) == expected
