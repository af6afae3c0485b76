"""Integrity monitor: VPL/LPL of the protected point with GBAS and while coasting (paper III).

**The protected point** (``[integrity] protected_point``) is the navigator's reference point,
the IMU at the CG (``"cg"``, the default: the position the navigator outputs and the guidance
flies), or the GBAS antenna (``"antenna"``). Its errors are what MI/HMI are scored on; the other
point's errors are reported beside them. ``docs/integrity.md`` explains the choices below.

**At the antenna** — the point the GBAS fixes measure — with an accepted fix (after the EKF's χ²
gate) the protection level is GBAS's, ``PL = max(PL_H0, PL_H1)`` (DO-253, Annex 10 App. B
3.6.5.5), raised to ``K_ffmd·σ_ant`` where the navigator's own antenna σ is larger. Without an
accepted fix the INS coasts and eq. (5) applies, seeded with the GBAS density of the last fix
(section III.B)::

    PL_INS(t) = max|b| + max( K_ffmd·max σ ,  PL_fix + K_md·(max σ − σ_fix) )      (eq. 5)

the maxima over the coast so far (monotone through an outage); the second branch carries the
fix's H1 bound. The vertical axis is DO-253's: ``s_vert = s_v + s_x·tan(GPA)``, i.e. the error
``e_up + e_along·tan(GPA)`` (Annex 10 App. B 3.6.5.5.1), the lateral one is right of the course.
σ of the coast comes from one of three methods (all three are computed; ``[integrity] method``
and ``analytic_seed`` choose the one that raises the alerts):

``ekf``
    ``σ²(t) = σ_ant²(t) + max(0, σ_fix² − σ_ant²(t_fix))``: the navigator's covariance of the
    antenna, with the position variance at the fix inflated to the GBAS overbound. Bias term
    ``b(t) = ½ Δt² ρ √λmax(P_ba)`` (``ρ = min(1, λmax(P_ba)/σ_ba,prior²)``): the part of the
    accelerometer bias the updates have not removed, carried without Gauss–Markov decay as a
    deterministic offset (the EKF takes the 100 s-correlated GBAS errors as partly white and
    cannot tell a slow fix error from a bias on short windows).
``analytic_paper`` (``method = "analytic"``, ``analytic_seed = "paper-literal"``)
    The paper's diffusion model (eq. 7–15) as the paper seeds it (Fig. 1–2): the averaged
    accelerometer bias of K IMUs, ``b1(0) ~ N(0, (1e-3 m/s²)²/K)``, ``v(0) = 0``, integrated
    twice; ``σ² = σ_fix² + Var h(Δt)`` (the GBAS density convolved, section III.B); the same
    model for both axes, no tilt coupling, as the paper.
``analytic_ekf`` (``analytic_seed = "ekf"``)
    The same diffusion model seeded from the navigator's covariance at the last fix
    (λmax(P_ba), P_vv, |cov(p, v)|); for the horizontal channels it adds the tilt–gyro chain the
    paper leaves out (its section III treats the VPL only): ``θ̇ = b_g + w_g``, ``v̇ = g θ + b_a
    + w_a``, seeded with the tilt and gyro-bias variances. The vertical adds ``tan²(GPA)`` times
    the along-track chain. Seeds are taken uncorrelated (the filter's negative tilt/bias
    correlations would only reduce the sum).

``[integrity] sigma_b1_reading`` says how the analytic chains read the IMU's σ_b1: the
stationary standard deviation (driving PSD ``2σ²/τ``, cosim's IMU model) or eq. (7) as printed
(``db1 = −b1/τ dt + σ_b1 dB``: driving PSD σ², stationary σ·√(τ/2)).

**At the CG**: the CG error is the antenna error minus the lever-arm error ``Δl = (Ĉ − C) l_b``.
Heading is all but unobservable on a straight approach (σ_ψ reaches tens of degrees with a MEMS
gyro), so the heading part is bounded without the small-angle assumption: with ``|ψ| ≤ ψ_max =
K_ffmd σ_ψ`` (σ_ψ the navigator's, at most π), ``|wᵀ Δl| ≤ max_{|ψ|≤ψ_max} |wᵀ (I − R_D(−ψ))
l̂|`` (a rotation about the down axis of the estimated lever arm ``l̂ = Ĉ l_b``), plus ``K_ffmd``
times the (small, linear) tilt part, plus ``(1 − e^{−σ_ψ²/2}) |w_hᵀ l̂_h|`` because the CG
estimate takes the lever arm's conditional mean (``ekf.lever_arm_mean``). By the triangle
inequality and a union bound, ``PL_cg = PL_ant + B`` bounds the CG error with at most the integrity risk of both terms. While
coasting ``B`` also covers the lever arm's rotation since the fix (``2 sin(ψ_max/2) |l̂ − l̂_fix|``,
attitude changes in turbulence or turns), for either protected point, and ``B`` is a running
maximum, so the PL stays monotone.

References: Grosch, Belabbas & Meurer (NAVITEC 2010) eq. (4)–(15); RTCA DO-253 / Annex 10 App. B
3.6.5.5 (protection levels, s_vert); Groves 2nd ed. eq. 2.174-type lever-arm relations. Scoring
against the truth: ``cosim.nav.scoring``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cosim.approach import Fas
from cosim.authorities import K_FFMD, K_MD, PAPER_FIG1_B1_0_SIGMA_MPS2
from cosim.geo import G0_MPS2
from cosim.nav._kernels import integrity as _k

if TYPE_CHECKING:
    from cosim.scenario import Scenario
    from cosim.sensors.imu_model import ImuErrorModel

Array = NDArray[np.float64]


class Method(StrEnum):
    """How σ_V of a coast is found."""

    EKF = "ekf"
    ANALYTIC = "analytic"


def k_multipliers(
    reference_receivers: int, k_ffmd: float | None = None, k_md: float | None = None
) -> tuple[float, float]:
    """``(K_ffmd, K_md)``: the given values, else the CAT I table for M receivers
    (``cosim.authorities``; M = 1 has no H1 multiplier)."""
    if reference_receivers not in K_MD:
        raise ValueError(f"gbas.reference_receivers = {reference_receivers}: allowed 2, 3 or 4")
    ffmd, md = K_FFMD[reference_receivers], K_MD[reference_receivers]
    return (ffmd if k_ffmd is None else float(k_ffmd)), (md if k_md is None else float(k_md))


# --- the analytic diffusion model (eq. 7–15) ---------------------------------------------------


@dataclass(frozen=True)
class AccelDiffusion:
    """The fused accelerometer error of ``count`` averaged IMUs, one axis (eq. 12–15).

    ``gm_sigma_mps2`` is the stationary std of one IMU's Gauss–Markov bias (driving PSD
    ``2σ²/τ``); ``noise_density_mps2_rthz`` its white noise; ``b0_sigma_mps2`` / ``b0_mean_mps2``
    the initial b1 of one accelerometer at the start of the coast (paper Fig. 1: N(0, 1e-3²));
    ``v0_sigma_mps`` the velocity error at the start (the paper assumes 0).
    """

    gm_sigma_mps2: float
    gm_tau_s: float
    count: int = 1
    noise_density_mps2_rthz: float = 0.0
    b0_sigma_mps2: float = 1e-3
    b0_mean_mps2: float = 0.0
    v0_sigma_mps: float = 0.0

    @property
    def q_b_m2ps5(self) -> float:
        """Driving PSD of the *averaged* bias: ``2σ²/(τK)`` (eq. 15: diffusion ÷ K)."""
        return 2.0 * self.gm_sigma_mps2**2 / (self.gm_tau_s * self.count)

    @property
    def q_v_m2ps3(self) -> float:
        """PSD of the averaged white noise, a velocity random walk: ``N²/K``."""
        return self.noise_density_mps2_rthz**2 / self.count


def gm_chain_moments(
    t_s: ArrayLike, tau_s: float, q_b: float, q_v: float, mean0: ArrayLike, cov0: ArrayLike
) -> tuple[Array, Array]:
    """Exact mean and covariance of ``x = [b, v, h]``: ``db = −b/τ dt + √q_b dB``, ``dv = b dt +
    √q_v dW``, ``dh = v dt`` (eq. 7, integrated twice).

    Parameters
    ----------
    t_s : (N,) times since the start [s].
    tau_s : correlation time τ [s]; q_b : bias driving PSD [m²/s⁵]; q_v : velocity white-noise PSD
        [m²/s³].
    mean0 : (3,) initial mean [m/s², m/s, m]; cov0 : (3, 3) initial covariance.

    Returns
    -------
    mean (N, 3), cov (N, 3, 3): ``m = Φ m0``, ``P = Φ P0 Φᵀ + ∫Φ Q Φᵀ`` (Lyapunov), by Van Loan.
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    a = np.array([[-1.0 / tau_s, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    q = np.diag([q_b, q_v, 0.0])
    m = np.zeros((t.size, 6, 6))
    m[:, :3, :3] = -a * t[:, None, None]  # Van Loan (1978): expm([[−A, Q], [0, Aᵀ]] t)
    m[:, :3, 3:] = q * t[:, None, None]
    m[:, 3:, 3:] = a.T * t[:, None, None]
    e = scipy.linalg.expm(m)
    phi = np.swapaxes(e[:, 3:, 3:], -1, -2)  # Φ = (e22)ᵀ
    qd = phi @ e[:, :3, 3:]  # ∫ Φ Q Φᵀ = Φ · e12
    qd = 0.5 * (qd + np.swapaxes(qd, -1, -2))
    mean = phi @ np.asarray(mean0, dtype=np.float64)
    cov = phi @ np.asarray(cov0, dtype=np.float64) @ np.swapaxes(phi, -1, -2) + qd
    return mean, cov


# --- the analytic chains, discretized once per monitor ---------------------------------------


def chain_matrices(
    accel: AccelDiffusion,
    gyro_gm_sigma_radps: float,
    gyro_gm_tau_s: float,
    gyro_noise_density_radps_rthz: float,
    reading: str,
    dt_s: float,
    gravity_mps2: float = G0_MPS2,
) -> tuple[Array, Array, Array, Array]:
    """Exact one-epoch ``(Φ, Q_d)`` of the vertical chain ``[b_a, v, h]`` (3 × 3) and of the
    horizontal chain ``[b_g, θ, b_a, v, p]`` (5 × 5), both of the averaged (fused) IMU.

    ``θ̇ = b_g + w_g``, ``v̇ = g θ + b_a + w_a``, ``ṗ = v``; the biases first-order Gauss–Markov
    (eq. 2), their driving PSD ``2σ²/τ`` (``reading = "stationary"``) or σ² (``"diffusion"``,
    eq. (7) as printed). Van Loan (1978) with ``scipy.linalg.expm``.
    """
    if reading not in READINGS:
        raise ValueError(f"sigma_b1 reading {reading!r}: allowed {', '.join(READINGS)}")

    def q(sigma: float, tau: float) -> float:
        return 2.0 * sigma**2 / tau if reading == "stationary" else sigma**2

    q_ba, q_bg = q(accel.gm_sigma_mps2, accel.gm_tau_s), q(gyro_gm_sigma_radps, gyro_gm_tau_s)
    a3 = np.array([[-1.0 / accel.gm_tau_s, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    q3 = np.diag([q_ba, accel.q_v_m2ps3, 0.0])
    a5 = np.zeros((5, 5))
    a5[0, 0], a5[1, 0] = -1.0 / gyro_gm_tau_s, 1.0
    a5[2, 2], a5[3, 1], a5[3, 2], a5[4, 3] = -1.0 / accel.gm_tau_s, gravity_mps2, 1.0, 1.0
    q5 = np.diag([q_bg, gyro_noise_density_radps_rthz**2, q_ba, accel.q_v_m2ps3, 0.0])
    out = []
    for a, qc in ((a3, q3), (a5, q5)):
        n = a.shape[0]
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n], m[:n, n:], m[n:, n:] = -a * dt_s, qc * dt_s, a.T * dt_s
        e = scipy.linalg.expm(m)
        phi = e[n:, n:].T
        qd = phi @ e[:n, n:]
        out += [np.ascontiguousarray(phi), np.ascontiguousarray(0.5 * (qd + qd.T))]
    return out[0], out[1], out[2], out[3]


READINGS = ("stationary", "diffusion")


# --- the monitor -------------------------------------------------------------------------------

PL_METHODS = ("ekf", "analytic_paper", "analytic_ekf")  # the columns of IntegrityEpoch.levels


def pl_method(method: str, analytic_seed: str) -> str:
    """The :data:`PL_METHODS` name of ``[integrity] method`` and ``analytic_seed``."""
    if method == Method.EKF:
        return "ekf"
    return "analytic_paper" if analytic_seed == "paper-literal" else "analytic_ekf"


@dataclass(frozen=True)
class IntegrityEpoch:
    """The monitor's output at one epoch, per run (all shape (R,) unless said).

    ``vpl_m``/``lpl_m`` protection levels of the chosen method at the protected point [m]
    (+inf before the first fix); ``vpl_alert`` / ``lpl_alert`` PL > AL; ``coasting`` no
    accepted fix this epoch; ``coast_s`` time since the last accepted fix [s] (0 with one, +inf
    before the first); ``levels (R, 3, 2)`` every method's (:data:`PL_METHODS`) VPL and LPL.
    """

    vpl_m: Array
    lpl_m: Array
    vpl_alert: NDArray[np.bool_]
    lpl_alert: NDArray[np.bool_]
    coasting: NDArray[np.bool_]
    coast_s: Array
    levels: Array


class IntegrityMonitor:
    """VPL/LPL of R runs at the protected point, epoch by epoch (module docstring).

    Parameters
    ----------
    method : :data:`PL_METHODS` name of the method that raises the alerts.
    k_ffmd, k_md : GBAS fault-free and H1 multipliers (:func:`k_multipliers`).
    course_rad : true course of the FAS [rad]; gpa_rad : its glide path angle [rad].
    accel : the fused accelerometer model (of the K-IMU average, count 1) of the analytic chains.
    gyro : ``(gm_sigma_radps, gm_tau_s, noise_density_radps_rthz)`` of the fused gyro.
    imu_count : K (the paper's seed is ``(1e-3 m/s²)² / K``).
    dt_epoch_s : the interval the monitor is stepped at [s] (the chains advance by it).
    protected_point : "cg" (the navigator's reference point) or "antenna".
    reading : how the analytic chains read σ_b1 (:data:`READINGS`).
    ba_prior_sigma_mps2 : prior std of the navigator's accelerometer-bias states [m/s²] for the
        ekf bias term's ρ; None takes ρ = 1 (no credit for observed bias).
    """

    def __init__(
        self,
        method: str,
        k_ffmd: float,
        k_md: float,
        course_rad: float,
        gpa_rad: float,
        accel: AccelDiffusion,
        gyro: tuple[float, float, float],
        imu_count: int,
        dt_epoch_s: float,
        protected_point: str = "cg",
        reading: str = "stationary",
        ba_prior_sigma_mps2: float | None = None,
    ) -> None:
        if method not in PL_METHODS:
            raise ValueError(f"integrity method {method!r}: allowed {', '.join(PL_METHODS)}")
        if protected_point not in ("cg", "antenna"):
            raise ValueError(f"protected point {protected_point!r}: allowed 'cg' or 'antenna'")
        if not dt_epoch_s > 0.0:
            raise ValueError(f"dt_epoch_s = {dt_epoch_s!r} must be > 0")
        self.method, self.protected_point = method, protected_point
        self.k_ffmd, self.k_md = float(k_ffmd), float(k_md)
        self.dt_epoch_s = float(dt_epoch_s)
        c, self.tan_gpa = course_rad, math.tan(gpa_rad)
        u_x = np.array([np.cos(c), np.sin(c), 0.0])  # along the course (forward)
        u_y = np.array([-np.sin(c), np.cos(c), 0.0])  # right of the course
        w_v = np.array([0.0, 0.0, -1.0]) + self.tan_gpa * u_x  # e_up + e_along · tan(GPA)
        self.directions = np.ascontiguousarray(np.stack([w_v, u_y, u_x]))
        self.ba_prior_var = None if ba_prior_sigma_mps2 is None else ba_prior_sigma_mps2**2
        self.b1_0_var = PAPER_FIG1_B1_0_SIGMA_MPS2**2 / imu_count  # paper Fig. 1, ÷ K
        self._chains = chain_matrices(accel, *gyro, reading, self.dt_epoch_s)
        self._state = _k.initial_state(0)

    @classmethod
    def from_scenario(cls, scenario: Scenario, fused_model: ImuErrorModel) -> IntegrityMonitor:
        """From the scenario (``[integrity]``, ``[gbas]``, ``[approach]``, ``[imu] count``,
        ``[navigator] output_rate_hz``) and the fused IMU model the navigator assumes
        (``cosim.nav.fusion.fused_error_model``: per body axis, already of the K-IMU average).
        The chains take the worst axis (largest σ and noise, shortest τ)."""
        k_ffmd, k_md = k_multipliers(
            scenario.gbas.reference_receivers, scenario.gbas.k_ffmd, scenario.gbas.k_md
        )
        fa, fg = fused_model.accel, fused_model.gyro
        sigma = float(np.max(fa.gm_sigma_u))
        accel = AccelDiffusion(
            gm_sigma_mps2=sigma,
            gm_tau_s=float(np.min(fa.gm_tau_s)),
            noise_density_mps2_rthz=float(np.max(fa.white_density_u_rthz)),
        )
        gyro = (
            float(np.max(fg.gm_sigma_u)),
            float(np.min(fg.gm_tau_s)),
            float(np.max(fg.white_density_u_rthz)),
        )
        fas = Fas.from_config(scenario.approach)
        integ = scenario.integrity
        return cls(
            pl_method(integ.method, integ.analytic_seed),
            k_ffmd,
            k_md,
            fas.course_rad,
            fas.gpa_rad,
            accel,
            gyro,
            scenario.imu.count,
            1.0 / scenario.navigator.output_rate_hz,
            integ.protected_point,
            integ.sigma_b1_reading,
            float(np.max(np.hypot(fa.gm_sigma_u, fa.bias_sigma_u))),  # P_ba's prior: both parts
        )

    def step(
        self,
        t_s: float,
        fix_accepted: ArrayLike,
        gbas_vpl_m: ArrayLike,
        gbas_lpl_m: ArrayLike,
        gbas_sigma_vert_m: ArrayLike,
        gbas_sigma_lat_m: ArrayLike,
        P: ArrayLike,
        lever_n_m: ArrayLike,
        val_m: ArrayLike,
        lal_m: ArrayLike,
        lever_jac_n_m: ArrayLike | None = None,
    ) -> IntegrityEpoch:
        """One epoch.

        Parameters
        ----------
        t_s : simulation time [s] (a whole number of ``dt_epoch_s`` after the last fix).
        fix_accepted : bool, scalar or (R,): the navigator applied a GBAS fix at this epoch
            (available *and* through the EKF's χ² gate).
        gbas_vpl_m, gbas_lpl_m : scalar or (R,) max(H0, H1) protection levels of the fix [m]
            (ignored without a fix; NaN allowed there).
        gbas_sigma_vert_m, gbas_sigma_lat_m : scalar or (R,) overbounding σ of the fix [m].
        P : (R, 15, 15) navigator covariance after this epoch's update (15-state order).
        lever_n_m : (3,) or (R, 3) estimated lever arm ``Ĉ_nb l_b`` from the IMU to the GBAS
            antenna, NED [m].
        val_m, lal_m : scalar or (R,) alert limits at the protected point's estimated position.
        lever_jac_n_m : (3,) or (R, 3) the lever arm of the fix's measurement row, NED [m]
            (``Navigator.jacobian_lever_arm_n_m``: the antenna's ``H P Hᵀ``); None: ``lever_n_m``.
        """
        P = np.ascontiguousarray(P, dtype=np.float64)
        r = P.shape[0]
        lever = np.broadcast_to(np.asarray(lever_n_m, np.float64), (r, 3))
        jac = lever if lever_jac_n_m is None else np.asarray(lever_jac_n_m, np.float64)
        pl, alert, coast_s = self.steps(
            np.array([float(t_s)]),
            _per_run(fix_accepted, r, np.bool_)[None],
            _pair(gbas_vpl_m, gbas_lpl_m, r)[None],
            _pair(gbas_sigma_vert_m, gbas_sigma_lat_m, r)[None],
            P[None],
            lever[None],
            np.broadcast_to(jac, (r, 3))[None],
            _pair(val_m, lal_m, r)[None],
        )
        return self.epoch(pl[0], alert[0], coast_s[0])

    def steps(
        self,
        t_s: Array,
        fix_accepted: NDArray[np.bool_],
        gbas_pl_m: Array,
        gbas_sigma_m: Array,
        P: Array,
        lever_n_m: Array,
        lever_jac_n_m: Array,
        al_m: Array,
    ) -> tuple[Array, NDArray[np.bool_], Array]:
        """``N`` epochs in turn, each as :meth:`step` (one kernel call).

        ``t_s (N,)``; ``fix_accepted (N, R')``; ``gbas_pl_m``, ``gbas_sigma_m`` ``(N, R', 2)``
        (vertical, lateral) [m]; ``P (N, R, 15, 15)``; ``lever_n_m``, ``lever_jac_n_m (N, R, 3)``
        [m, NED]; ``al_m (N, R', 2)`` (VAL, LAL) [m]; ``R'`` is 1 (the same for every run) or ``R``.
        Returns every method's protection levels ``(N, R, 3, 2)`` [m], the chosen method's
        alerts ``(N, R, 2)`` and the coast times ``(N, R)`` [s] (:meth:`epoch` reads one).
        """
        P = np.ascontiguousarray(P, dtype=np.float64)
        if self._state.shape[0] != P.shape[1]:
            self._state = _k.initial_state(P.shape[1])
        c = np.ascontiguousarray
        pl, alert, coast_s = _k.monitor_steps(
            c(t_s, np.float64),
            c(fix_accepted, np.bool_),
            c(gbas_pl_m, np.float64),
            c(gbas_sigma_m, np.float64),
            P,
            c(lever_n_m, np.float64),
            c(lever_jac_n_m, np.float64),
            c(al_m, np.float64),
            self._state,
            self.directions,
            self.k_ffmd,
            self.k_md,
            -1.0 if self.ba_prior_var is None else self.ba_prior_var,
            self.protected_point == "cg",
            self.b1_0_var,
            self.dt_epoch_s,
            *self._chains,
            self.tan_gpa,
            PL_METHODS.index(self.method),
        )
        return pl, alert, coast_s

    def epoch(self, pl: Array, alert: NDArray[np.bool_], coast_s: Array) -> IntegrityEpoch:
        """One epoch's :class:`IntegrityEpoch` from :meth:`steps`' ``pl (R, 3, 2)``, ``alert (R,
        2)`` and ``coast_s (R,)`` at that epoch."""
        m = PL_METHODS.index(self.method)
        return IntegrityEpoch(
            pl[:, m, 0].copy(),
            pl[:, m, 1].copy(),
            alert[:, 0].copy(),
            alert[:, 1].copy(),
            coast_s != 0.0,
            coast_s.copy(),
            pl.copy(),
        )


def _per_run(x: ArrayLike, r: int, dtype: type = np.float64) -> NDArray[Any]:
    """A scalar or (R,) input as a 1-D array of 1 or R values (the kernel reads value 0 of 1)."""
    a: NDArray[Any] = np.ascontiguousarray(np.asarray(x, dtype=dtype).reshape(-1))
    if a.size not in (1, r):
        raise ValueError(f"integrity monitor: an input has {a.size} values for {r} runs")
    return a


def _pair(x: ArrayLike, y: ArrayLike, r: int) -> Array:
    """Two scalar-or-(R,) inputs as ``(R', 2)`` (R' = 1 when both are scalars)."""
    a, b = _per_run(x, r), _per_run(y, r)
    out = np.empty((max(a.size, b.size), 2))
    out[:, 0], out[:, 1] = a, b
    return out
