"""The onboard navigator: strapdown + loosely coupled error-state EKF, one stage, batched over runs.

``Navigator.propagate`` integrates the fused IMU increments (bias estimates removed) with the
strapdown of eq. (3) and propagates the error covariance at ``covariance_rate_hz``, whatever
the block length the loop hands over. ``Navigator.update`` takes the GBAS position fix of each
run (with its broadcast covariance mapped to NED), corrects for the GNSS antenna lever arm,
gates the innovation with a χ² test, applies the Joseph-form correction and feeds the error
estimate back into the strapdown and the bias estimates (closed loop), resetting the error state.

Heading consistency: on a straight approach the heading is all but unobservable, and an EKF that
evaluates its Jacobians at its own moving, noisy estimate gains heading information that does not
exist (Huang, Mourikis & Roumeliotis 2008). Two places did so: the lever-arm column of the
update, rotated by the filter's own heading corrections (fixed by ``ekf.antenna_reset`` at each
feedback), and ``F_vψ`` evaluated at the noisy estimated specific force (fixed by
``ekf.jacobian_specific_force``). ``set_imu_model`` changes the process noise per run (FDI).
The GBAS fix errors, correlated over the 100 s smoothing, are three Gauss–Markov states of the
filter (``[navigator] fix_error_tau_s``; 0 treats fixes as white). Without fixes the navigator
coasts on the INS.

Initialisation (documented alignment): the approach starts with an aligned, GBAS-initialised
navigator; ``initial_state_from_truth`` takes the truth at ``t0`` and adds seeded Gaussian
position, velocity and attitude errors with the configured sigmas (``[navigator] init_*``), and
the bias estimates start at zero with the IMU's stationary Gauss–Markov sigma as uncertainty.

Covariance epochs fall on whole IMU steps (``round(imu_rate / covariance_rate_hz)`` steps), so
any block split of the increments gives bit-identical results; the covariance is also brought
to the fix time before each update. The hot paths (strapdown, covariance epoch, update,
feedback) are numba kernels that loop over runs one by one, so run i is bit-identical whatever
the batch; they are tested equal to the readable numpy functions of ``cosim.nav.ekf``.

References: Groves 2nd ed. (2013) ch. 14 (loosely coupled INS/GNSS: closed-loop correction,
position measurement with the antenna lever arm); the paper, section II.C.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import geo
from cosim.nav import ekf
from cosim.nav.strapdown import NavState, _qmul, _radii, _rotvec_quat, mechanize_in_place
from cosim.rng import Source, generator
from cosim.sensors.imu_model import ImuErrorModel

if TYPE_CHECKING:
    from cosim.scenario import Scenario

Array = NDArray[np.float64]


def _axes(x: ArrayLike) -> Array:
    """A per-axis parameter as ``(3,)``."""
    return np.broadcast_to(np.asarray(x, dtype=np.float64), (3,)).copy()


@dataclass(frozen=True)
class InitialSigmas:
    """One-sigma initial errors of the navigator (all (3,)).

    ``pos_ned_m`` (m), ``vel_ned_mps`` (m/s), ``att_rad`` (ψ about N, E, D), ``accel_bias_mps2``
    and ``gyro_bias_radps`` (body axes; the bias estimates start at zero).
    """

    pos_ned_m: Array
    vel_ned_mps: Array
    att_rad: Array
    accel_bias_mps2: Array
    gyro_bias_radps: Array

    def covariance(self) -> Array:
        """The diagonal initial covariance ``P0 (15, 15)``."""
        d = np.concatenate(
            [
                self.pos_ned_m,
                self.vel_ned_mps,
                self.att_rad,
                self.accel_bias_mps2,
                self.gyro_bias_radps,
            ]
        )
        return np.diag(np.asarray(d, dtype=np.float64) ** 2)


@dataclass(frozen=True)
class NavigatorParams:
    """Everything the navigator needs besides its initial state.

    Attributes
    ----------
    imu : the fused IMU's error model the filter assumes (per body axis,
        ``cosim.nav.fusion.fused_error_model``).
    covariance_rate_hz : covariance propagation rate, Hz.
    gate_probability : χ² gate probability of the 3-D position innovation.
    lever_arm_b_m : (3,) GNSS antenna position from the navigation reference point (the CG, to
        which the fused IMU output is referred), body axes, m.
    initial : initial one-sigma errors.
    fix_error_tau_s : correlation time of the GBAS fix errors the filter models, s (0: white).
    heading_aid_sigma_rad : σ of the heading aid's (white) measurement errors, rad.
    """

    imu: ImuErrorModel
    covariance_rate_hz: float
    gate_probability: float
    lever_arm_b_m: Array
    initial: InitialSigmas
    fix_error_tau_s: float = 0.0
    heading_aid_sigma_rad: float = math.radians(2.0)

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, fused_model: ImuErrorModel, *, antenna_b_m: ArrayLike
    ) -> NavigatorParams:
        """From the scenario's ``[navigator]`` section, the fused IMU model and the GNSS antenna's
        lever arm ``antenna_b_m`` (3,) from the CG, body axes [m] (the aircraft's installation at
        the flight's CG: ``cosim.installation.structural_to_body_m``).

        ``fused_model`` is ``cosim.nav.fusion.fused_error_model(...)`` of all K IMUs (parameters
        ``(3,)``). The initial bias uncertainty is the stationary Gauss–Markov sigma and the
        turn-on bias sigma in quadrature.
        """
        nav = scenario.navigator
        a, g = fused_model.accel, fused_model.gyro
        return cls(
            imu=fused_model,
            covariance_rate_hz=float(nav.covariance_rate_hz),
            gate_probability=float(nav.gate_probability),
            lever_arm_b_m=np.asarray(antenna_b_m, dtype=np.float64).reshape(3),
            initial=InitialSigmas(
                pos_ned_m=np.full(3, nav.init_pos_sigma_m),
                vel_ned_mps=np.full(3, nav.init_vel_sigma_mps),
                att_rad=np.radians(np.asarray(nav.init_att_sigma_deg, dtype=np.float64)),
                accel_bias_mps2=_axes(np.hypot(a.gm_sigma_u, a.bias_sigma_u)),
                gyro_bias_radps=_axes(np.hypot(g.gm_sigma_u, g.bias_sigma_u)),
            ),
            fix_error_tau_s=float(nav.fix_error_tau_s),
            heading_aid_sigma_rad=math.radians(nav.heading_aid_sigma_deg),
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


def innovation_covariance(P: Array, l_n: Array, Rm: Array) -> Array:
    """``S = H P Hᵀ + R`` of the antenna position fix, ``(R, 3, 3)`` m².

    ``H = [I₃, 0, −[l_n×], 0, 0, I₃]`` over the 18 error states (position, attitude through the
    lever arm ``l_n (R, 3)`` NED, fix error), ``P (R, 18, 18)``, ``Rm (R, 3, 3)`` the white fix
    covariance. Element-wise over runs (the same sums as the update kernel), so a run's value does
    not depend on its batch.
    """
    l0, l1, l2 = (l_n[:, i, None] for i in range(3))
    a, b, c = P[:, :, 6], P[:, :, 7], P[:, :, 8]  # P's attitude columns, (R, 18)
    PHt = np.stack(  # P Hᵀ, (R, 18, 3): P_p + P_ψ [l×] + P_e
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


class Navigator:
    """Strapdown + error-state EKF for ``R`` runs (closed loop, GBAS position aiding).

    The filter carries the 15 navigation error states and 3 GBAS fix-error states
    (``cosim.nav.ekf``); ``P`` shows the 15 navigation states. The fix-error block starts at the
    first fix of each run, with the fix covariance as its stationary covariance.

    Parameters
    ----------
    params : the navigator's parameters.
    initial : initial navigation state, ``R`` runs.
    P0 : (R, 15, 15) or (15, 15) initial error covariance.
    t0_s : simulation time of ``initial``, s.
    runs : (R,) global run indices, used in error messages (default ``0 … R−1``).
    """

    def __init__(
        self,
        params: NavigatorParams,
        initial: NavState,
        P0: ArrayLike,
        t0_s: float,
        runs: ArrayLike | None = None,
    ) -> None:
        R = initial.runs
        self._params = params
        self._tau_a, self._tau_g = np.empty((R, 3)), np.empty((R, 3))
        self._qc = np.empty((R, 12))
        self.set_imu_model(params.imu)
        self._gate = ekf.chi2_gate(params.gate_probability, 3)
        self._gate_heading = ekf.chi2_gate(params.gate_probability, 1)
        self._lat, self._lon = initial.lat_rad.copy(), initial.lon_rad.copy()
        self._h, self._v, self._q = initial.h_m.copy(), initial.v_n_mps.copy(), initial.q_nb.copy()
        self._b_a, self._b_g = np.zeros((R, 3)), np.zeros((R, 3))
        n, k = ekf.N_STATES, ekf.N_NAV_STATES
        self._P = np.zeros((R, n, n))
        self._P[:, :k, :k] = np.broadcast_to(np.asarray(P0, dtype=np.float64), (R, k, k))
        self._P[:, ekf.FIX, ekf.FIX] = np.eye(3)  # placeholder until the first fix (decoupled)
        self._e = np.zeros((R, 3))  # fix-error estimate, NED m
        self._C_fix = np.tile(np.eye(3), (R, 1, 1))  # its stationary covariance (GM part)
        self._has_fix = np.zeros(R, dtype=bool)
        self._runs = np.arange(R) if runs is None else np.asarray(runs)
        self._t_s = float(t0_s)
        self._dth_prev, self._dv_prev = np.zeros((R, 3)), np.zeros((R, 3))
        self._f_n_sum = np.zeros((R, 3))  # ∫ f_n dt since the last covariance epoch
        self._f_lp = np.zeros((R, 3))  # its low-pass (ekf.SPECIFIC_FORCE_TAU_S) for F
        self._f_lp_started = False
        self._steps = 0  # IMU steps since the last covariance epoch
        self._elapsed_s = 0.0  # their duration
        self._nis_ratio = np.full(R, np.nan)
        self._mark_start()
        ekf.check_divergence(self._P, self._t_s, self._runs, self._nav_arrays())

    def set_antenna_lever_arm(self, lever_arm_b_m: ArrayLike) -> None:
        """The GNSS antenna's lever arm (3,) from the CG [m, body axes] from the next update on
        (the CG moves as fuel burns: the aircraft's weight-and-balance CG)."""
        arm = np.asarray(lever_arm_b_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(arm)):
            raise ValueError(f"set_antenna_lever_arm: {arm} must be finite")
        self._params = replace(self._params, lever_arm_b_m=arm)

    def set_imu_model(self, fused_model: ImuErrorModel) -> None:
        """Use another fused IMU error model from the next covariance step on (e.g. after the
        FDI excluded an IMU: the fused noise grows from K = 3 to K = 2).

        ``fused_model`` is ``cosim.nav.fusion.fused_error_model(model, C_sb, include)``: its
        white-noise densities, Gauss–Markov sigmas and correlation times per body axis, ``(3,)``
        for all runs or ``(R, 3)`` per run (``include (R, K)``). It sets the process-noise PSD
        ``Qc`` and the bias correlation times of each run; the covariance already accumulated is
        kept.
        """
        R = self._qc.shape[0]
        a, g = fused_model.accel, fused_model.gyro
        per_run = {}
        for name, x in (
            ("accel white_density_u_rthz", a.white_density_u_rthz),
            ("gyro white_density_u_rthz", g.white_density_u_rthz),
            ("accel gm_sigma_u", a.gm_sigma_u),
            ("gyro gm_sigma_u", g.gm_sigma_u),
            ("accel gm_tau_s", a.gm_tau_s),
            ("gyro gm_tau_s", g.gm_tau_s),
        ):
            if x.shape not in ((3,), (R, 3)):
                raise ValueError(
                    f"set_imu_model: {name} has shape {x.shape}; need (3,) or (R={R}, 3)"
                )
            per_run[name] = np.broadcast_to(x, (R, 3))
        tau_a, tau_g = per_run["accel gm_tau_s"], per_run["gyro gm_tau_s"]
        # Qc = diag(N_a², N_g², 2σ_a²/τ_a, 2σ_g²/τ_g) per run (ekf.process_noise_psd)
        self._qc[:] = np.concatenate(
            [
                per_run["accel white_density_u_rthz"] ** 2,
                per_run["gyro white_density_u_rthz"] ** 2,
                2.0 * per_run["accel gm_sigma_u"] ** 2 / tau_a,
                2.0 * per_run["gyro gm_sigma_u"] ** 2 / tau_g,
            ],
            axis=1,
        )
        self._tau_a[:], self._tau_g[:] = tau_a, tau_g

    # --- read-only views ----------------------------------------------------------------------

    @property
    def state(self) -> NavState:
        """The current navigation estimate (a copy)."""
        return NavState(
            self._lat.copy(), self._lon.copy(), self._h.copy(), self._v.copy(), self._q.copy()
        )

    @property
    def P(self) -> Array:
        """(R, 15, 15) navigation error covariance as of the last covariance epoch or update."""
        return self._P[:, : ekf.N_NAV_STATES, : ekf.N_NAV_STATES].copy()

    @property
    def fix_error_ned_m(self) -> Array:
        """(R, 3) estimate of the GBAS fix error (fix − true antenna), NED, m."""
        return self._e.copy()

    @property
    def sigma_ned_m(self) -> Array:
        """(R, 3) one-sigma position uncertainty N, E, D of the IMU (CG), m: the square root of
        the diagonal of :attr:`position_mse_ned_m2`."""
        return np.sqrt(np.diagonal(self.position_mse_ned_m2, axis1=1, axis2=2))

    @property
    def position_mse_ned_m2(self) -> Array:
        """(R, 3, 3) mean square CG position error the filter implies, with the heading error's
        true (not small-angle) effect on the lever arm to the antenna the fixes measure
        (:func:`cosim.nav.ekf.position_mse_cg`); ``P_pp`` while the heading is well known."""
        return ekf.position_mse_cg(self._P, self.lever_arm_n_m)

    @property
    def sigma_heading_rad(self) -> Array:
        """(R,) one-sigma heading uncertainty (attitude error about the down axis), rad."""
        return np.sqrt(self._P[:, 8, 8])

    @property
    def lever_arm_n_m(self) -> Array:
        """(R, 3) the estimated lever arm ``Ĉ_nb l_b`` from the IMU to the GNSS antenna, NED, m."""
        out: Array = geo.quat_to_dcm(self._q) @ self._params.lever_arm_b_m
        return out

    @property
    def bias_accel_mps2(self) -> Array:
        """(R, 3) accelerometer bias estimate, body axes, m/s²."""
        return self._b_a.copy()

    @property
    def bias_gyro_radps(self) -> Array:
        """(R, 3) gyro bias estimate, body axes, rad/s."""
        return self._b_g.copy()

    @property
    def last_innovation_ratio(self) -> Array:
        """(R,) NIS of the last fix over the χ² gate (≤ 1 passed; NaN before a fix or without one)."""
        return self._nis_ratio.copy()

    @property
    def t_s(self) -> float:
        """Simulation time of the estimate, s."""
        return self._t_s

    def _nav_arrays(self) -> dict[str, Array]:
        return {
            "lat_rad": self._lat,
            "lon_rad": self._lon,
            "h_m": self._h,
            "v_n_mps": self._v,
            "q_nb": self._q,
        }

    # --- time update --------------------------------------------------------------------------

    def propagate(
        self,
        dtheta_b_rad: ArrayLike,
        dv_b_mps: ArrayLike,
        dt_s: float,
        heading_rad: ArrayLike | None = None,
    ) -> None:
        """Integrate ``T`` fused IMU intervals and propagate the covariance at its own rate.

        Parameters
        ----------
        dtheta_b_rad : (R, T, 3) attitude increments, body axes, rad.
        dv_b_mps : (R, T, 3) velocity increments, body axes, m/s.
        dt_s : IMU interval, s.
        heading_rad : (R, T) heading-aid measurements (true heading + error) at the end of
            each interval, NaN where there is none (the same samples in every run); each is
            applied by :meth:`update_heading` right after its sample.
        """
        dth = np.asarray(dtheta_b_rad, dtype=np.float64)
        dv = np.asarray(dv_b_mps, dtype=np.float64)
        R = self._lat.shape[0]
        if dth.shape != dv.shape or dth.ndim != 3 or dth.shape[0] != R or dth.shape[2] != 3:
            raise ValueError(f"increments must both be (R={R}, T, 3): {dth.shape}, {dv.shape}")
        aids: list[int] = []
        if heading_rad is not None:
            hdg = np.asarray(heading_rad, dtype=np.float64)
            if hdg.shape != dth.shape[:2]:
                raise ValueError(f"heading_rad must be (R, T) = {dth.shape[:2]}: {hdg.shape}")
            aids = np.flatnonzero(np.isfinite(hdg).any(axis=0)).tolist()
        per_epoch = max(1, round(1.0 / (self._params.covariance_rate_hz * dt_s)))
        k, T = 0, dth.shape[1]
        while k < T:
            n = min(T - k, per_epoch - self._steps)
            if aids and aids[0] < k + n:  # stop right after the next aid sample
                n = aids[0] - k + 1
            # the bias estimates, held over the segment, are removed from the raw increments
            th = np.ascontiguousarray(dth[:, k : k + n] - self._b_g[:, None, :] * dt_s)
            u = np.ascontiguousarray(dv[:, k : k + n] - self._b_a[:, None, :] * dt_s)
            mechanize_in_place(
                self._lat,
                self._lon,
                self._h,
                self._v,
                self._q,
                th,
                u,
                self._dth_prev,
                self._dv_prev,
                float(dt_s),
                self._f_n_sum,
            )
            self._steps += n
            self._elapsed_s += n * dt_s
            self._t_s += n * dt_s
            k += n
            if self._steps >= per_epoch:
                self._propagate_covariance()
            if aids and aids[0] == k - 1:
                self.update_heading(hdg[:, aids.pop(0)])

    def _propagate_covariance(self) -> None:
        """``P = Φ P Φᵀ + Q`` over the steps since the last epoch; decay the bias and fix-error
        estimates."""
        dt = self._elapsed_s
        if self._steps == 0:
            return
        # F at the mid-interval estimate, with ekf.jacobian_specific_force of the low-passed
        # specific force (numba kernel of ekf.error_dynamics + ekf.discretize +
        # ekf.fix_error_discrete + ekf.predict)
        lat0, h0, v0, q0 = self._start
        q_mid = self._q + q0
        q_mid /= np.linalg.norm(q_mid, axis=1, keepdims=True)
        alpha = 1.0 - math.exp(-dt / ekf.SPECIFIC_FORCE_TAU_S) if self._f_lp_started else 1.0
        self._f_lp_started = True
        phi_f, _ = ekf.fix_error_discrete(0.0, self._params.fix_error_tau_s, dt)
        r, i = ekf.propagate_covariance_kernel(
            self._P,
            0.5 * (lat0 + self._lat),
            self._lon,
            0.5 * (h0 + self._h),
            0.5 * (v0 + self._v),
            q_mid,
            self._f_n_sum,
            self._f_lp,
            alpha,
            dt,
            self._tau_a,
            self._tau_g,
            self._qc,
            phi_f,
            self._C_fix,
        )
        if r >= 0:
            raise ekf.divergence_error(self._runs, r, self._t_s, i, self._P)
        # the estimates follow the Gauss–Markov mean, b̂' = exp(−Δt/τ) b̂ (eq. (2), F_aa, F_gg)
        self._b_a *= np.exp(-dt / self._tau_a)
        self._b_g *= np.exp(-dt / self._tau_g)
        self._e *= phi_f
        self._f_n_sum[:] = 0.0
        self._steps, self._elapsed_s = 0, 0.0
        self._mark_start()

    def _mark_start(self) -> None:
        """Remember the state at the start of a covariance interval (for the mid-interval F)."""
        self._start = (self._lat.copy(), self._h.copy(), self._v.copy(), self._q.copy())

    # --- measurement update -------------------------------------------------------------------

    def update(
        self,
        fix_lat_rad: ArrayLike,
        fix_lon_rad: ArrayLike,
        fix_h_m: ArrayLike,
        cov_ned_m2: ArrayLike,
        valid: ArrayLike,
    ) -> UpdateResult:
        """GBAS position update of the antenna, χ²-gated, closed loop.

        Parameters
        ----------
        fix_lat_rad, fix_lon_rad, fix_h_m : (R,) the GBAS fix of the antenna (rad, rad, m
            ellipsoidal); ignored where ``valid`` is False (may be NaN there).
        cov_ned_m2 : (3, 3) or (R, 3, 3) fix error covariance in NED, m².
        valid : (R,) a fix is available.

        Returns
        -------
        UpdateResult
        """
        self._propagate_covariance()  # bring P to the fix time
        R = self._lat.shape[0]
        valid = np.ascontiguousarray(np.broadcast_to(np.asarray(valid, dtype=bool), (R,)))
        fix = [
            np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (R,)))
            for a in (fix_lat_rad, fix_lon_rad, fix_h_m)
        ]
        cov = np.broadcast_to(np.asarray(cov_ned_m2, dtype=np.float64), (R, 3, 3))
        self._start_fix_errors(valid, cov)
        Rm = np.ascontiguousarray(cov * ekf.FIX_WHITE_FRACTION)  # the white part of the fix error
        nu, l_n = np.empty((R, 3)), np.empty((R, 3))
        _innovation_kernel(
            self._lat,
            self._lon,
            self._h,
            self._q,
            self._e,
            fix[0],
            fix[1],
            fix[2],
            valid,
            self._params.lever_arm_b_m,
            nu,
            l_n,
        )
        x, nis, accepted = np.empty((R, ekf.N_STATES)), np.empty(R), np.empty(R, dtype=bool)
        r, i = ekf.correct_position_kernel(
            self._P, nu, l_n, Rm, valid, self._gate, x, nis, accepted
        )
        if r >= 0:
            raise ekf.divergence_error(self._runs, r, self._t_s, i, self._P)
        _feedback_kernel(
            x,
            accepted,
            self._lat,
            self._lon,
            self._h,
            self._v,
            self._q,
            self._b_a,
            self._b_g,
            self._e,
            self._P,
            self._params.lever_arm_b_m,
        )
        self._mark_start()
        nu[~valid] = np.nan
        self._nis_ratio = nis / self._gate
        return UpdateResult(innovation_ned_m=nu, nis=nis, accepted=accepted)

    def predict_fix(
        self,
        fix_lat_rad: ArrayLike,
        fix_lon_rad: ArrayLike,
        fix_h_m: ArrayLike,
        cov_ned_m2: ArrayLike,
        valid: ArrayLike,
    ) -> FixPrediction:
        """The innovation of a GBAS fix against the INS prediction, and its covariance, without
        applying the fix (for the airborne fix monitor, ``cosim.nav.fix_monitor``).

        The same ``ν`` and ``S = H P Hᵀ + R`` as :meth:`update` forms (the covariance brought
        to the fix time, the fix-error states started at a run's first fix), so a following
        :meth:`update` gives what it gives alone. Arguments as :meth:`update`.
        """
        self._propagate_covariance()
        R = self._lat.shape[0]
        ok = np.ascontiguousarray(np.broadcast_to(np.asarray(valid, dtype=bool), (R,)))
        fix = [
            np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (R,)))
            for a in (fix_lat_rad, fix_lon_rad, fix_h_m)
        ]
        cov = np.broadcast_to(np.asarray(cov_ned_m2, dtype=np.float64), (R, 3, 3))
        self._start_fix_errors(ok, cov)
        nu, l_n = np.empty((R, 3)), np.empty((R, 3))
        _innovation_kernel(
            self._lat,
            self._lon,
            self._h,
            self._q,
            self._e,
            fix[0],
            fix[1],
            fix[2],
            ok,
            self._params.lever_arm_b_m,
            nu,
            l_n,
        )
        S = innovation_covariance(self._P, l_n, cov * ekf.FIX_WHITE_FRACTION)
        nu[~ok], S[~ok] = np.nan, np.nan
        return FixPrediction(nu, S)

    def update_heading(self, heading_rad: ArrayLike) -> UpdateResult:
        """Heading-aid update (AHRS / magnetic heading), χ²-gated, closed loop.

        The measurement is the yaw angle of ``C_nb``: with ``Ĉ = (I + [ψ×]) C`` its error is
        ``δψ_yaw = ψ_D − C20 (ψ_N C00 + ψ_E C10) / (C00² + C10²)`` (first order), so ``H`` has
        that row on ψ; the errors are white with ``σ = heading_aid_sigma_rad``.

        Parameters
        ----------
        heading_rad : (R,) measured heading [rad]; NaN: none for that run.

        Returns
        -------
        UpdateResult : ``innovation_ned_m`` holds the wrapped innovation (measured − predicted)
            in its first column [rad].
        """
        self._propagate_covariance()  # bring P to the measurement time
        R = self._lat.shape[0]
        hdg = np.ascontiguousarray(np.broadcast_to(np.asarray(heading_rad, np.float64), (R,)))
        x, nis, accepted = np.empty((R, ekf.N_STATES)), np.empty(R), np.empty(R, dtype=bool)
        nu = np.empty(R)
        r, i = ekf.correct_heading_kernel(
            self._P,
            self._q,
            hdg,
            self._params.heading_aid_sigma_rad**2,
            self._gate_heading,
            x,
            nu,
            nis,
            accepted,
        )
        if r >= 0:
            raise ekf.divergence_error(self._runs, r, self._t_s, i, self._P)
        _feedback_kernel(
            x,
            accepted,
            self._lat,
            self._lon,
            self._h,
            self._v,
            self._q,
            self._b_a,
            self._b_g,
            self._e,
            self._P,
            self._params.lever_arm_b_m,
        )
        self._mark_start()
        out = np.full((R, 3), np.nan)
        out[:, 0] = nu
        return UpdateResult(innovation_ned_m=out, nis=nis, accepted=accepted)

    def _start_fix_errors(self, valid: NDArray[np.bool_], cov: Array) -> None:
        """The fix-error model follows the latest fix covariance; at a run's first fix its
        block starts from that stationary covariance, uncorrelated with the INS errors."""
        gm = cov * (1.0 - ekf.FIX_WHITE_FRACTION)
        self._C_fix[valid] = gm[valid]
        first = valid & ~self._has_fix
        if first.any():
            self._P[first, ekf.FIX, :] = 0.0
            self._P[first, :, ekf.FIX] = 0.0
            self._P[first, ekf.FIX, ekf.FIX] = gm[first]
            self._e[first] = 0.0
            self._has_fix |= first


