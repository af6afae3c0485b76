"""The error-state Kalman filter of the loosely coupled INS/GBAS navigator, batched over runs.

Plain functions over ``R`` runs that read like the equations: the error dynamics ``F, G`` of the
NED strapdown (DOMAIN.md 5, Gebre-Egziabher's ``gnss_ins`` formulation), their second-order
discretization, the covariance prediction, the Joseph-form correction with the normalized
innovation squared, the χ² gate and the divergence guard.

Error state (``cosim`` convention, estimate − truth): the 15 navigation states in this order,
then 3 states of the GBAS fix error::

    δp_n (N, E, D; m) | δv_n (m/s) | ψ (rad) | δb_a (body, m/s²) | δb_g (body, rad/s) | δe_n (m)

The GBAS fix error ``e_n`` (fix − true antenna, NED) is correlated over the 100 s carrier
smoothing (DOMAIN.md 1.1), so fixes at 2 Hz are not independent: it is modelled as a first-order
Gauss–Markov process with correlation time ``τ_f`` and the broadcast covariance as its stationary
covariance, decoupled from the INS errors and discretized exactly (``τ_f = 0``: white fixes, the
classic 15-state filter); a small white part (``FIX_WHITE_FRACTION``) keeps the update regular.

``F_vψ`` is evaluated at :func:`jacobian_specific_force` (low-passed, with its horizontal part
shrunk where it is indistinguishable from its own error) and the covariance is re-referenced to
the rotated lever arm after each correction (:func:`antenna_reset`): both keep the heading of a
straight flight unobservable, as it is, instead of manufacturing heading information.

The attitude error ψ is defined by ``Ĉ_nb = (I + [ψ×]) C_nb``; ``δb = b̂ − b`` is the error of
the bias estimate the navigator subtracts from the raw increments, so the corrected specific force
and rate carry ``−δb_a`` and ``−δb_g``. The biases are first-order Gauss–Markov processes with the
IMU's correlation times τ (paper eq. (2)).

References: Groves 2nd ed. (2013) ch. 3 (Kalman filter, Joseph form eq. 3.58), ch. 14.2 (INS
error model); D. Gebre-Egziabher, ``gnss_ins`` toolbox (``gnss_ins_EKF_loose_integration.m``);
Y. Bar-Shalom et al., *Estimation with Applications to Tracking and Navigation* (2001) 5.4 (NIS).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from cosim import geo
from cosim.errors import CosimError
from cosim.nav.strapdown import M_GRAVITY, SOMIGLIANA_K, _gravity

Array = NDArray[np.float64]

_A, _E2, _F, _WIE, _GE = geo.A_M, geo.E2, geo.F, geo.OMEGA_IE_RADPS, geo.GAMMA_EQUATOR_MPS2

N_NAV_STATES = 15  # the navigation error states (the navigator's public P)
N_STATES = 18
POS, VEL, ATT, BA, BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
FIX = slice(15, 18)
# White share of the fix covariance in the update: it only keeps S regular. The emulator's
# smoothed fix errors have no white part, and over 0.5 s the Gauss–Markov increment is already
# 1 − e^(−2·0.5/100) ≈ 1 % of the variance, so a 1 % white share doubled the innovation variance
# the filter expected (innovations at 0.67 of their σ, lag-1 correlation 0.38, 50 runs with
# gbas.error_fraction = 1); at 1e-4 they are white and consistent (σ ratio 0.99, lag-1 0.006),
# which the airborne fix monitor's false-alarm probability needs. The navigation errors and
# their σ do not change (RMS err/σ N, E, D 1.13, 0.98, 0.98 either way, 100 runs).
FIX_WHITE_FRACTION = 1e-4
SPECIFIC_FORCE_TAU_S = 1.0  # low-pass of the specific force in F: white noise 0.018 → 0.004 m/s²
SPECIFIC_FORCE_SHRINK = 6.0  # k of jacobian_specific_force: P(χ²(2) > 6) = 5 %
STATE_NAMES = (
    "dp_N_m", "dp_E_m", "dp_D_m",
    "dv_N_mps", "dv_E_mps", "dv_D_mps",
    "psi_N_rad", "psi_E_rad", "psi_D_rad",
    "dba_x_mps2", "dba_y_mps2", "dba_z_mps2",
    "dbg_x_radps", "dbg_y_radps", "dbg_z_radps",
    "de_N_m", "de_E_m", "de_D_m",
)  # fmt: skip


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

    The blocks of DOMAIN.md 5 in the true-frame ("φ") form of Groves eq. 14.63–14.66, which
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
    R = lat.shape[0]
    w_ie = geo.earth_rate_n(lat)
    w_en = geo.transport_rate_n(lat, h, v_n_mps)
    R_N, R_E = geo.radii_of_curvature(lat)
    g_over_r = geo.normal_gravity(lat, h) / (np.sqrt(R_N * R_E) + h)
    I3 = np.eye(3)
    F = np.zeros((R, N_NAV_STATES, N_NAV_STATES))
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
    G = np.zeros((R, N_NAV_STATES, 12))
    G[:, VEL, 0:3] = C
    G[:, ATT, 3:6] = C
    G[:, BA, 6:9] = I3
    G[:, BG, 9:12] = I3
    return F, G


def process_noise_psd(
    accel_noise_density_mps2_rthz: ArrayLike,
    gyro_noise_density_radps_rthz: ArrayLike,
    accel_gm_sigma_mps2: ArrayLike,
    accel_gm_tau_s: ArrayLike,
    gyro_gm_sigma_radps: ArrayLike,
    gyro_gm_tau_s: ArrayLike,
) -> Array:
    """Power spectral density ``Qc (12, 12)`` of ``w`` (DOMAIN.md 4–5).

    ``diag(N_a², N_g², 2σ_a²/τ_a, 2σ_g²/τ_g)``: white-noise densities squared, and the driving
    noise of a Gauss–Markov bias whose *stationary* standard deviation is σ. All arguments (3,).
    """
    na, ng = np.asarray(accel_noise_density_mps2_rthz), np.asarray(gyro_noise_density_radps_rthz)
    sa, ta = np.asarray(accel_gm_sigma_mps2), np.asarray(accel_gm_tau_s)
    sg, tg = np.asarray(gyro_gm_sigma_radps), np.asarray(gyro_gm_tau_s)
    return np.diag(np.concatenate([na**2, ng**2, 2.0 * sa**2 / ta, 2.0 * sg**2 / tg]))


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
    (DOMAIN.md 4, the same law as the IMU biases). Returns ``(φ, Q)``.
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
    P : (R, n, n) covariance (n ≥ 15) of the error state.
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


def heading_moments(sigma_rad: ArrayLike) -> tuple[Array, Array, Array]:
    """``(E[(1 − cos ψ)²], E[sin² ψ], E[ψ sin ψ])`` of ``ψ ~ N(0, σ²)`` (closed forms:
    ``E cos ψ = e^{−σ²/2}``, ``E cos² ψ = (1 + e^{−2σ²})/2``, ``E ψ sin ψ = σ² e^{−σ²/2}``)."""
    v = np.asarray(sigma_rad, dtype=np.float64) ** 2
    c1, c2 = np.exp(-0.5 * v), np.exp(-2.0 * v)
    return 1.0 - 2.0 * c1 + 0.5 * (1.0 + c2), 0.5 * (1.0 - c2), v * c1


def position_mse_cg(P: ArrayLike, lever_n_m: ArrayLike) -> Array:
    """``E[e eᵀ] (R, 3, 3)`` of the CG position error, the heading error taken at its true
    (nonlinear) effect on the lever arm instead of the small-angle ``ψ × l``.

    The fixes measure the antenna; the CG is the antenna minus the lever arm ``C l_b``. With a
    heading error ψ (about the down axis) the lever arm's error is ``Δl = (1 − cos ψ) l_h +
    sin ψ m`` (``l_h`` the horizontal part of ``l̂ = Ĉ l_b``, ``m = e_D × l_h``), of which the
    filter's linear model keeps ``ψ m``. From its covariance, ``y = δp + ψ_D m`` (the CG error
    plus the linear heading term: the antenna error without its tilt part) and ψ_D are jointly
    Gaussian; with ``β = cov(y, ψ_D) / σ²`` and the moments of :func:`heading_moments`::

        E[e eᵀ] = Σ_y + E(1 − cos ψ)² l_h l_hᵀ + E sin²ψ m mᵀ − E ψ sin ψ (β mᵀ + m βᵀ)

    (second moments, so the heading's non-zero mean effect ``−(1 − e^{−σ²/2}) l_h`` is
    included). For σ → 0 it is the filter's ``P_pp``. ``P (R, n, n)``, ``lever_n_m (R, 3)``.
    """
    P = np.asarray(P, dtype=np.float64)
    lh = np.array(lever_n_m, dtype=np.float64)
    lh[..., 2] = 0.0
    m = np.stack([-lh[..., 1], lh[..., 0], np.zeros_like(lh[..., 0])], -1)  # e_D × l_h
    var = P[:, 8, 8]
    p8 = P[:, 0:3, 8]
    cov_y = p8 + var[:, None] * m  # cov(y, ψ_D)
    Sy = (
        P[:, 0:3, 0:3]
        + p8[:, :, None] * m[:, None, :]
        + m[:, :, None] * p8[:, None, :]
        + var[:, None, None] * m[:, :, None] * m[:, None, :]
    )
    a_u, a_s, a_ps = heading_moments(np.sqrt(np.maximum(var, 0.0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = np.where(var[:, None] > 0.0, cov_y / var[:, None], 0.0)
    bm = beta[:, :, None] * m[:, None, :]
    out: Array = (
        Sy
        + a_u[:, None, None] * lh[:, :, None] * lh[:, None, :]
        + a_s[:, None, None] * m[:, :, None] * m[:, None, :]
        - a_ps[:, None, None] * (bm + np.swapaxes(bm, 1, 2))
    )
    return out


def antenna_reset(P: ArrayLike, dl_n_m: ArrayLike) -> Array:
    """Covariance after a closed-loop correction that rotated the lever arm by ``δl = l⁺ − l⁻``.

    The fixes measure the antenna error ``δp + ψ × l_n`` (H = [I₃, 0, −[l_n×], …]); the
    attitude correction rotates the estimated lever arm ``l_n = Ĉ_nb l_b`` while the true one
    does not move. The error state is re-referenced so that the antenna error is carried over
    unchanged: ``δp⁺ − [l⁺×] ψ⁺ = δp − [l⁻×] ψ``, i.e. ``P⁺ = G P Gᵀ`` with ``G = I`` except
    ``G_pψ = [δl×]``. Without it the filter reads its own heading corrections as rotations of
    the lever arm and gains heading information it does not have (the EKF inconsistency of
    linearising at moving estimates: Huang, Mourikis & Roumeliotis, ISER 2008 / IJRR 2010).
    ``P (R, n, n)``, ``dl_n_m (R, 3)`` NED m; returns the new ``(R, n, n)``.
    """
    P0 = np.asarray(P, dtype=np.float64)
    G = np.broadcast_to(np.eye(P0.shape[-1]), P0.shape).copy()
    G[:, POS, ATT] = geo.skew(np.asarray(dl_n_m, dtype=np.float64))
    out: Array = G @ P0 @ np.swapaxes(G, -1, -2)
    return out


@numba.njit(cache=True)
def antenna_reset_run(P, d0, d1, d2):
    """:func:`antenna_reset` in place for one run, ``δl = (d0, d1, d2)``: rows then columns."""
    n = P.shape[0]
    for k in range(n):  # rows p += [δl×] P_ψ
        a0, a1, a2 = P[6, k], P[7, k], P[8, k]
        P[0, k] += -d2 * a1 + d1 * a2
        P[1, k] += d2 * a0 - d0 * a2
        P[2, k] += -d1 * a0 + d0 * a1
    for k in range(n):  # columns p += P_ψ [δl×]ᵀ
        a0, a1, a2 = P[k, 6], P[k, 7], P[k, 8]
        P[k, 0] += -d2 * a1 + d1 * a2
        P[k, 1] += d2 * a0 - d0 * a2
        P[k, 2] += -d1 * a0 + d0 * a1


def predict(P: ArrayLike, Phi: ArrayLike, Q: ArrayLike) -> Array:
    """Covariance prediction ``P = Φ P Φᵀ + Q`` (Groves eq. 3.46), symmetrized.

    ``P, Phi, Q`` : (R, n, n) (``Q`` may also be (n, n)). Returns the new (R, n, n).
    """
    P0, Phi_ = np.asarray(P, dtype=np.float64), np.asarray(Phi, dtype=np.float64)
    P1: Array = Phi_ @ P0 @ np.swapaxes(Phi_, -1, -2) + np.asarray(Q, dtype=np.float64)
    return 0.5 * (P1 + np.swapaxes(P1, -1, -2))


def predict_state(x: ArrayLike, Phi: ArrayLike) -> Array:
    """State prediction ``x = Φ x``; ``x (R, n)``, ``Phi (R, n, n)``."""
    return np.einsum(
        "rij,rj->ri", np.asarray(Phi, dtype=np.float64), np.asarray(x, dtype=np.float64)
    )


def correct(
    x: ArrayLike, P: ArrayLike, z: ArrayLike, H: ArrayLike, R: ArrayLike
) -> tuple[Array, Array, Array]:
    """Kalman measurement update in Joseph form, batched (Groves eq. 3.58).

    Parameters
    ----------
    x : (R, n) state.          P : (R, n, n) covariance.
    z : (R, m) measurement.    H : (m, n) or (R, m, n) measurement matrix.
    R : (m, m) or (R, m, m) measurement noise covariance.

    Returns
    -------
    x : (R, n) ``x + K (z − H x)``.
    P : (R, n, n) ``(I − K H) P (I − K H)ᵀ + K R Kᵀ``.
    nis : (R,) normalized innovation squared ``yᵀ S⁻¹ y``, χ²(m) under the filter's model.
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


