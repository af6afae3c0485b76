"""Integrity monitor: VPL/LPL with GBAS and while coasting (paper section III).

With a GBAS fix the protection level is GBAS's, ``VPL = max(VPL_H0, VPL_H1)`` (DO-253, DOMAIN.md
1.3); the monitor also bounds the *filtered* solution it scores, ``VPL >= K_ffmd·sqrt(P_DD)``, so a
filter whose own covariance exceeds the fix's never goes unprotected. Without a fix the INS coasts
and eq. (5) applies, seeded with the GBAS error density at the last fix (section III.B)::

    VPL_INS(t) = max|b_V| + max( K_ffmd·max σ_V ,  VPL_fix + K_md·(max σ_V − σ_V,fix) )   (eq. 5)

with the maxima over the coast so far, hence monotone non-decreasing through an outage. The
second branch carries the H1 (faulty reference receiver) bound of the last fix through the coast:
its bias stays, its σ_H1 ≥ σ_V,fix grows by at most σ_V − σ_V,fix. σ_V combines the GBAS σ_vert of
the last fix with the inertial growth, by one of two methods:

``ekf``
    ``σ_V²(t) = P_DD(t) + max(0, σ_vert,fix² − P_DD(t_fix))``: the navigator's covariance with
    the position variance at the fix inflated to the GBAS overbound (an additive, uncorrelated
    inflation of δp, which the coast carries unchanged). Bias term (the "unobservable part of the
    bias states"): ``b_V(t) = ½ Δt² · ρ · sqrt(λ_max(P_ba))`` with ``ρ = min(1, λ_max(P_ba) /
    σ_ba,prior²)`` at the fix, Δt the coast time. λ_max bounds the accelerometer-bias variance in
    any direction (so no attitude is needed); ρ is the fraction of the prior bias variance the
    updates have not removed (1 = unobserved). That unobserved part is carried, at one σ and with
    no Gauss–Markov decay, as a deterministic offset on top of its Gaussian share in P: the EKF
    takes the time-correlated (100 s smoothed) GBAS errors as white and cannot tell a slow fix
    error from a bias on short windows, so its Gaussian alone is not trusted for that part.
``analytic``
    The paper's diffusion model (eq. 7–10, 12–15): the fused accelerometer bias of K averaged
    IMUs is a Gauss–Markov process with driving PSD ``2σ²/(τK)`` (σ the stationary std, the
    scenario's convention) plus white noise ``N²/K``, integrated twice; the altitude variance
    from the exact Gaussian moments (matrix exponential, Van Loan), convolved with the GBAS
    density: ``σ_V² = σ_vert,fix² + σ_h²(Δt)``; bias ``|E h(Δt)|`` from a non-centred initial b1.
    Lateral: the same model for the horizontal accelerometer (no tilt coupling, as the paper).

LPL is the same with the lateral direction (right of the FAS course) and σ_lat.

References: Grosch, Belabbas & Meurer (NAVITEC 2010) eq. (4)–(15); RTCA DO-253 / Annex 10
App. B 3.6.5.5 (protection levels). Scoring against the truth: ``cosim.nav.scoring``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cosim.approach import Fas
from cosim.authorities import K_FFMD, K_MD, PAPER_FIG1_B1_0_SIGMA_MPS2
from cosim.errors import InputError

if TYPE_CHECKING:
    from cosim.scenario import Scenario
    from cosim.sensors.imu_model import ImuErrorModel

Array = NDArray[np.float64]

ANALYTIC_TABLE_DT_S = 0.05  # σ_h² tabulated every 50 ms; linear in σ² over-bounds (σ² is convex)
ANALYTIC_TABLE_MAX_S = 900.0  # beyond it the analytic PL is +inf (alert)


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
        raise InputError(f"gbas.reference_receivers = {reference_receivers}: allowed 2, 3 or 4")
    ffmd, md = K_FFMD[reference_receivers], K_MD[reference_receivers]
    return (ffmd if k_ffmd is None else float(k_ffmd)), (md if k_md is None else float(k_md))


# --- the analytic diffusion model (eq. 7–15) ---------------------------------------------------


@dataclass(frozen=True)
class AccelDiffusion:
    """The fused accelerometer error of ``count`` averaged IMUs, one axis (eq. 12–15).

    The analytic method's own reduction of the IMU noise model (``ImuErrorModel``) to the
    paper's scalar diffusion, with the initial conditions of a coast; the monitor builds it from
    the fused model in :meth:`IntegrityMonitor.from_scenario`.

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