@numba.njit(cache=True)
def _innovation_kernel(lat, lon, h, q, e, fix_lat, fix_lon, fix_h, valid, lever_b, nu, l_n):
    """Lever arm ``l_n = C_nb l_b`` and innovation ``ν = fix − (p + l_n + ê)`` in NED metres
    (curvilinear small offsets, Groves eq. 2.119; ê the fix-error estimate); ν = 0 without a fix."""
    for r in range(lat.shape[0]):
        l_n[r, 0], l_n[r, 1], l_n[r, 2] = _lever_n(q[r], lever_b[0], lever_b[1], lever_b[2])
        if not valid[r]:
            nu[r, 0], nu[r, 1], nu[r, 2] = 0.0, 0.0, 0.0
            continue
        RN, RE = _radii(math.sin(lat[r]))
        nu[r, 0] = (fix_lat[r] - lat[r]) * (RN + h[r]) - l_n[r, 0] - e[r, 0]
        nu[r, 1] = (fix_lon[r] - lon[r]) * (RE + h[r]) * math.cos(lat[r]) - l_n[r, 1] - e[r, 1]
        nu[r, 2] = -(fix_h[r] - h[r]) - l_n[r, 2] - e[r, 2]


@numba.njit(cache=True, inline="always")
def _lever_n(q, b0, b1, b2):
    """``l_n = C_nb(q) l_b``."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    return (
        (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * b0
        + 2 * (q1 * q2 - q0 * q3) * b1
        + 2 * (q1 * q3 + q0 * q2) * b2,
        2 * (q1 * q2 + q0 * q3) * b0
        + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * b1
        + 2 * (q2 * q3 - q0 * q1) * b2,
        2 * (q1 * q3 - q0 * q2) * b0
        + 2 * (q2 * q3 + q0 * q1) * b1
        + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * b2,
    )


@numba.njit(cache=True)
def _feedback_kernel(x, accepted, lat, lon, h, v, q, b_a, b_g, e, P, lever_b):
    """Closed-loop correction of the accepted runs with ``x = estimate − truth``, then δx = 0.

    ``p −= δp`` (curvilinear), ``v −= δv``, ``Ĉ ← exp(−[ψ×]) Ĉ`` (``q ← q(−ψ) ⊗ q``),
    ``b̂ −= δb``, ``ê −= δe`` (Groves 2nd ed. ch. 14.1.1, closed-loop integration); the
    covariance is re-referenced to the rotated lever arm (:func:`ekf.antenna_reset`).
    """
    b0, b1, b2 = lever_b[0], lever_b[1], lever_b[2]
    for r in range(lat.shape[0]):
        if not accepted[r]:
            continue
        RN, RE = _radii(math.sin(lat[r]))
        lat[r] -= x[r, 0] / (RN + h[r])
        lon[r] -= x[r, 1] / ((RE + h[r]) * math.cos(lat[r]))
        h[r] += x[r, 2]
        for i in range(3):
            v[r, i] -= x[r, 3 + i]
            b_a[r, i] -= x[r, 9 + i]
            b_g[r, i] -= x[r, 12 + i]
            e[r, i] -= x[r, 15 + i]
        l0, l1, l2 = _lever_n(q[r], b0, b1, b2)
        p0, p1, p2, p3 = _rotvec_quat(-x[r, 6], -x[r, 7], -x[r, 8])
        q0, q1, q2, q3 = _qmul(p0, p1, p2, p3, q[r, 0], q[r, 1], q[r, 2], q[r, 3])
        nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q[r, 0], q[r, 1], q[r, 2], q[r, 3] = q0 / nq, q1 / nq, q2 / nq, q3 / nq
        m0, m1, m2 = _lever_n(q[r], b0, b1, b2)
        ekf.antenna_reset_run(P[r], m0 - l0, m1 - l1, m2 - l2)


def initial_state_from_truth(
    lat_rad: float,
    lon_rad: float,
    h_m: float,
    v_n_mps: ArrayLike,
    q_nb: ArrayLike,
    runs: int | ArrayLike,
    seed: int,
    sigmas: InitialSigmas,
    draw: bool = True,
) -> tuple[NavState, Array]:
    """Initial estimate = truth + seeded Gaussian errors, and its covariance.

    Each run draws ``[δp_n, δv_n, ψ]`` (9 standard normals scaled by ``sigmas``) from its own
    stream ``cosim.rng.generator(seed, run, Source.NAV_INIT)``, so run i is the same whatever
    the batch. The attitude error is applied as ``Ĉ_nb = exp([ψ×]) C_nb``.

    Parameters
    ----------
    lat_rad, lon_rad, h_m : true position at t0 (rad, rad, m ellipsoidal).
    v_n_mps : (3,) true NED velocity, m/s.     q_nb : (4,) true attitude.
    runs : number of runs R (runs 0 … R−1) or (R,) global run indices.
    seed : scenario seed.                       sigmas : the one-sigma initial errors.
    draw : False starts every run at the truth (the counterfactual without initial errors);
        the covariance is the same.

    Returns
    -------
    state : NavState of the R runs.             P0 : (15, 15) initial covariance.
    """
    idx = np.arange(int(runs)) if isinstance(runs, int | np.integer) else np.asarray(runs)
    scale = np.concatenate([sigmas.pos_ned_m, sigmas.vel_ned_mps, sigmas.att_rad])
    e = np.stack([generator(seed, int(i), Source.NAV_INIT).standard_normal(9) for i in idx])
    e = e * scale if draw else np.zeros_like(e)
    R = idx.shape[0]
    R_N, R_E = geo.radii_of_curvature(lat_rad)
    lat = np.full(R, lat_rad) + e[:, 0] / (R_N + h_m)
    lon = np.full(R, lon_rad) + e[:, 1] / ((R_E + h_m) * np.cos(lat_rad))
    h = np.full(R, h_m) - e[:, 2]
    v = np.asarray(v_n_mps, dtype=np.float64) + e[:, 3:6]
    q = geo.quat_normalize(geo.quat_multiply(geo.rotvec_to_quat(e[:, 6:9]), np.asarray(q_nb)))
    return NavState.from_arrays(lat, lon, h, v, q), sigmas.covariance()


def bench_navigator(seconds_r1: float = 20.0, seconds_r1000: float = 2.0) -> dict[str, float]:
    """Cost of the navigator per IMU step at R = 1 and R = 1000, and the single-run real-time factor.

    A level 70 m/s flight at 100 Hz with 3-IMU fused errors, 10 Hz covariance, 2 Hz fixes, in
    blocks of one fix interval (the loop's calling pattern). Returns
    ``{"step_us_r1", "run_step_us_r1000", "rtf_r1", "run_sim_s_per_s_r1000"}``.
    """
    out: dict[str, float] = {}
    _bench_once(1, 1.0)  # compile (or load) the numba kernels first
    for R, seconds in ((1, seconds_r1), (1000, seconds_r1000)):
        wall, steps = _bench_once(R, seconds)
        if R == 1:
            out["step_us_r1"] = wall / steps * 1e6
            out["rtf_r1"] = seconds / wall
        else:
            out["run_step_us_r1000"] = wall / (steps * R) * 1e6
            out["run_sim_s_per_s_r1000"] = R * seconds / wall
    return out


def _bench_once(R: int, seconds: float) -> tuple[float, int]:
    dt, block = 0.01, 50
    lat, lon, h = np.radians(52.3), np.radians(10.6), 500.0
    # the default scenario's IMUs (the paper's Table I, cosim.authorities), 3 aligned, fused
    from cosim.nav.fusion import fused_error_model
    from cosim.scenario import ImuConfig
    from cosim.sensors.imu_model import mounting_dcms

    imu = fused_error_model(ImuErrorModel.from_config(ImuConfig()), mounting_dcms("aligned", 3))
    sig = InitialSigmas(
        np.ones(3), np.full(3, 0.1), np.full(3, 1e-3), np.full(3, 6.8e-3), np.full(3, 1e-3)
    )
    params = NavigatorParams(imu, 10.0, 0.9999, np.array([5.0, 0.0, -2.5]), sig)
    state, P0 = initial_state_from_truth(lat, lon, h, [70.0, 0.0, 0.0], [1, 0, 0, 0], R, 1, sig)
    nav = Navigator(params, state, P0, 0.0)
    w_ie_b = geo.earth_rate_n(lat)  # level, north-bound: body = NED
    dth = np.broadcast_to(w_ie_b * dt, (R, block, 3)).copy()
    dv = np.broadcast_to([0.0, 0.0, -geo.normal_gravity(lat, h) * dt], (R, block, 3)).copy()
    cov = np.diag([0.5, 0.5, 1.0]) ** 2
    valid = np.ones(R, dtype=bool)
    n_blocks = int(round(seconds / (block * dt)))
    t = time.perf_counter()
    R_N, R_E = geo.radii_of_curvature(lat)
    for _ in range(n_blocks):
        nav.propagate(dth, dv, dt)
        s = nav.state  # fix = the estimated antenna position (an accepted update, closed loop)
        l_n = np.einsum("rij,j->ri", geo.quat_to_dcm(s.q_nb), params.lever_arm_b_m)
        nav.update(
            s.lat_rad + l_n[:, 0] / (R_N + h),
            s.lon_rad + l_n[:, 1] / ((R_E + h) * np.cos(lat)),
            s.h_m - l_n[:, 2],
            cov,
            valid,
        )
    return time.perf_counter() - t, n_blocks * block