@numba.njit(cache=True)
def propagate_covariance_kernel(
    P, lat, lon, h, v, q, f_n_sum, f_lp, alpha, dt, tau_a, tau_g, qc, phi_f, C_fix
):
    """``error_dynamics`` + ``discretize`` + ``fix_error_discrete`` + ``predict``, in place.

    The same equations as the three numpy functions (the tests check that they agree), as
    scalar loops that skip the structural zeros, because 15×15 products dominate the campaign
    cost. ``P (R, 18, 18)`` is overwritten; ``lat, h (R,)``, ``v (R, 3)``, ``q (R, 4)`` are the
    state at which ``F`` is evaluated (the navigator passes the mid-interval state, which keeps
    the time-varying ``F`` second-order accurate); ``lon`` is only checked; ``f_n_sum (R, 3)`` is
    ``∫ f̂_n dt`` over ``dt``, which updates the low-pass ``f_lp (R, 3)`` in place with gain
    ``alpha`` (1: start it), and ``F_vψ`` takes :func:`jacobian_specific_force` of ``f_lp`` and
    the covariance at the start of the interval; ``tau_a, tau_g (R, 3)``
    the Gauss–Markov times and ``qc (R, 12)`` the diagonal of ``Qc`` of each run; ``phi_f`` and
    ``C_fix (R, 3, 3)`` the fix-error transition and stationary covariance. Each run is computed
    alone and in the same order whatever ``R`` (batch invariance). Returns ``(run, state)`` of the
    first non-finite navigation state (state −1) or non-finite / non-positive variance, else
    (−1, −1).
    """
    n = N_STATES
    F, Phi, Qg = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    FQ, PhiP = np.zeros((n, n)), np.zeros((n, n))
    C = np.zeros((3, 3))
    f_jac = np.zeros(3)
    bad_run, bad_state = -1, -1
    for r in range(P.shape[0]):
        for i in range(3):
            f_lp[r, i] += alpha * (f_n_sum[r, i] / dt - f_lp[r, i])
        _jacobian_force_run(
            f_lp[r],
            P[r],
            _gravity(math.sin(lat[r]), h[r]),
            (qc[r, 0] + qc[r, 1] + qc[r, 2]) / 3.0,
            f_jac,
        )
        _fill_error_dynamics(F, C, lat[r], h[r], v[r], q[r], f_jac, tau_a[r], tau_g[r])
        _fill_discrete(F, C, qc[r], dt, Phi, Qg, FQ)
        for i in range(3):
            Phi[15 + i, 15 + i] = phi_f  # exact fix-error transition (F, Qg are zero there)
        _predict_run(P[r], Phi, Qg, FQ, dt, PhiP)
        for i in range(3):
            for j in range(3):
                P[r, 15 + i, 15 + j] += C_fix[r, i, j] * (1.0 - phi_f * phi_f)
        if bad_run < 0:
            bad_state = _first_bad(lat[r], lon[r], h[r], v[r], q[r], P[r])
            if bad_state != -2:
                bad_run = r
    return bad_run, (bad_state if bad_run >= 0 else -1)


