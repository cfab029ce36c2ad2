"""The committed protocol-v3 and own-network tables regenerate byte for byte from the committed
CSVs (and the final checkpoints' episode counts): the summaries read what the runs wrote."""

import io
import json
from pathlib import Path

import pytest

from rlmpc_sumo.config import from_dict
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.experiment.summaries import (
    convergence,
    dcross,
    safety_note,
    table,
    table1_markdown,
    table_markdown,
)

RESULTS = Path(__file__).resolve().parents[2] / "results" / "protocol_v3"


@pytest.fixture(scope="module")
def tables():
    cfg = from_dict(ReproduceConfig, json.loads((RESULTS / "config.json").read_text()))
    return cfg, table(cfg, RESULTS), convergence(cfg, RESULTS)


def _csv(frame, **kwargs) -> str:
    text = io.StringIO()
    frame.to_csv(text, index=False, **kwargs)
    return text.getvalue()


def test_table_csv_and_md_regenerate_identically(tables):
    _, tab, _ = tables
    assert _csv(tab, float_format="%.4f") == (RESULTS / "table.csv").read_text()
    assert table_markdown(tab) == (RESULTS / "table.md").read_text()
    assert len(tab) == 4 * 2 + 4 * 6  # 4 cells x (final, best) + 4 cells x 6 fixed actions


def test_table1_convergence_and_dcross_regenerate_identically(tables):
    cfg, tab, conv = tables
    assert table1_markdown(tab, conv) == (RESULTS / "table1.md").read_text()
    assert _csv(conv) == (RESULTS / "convergence.csv").read_text()
    assert _csv(dcross(cfg, RESULTS), float_format="%.4f") == (RESULTS / "dcross.csv").read_text()


def test_the_own_network_tables_regenerate_identically():
    """results/own_tjunction (a scenario given as a spec path): table.csv and table.md."""
    own = RESULTS.parent / "own_tjunction"
    cfg = from_dict(ReproduceConfig, json.loads((own / "config.json").read_text()))
    tab = table(cfg, own)
    assert _csv(tab, float_format="%.4f") == (own / "table.csv").read_text()
    assert table_markdown(tab) + safety_note(cfg) == (own / "table.md").read_text()
    assert "infeasible mask" in safety_note(cfg)  # the MPC agent's default scoring layer
    assert len(tab) == 2 * 2 + 2 * 6  # 2 agents x (final, best) + 2 x 6 fixed actions
