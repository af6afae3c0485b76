"""The run's telemetry hook forms the IMUs' mean rate as numpy's mean and nan_to_num would."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.runner import _nan_to_num


@pytest.mark.parametrize(
    "x", [math.nan, math.inf, -math.inf, 0.0, -0.0, 1.5, -2.25e-3, 1e308, 5e-324]
)
def test_nan_to_num_of_one_float_is_numpys(x) -> None:
    want = float(np.nan_to_num(np.float64(x)))
    got = _nan_to_num(x)
    assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want)


@pytest.mark.parametrize("k", [1, 2, 3, 4, 7])
def test_the_sum_over_k_is_numpys_mean_bit_for_bit(k) -> None:
    # the hook's (K, 3) rates summed down the IMU axis and divided by K: numpy's mean
    rng = np.random.default_rng(k)
    for _ in range(200):
        g = rng.normal(0.0, 1.0, (k, 3)) * 10.0 ** rng.integers(-6, 2, (k, 3))
        assert np.array_equal(g.sum(axis=0) / len(g), g.mean(axis=0))