def coast_error_table(model: AccelDiffusion, dt_s: float, n: int) -> tuple[Array, Array]:
    """``(|E h|, Var h)`` of one axis at coast times ``k·dt_s``, k = 0 … n−1, averaged model.

    The K accelerometers start independent: the mean of their initial b1 is ``b0_mean``, its
    variance ``b0_sigma²/K``; the velocity error starts at ``N(0, v0_sigma²)``. Exact
    recursion ``m ← Φ m``, ``P ← Φ P Φᵀ + Q_d`` with the one-step Φ, Q_d of
    :func:`gm_chain_moments` (one matrix exponential instead of n).
    """
    cov = np.diag([model.b0_sigma_mps2**2 / model.count, model.v0_sigma_mps**2, 0.0])
    mean = np.array([model.b0_mean_mps2, 0.0, 0.0])
    phi_m, qd = gm_chain_moments(
        [dt_s], model.gm_tau_s, model.q_b_m2ps5, model.q_v_m2ps3, np.eye(3), np.zeros((3, 3))
    )
    return _moment_recursion(phi_m[0], qd[0], mean, cov, n)  # mean0 = I gives Φ itself


@numba.njit(cache=True)
def _moment_recursion(phi, qd, mean, cov, n):  # noqa: ANN001, ANN202
    """``(|m_h|, P_hh)`` of ``m ← Φ m``, ``P ← (Φ P) Φᵀ + Q_d`` for n steps (3-state chain)."""
    bias, var = np.empty(n), np.empty(n)
    m, P, FP = mean.copy(), cov.copy(), np.empty((3, 3))
    for k in range(n):
        bias[k], var[k] = abs(m[2]), P[2, 2]
        m = phi @ m
        for i in range(3):
            for j in range(3):
                FP[i, j] = phi[i, 0] * P[0, j] + phi[i, 1] * P[1, j] + phi[i, 2] * P[2, j]
        for i in range(3):
            for j in range(3):
                P[i, j] = (
                    FP[i, 0] * phi[j, 0] + FP[i, 1] * phi[j, 1] + FP[i, 2] * phi[j, 2] + qd[i, j]
                )
    return bias, var


# --- the monitor -------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntegrityEpoch:
    """The monitor's output at one epoch, per run (all shape (R,)).

    ``vpl_m``/``lpl_m`` protection levels [m] (+inf before the first fix); ``vpl_alert`` /
    ``lpl_alert`` PL > AL; ``coasting`` no GBAS fix this epoch; ``coast_s`` time since the last
    fix [s] (0 with a fix, +inf before the first).
    """

    vpl_m: Array
    lpl_m: Array
    vpl_alert: NDArray[np.bool_]
    lpl_alert: NDArray[np.bool_]
    coasting: NDArray[np.bool_]
    coast_s: Array


@numba.njit(cache=True)
def coast_protection_level(
    max_bias_m: Array,
    max_sigma_m: Array,
    pl_fix_m: Array,
    sigma_fix_m: Array,
    k_ffmd: float,
    k_md: float,
) -> Array:
    """eq. (5) with the last fix's H1 bound carried through the coast (module docstring).

    Scalars or arrays of one shape: the maxima of |b| and σ over the coast so far [m], the PL and
    σ of the last fix [m].
    """
    h1 = pl_fix_m + k_md * (max_sigma_m - sigma_fix_m)
    return max_bias_m + np.maximum(k_ffmd * max_sigma_m, h1)  # eq. (5)


