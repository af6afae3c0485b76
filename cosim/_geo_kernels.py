"""The numba kernel behind :func:`cosim.geo.quat_to_dcm` for batches: the operations of
``geo._dcm_rows`` in the same order, element by element, so bit for bit what its numpy
expressions give (the tests check it) without their strided temporaries.

The records of a batch (every run at every output epoch) go through it after the loop and in
each chunk's flush: 750,000 quaternions took 72 ms as numpy expressions, 7.5 ms here.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True)
def quat_to_dcm_into(q, C):  # noqa: ANN001, ANN201
    """``C (N, 3, 3)`` of the unit quaternions ``q (N, 4)``, as ``geo._dcm_rows``."""
    for n in range(q.shape[0]):
        w, x, y, z = q[n, 0], q[n, 1], q[n, 2], q[n, 3]
        C[n, 0, 0] = w * w + x * x - y * y - z * z
        C[n, 0, 1] = 2 * (x * y - w * z)
        C[n, 0, 2] = 2 * (x * z + w * y)
        C[n, 1, 0] = 2 * (x * y + w * z)
        C[n, 1, 1] = w * w - x * x + y * y - z * z
        C[n, 1, 2] = 2 * (y * z - w * x)
        C[n, 2, 0] = 2 * (x * z - w * y)
        C[n, 2, 1] = 2 * (y * z + w * x)
        C[n, 2, 2] = w * w - x * x - y * y + z * z
