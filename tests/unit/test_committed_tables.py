"""The committed protocol-v3 tables regenerate byte for byte from the committed CSVs (and the
final checkpoints' episode counts): the summaries read what the runs wrote, nothing else."""

import io
import json
from pathlib import Path

import pytest

from rlmpc_sumo.config import from_dict
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.experiment.summaries import (
    convergence,
    dcross,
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
