"""numba's PCG64 + ziggurat against numpy's, bit for bit."""

from __future__ import annotations

import numpy as np

from cosim.rng import Source, generator
from cosim.sensors.pcg import normals, pcg64_state


def test_kernel_stream_is_numpy_pcg64_bit_for_bit() -> None:
    # 2e6 draws pass through the ziggurat's wedge and tail branches many times
    for seed, run, k in [(0, 0, 0), (2010, 7, 2), (123456789, 999, 11)]:
        a, b = generator(seed, run, Source.IMU, k), generator(seed, run, Source.IMU, k)
        st = pcg64_state(a)
        assert np.array_equal(normals(st, 2_000_000), b.standard_normal(2_000_000))
        assert np.array_equal(normals(st, 5), b.standard_normal(5))  # the state carried on