class IntegrityMonitor:
    """VPL/LPL of R runs, epoch by epoch (eq. 4–5); holds the last fix and the coast maxima.

    Parameters
    ----------
    method : "ekf" or "analytic" (module docstring).
    k_ffmd, k_md : GBAS fault-free and H1 multipliers (:func:`k_multipliers`).
    course_rad : true course of the FAS [rad]; the lateral direction is its right normal in NED.
    accel : the fused accelerometer model; required for "analytic" (vertical and lateral axes).
    ba_prior_sigma_mps2 : prior std of the navigator's fused accelerometer-bias states [m/s²] for
        the ekf bias term's ρ; None takes ρ = 1 (no credit for observed bias).
    """

    def __init__(
        self,
        method: str,
        k_ffmd: float,
        k_md: float,
        course_rad: float,
        accel: AccelDiffusion | None = None,
        ba_prior_sigma_mps2: float | None = None,
    ) -> None:
        if method not in tuple(Method):
            raise InputError(f"integrity.method = {method!r}: allowed 'ekf' or 'analytic'")
        self.method = Method(method)
        if self.method is Method.ANALYTIC and accel is None:
            raise InputError("integrity.method = 'analytic' needs the accelerometer model")
        self.k_ffmd, self.k_md = float(k_ffmd), float(k_md)
        self.u_lat_n = np.array([-np.sin(course_rad), np.cos(course_rad), 0.0])  # right of course
        self.ba_prior_var = None if ba_prior_sigma_mps2 is None else ba_prior_sigma_mps2**2
        self._table_t_s: Array = np.empty(0)
        self._table_bias_m, self._table_var_m2 = self._table_t_s, self._table_t_s
        if self.method is Method.ANALYTIC and accel is not None:
            n = int(round(ANALYTIC_TABLE_MAX_S / ANALYTIC_TABLE_DT_S)) + 1
            self._table_t_s = ANALYTIC_TABLE_DT_S * np.arange(n, dtype=np.float64)
            self._table_bias_m, self._table_var_m2 = coast_error_table(
                accel, ANALYTIC_TABLE_DT_S, n
            )
        self._state = _initial_state(0)  # (R, N_STATE): the last fix and the coast maxima

    @classmethod
    def from_scenario(cls, scenario: Scenario, fused_model: ImuErrorModel) -> IntegrityMonitor:
        """From the scenario (``[integrity]``, ``[gbas]``, ``[approach]``, ``[imu] count``) and
        the fused IMU model the navigator assumes (``cosim.nav.fusion.fused_error_model``: per
        body axis, already of the K-IMU average).

        The analytic model takes the worst axis of the fused model (largest σ and noise, shortest
        τ) for both directions, with count 1 (the fused σ is already ÷√K) and the initial b1
        σ ``integrity.analytic_b1_0_sigma_mps2`` of one accelerometer ÷ √K.
        """
        k_ffmd, k_md = k_multipliers(
            scenario.gbas.reference_receivers, scenario.gbas.k_ffmd, scenario.gbas.k_md
        )
        fused_accel = fused_model.accel
        sigma = float(np.max(fused_accel.gm_sigma_u))
        accel = AccelDiffusion(
            gm_sigma_mps2=sigma,
            gm_tau_s=float(np.min(fused_accel.gm_tau_s)),
            noise_density_mps2_rthz=float(np.max(fused_accel.white_density_u_rthz)),
            b0_sigma_mps2=PAPER_FIG1_B1_0_SIGMA_MPS2 / np.sqrt(scenario.imu.count),
            v0_sigma_mps=0.0,
        )
        course = Fas.from_config(scenario.approach).course_rad
        return cls(scenario.integrity.method, k_ffmd, k_md, course, accel, sigma)

    def step(
        self,
        t_s: float,
        gbas_available: ArrayLike,
        gbas_vpl_m: ArrayLike,
        gbas_lpl_m: ArrayLike,
        gbas_sigma_vert_m: ArrayLike,
        gbas_sigma_lat_m: ArrayLike,
        P: ArrayLike,
        val_m: ArrayLike,
        lal_m: ArrayLike,
    ) -> IntegrityEpoch:
        """One epoch.

        Parameters
        ----------
        t_s : simulation time [s].
        gbas_available : bool, scalar or (R,): a GBAS fix at this epoch.
        gbas_vpl_m, gbas_lpl_m : (R,) max(H0, H1) protection levels of the fix [m] (ignored
            without a fix; NaN allowed there).
        gbas_sigma_vert_m, gbas_sigma_lat_m : (R,) overbounding σ of the fix [m].
        P : (R, 15, 15) navigator covariance after this epoch's update (15-state order).
        val_m, lal_m : scalar or (R,) alert limits [m].

        Each run's arithmetic is scalar, in one numba kernel, so run i is bit-identical
        whatever the batch (DESIGN.md principle 4).
        """
        P = np.asarray(P, dtype=np.float64)
        r = P.shape[0]
        if self._state.shape[0] != r:
            self._state = _initial_state(r)
        vpl, lpl, vpl_alert, lpl_alert, coasting, coast_s = _monitor_step(
            float(t_s),
            _per_run(gbas_available, r, np.bool_),
            _per_run(gbas_vpl_m, r),
            _per_run(gbas_lpl_m, r),
            _per_run(gbas_sigma_vert_m, r),
            _per_run(gbas_sigma_lat_m, r),
            P,
            _per_run(val_m, r),
            _per_run(lal_m, r),
            self._state,
            self.u_lat_n[0],
            self.u_lat_n[1],
            self.k_ffmd,
            self.k_md,
            -1.0 if self.ba_prior_var is None else self.ba_prior_var,
            self.method is Method.ANALYTIC,
            self._table_t_s,
            self._table_bias_m,
            self._table_var_m2,
        )
        return IntegrityEpoch(vpl, lpl, vpl_alert, lpl_alert, coasting, coast_s)


