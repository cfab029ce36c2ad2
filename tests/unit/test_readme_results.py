"""The README's results table and its sentence on what learning adds are the committed tables'
numbers (results/protocol_v4, and protocol v3's agents in its world): every cell copied, none
typed in, and every rule behind the same safety layer as the agent it is set against."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
V4 = ROOT / "results" / "protocol_v4"
V3_HERE = ROOT / "results" / "protocol_v3_in_v4" / "transfer.md"
# README row -> (file, its label there); table1.md and transfer.md rows are (agent, scenario),
# rules.md's are per scenario section, table.md's (controller, scenario, checkpoint)
ROWS = {
    "SM agent": ("table1", "SM"),
    "MPC agent + same layer": ("table1", "MPC"),
    "protocol v3's MPC agent + same layer, here": ("transfer", "MPC"),
    "no DQN: take way unless masked + same layer": ("rules", "take way unless masked"),
    "no DQN: random allowed action + same layer": ("rules", "random allowed action"),
    "always give way (MPC ego)": ("table", "always give_way"),
    "always take way (MPC ego)": ("table", "always take_way"),
}
SECONDS = r"\d+\.\d{2} s"


def _markdown(text: str) -> list[list[str]]:
    """The rows of the markdown tables in `text` (header and separator rows left out)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()]
    rows = [r for r in rows if len(r) > 1 and not set(r[0]) <= {"-"}]
    return [r for r in rows if r[0] not in ("agent", "controller", "policy")]


def _results_section() -> str:
    text = (ROOT / "README.md").read_text()
    return text.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]


def _rules() -> dict[tuple[str, str], list[str]]:
    """rules.md's rows by (policy, scenario)."""
    sections = (V4 / "rules.md").read_text().split("\n## ")[1:]
    return {
        (row[0], section.split("\n", 1)[0].strip()): row
        for section in sections
        for row in _markdown(section)
    }


def _expected(label: str, scenario: str) -> tuple[str, str]:
    """(success [95% CI], paper) of a README row in its committed file."""
    kind, name = ROWS[label]
    if kind == "table1":
        row = {(r[0], r[1]): r for r in _markdown((V4 / "table1.md").read_text())}[(name, scenario)]
        return row[2], row[3]
    if kind == "transfer":
        row = {(r[0], r[1]): r for r in _markdown(V3_HERE.read_text())}[(name, scenario)]
        return row[3], "-"
    if kind == "rules":
        return _rules()[(name, scenario)][2], "-"
    table = {(r[0], r[1], r[2]): r for r in _markdown((V4 / "table.md").read_text())}
    return table[("mpc", scenario, name)][3], "-"


def test_the_readme_results_table_is_the_committed_tables():
    readme = _markdown(_results_section())
    assert [r[0] for r in readme] == list(ROWS)  # no row unaccounted for
    for label, *cells in readme:  # single crossing, paper, double crossing, paper
        for scenario, cell, paper in (("single", *cells[:2]), ("double", *cells[2:])):
            assert (cell.replace("**", ""), paper) == _expected(label, scenario), (label, scenario)


def test_what_learning_adds_is_the_paired_times_to_cross():
    """The sentence under the table: the agents' median time to cross against a random allowed
    action and always give way (rules.md), single then double, and the change against
    protocol v3's agents (compare_against_protocol_v3_in_v4.md)."""
    sentence = [p for p in _results_section().split("\n\n") if "learned decision adds" in p]
    assert len(sentence) == 1
    text = " ".join(sentence[0].split())
    rules = _rules()
    times = []
    for policy in ("random allowed action", "always give_way"):
        pairs = [rules[(policy, s)][7].split(" vs ") for s in ("single", "double")]
        times.append([pairs[0][0], pairs[1][0], pairs[0][1], pairs[1][1]])
    assert times[0][:2] == times[1][:2]  # the agents' median: the same pairs in both
    assert re.findall(SECONDS, text) == [*times[0], *times[1][2:]]
    compare = _markdown((V4 / "compare_against_protocol_v3_in_v4.md").read_text())
    change = {(r[0], r[1]): r[8].split(" ")[0] for r in compare}
    assert f"{change[('MPC', 'single')]} % / {change[('MPC', 'double')]} %" in text