@numba.njit(cache=True)
def _jacobian_force_run(f_lp, P, gamma, q_a, out):
    """:func:`jacobian_specific_force` for one run into ``out (3,)``."""
    var = (
        gamma * gamma * 0.5 * (P[6, 6] + P[7, 7])
        + (P[9, 9] + P[10, 10] + P[11, 11]) / 3.0
        + q_a / (2.0 * SPECIFIC_FORCE_TAU_S)
    )
    fh2 = f_lp[0] * f_lp[0] + f_lp[1] * f_lp[1]
    s = max(0.0, 1.0 - SPECIFIC_FORCE_SHRINK * var / fh2) if fh2 > 0.0 else 0.0
    out[0], out[1], out[2] = s * f_lp[0], s * f_lp[1], f_lp[2]


@numba.njit(cache=True)
def _fill_error_dynamics(F, C, lat, h, v, q, f_n, tau_a, tau_g):
    """``F`` of :func:`error_dynamics` and ``C = C_nb(q)`` for one run, into preallocated arrays."""
    sL, cL = math.sin(lat), math.cos(lat)
    d = 1.0 - _E2 * sL * sL
    RN, RE = _A * (1.0 - _E2) / (d * math.sqrt(d)), _A / math.sqrt(d)
    wie0, wie2 = _WIE * cL, -_WIE * sL
    wen0, wen1, wen2 = v[1] / (RE + h), -v[0] / (RN + h), -v[1] * sL / cL / (RE + h)
    s2 = sL * sL
    g = (
        _GE
        * (1.0 + SOMIGLIANA_K * s2)
        / math.sqrt(d)
        * (1.0 - 2.0 / _A * (1.0 + _F * (1.0 - 2.0 * s2) + M_GRAVITY) * h + 3.0 * h * h / _A**2)
    )
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    C[0, 0], C[0, 1], C[0, 2] = (
        q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3,
        2 * (q1 * q2 - q0 * q3),
        2 * (q1 * q3 + q0 * q2),
    )
    C[1, 0], C[1, 1], C[1, 2] = (
        2 * (q1 * q2 + q0 * q3),
        q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3,
        2 * (q2 * q3 - q0 * q1),
    )
    C[2, 0], C[2, 1], C[2, 2] = (
        2 * (q1 * q3 - q0 * q2),
        2 * (q2 * q3 + q0 * q1),
        q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3,
    )
    F[:] = 0.0
    _put_neg_skew(F, 0, 0, wen0, wen1, wen2)  # F_pp = −[ω_en×]
    _put_neg_skew(F, 3, 3, 2 * wie0 + wen0, wen1, 2 * wie2 + wen2)  # F_vv
    _put_neg_skew(F, 3, 6, f_n[0], f_n[1], f_n[2])  # F_vψ = −[f_n×]
    _put_neg_skew(F, 6, 6, wie0 + wen0, wen1, wie2 + wen2)  # F_ψψ = −[ω_in×]
    F[5, 2] = 2.0 * g / (math.sqrt(RN * RE) + h)  # F_vp
    F[6, 4], F[7, 3], F[8, 4] = -1.0 / (RE + h), 1.0 / (RN + h), sL / cL / (RE + h)  # F_ψv
    for i in range(3):
        F[i, 3 + i] = 1.0  # F_pv
        F[9 + i, 9 + i] = -1.0 / tau_a[i]  # F_aa
        F[12 + i, 12 + i] = -1.0 / tau_g[i]  # F_gg
        for j in range(3):
            F[3 + i, 9 + j] = -C[i, j]  # F_va
            F[6 + i, 12 + j] = -C[i, j]  # F_ψg


