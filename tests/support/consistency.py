"""What a consistent navigator's CG statistics look like, by Monte Carlo of its own error model.

The navigator's CG error model (``cosim.nav.ekf.position_mse_cg``, docs/integrity.md, "The CG
estimate and its covariance"): the antenna error ``y ~ N(0, Σ_a)``, the heading error
``ψ ~ N(0, σ_ψ²)`` independent of it, the estimated lever arm ``l̂ = R_D(ψ) l`` (the true one
turned by the heading error, the runs sharing one true heading as they share one flight), the CG
estimate the antenna's minus the conditional mean ``l̄`` (``ekf.lever_arm_mean``), its covariance
``ekf.position_mse_cg``. Two statistics of such a filter are not those of a linear Gaussian one:

- **err/σ in fixed axes.** The covariance turns with each run's ``l̂``, so in fixed axes
  ``E[e_x² / P_xx]`` over the runs is not 1 (Jensen: a run whose heading error is large has its
  covariance turned away from its error). In the estimate's own track axes it is 1, the
  posterior's promise: conditional on the estimate, ``E[e_x² | l̂] = P_xx``, and the average
  over one true heading equals that over any, everything turning together.
- **The NEES** has mean 3 when the antenna's covariance is isotropic in the horizontal (then
  everything turns together), a little less otherwise, and the lever arm's error is not
  Gaussian: its variance is larger than χ²(3)'s 6, so the band of a mean over R runs is wider
  than χ²(3R)/R.

These are the values of a consistent filter in the experiment of one flight flown many times,
against which the errors are checked (``tests/acceptance/test_consistency_as_broadcast.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import gamma

from cosim.nav import ekf


@dataclass(frozen=True)
class CgModelStatistics:
    """Mean of ``e_x²/P_xx`` along and across the true track (fixed axes) and in the estimate's
    track axes, and the NEES's mean and variance, of one epoch's model."""

    z2_fixed_along: float
    z2_fixed_across: float
    z2_est_along: float
    z2_est_across: float
    nees_mean: float
    nees_var: float


def cg_model_statistics(
    sigma_psi_rad: float,
    cov_ant_ned_m2: np.ndarray,
    lever_h_m: float,
    track_rad: float,
    draws: int,
    rng: np.random.Generator,
) -> CgModelStatistics:
    """The model at one epoch: heading σ, the antenna covariance ``(3, 3)``, the horizontal lever
    arm's length and the true track angle (the lever arm lies along it)."""
    v = sigma_psi_rad**2
    u = np.array([np.cos(track_rad), np.sin(track_rad), 0.0])
    w = np.array([-u[1], u[0], 0.0])
    psi = rng.normal(0.0, sigma_psi_rad, draws)
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    u_hat, w_hat = c * u + s * w, c * w - s * u  # the estimate's track axes: u, w turned by ψ
    l_hat = lever_h_m * u_hat
    m_hat = lever_h_m * w_hat  # e_D × l̂
    P = np.zeros((draws, 9, 9))
    P[:, 8, 8] = v
    P[:, :3, 8] = P[:, 8, :3] = -v * m_hat  # δp = y − ψ m̂: the antenna error y independent of ψ
    P[:, :3, :3] = cov_ant_ned_m2 + v * m_hat[:, :, None] * m_hat[:, None, :]
    y = rng.multivariate_normal(np.zeros(3), cov_ant_ned_m2, draws)
    e = y - (ekf.lever_arm_mean(l_hat, P[:, 8, 8]) - lever_h_m * u)  # e = y − (l̄ − l)
    mse = ekf.position_mse_cg(P, l_hat, l_hat)
    nees = np.einsum("ri,ri->r", e, np.linalg.solve(mse, e[..., None])[..., 0])

    def z2(axes: np.ndarray) -> float:
        ax = np.broadcast_to(axes, e.shape)
        return float(np.mean((e * ax).sum(-1) ** 2 / np.einsum("ri,rij,rj->r", ax, mse, ax)))

    return CgModelStatistics(
        z2(u), z2(w), z2(u_hat), z2(w_hat), float(nees.mean()), float(nees.var())
    )


def nees_band(
    nees_mean: np.ndarray, nees_var: np.ndarray, runs: int, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided band of the NEES averaged over ``runs`` independent runs of that mean and
    variance: ``R · NEES̄`` as a gamma of their mean and variance (Welch–Satterthwaite), which
    is χ²(3R) for mean 3 and χ²(3)'s variance 6."""
    mean, var = np.asarray(nees_mean), np.asarray(nees_var)
    shape, scale = runs * mean**2 / var, var / mean
    q = (1.0 - level) / 2.0
    return gamma.ppf(q, shape, scale=scale) / runs, gamma.ppf(1.0 - q, shape, scale=scale) / runs
