"""Shared flights of the flight tests: each approach is flown once per session (≈ 1.5 s each)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim import approach
from cosim.flight import fly
from cosim.scenario import default_scenario


@pytest.fixture(scope="session")
def scenario():
    """The default scenario (EDVE RWY 26, 737, 300 s, calm air)."""
    return default_scenario()


@pytest.fixture(scope="session")
def fas(scenario):
    return approach.Fas.from_config(scenario.approach)


@pytest.fixture(scope="session")
def calm_truth(scenario):
    with np.errstate(all="raise"):
        return fly(scenario)


@pytest.fixture(scope="session")
def turbulent_truth(scenario):
    """The default approach in MIL-F-8785C moderate turbulence (W20 = 30 kt), seed 0."""
    sc = scenario.with_updates({"environment": {"turbulence": "moderate"}})
    with np.errstate(all="raise"):
        return fly(sc)