@numba.njit(cache=True)
def _fill_discrete(F, C, qc, dt, Phi, Qg, FQ):
    """``Φ = I + F Δt + (F Δt)²/2``, ``Qg = G Qc Gᵀ`` and ``FQ = F Δt Qg`` (as :func:`discretize`)."""
    n = F.shape[0]
    Phi[:] = 0.0
    for i in range(n):
        Phi[i, i] = 1.0
        for j in range(n):
            fij = F[i, j] * dt
            if fij != 0.0:
                Phi[i, j] += fij
                for k in range(n):
                    Phi[i, k] += 0.5 * fij * F[j, k] * dt
    # Qg: C diag(q_a) Cᵀ, C diag(q_g) Cᵀ, diag(q_ba), diag(q_bg)
    Qg[:] = 0.0
    for i in range(3):
        Qg[9 + i, 9 + i] = qc[6 + i]
        Qg[12 + i, 12 + i] = qc[9 + i]
        for j in range(3):
            sa, sg = 0.0, 0.0
            for k in range(3):
                sa += C[i, k] * qc[k] * C[j, k]
                sg += C[i, k] * qc[3 + k] * C[j, k]
            Qg[3 + i, 3 + j], Qg[6 + i, 6 + j] = sa, sg
    FQ[:] = 0.0  # Qg is 3×3 block diagonal
    for i in range(n):
        for j in range(3, n):
            fij = F[i, j] * dt
            if fij != 0.0:
                b = j - j % 3
                for k in range(b, b + 3):
                    FQ[i, k] += fij * Qg[j, k]


