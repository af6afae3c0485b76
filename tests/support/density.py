"""Density-study test helpers: Monte-Carlo paths of the averaged bias of eq. (12)–(15) and the
diffusion coefficient fitted to them, to check cosim.study.density's exact moments."""

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def simulate_averaged_bias(
    rng: np.random.Generator,
    count: int,
    tau_s: float,
    sigma_d: float,
    dt_s: float,
    n_steps: int,
    n_paths: int,
    b0_means_mps2: ArrayLike | None = None,
    b0_sigma_mps2: float = 0.0,
) -> Array:
    """``(n_paths, n_steps + 1)`` paths of the average of ``count`` independent eq. (13) biases.

    Exact discretisation: ``b_k+1 = e^(−Δt/τ) b_k + η``, ``var η = σ_d² τ/2 (1 − e^(−2Δt/τ))``.
    ``b0_means_mps2`` (count,) are the initial biases' means (default 0).
    """
    means = (
        np.zeros(count) if b0_means_mps2 is None else np.asarray(b0_means_mps2, dtype=np.float64)
    )
    phi = np.exp(-dt_s / tau_s)
    s_eta = sigma_d * np.sqrt(0.5 * tau_s * (1.0 - phi**2))
    b = np.empty((n_paths, count, n_steps + 1))
    b[:, :, 0] = means + b0_sigma_mps2 * rng.standard_normal((n_paths, count))
    eta = s_eta * rng.standard_normal((n_paths, count, n_steps))
    for k in range(n_steps):
        b[:, :, k + 1] = phi * b[:, :, k] + eta[:, :, k]
    return b.mean(axis=1)  # eq. (12), (14)


def fit_diffusion_coefficient(b_mps2: Array, dt_s: float, tau_s: float) -> float:
    """The diffusion coefficient ½σ_d² (the paper's, eq. 7) fitted to paths ``(P, N)`` by the
    variance of the one-step residuals ``b_k+1 − e^(−Δt/τ) b_k``."""
    phi = np.exp(-dt_s / tau_s)
    resid = b_mps2[:, 1:] - phi * b_mps2[:, :-1]
    sigma_d2 = np.mean(resid**2) / (0.5 * tau_s * (1.0 - phi**2))
    return 0.5 * float(sigma_d2)
