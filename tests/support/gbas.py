"""GBAS test helpers."""

import numpy as np


def epoch_times(emulator, duration_s):
    """The emulator's GBAS epochs ``k / rate`` from 0 to ``duration_s`` inclusive, s."""
    rate = emulator.rate_hz
    return np.arange(int(np.floor(duration_s * rate + 1e-9)) + 1) / rate