@numba.njit(cache=True)
def _predict_run(P, Phi, Qg, FQ, dt, PhiP):
    """``P = Φ P Φᵀ + Qg Δt + (F Qg + Qg Fᵀ) Δt²/2`` in place for one run.

    The bias and fix-error rows of Φ are diagonal (F_aa, F_gg, φ_f); the 9 others are dense
    over the 15 navigation columns (the fix error does not drive the INS errors).
    """
    n, m = P.shape[0], N_NAV_STATES
    for i in range(n):
        for k in range(n):
            s = 0.0
            if i < 9:
                for j in range(m):
                    s += Phi[i, j] * P[j, k]
            else:
                s = Phi[i, i] * P[i, k]
            PhiP[i, k] = s
    for i in range(n):
        for k in range(i, n):
            s = Qg[i, k] * dt + 0.5 * dt * (FQ[i, k] + FQ[k, i])
            if k < 9:
                for j in range(m):
                    s += PhiP[i, j] * Phi[k, j]
            else:
                s += PhiP[i, k] * Phi[k, k]
            P[i, k] = s
            P[k, i] = s


@numba.njit(cache=True)
def _first_bad(lat, lon, h, v, q, P):
    """−1: the navigation state is not finite; i: variance i is not finite and > 0; else −2."""
    ok = math.isfinite(lat) and math.isfinite(lon) and math.isfinite(h)
    for i in range(3):
        ok = ok and math.isfinite(v[i])
    for i in range(4):
        ok = ok and math.isfinite(q[i])
    if not ok:
        return -1
    for i in range(P.shape[0]):
        if not (P[i, i] > 0.0 and math.isfinite(P[i, i])):
            return i
    return -2