# --- the per-epoch kernel ----------------------------------------------------------------------

# columns of the monitor state (R, N_STATE), per run: the last fix (time, ekf bias rate ρ·√λmax,
# PL, σ and navigator variance of each axis) and the coast maxima of σ and |b| of each axis
T_FIX, BU, PL, SIGMA, P_FIX, MAX_SIGMA, MAX_BIAS = 0, 1, 2, 4, 6, 8, 10
N_STATE = 12


def _initial_state(r: int) -> Array:
    """No fix yet: ``t_fix = -inf`` (every other column 0)."""
    state = np.zeros((r, N_STATE))
    state[:, T_FIX] = -np.inf
    return state


def _per_run(x: ArrayLike, r: int, dtype: type = np.float64) -> NDArray[Any]:
    """A scalar or (R,) input as a 1-D array of 1 or R values (the kernel reads value 0 of 1)."""
    a: NDArray[Any] = np.asarray(x, dtype=dtype).reshape(-1)
    if a.size not in (1, r):
        raise InputError(f"integrity monitor: an input has {a.size} values for {r} runs")
    return a


@numba.njit(cache=True, inline="always")
def _max(a: float, b: float) -> float:
    """``np.maximum`` of two scalars (NaN if either is NaN)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True)
def _lambda_max_sym3(P: Array, i: int, o: int) -> float:
    """λmax of the symmetric part of the 3 × 3 block ``P[i, o:o+3, o:o+3]`` (Smith 1961, closed
    form: the trigonometric solution of the characteristic cubic)."""
    a00, a11, a22 = P[i, o, o], P[i, o + 1, o + 1], P[i, o + 2, o + 2]
    a01 = 0.5 * (P[i, o, o + 1] + P[i, o + 1, o])
    a02 = 0.5 * (P[i, o, o + 2] + P[i, o + 2, o])
    a12 = 0.5 * (P[i, o + 1, o + 2] + P[i, o + 2, o + 1])
    off = a01 * a01 + a02 * a02 + a12 * a12
    if off == 0.0:
        return max(a00, a11, a22)
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    s = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    c = min(1.0, max(-1.0, det / (2.0 * s * s * s)))
    return q + 2.0 * s * math.cos(math.acos(c) / 3.0)


@numba.njit(cache=True)
def _interp_right_inf(x: float, xp: Array, fp: Array) -> float:
    """``np.interp(x, xp, fp, right=inf)`` for one x >= xp[0], the same arithmetic as numpy's."""
    n = xp.size
    if x > xp[n - 1]:
        return math.inf
    if x == xp[n - 1]:
        return fp[n - 1]
    lo, hi = 0, n - 1  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if xp[lo] == x:
        return fp[lo]
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    return slope * (x - xp[lo]) + fp[lo]


