"""Random streams, one per source and run (docs/conventions.md, randomness).

Every stochastic stage draws from its own `numpy.random.Generator`, spawned from the scenario seed
by a spawn key ``(run, source, index)``. Run ``i`` of a scenario is therefore the same whatever
the batch size, the process or the machine, and adding a sensor does not change another's noise.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Source(IntEnum):
    """What a random stream feeds; ``index`` tells instances apart (IMU k, satellite j)."""

    IMU = 1
    GBAS = 2
    NAV_INIT = 3
    FLIGHT = 4
    HEADING_AID = 5  # the heading aid's measurement errors


def generator(seed: int, run: int, source: Source, index: int = 0) -> np.random.Generator:
    """The generator of one source instance in one run.

    Parameters
    ----------
    seed : the scenario seed (non-negative int).
    run : the Monte-Carlo run index (0-based).
    source : the stage that draws.
    index : the instance within the stage (IMU index, ...).
    """
    seq = np.random.SeedSequence(int(seed), spawn_key=(int(run), int(source), int(index)))
    return np.random.Generator(np.random.PCG64(seq))