@numba.njit(cache=True, inline="always")
def _put_neg_skew(M, i, j, x, y, z):
    """``M[i:i+3, j:j+3] = −[(x, y, z)×]``."""
    M[i, j + 1], M[i, j + 2] = z, -y
    M[i + 1, j], M[i + 1, j + 2] = -z, x
    M[i + 2, j], M[i + 2, j + 1] = y, -x


@numba.njit(cache=True)
def correct_position_kernel(P, nu, l_n, Rm, valid, gate, x, nis, accepted):
    """χ²-gated Joseph-form update with a lever-arm position fix, in place, for ``R`` runs.

    The measurement of :func:`correct` with ``z = −nu`` (estimate − fix) and
    ``H = [I₃, 0, −[l_n×], 0, 0, I₃]``, written out because the products dominate:
    ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``, ``x = K z``,
    ``P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` (the tests check that both agree).

    Parameters (R runs): ``P (R, 18, 18)`` updated where accepted; ``nu (R, 3)`` innovation fix −
    predicted fix, NED m; ``l_n (R, 3)`` lever arm in NED, m; ``Rm (R, 3, 3)`` white fix covariance;
    ``valid (R,)``; ``gate`` χ² threshold. Outputs: ``x (R, 15)`` (zero where not accepted),
    ``nis (R,)`` (NaN without a fix), ``accepted (R,)``. Returns ``(run, state)`` of the first
    updated covariance whose Cholesky factorization fails, else ``(−1, −1)``.
    """
    n = N_STATES
    PHt, K, MHt = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    S, Si = np.zeros((3, 3)), np.zeros((3, 3))
    M, L = np.zeros((n, n)), np.zeros((n, n))
    bad_run, bad_state = -1, -1
    for r in range(P.shape[0]):
        x[r, :] = 0.0
        accepted[r] = False
        nis[r] = np.nan
        if not valid[r]:
            continue
        _times_ht(P[r], l_n[r], PHt)  # P Hᵀ
        for j in range(3):  # S = H (P Hᵀ) + R: rows p, −[l×] ψ, e of P Hᵀ
            b0, b1, b2 = PHt[6, j], PHt[7, j], PHt[8, j]
            S[0, j] = PHt[0, j] - (l_n[r, 1] * b2 - l_n[r, 2] * b1) + PHt[15, j] + Rm[r, 0, j]
            S[1, j] = PHt[1, j] - (l_n[r, 2] * b0 - l_n[r, 0] * b2) + PHt[16, j] + Rm[r, 1, j]
            S[2, j] = PHt[2, j] - (l_n[r, 0] * b1 - l_n[r, 1] * b0) + PHt[17, j] + Rm[r, 2, j]
        if not _inverse3(S, Si):
            continue
        z0, z1, z2 = -nu[r, 0], -nu[r, 1], -nu[r, 2]  # z = estimate − fix
        q = 0.0
        for i in range(3):
            q += (z0 * Si[0, i] + z1 * Si[1, i] + z2 * Si[2, i]) * (z0, z1, z2)[i]
        nis[r] = q  # νᵀ S⁻¹ ν
        if not q <= gate:
            continue
        accepted[r] = True
        for i in range(n):  # K = P Hᵀ S⁻¹, x = K z
            for j in range(3):
                K[i, j] = PHt[i, 0] * Si[0, j] + PHt[i, 1] * Si[1, j] + PHt[i, 2] * Si[2, j]
            x[r, i] = K[i, 0] * z0 + K[i, 1] * z1 + K[i, 2] * z2
        _joseph_run(P[r], PHt, K, l_n[r], Rm[r], M, MHt)
        if bad_run < 0:
            bad_state = _cholesky_fails(P[r], L)
            if bad_state >= 0:
                bad_run = r
    return bad_run, (bad_state if bad_run >= 0 else -1)