@numba.njit(cache=True)
def _monitor_step(
    t_s,
    fix,
    g_vpl,
    g_lpl,
    g_sv,
    g_sl,
    P,
    val,
    lal,
    state,
    u0,
    u1,
    k_ffmd,
    k_md,
    ba_prior_var,
    analytic,
    tab_t,
    tab_bias,
    tab_var,
):  # noqa: ANN001, ANN202
    """One epoch of every run (module docstring, eq. 4–5): update the state (R, N_STATE) in
    place; return vpl, lpl (R,) [m], their alerts, coasting (R,) and the coast time (R,) [s]."""
    R = P.shape[0]
    vpl, lpl, coast_s = np.empty(R), np.empty(R), np.empty(R)
    vpl_alert, lpl_alert, coasting = (
        np.empty(R, np.bool_),
        np.empty(R, np.bool_),
        np.empty(R, np.bool_),
    )
    p, pl_fix, sigma_fix, pl = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    for i in range(R):
        f = fix[min(i, fix.size - 1)]
        st = state[i]
        p[0] = P[i, 2, 2]  # δp_D; the lateral uᵀ P u written out (u has no down part)
        p[1] = u0 * u0 * P[i, 0, 0] + 2.0 * u0 * u1 * P[i, 0, 1] + u1 * u1 * P[i, 1, 1]
        g_pl = (g_vpl[min(i, g_vpl.size - 1)], g_lpl[min(i, g_lpl.size - 1)])
        g_sigma = (g_sv[min(i, g_sv.size - 1)], g_sl[min(i, g_sl.size - 1)])
        for a in range(2):
            pl_fix[a] = _max(g_pl[a], k_ffmd * math.sqrt(p[a]))
            sigma_fix[a] = _max(g_sigma[a], math.sqrt(p[a]))
        if f:  # store the fix; restart the coast maxima (eq. 5's max over [0, T] includes it)
            lam = max(_lambda_max_sym3(P, i, 9), 0.0)  # λmax(P_ba): any direction
            rho = 1.0 if ba_prior_var < 0.0 else min(1.0, lam / ba_prior_var)
            st[T_FIX], st[BU] = t_s, rho * math.sqrt(lam)
            for a in range(2):
                st[PL + a], st[SIGMA + a], st[P_FIX + a] = pl_fix[a], sigma_fix[a], p[a]
                st[MAX_SIGMA + a], st[MAX_BIAS + a] = sigma_fix[a], 0.0
        dt = 0.0 if f else t_s - st[T_FIX]
        seeded = math.isfinite(dt)
        dtc = dt if seeded else 0.0
        if analytic:
            bias = _interp_right_inf(dtc, tab_t, tab_bias)
            var = _interp_right_inf(dtc, tab_t, tab_var)
        else:
            bias = 0.5 * (dtc * dtc) * st[BU]
        for a in range(2):
            if analytic:
                sigma = math.sqrt(st[SIGMA + a] * st[SIGMA + a] + var)
            else:
                sigma = math.sqrt(p[a] + _max(0.0, st[SIGMA + a] * st[SIGMA + a] - st[P_FIX + a]))
            if seeded and not f:
                st[MAX_SIGMA + a] = _max(st[MAX_SIGMA + a], sigma)
                st[MAX_BIAS + a] = _max(st[MAX_BIAS + a], bias)
            if not seeded:
                pl[a] = math.inf
            elif f:
                pl[a] = pl_fix[a]
            else:
                pl[a] = coast_protection_level(
                    st[MAX_BIAS + a], st[MAX_SIGMA + a], st[PL + a], st[SIGMA + a], k_ffmd, k_md
                )
        vpl[i], lpl[i], coasting[i], coast_s[i] = pl[0], pl[1], not f, dt
        vpl_alert[i] = not pl[0] <= val[min(i, val.size - 1)]
        lpl_alert[i] = not pl[1] <= lal[min(i, lal.size - 1)]
    return vpl, lpl, vpl_alert, lpl_alert, coasting, coast_s
