"""Unit-variance first-order Gauss–Markov sequences: the GBAS pseudorange errors of every run and
the reference receivers' errors behind the B-values (``cosim.sensors.gbas``).

The recursion runs in a numba kernel, one multiply and one add per element in numpy's order
(``φ·z_{k−1}`` then ``+ q·w``, ``q = sqrt(1 − φ²)``), so it is the readable recursion bit for
bit (the tests check it) at a fraction of the per-epoch numpy calls it replaced.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray


def unit_gauss_markov(w: ArrayLike, phi: ArrayLike, restart: ArrayLike) -> NDArray[np.float64]:
    """Unit-variance first-order Gauss–Markov sequences from white draws.

    ``z_0 = w_0``; ``z_k = φ_k·z_{k−1} + sqrt(1 − φ_k²)·w_k``, restarted at ``z_k = w_k`` where
    ``restart[k]`` (a satellite rising). Stationary N(0, 1) at every step.

    Parameters
    ----------
    w : ``(R, T, N)`` standard normal draws.
    phi : ``(T − 1,)`` ``e^(−Δt_k/τ)`` between epochs k−1 and k.
    restart : ``(T, N)`` bool.
    """
    w = np.ascontiguousarray(w, dtype=np.float64)
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    restart = np.ascontiguousarray(restart, dtype=np.bool_)
    if phi.shape != (max(w.shape[1] - 1, 0),) or restart.shape != w.shape[1:]:
        raise ValueError(
            f"unit_gauss_markov: w {w.shape}, phi {phi.shape}, restart {restart.shape}"
        )
    z = np.empty_like(w)
    _recursion(w, phi, restart, z)
    return z


@numba.njit(cache=True)
def _recursion(w, phi, restart, z):  # noqa: ANN001, ANN202
    """``z`` of :func:`unit_gauss_markov`, in place."""
    n_runs, T, N = w.shape
    for r in range(n_runs):
        for n in range(N):
            z[r, 0, n] = w[r, 0, n]
        for k in range(1, T):
            q = math.sqrt(1.0 - phi[k - 1] * phi[k - 1])
            for n in range(N):
                if restart[k, n]:
                    z[r, k, n] = w[r, k, n]
                else:
                    z[r, k, n] = z[r, k - 1, n] * phi[k - 1] + q * w[r, k, n]
