"""The error-state Kalman filter of the loosely coupled INS/GBAS navigator, batched over runs.

Plain functions over ``R`` runs that read like the equations: the error dynamics ``F, G`` of the
NED strapdown (Groves 2nd ed. ch. 14.2, Gebre-Egziabher's ``gnss_ins`` formulation), their second-order
discretization, the covariance prediction, the Joseph-form correction with the normalized
innovation squared, the χ² gate and the divergence guard.

Error state (``cosim`` convention, estimate − truth): the 15 navigation states in this order,
then 3 states of the GBAS fix error, then the turn-on bias states of an IMU that has a turn-on
bias (:class:`StateLayout`)::

    δp_n (N, E, D; m) | δv_n (m/s) | ψ (rad) | δb_a (body, m/s²) | δb_g (body, rad/s) | δe_n (m)
    [ | δb0_a (body, m/s²) ] [ | δb0_g (body, rad/s) ]

An IMU's bias is a turn-on constant ``b0`` plus a first-order Gauss–Markov part (paper eq.
(1)–(2)). With both present ``b0`` has states of its own: a random constant (no process noise,
no decay: Groves 2nd ed. ch. 14.2), prior σ the turn-on sigma, driving ``δv`` and ``ψ`` as the
GM part does; the navigator removes their sum (one state per axis would lose 26 % of a constant
accelerometer bias in a 30 s outage at τ = 100 s). Without a turn-on bias: 18 states; without
a GM part (σ = 0) the ``δb`` state holds the turn-on bias, τ = ∞.

The GBAS fix error ``e_n`` (fix − true antenna, NED) is correlated over the 100 s carrier
smoothing (Annex 10 App. B 3.6.5.1), so fixes at 2 Hz are not independent: it is modelled as a first-order
Gauss–Markov process with correlation time ``τ_f`` and the broadcast covariance as its stationary
covariance, decoupled from the INS errors and discretized exactly (``τ_f = 0``: white fixes, the
classic 15-state filter); a small white part (``FIX_WHITE_FRACTION``) keeps the update regular.

``F_vψ`` is evaluated at :func:`jacobian_specific_force` (low-passed, with its horizontal part
shrunk where it is indistinguishable from its own error) and the fix's row at the smoothed lever
arm ``l_j``: both keep the heading of a straight flight unobservable, as it is.

The lever arm of the Jacobian: the fixes measure the antenna, error ``δp + ψ × l``. At the
estimate ``l̂ = Ĉ l_b`` the row moves with every heading correction and with the heading error's
own random walk: it is correlated with the error it measures, and with fixes whose increments
are centimetres (:data:`FIX_WHITE_FRACTION`) the filter reads that as heading information (the
EKF inconsistency of moving linearisation points: Huang, Mourikis & Roumeliotis, IJRR 2010). The
row is taken at ``l_j``, the estimate low-passed (:data:`LEVER_JACOBIAN_TAU_S`) in the frame of the
low-passed ground track (:data:`TRACK_TAU_S`): it turns with the aircraft, not with the filter's
corrections; the feedback moves the antenna estimate by exactly the ``δp + ψ × l_j`` the update
computed (``_kernels.navigator.feedback``). Measured in docs/integrity.md, "Consistency".

The attitude error ψ is defined by ``Ĉ_nb = (I + [ψ×]) C_nb``; ``δb = b̂ − b`` is the error of
the bias estimate the navigator subtracts from the raw increments, so the corrected specific force
and rate carry ``−δb_a − δb0_a`` and ``−δb_g − δb0_g``. The ``δb`` are first-order Gauss–Markov
processes with the IMU's correlation times τ (paper eq. (2)).

Kernels (``cosim.nav._kernels.ekf``, tested equal to these functions): the navigator's covariance
epoch ``propagate_covariance_kernel`` is :func:`error_dynamics` + :func:`discretize` +
:func:`fix_error_discrete` + :func:`predict` with ``F_vψ`` at :func:`jacobian_specific_force`;
its position update ``correct_position_kernel`` is :func:`correct` with ``H = [I₃, 0, −[l_j×], 0,
0, I₃]`` and the χ² gate of :func:`chi2_gate`.

References: Groves 2nd ed. (2013) ch. 3 (Kalman filter, Joseph form eq. 3.58), ch. 14.2 (INS
error model); D. Gebre-Egziabher, ``gnss_ins`` toolbox (``gnss_ins_EKF_loose_integration.m``);
Y. Bar-Shalom et al., *Estimation with Applications to Tracking and Navigation* (2001) 5.4 (NIS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaincinv

from cosim import geo
from cosim.errors import CosimError
from cosim.nav._kernels.ekf import N_NAV_STATES as N_NAV_STATES  # the layout of the kernels
from cosim.nav._kernels.ekf import N_STATES as N_STATES
from cosim.nav._kernels.ekf import SPECIFIC_FORCE_SHRINK as SPECIFIC_FORCE_SHRINK
from cosim.nav._kernels.ekf import SPECIFIC_FORCE_TAU_S as SPECIFIC_FORCE_TAU_S
from cosim.nav._kernels.update import first_not_positive_definite
from cosim.nav.error_state import ATT, BA, BG, FIX, POS, STATE_NAMES, VEL  # noqa: F401
from cosim.nav.error_state import TURN_ON_NAMES as TURN_ON_NAMES
from cosim.nav.error_state import StateLayout as StateLayout

if TYPE_CHECKING:
    from cosim.sensors.imu_model import ImuErrorModel

Array = NDArray[np.float64]

# White share of the fix covariance in the update: it only keeps S regular. The emulator's
# smoothed fix errors have no white part, and over 0.5 s the Gauss–Markov increment is already
# 1 − e^(−2·0.5/100) ≈ 1 % of the variance, so a 1 % white share doubled the innovation variance
# the filter expected (innovations at 0.67 of their σ, lag-1 correlation 0.38, 50 runs with
# gbas.error_fraction = 1); at 1e-4 they are white and consistent (σ ratio 0.99, lag-1 0.006),
# which the airborne fix monitor's false-alarm probability needs. The navigation errors and
# their σ do not change (RMS err/σ N, E, D 1.13, 0.98, 0.98 either way, 100 runs).
FIX_WHITE_FRACTION = 1e-4

# The fix Jacobian's lever arm (module docstring): 20 s is 40 fixes, the row all but independent
# of the last corrections (2 s: heading σ 3x optimistic; 50 s as 20 s); the 5 s track follows a
# rate-one turn (3°/s) within 15°, and is held below MIN_TRACK_SPEED_MPS.
LEVER_JACOBIAN_TAU_S = 20.0
TRACK_TAU_S = 5.0
MIN_TRACK_SPEED_MPS = 5.0


def error_dynamics(
    lat_rad: ArrayLike,
    h_m: ArrayLike,
    v_n_mps: ArrayLike,
    C_nb: ArrayLike,
    f_n_mps2: ArrayLike,
    accel_gm_tau_s: ArrayLike,
    gyro_gm_tau_s: ArrayLike,
) -> tuple[Array, Array]:
    """Continuous error dynamics ``δẋ = F δx + G w`` of the NED strapdown.

    The blocks of the NED error model in the true-frame ("φ") form of Groves eq. 14.63–14.66, which
    matches this navigator's attitude error (each attitude relative to its own local NED frame)
    and its closed-loop correction: the horizontal ``−g/R`` position terms of the ψ-angle form
    are replaced by ``F_ψv = −∂ω_en/∂v``, which gives the same Schuler dynamics. Terms of order
    ``v/R`` and ``Ω sin L δL`` on the position errors (< 2e-5 /s) are neglected.

    Parameters
    ----------
    lat_rad, h_m : (R,) geodetic latitude (rad) and ellipsoidal height (m) of the estimate.
    v_n_mps : (R, 3) estimated NED velocity, m/s.
    C_nb : (R, 3, 3) estimated body -> NED DCM.
    f_n_mps2 : (R, 3) specific force in NED (mean over the interval), m/s².
    accel_gm_tau_s, gyro_gm_tau_s : (3,) Gauss–Markov correlation times per body axis, s.

    Returns (the 15 navigation states; the fix-error block is :func:`fix_error_discrete`)
    -------
    F : (R, 15, 15) system matrix, 1/s.
    G : (R, 15, 12) noise mapping of ``w = [w_a (m/s²), w_g (rad/s), η_a, η_g]`` (white noise of
        accelerometer and gyro, driving noise of the two Gauss–Markov biases), body axes.
    """
    lat, h = np.asarray(lat_rad, dtype=np.float64), np.asarray(h_m, dtype=np.float64)
    C = np.asarray(C_nb, dtype=np.float64)
    n_runs = lat.shape[0]
    w_ie = geo.earth_rate_n(lat)
    w_en = geo.transport_rate_n(lat, h, v_n_mps)
    R_N, R_E = geo.radii_of_curvature(lat)
    g_over_r = geo.normal_gravity(lat, h) / (np.sqrt(R_N * R_E) + h)
    I3 = np.eye(3)
    F = np.zeros((n_runs, N_NAV_STATES, N_NAV_STATES))
    F[:, POS, POS] = -geo.skew(w_en)  # F_pp = −[ω_en×]
    F[:, POS, VEL] = I3  # F_pv = I
    F[:, 5, 2] = 2.0 * g_over_r  # F_vp: vertical gravity gradient, δg_D = 2γ/r δp_D
    F[:, VEL, VEL] = -geo.skew(2.0 * w_ie + w_en)  # F_vv = −[(2ω_ie + ω_en)×]
    F[:, VEL, ATT] = -geo.skew(f_n_mps2)  # F_vψ = −[(C_nb f_b)×], from Ĉ = (I + [ψ×]) C
    F[:, VEL, BA] = -C  # F_va = −C_nb  (δb = b̂ − b)
    F[:, ATT, ATT] = -geo.skew(w_ie + w_en)  # F_ψψ = −[ω_in×]
    F[:, 6, 4] = -1.0 / (R_E + h)  # F_ψv = −∂ω_en/∂v (Groves eq. 14.64, F12)
    F[:, 7, 3] = 1.0 / (R_N + h)
    F[:, 8, 4] = np.tan(lat) / (R_E + h)
    F[:, ATT, BG] = -C  # F_ψg = −C_nb
    F[:, BA, BA] = -I3 / np.asarray(accel_gm_tau_s, dtype=np.float64)[:, None]  # eq. (2)
    F[:, BG, BG] = -I3 / np.asarray(gyro_gm_tau_s, dtype=np.float64)[:, None]  # eq. (2)
    G = np.zeros((n_runs, N_NAV_STATES, 12))
    G[:, VEL, 0:3] = C
    G[:, ATT, 3:6] = C
    G[:, BA, 6:9] = I3
    G[:, BG, 9:12] = I3
    return F, G


def process_noise_psd(imu: ImuErrorModel) -> Array:
    """The diagonal ``(..., 12)`` of the power spectral density ``Qc`` of ``w`` (paper eq. (2)).

    ``Qc = diag(N_a², N_g², 2σ_a²/τ_a, 2σ_g²/τ_g)`` in the order of ``w`` (the state order: the
    accelerometer drives δv, the gyro ψ): white-noise densities squared, and the driving noise of
    a Gauss–Markov bias whose *stationary* standard deviation is σ (first-order Gauss–Markov,
    Groves 2nd ed. ch. 14.2). ``imu`` is the fused model the filter assumes, its parameters per
    body axis ``(3,)`` or per run ``(R, 3)``.
    """
    a, g = imu.accel, imu.gyro
    parts = np.broadcast_arrays(
        a.white_density_u_rthz**2,
        g.white_density_u_rthz**2,
        2.0 * a.gm_sigma_u**2 / a.gm_tau_s,
        2.0 * g.gm_sigma_u**2 / g.gm_tau_s,
    )
    return np.concatenate(parts, axis=-1)


def discretize(F: ArrayLike, G: ArrayLike, Qc: ArrayLike, dt_s: float) -> tuple[Array, Array]:
    """Second-order discretization of ``(F, G, Qc)`` over ``dt_s``.

    ``Φ = I + F Δt + (F Δt)² / 2`` and ``Q = Qg Δt + (F Qg + Qg Fᵀ) Δt² / 2`` with
    ``Qg = G Qc Gᵀ``: the Taylor series of ``expm(F Δt)`` and of Van Loan's integral
    ``∫ Φ(s) Qg Φ(s)ᵀ ds`` to second order (Groves eq. 3.33, 3.45; Van Loan 1978).

    Parameters
    ----------
    F : (R, 15, 15) system matrix, 1/s.   G : (R, 15, 12) noise mapping.
    Qc : (12, 12) noise PSD.               dt_s : interval, s.

    Returns
    -------
    Phi : (R, 15, 15) transition matrix.   Q : (R, 15, 15) process noise covariance.
    """
    F = np.asarray(F, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    Fdt = F * dt_s
    Phi = np.eye(F.shape[-1]) + Fdt + 0.5 * (Fdt @ Fdt)
    Qg = G @ np.asarray(Qc, dtype=np.float64) @ np.swapaxes(G, -1, -2)
    FQ = Fdt @ Qg
    Q = Qg * dt_s + 0.5 * dt_s * (FQ + np.swapaxes(FQ, -1, -2))
    return Phi, Q


def fix_error_discrete(cov_ned_m2: ArrayLike, tau_s: float, dt_s: float) -> tuple[float, Array]:
    """Exact discretization of the GBAS fix-error Gauss–Markov process over ``dt_s``.

    ``e_{k+1} = φ e_k + w_k`` with ``φ = exp(−Δt/τ)`` (0 for ``τ = 0``: white) and
    ``Q = C (1 − φ²)``, so that ``C`` (3, 3) or (R, 3, 3) stays the stationary covariance
    (the same law as the IMU biases, paper eq. (2)). Returns ``(φ, Q)``.
    """
    phi = math.exp(-dt_s / tau_s) if tau_s > 0.0 else 0.0
    return phi, np.asarray(cov_ned_m2, dtype=np.float64) * (1.0 - phi * phi)


def jacobian_specific_force(
    f_lp_n_mps2: ArrayLike,
    P: ArrayLike,
    gravity_mps2: ArrayLike,
    accel_noise_psd_m2ps3: ArrayLike,
) -> Array:
    """The specific force at which ``F_vψ = −[f_n×]`` is evaluated.

    ``F_vψ`` needs the *true* specific force; the navigator only has its estimate
    ``f̂_n = Ĉ_nb (f̃_b − b̂_a)``, whose horizontal part carries its own errors: white
    accelerometer noise and ``g × tilt error`` plus the accelerometer-bias error — about
    0.02 m/s² each with the paper's MEMS IMU. Used as an exactly known coefficient, that
    horizontal part multiplies the heading error ψ_D (``δv̇ = ψ_D e_D × f_h``) and manufactures
    heading observability in straight flight, where in truth there is none; the filter then
    becomes overconfident in heading once ψ_D is tens of degrees. So ``f̂_n`` is low-passed
    (``f_lp_n_mps2``, removing most of the white noise) and its horizontal part is shrunk by
    the positive-part Wiener factor ``s = max(0, 1 − k σ_f² / |f_h|²)`` (``k =
    SPECIFIC_FORCE_SHRINK``), ``σ_f²`` the variance of its error per horizontal axis from ``P``:
    ``γ² (P_ψN + P_ψE)/2 + mean P_ba + q_a / (2 τ_lp)``. In turns (``|f_h|`` ≳ 1 m/s²) ``s``
    is > 0.998; on a straight approach it is 0. The vertical component is used as is.

    Parameters
    ----------
    f_lp_n_mps2 : (R, 3) low-passed estimated specific force (``SPECIFIC_FORCE_TAU_S``), NED.
    P : (R, n, n) (n ≥ 15) covariance of the navigation errors with the biases summed
        (:meth:`StateLayout.summing`; the 18 states' own without turn-on states).
    gravity_mps2 : (R,) normal gravity γ.
    accel_noise_psd_m2ps3 : (R,) accelerometer white-noise PSD (mean over the axes).

    Returns
    -------
    (R, 3) specific force for ``F``, m/s².
    """
    f = np.array(f_lp_n_mps2, dtype=np.float64)
    Pm = np.asarray(P, dtype=np.float64)
    var = (
        np.asarray(gravity_mps2) ** 2 * 0.5 * (Pm[:, 6, 6] + Pm[:, 7, 7])
        + np.diagonal(Pm[:, BA, BA], axis1=1, axis2=2).mean(axis=1)
        + np.asarray(accel_noise_psd_m2ps3) / (2.0 * SPECIFIC_FORCE_TAU_S)
    )
    fh2 = f[:, 0] ** 2 + f[:, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(fh2 > 0.0, np.maximum(0.0, 1.0 - SPECIFIC_FORCE_SHRINK * var / fh2), 0.0)
    f[:, 0:2] *= s[:, None]
    return f


def heading_lever_moments(var_psi_rad2: ArrayLike) -> tuple[Array, Array, Array]:
    """``(c̄, r_l, r_m)``: the lever arm under a heading error ``ψ ~ N(0, σ²)``, linearised
    statistically (Gelb, *Applied Optimal Estimation* §6.2; Särkkä, *Bayesian Filtering and
    Smoothing* §5.5).

    Given the estimated lever arm ``l̂`` (horizontal part ``l_h``, ``m = e_D × l_h``) the true
    one is ``l = l̂ − (1 − cos ψ) l_h − sin ψ m``: its conditional mean is ``l̄ = l̂ − (1 − c̄)
    l_h`` with ``c̄ = E cos ψ = e^{−σ²/2}``, its expected Jacobian in ψ is ``c̄ m`` (Stein's lemma:
    ``cov(x, sin ψ) = c̄ cov(x, ψ)`` for every ``x`` jointly Gaussian with ψ), and the residual
    ``(c̄ − cos ψ) l_h + (sin ψ − c̄ ψ) m`` has zero mean, is uncorrelated with every state and has
    the covariance ``r_l l_h l_hᵀ + r_m m mᵀ``, ``r_l = E(c̄ − cos ψ)² = (1 − e^{−σ²})²/2`` and
    ``r_m = E(sin ψ − c̄ ψ)² = (1 − e^{−2σ²})/2 − σ² e^{−σ²}`` (≈ σ⁴/2 and σ⁶/6 for small σ).
    """
    v = np.maximum(np.asarray(var_psi_rad2, dtype=np.float64), 0.0)
    r_m = np.maximum(-0.5 * np.expm1(-2.0 * v) - v * np.exp(-v), 0.0)
    return np.exp(-0.5 * v), 0.5 * np.expm1(-v) ** 2, r_m


def lever_arm_mean(lever_n_m: ArrayLike, var_psi_rad2: ArrayLike) -> Array:
    """``(R, 3)`` the conditional mean ``l̄ = l̂ − (1 − e^{−σ²/2}) l_h`` of the lever arm from the
    CG to the antenna, NED m (:func:`heading_lever_moments`), from the estimate ``l̂ (R, 3)`` and
    the heading variance ``(R,)``: the CG estimate is the antenna estimate minus it."""
    out = np.array(lever_n_m, dtype=np.float64)
    out[:, :2] *= heading_lever_moments(var_psi_rad2)[0][:, None]
    return out


def position_mse_cg(P: ArrayLike, lever_n_m: ArrayLike, lever_jac_n_m: ArrayLike) -> Array:
    """``(R, 3, 3)`` covariance of the CG position error about the navigator's CG estimate, NED m².

    The fixes pin the antenna, whose error is ``y = δp + ψ_D m_j`` in the filter's linear model (the
    heading part; ``m_j = e_D × l_j``, ``l_j`` the lever arm of the Jacobian). The CG estimate is
    the antenna's minus the lever arm's conditional mean ``l̄`` (:func:`lever_arm_mean`, from the
    estimate ``l̂``, ``m = e_D × l_h``), so its error is ``y`` minus the statistically linearised
    lever-arm error ``c̄ ψ_D m`` minus the residual of :func:`heading_lever_moments`, uncorrelated
    with ``y``::

        E[e eᵀ] = cov(δp + ψ_D (m_j − c̄ m)) + r_l l_h l_hᵀ + r_m m mᵀ

    with zero mean: no small-angle assumption on ψ_D, exact for a Gaussian ``(δp, ψ_D)``. For
    σ_ψ → 0 it is ``P_pp``. ``P (R, n, n)`` (n ≥ 9), ``lever_n_m, lever_jac_n_m (R, 3)``.
    """
    P = np.asarray(P, dtype=np.float64)
    lh = np.array(lever_n_m, dtype=np.float64)
    lh[:, 2] = 0.0
    lj = np.asarray(lever_jac_n_m, dtype=np.float64)
    m = np.stack([-lh[:, 1], lh[:, 0], np.zeros_like(lh[:, 0])], -1)  # e_D × l_h
    var = P[:, 8, 8]
    c, r_l, r_m = heading_lever_moments(var)
    a = np.stack([-lj[:, 1], lj[:, 0], np.zeros_like(lh[:, 0])], -1) - c[:, None] * m
    pm = P[:, 0:3, 8][:, :, None] * a[:, None, :]  # cov(δp, ψ_D (m_j − c̄ m))
    out: Array = (
        P[:, 0:3, 0:3]
        + pm
        + np.swapaxes(pm, 1, 2)
        + var[:, None, None] * a[:, :, None] * a[:, None, :]
        + r_m[:, None, None] * m[:, :, None] * m[:, None, :]
        + r_l[:, None, None] * lh[:, :, None] * lh[:, None, :]
    )
    return out


def heading_row(C_nb: ArrayLike) -> Array:
    """``H_ψ (…, 3)``: the yaw error of ``Ĉ = (I + [ψ×]) C`` per unit ψ (first order),
    ``δyaw = ψ_D − C20 (ψ_N C00 + ψ_E C10) / (C00² + C10²)`` (yaw = atan2(C10, C00))."""
    C = np.asarray(C_nb, dtype=np.float64)
    d = C[..., 0, 0] ** 2 + C[..., 1, 0] ** 2
    return np.stack(
        [-C[..., 2, 0] * C[..., 0, 0] / d, -C[..., 2, 0] * C[..., 1, 0] / d, np.ones_like(d)], -1
    )


def predict(P: ArrayLike, Phi: ArrayLike, Q: ArrayLike) -> Array:
    """Covariance prediction ``P = Φ P Φᵀ + Q`` (Groves eq. 3.46), symmetrized.

    ``P, Phi, Q`` : (R, n, n) (``Q`` may also be (n, n)). Returns the new (R, n, n).
    """
    P0, Phi_ = np.asarray(P, dtype=np.float64), np.asarray(Phi, dtype=np.float64)
    P1: Array = Phi_ @ P0 @ np.swapaxes(Phi_, -1, -2) + np.asarray(Q, dtype=np.float64)
    return 0.5 * (P1 + np.swapaxes(P1, -1, -2))


def correct(
    x: ArrayLike, P: ArrayLike, z: ArrayLike, H: ArrayLike, R: ArrayLike
) -> tuple[Array, Array, Array]:
    """Kalman measurement update in Joseph form, batched (Groves eq. 3.58).

    Here ``R`` is the measurement noise (the equations' letter); the leading axis ``N`` of every
    argument is the run axis.

    Parameters
    ----------
    x : (N, n) state.          P : (N, n, n) covariance.
    z : (N, m) measurement.    H : (m, n) or (N, m, n) measurement matrix.
    R : (m, m) or (N, m, m) measurement noise covariance.

    Returns
    -------
    x : (N, n) ``x + K (z − H x)``.
    P : (N, n, n) ``(I − K H) P (I − K H)ᵀ + K R Kᵀ``.
    nis : (N,) normalized innovation squared ``yᵀ S⁻¹ y``, χ²(m) under the filter's model.
    """
    x0, P0 = np.asarray(x, dtype=np.float64), np.asarray(P, dtype=np.float64)
    Hb = np.broadcast_to(np.asarray(H, dtype=np.float64), (P0.shape[0], *np.shape(H)[-2:]))
    Rm = np.asarray(R, dtype=np.float64)
    y = np.asarray(z, dtype=np.float64) - np.einsum("rmn,rn->rm", Hb, x0)  # innovation
    PHt = P0 @ np.swapaxes(Hb, -1, -2)
    S = Hb @ PHt + Rm  # S = H P Hᵀ + R
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, -1, -2)), -1, -2)  # K = P Hᵀ S⁻¹
    x1: Array = x0 + np.einsum("rnm,rm->rn", K, y)
    I_KH = np.eye(P0.shape[-1]) - K @ Hb
    P1: Array = I_KH @ P0 @ np.swapaxes(I_KH, -1, -2) + K @ Rm @ np.swapaxes(K, -1, -2)
    nis: Array = np.einsum("rm,rm->r", y, np.linalg.solve(S, y[..., None])[..., 0])
    return x1, P1, nis


def innovation_covariance(P: Array, l_n: Array, Rm: Array) -> Array:
    """``S = H P Hᵀ + R`` of the antenna position fix, ``(R, 3, 3)`` m².

    ``H = [I₃, 0, −[l_n×], 0, 0, I₃, 0]`` over the error states (position, attitude through the
    lever arm ``l_n (R, 3)`` NED, fix error), ``P (R, n, n)``, ``Rm (R, 3, 3)`` the white fix
    covariance. Element-wise over runs (the same sums as the update kernel), so a run's value does
    not depend on its batch.
    """
    l0, l1, l2 = (l_n[:, i, None] for i in range(3))
    a, b, c = P[:, :, 6], P[:, :, 7], P[:, :, 8]  # P's attitude columns, (R, n)
    PHt = np.stack(  # P Hᵀ, (R, n, 3): P_p + P_ψ [l×] + P_e
        [
            P[:, :, 0] + b * l2 - c * l1 + P[:, :, 15],
            P[:, :, 1] - a * l2 + c * l0 + P[:, :, 16],
            P[:, :, 2] + a * l1 - b * l0 + P[:, :, 17],
        ],
        axis=-1,
    )
    x, y, z = PHt[:, 6], PHt[:, 7], PHt[:, 8]  # (R, 3): the attitude rows of P Hᵀ
    return (
        np.stack(
            [
                PHt[:, 0] - (l1 * z - l2 * y) + PHt[:, 15],
                PHt[:, 1] - (l2 * x - l0 * z) + PHt[:, 16],
                PHt[:, 2] - (l0 * y - l1 * x) + PHt[:, 17],
            ],
            axis=1,
        )
        + Rm
    )


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one GBAS update for ``R`` runs.

    ``innovation_ned_m (R, 3)``: fix − predicted fix (antenna position plus the fix-error
    estimate), NED, m (NaN where no fix);
    ``nis (R,)``: normalized innovation squared (NaN where no fix); ``accepted (R,)``: the fix
    was valid and passed the χ² gate, and was applied.
    """

    innovation_ned_m: Array
    nis: Array
    accepted: NDArray[np.bool_]


@dataclass(frozen=True)
class FixPrediction:
    """A GBAS fix against the INS prediction, before any update, for ``R`` runs.

    ``innovation_ned_m (R, 3)``: fix − predicted fix (antenna position plus the fix-error
    estimate), NED, m; ``S_ned_m2 (R, 3, 3)``: its covariance ``H P Hᵀ + R`` under the filter's
    model, m². NaN where no fix.
    """

    innovation_ned_m: Array
    S_ned_m2: Array


def chi2_gate(probability: float, dof: int) -> float:
    """Innovation gate: the ``probability`` quantile of χ²(dof); reject when ``nis`` exceeds it.

    ``2 P⁻¹(dof/2, p)`` (the regularized lower incomplete gamma function inverted), as
    ``scipy.stats.chi2.ppf`` computes it, without importing scipy.stats (~0.5 s per process)."""
    return float(2.0 * gammaincinv(dof / 2.0, probability))


def axis_test_ratios(nu: Array, S: Array, probability: float, valid: ArrayLike) -> Array:
    """``(R, 2)`` horizontal and vertical test ratios of a fix's innovation ``ν (R, 3)`` NED with
    covariance ``S (R, 3, 3)`` (before the update): ``ν_hᵀ S_hh⁻¹ ν_h`` over the χ²(2) gate and
    ``ν_D² / S_DD`` over the χ²(1) gate at ``probability`` (≤ 1 passed; NaN where not ``valid``)."""
    nu_h = nu[:, :2, None]
    q_h = (np.swapaxes(nu_h, 1, 2) @ np.linalg.solve(S[:, :2, :2], nu_h))[:, 0, 0]
    q_v = nu[:, 2] ** 2 / S[:, 2, 2]
    q = np.stack([q_h / chi2_gate(probability, 2), q_v / chi2_gate(probability, 1)], axis=-1)
    return np.where(np.asarray(valid, dtype=bool)[:, None], q, np.nan)


# --- divergence guard ------------------------------------------------------------------------


def divergence_error(
    runs: ArrayLike, r: int, t_s: float, state: int, P: Array, names: tuple[str, ...] = STATE_NAMES
) -> CosimError:
    """The error that stops a diverged run: which run, when, which state (−1: navigation state;
    ``names`` of the states, :attr:`StateLayout.names`)."""
    what = (
        "the navigation state (position, velocity or attitude) is not finite"
        if state < 0
        else f"covariance is not positive definite at state {names[state]} "
        f"(variance {P[r, state, state]:.3g})"
    )
    return CosimError(f"navigator diverged: run {np.asarray(runs)[r]} at t = {t_s:.3f} s: {what}")


def check_divergence(
    P: Array,
    t_s: float,
    runs: ArrayLike,
    states: dict[str, Array] | None = None,
    names: tuple[str, ...] = STATE_NAMES,
) -> None:
    """Raise :class:`CosimError` if a state is NaN/Inf or a covariance is not positive definite.

    Parameters
    ----------
    P : (R, n, n) covariance (Cholesky-tested run by run).
    t_s : simulation time, s.
    runs : (R,) global run indices (for the message).
    states : navigation arrays ``name -> (R, ...)`` checked for NaN/Inf.
    names : the state names (:attr:`StateLayout.names`).
    """
    for a in (states or {}).values():
        bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
        if bad.any():
            raise divergence_error(runs, int(np.argmax(bad)), t_s, -1, P, names)
    r, i = first_not_positive_definite(np.ascontiguousarray(P, dtype=np.float64))
    if r >= 0:
        raise divergence_error(runs, r, t_s, i, P, names)
