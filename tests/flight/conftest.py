"""Shared flights of the flight tests: each approach is flown once per session (1.5–2.5 s)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim import approach
from cosim.flight import fly
from cosim.scenario import default_scenario, load_scenario

_FLOWN: dict[tuple[str, str, int], object] = {}


def _flown(name: str = "edve-rwy26", turbulence: str = "none", seed: int = 0):
    """The truth of a shipped scenario in the given turbulence, flown once per session."""
    key = (name, turbulence, seed)
    if key not in _FLOWN:
        sc = load_scenario(name).with_updates(
            {"environment": {"turbulence": turbulence, "turbulence_seed": seed}}
        )
        with np.errstate(all="raise"):
            _FLOWN[key] = fly(sc)
    return _FLOWN[key]


@pytest.fixture(scope="session")
def flown():
    """``flown(name="edve-rwy26", turbulence="none", seed=0) -> Truth``, cached per session."""
    return _flown


@pytest.fixture(scope="session")
def scenario():
    """The default scenario (EDVE RWY 26, 737, 300 s, calm air)."""
    return default_scenario()


@pytest.fixture(scope="session")
def fas(scenario):
    return approach.Fas.from_config(scenario.approach)


@pytest.fixture(scope="session")
def calm_truth():
    return _flown()


@pytest.fixture(scope="session")
def turbulent_truth():
    """The default approach in MIL-F-8785C moderate turbulence (W20 = 30 kt), seed 0."""
    return _flown(turbulence="moderate", seed=0)