def heading_row(C_nb: ArrayLike) -> Array:
    """``H_ψ (…, 3)``: the yaw error of ``Ĉ = (I + [ψ×]) C`` per unit ψ (first order),
    ``δyaw = ψ_D − C20 (ψ_N C00 + ψ_E C10) / (C00² + C10²)`` (yaw = atan2(C10, C00))."""
    C = np.asarray(C_nb, dtype=np.float64)
    d = C[..., 0, 0] ** 2 + C[..., 1, 0] ** 2
    return np.stack(
        [-C[..., 2, 0] * C[..., 0, 0] / d, -C[..., 2, 0] * C[..., 1, 0] / d, np.ones_like(d)], -1
    )


@numba.njit(cache=True)
def correct_heading_kernel(P, q, hdg, r_var, gate, x, nu, nis, accepted):
    """χ²-gated Joseph-form update with a heading (yaw) measurement, in place, for ``R`` runs.

    ``z = yaw(q̂) − hdg`` (wrapped to ±π) ``= H x + v``, ``H`` nonzero on ψ only
    (:func:`heading_row`), ``var v = r_var``; ``S = H P Hᵀ + r``, ``K = P Hᵀ / S``,
    ``P = P − (P Hᵀ)(P Hᵀ)ᵀ / S`` (the Joseph form ``(I − K H) P (I − K H)ᵀ + K r Kᵀ`` at the
    optimal gain, written symmetric).
    ``hdg`` NaN: no measurement for that run. Outputs ``x (R, n)`` (zero where not accepted),
    ``nu (R,)`` the innovation ``hdg − yaw(q̂)`` (NaN without a measurement), ``nis (R,)``,
    ``accepted (R,)``. Returns ``(run, state)`` of the first updated covariance whose Cholesky
    factorization fails, else ``(−1, −1)``.
    """
    n = P.shape[1]
    PHt = np.zeros(n)
    L = np.zeros((n, n))
    bad_run, bad_state = -1, -1
    for r in range(P.shape[0]):
        x[r, :] = 0.0
        accepted[r] = False
        nis[r] = np.nan
        nu[r] = np.nan
        if not math.isfinite(hdg[r]):
            continue
        q0, q1, q2, q3 = q[r, 0], q[r, 1], q[r, 2], q[r, 3]
        c00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
        c10 = 2.0 * (q1 * q2 + q0 * q3)
        c20 = 2.0 * (q1 * q3 - q0 * q2)
        d = c00 * c00 + c10 * c10
        h0, h1, h2 = -c20 * c00 / d, -c20 * c10 / d, 1.0
        yaw = math.atan2(c10, c00)
        z = yaw - hdg[r]
        z = math.atan2(math.sin(z), math.cos(z))  # wrapped to ±π
        nu[r] = -z
        for i in range(n):
            PHt[i] = P[r, i, 6] * h0 + P[r, i, 7] * h1 + P[r, i, 8] * h2
        S = PHt[6] * h0 + PHt[7] * h1 + PHt[8] * h2 + r_var
        if not S > 0.0:
            continue
        nis[r] = z * z / S
        if not nis[r] <= gate:
            continue
        accepted[r] = True
        for i in range(n):
            x[r, i] = PHt[i] / S * z
        for i in range(n):
            for k in range(i, n):
                v = P[r, i, k] - PHt[i] * PHt[k] / S
                P[r, i, k] = v
                P[r, k, i] = v
        if bad_run < 0:
            bad_state = _cholesky_fails(P[r], L)
            if bad_state >= 0:
                bad_run = r
    return bad_run, (bad_state if bad_run >= 0 else -1)


