"""Shared fixtures. libsumo holds one simulation per process: every fixture closes its session."""

import numpy as np
import pytest

from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.sim.cosim import CoSimulation


@pytest.fixture
def make_sim():
    """Factory for a CoSimulation on a committed scenario, closed after the test."""
    sims = []

    def factory(name: str = "single", **kwargs) -> CoSimulation:
        _, geometry = load_scenario(name)
        sim = CoSimulation(geometry, **kwargs)
        sims.append(sim)
        return sim

    yield factory
    for sim in sims:
        sim.close()


@pytest.fixture
def rng():
    return np.random.default_rng(0)
