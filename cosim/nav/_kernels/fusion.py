"""The fusion kernels of ``cosim.nav.fusion``: sums over the K IMUs in IMU order.

``average`` is the paper's mean of the K outputs rotated to the body frame (``average_pair``
both sensor types in one call), ``gain_sum`` the weighted least-squares ``Σ_k G_k m_k``; both
loop over runs and IMUs in a fixed order (no einsum, whose summation order depends on the
batch), so run i is the same whatever the batch.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def average(m, include, C_sb):  # noqa: ANN001, ANN202
    """Mean over the included IMUs of ``C_bs m`` (rows: mᵀ C_sb): m (R, K, T, 3), include (R, K),
    C_sb (K, 3, 3). Returns the (R, T, 3) mean and False if a run has no IMU included.

    Identical identity mountings (the paper) skip the rotation: Σ_k (1/n) m_k, in IMU order.
    """
    out = np.empty((m.shape[0], m.shape[2], 3))
    return out, average_into(m, include, C_sb, out)


@numba.njit(cache=True)
def average_into(m, include, C_sb, out):  # noqa: ANN001, ANN202
    """:func:`average` into ``out (R, T, 3)``; returns False if a run has no IMU included."""
    n_runs, K, T = m.shape[0], m.shape[1], m.shape[2]
    plain = True
    for k in range(K):
        for i in range(3):
            for j in range(3):
                plain &= C_sb[k, i, j] == (1.0 if i == j else 0.0)
    w = np.empty(K)
    for r in range(n_runs):
        n = 0
        for k in range(K):
            n += include[r, k]
        if n == 0:
            return False
        for k in range(K):
            w[k] = include[r, k] / n
        for t in range(T):
            for i in range(3):
                acc = 0.0
                for k in range(K):
                    x = (
                        m[r, k, t, i]
                        if plain
                        else (
                            C_sb[k, 0, i] * m[r, k, t, 0]
                            + C_sb[k, 1, i] * m[r, k, t, 1]
                            + C_sb[k, 2, i] * m[r, k, t, 2]
                        )
                    )
                    acc = x * w[k] if k == 0 else acc + x * w[k]
                out[r, t, i] = acc
    return True


@numba.njit(cache=True)
def average_pair(m_gyro, m_accel, include, C_sb, gyro_out, accel_out):  # noqa: ANN001, ANN202
    """:func:`average_into` of both sensor types in one call (the outputs passed in: numba boxes
    each array it returns, about 0.8 µs a call); False if a run has no IMU included."""
    return average_into(m_gyro, include, C_sb, gyro_out) and average_into(
        m_accel, include, C_sb, accel_out
    )


@numba.njit(cache=True)
def gain_sum(m, G):  # noqa: ANN001, ANN202
    """``Σ_k G_k m_k``: m (R, K, T, 3), G (R, K, 3, 3) -> (R, T, 3), in IMU order."""
    n_runs, K, T = m.shape[0], m.shape[1], m.shape[2]
    out = np.zeros((n_runs, T, 3))
    for r in range(n_runs):
        for k in range(K):
            for t in range(T):
                for i in range(3):
                    out[r, t, i] += (
                        G[r, k, i, 0] * m[r, k, t, 0]
                        + G[r, k, i, 1] * m[r, k, t, 1]
                        + G[r, k, i, 2] * m[r, k, t, 2]
                    )
    return out