@numba.njit(cache=True)
def _joseph_run(P, PHt, K, l, Rm, M, MHt):
    """``P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` in place for one run, as
    ``M = P − K (P Hᵀ)ᵀ`` and ``P = M − (M Hᵀ) Kᵀ + K R Kᵀ`` (symmetric by construction)."""
    n = P.shape[0]
    for i in range(n):
        for k in range(n):
            M[i, k] = P[i, k] - (K[i, 0] * PHt[k, 0] + K[i, 1] * PHt[k, 1] + K[i, 2] * PHt[k, 2])
    _times_ht(M, l, MHt)
    for i in range(n):
        for k in range(i, n):
            s = M[i, k]
            for j in range(3):
                KR = K[i, 0] * Rm[0, j] + K[i, 1] * Rm[1, j] + K[i, 2] * Rm[2, j]
                s += (KR - MHt[i, j]) * K[k, j]
            P[i, k] = s
            P[k, i] = s


@numba.njit(cache=True)
def _times_ht(A, l, out):
    """``out (n, 3) = A Hᵀ`` for ``H = [I₃, 0, −[l×], 0, 0, I₃]``: ``A[:, p] + A[:, ψ] [l×] + A[:, e]``."""
    for i in range(A.shape[0]):
        a0, a1, a2 = A[i, 6], A[i, 7], A[i, 8]
        out[i, 0] = A[i, 0] + a1 * l[2] - a2 * l[1] + A[i, 15]
        out[i, 1] = A[i, 1] - a0 * l[2] + a2 * l[0] + A[i, 16]
        out[i, 2] = A[i, 2] + a0 * l[1] - a1 * l[0] + A[i, 17]


@numba.njit(cache=True)
def _inverse3(S, Si):
    """``Si = S⁻¹`` (adjugate) for a 3×3 ``S``; False if ``det S`` is not positive."""
    det = (
        S[0, 0] * (S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1])
        - S[0, 1] * (S[1, 0] * S[2, 2] - S[1, 2] * S[2, 0])
        + S[0, 2] * (S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0])
    )
    if not det > 0.0:
        return False
    Si[0, 0] = (S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]) / det
    Si[0, 1] = (S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]) / det
    Si[0, 2] = (S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]) / det
    Si[1, 0] = (S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]) / det
    Si[1, 1] = (S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]) / det
    Si[1, 2] = (S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]) / det
    Si[2, 0] = (S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]) / det
    Si[2, 1] = (S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]) / det
    Si[2, 2] = (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) / det
    return True


@numba.njit(cache=True)
def _cholesky_fails(P, L):
    """The pivot at which the Cholesky factorization of ``P (n, n)`` fails (NaN too), else −1."""
    n = P.shape[0]
    for j in range(n):
        d = P[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return j
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return -1


def chi2_gate(probability: float, dof: int) -> float:
    """Innovation gate: the ``probability`` quantile of χ²(dof); reject when ``nis`` exceeds it."""
    return float(chi2.ppf(probability, dof))


# --- divergence guard ------------------------------------------------------------------------


@numba.njit(cache=True)
def _first_not_positive_definite(P):
    """``(run, pivot)`` of the first covariance whose Cholesky factorization fails, else (−1, −1)."""
    L = np.zeros((P.shape[1], P.shape[1]))
    for r in range(P.shape[0]):
        j = _cholesky_fails(P[r], L)
        if j >= 0:
            return r, j
    return -1, -1


def divergence_error(runs: ArrayLike, r: int, t_s: float, state: int, P: Array) -> CosimError:
    """The error that stops a diverged run: which run, when, which state (−1: navigation state)."""
    what = (
        "the navigation state (position, velocity or attitude) is not finite"
        if state < 0
        else f"covariance is not positive definite at state {STATE_NAMES[state]} "
        f"(variance {P[r, state, state]:.3g})"
    )
    return CosimError(f"navigator diverged: run {np.asarray(runs)[r]} at t = {t_s:.3f} s: {what}")


def check_divergence(
    P: Array, t_s: float, runs: ArrayLike, states: dict[str, Array] | None = None
) -> None:
    """Raise :class:`CosimError` if a state is NaN/Inf or a covariance is not positive definite.

    Parameters
    ----------
    P : (R, n, n) covariance (Cholesky-tested run by run).
    t_s : simulation time, s.
    runs : (R,) global run indices (for the message).
    states : navigation arrays ``name -> (R, ...)`` checked for NaN/Inf.
    """
    for a in (states or {}).values():
        bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
        if bad.any():
            raise divergence_error(runs, int(np.argmax(bad)), t_s, -1, P)
    r, i = _first_not_positive_definite(P)
    if r >= 0:
        raise divergence_error(runs, r, t_s, i, P)
