"""The onboard navigator: strapdown + loosely coupled error-state EKF, one stage, batched over runs.

``Navigator.propagate`` integrates the fused IMU increments (bias estimates removed) with the
strapdown of eq. (3) and propagates the error covariance at ``covariance_rate_hz``, whatever
the block length the loop hands over. ``Navigator.update`` takes the GBAS position fix of each
run (with its broadcast covariance mapped to NED), corrects for the GNSS antenna lever arm,
gates the innovation with a χ² test, applies the Joseph-form correction and feeds the error
estimate back into the strapdown and the bias estimates (closed loop), resetting the error state.

Heading consistency: on a straight approach the heading is all but unobservable, and an EKF with
Jacobians at its own moving, noisy estimate gains heading information that does not exist
(Huang, Mourikis & Roumeliotis 2008): the fix's row is taken at the smoothed lever arm
(``_kernels.navigator.jacobian_lever_arm``, ``ekf``'s "The lever arm of the Jacobian") and
``F_vψ`` at the low-passed estimated specific force (``ekf.jacobian_specific_force``). ``set_imu_model`` changes the process noise per run (FDI).
The GBAS fix errors, correlated over the 100 s smoothing, are three Gauss–Markov states of the
filter (``[navigator] fix_error_tau_s``; 0 treats fixes as white). Without fixes the navigator
coasts on the INS. Its parameters and its initial state (a documented alignment from the truth)
are built in ``cosim.nav.params``.

Covariance epochs fall on whole IMU steps (``round(imu_rate / covariance_rate_hz)`` steps), so
any block split of the increments gives bit-identical results; the covariance is also brought
to the fix time before each update. The hot paths are numba kernels that loop over runs one
by one, so run i is bit-identical whatever the batch, each tested equal to the readable
equations: the strapdown of ``cosim.nav.strapdown`` (``_kernels.strapdown.mechanize_in_place``),
the covariance epoch (``_kernels.ekf.propagate_covariance_kernel``: ``ekf.error_dynamics``,
``ekf.discretize``, ``ekf.predict``), the update (``_kernels.navigator.innovation`` and
``_kernels.update.correct_position_kernel``: ``ekf.correct``) and the feedback
(``_kernels.navigator.feedback``). References: Groves 2nd ed. (2013)
ch. 14 (loosely coupled INS/GNSS: closed-loop correction, position measurement with the antenna
lever arm); the paper, section II.C.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.nav import ekf, estimate
from cosim.nav._kernels import navigator as update_kernels
from cosim.nav._kernels import propagate as propagate_kernels
from cosim.nav._kernels import update as correct_kernels
from cosim.nav.ekf import FixPrediction, UpdateResult
from cosim.nav.error_state import BiasEstimates, StateLayout
from cosim.nav.params import NavigatorParams
from cosim.nav.strapdown import NavState
from cosim.sensors.imu_model import ImuErrorModel

Array = NDArray[np.float64]


class Navigator:
    """Strapdown + error-state EKF for ``R`` runs (closed loop, GBAS position aiding).

    The filter carries the 15 navigation error states, 3 GBAS fix-error states and any turn-on
    bias states (``cosim.nav.error_state``); ``P`` shows the 15 navigation states with the
    biases summed. The fix-error block starts at the first fix of each run, with the fix
    covariance as its stationary covariance.

    Parameters
    ----------
    params : the navigator's parameters.
    initial : initial navigation state, ``R`` runs.
    P0 : (R, 15, 15) or (15, 15) initial error covariance of the navigation states (bias
        rows: the bias states'; ``StateLayout.initial_covariance`` adds the others).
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
        n_runs = initial.runs
        self._params = params
        self._lever_b_m = params.lever_arm_b_m  # the antenna's, as the CG moves
        self._tau_a, self._tau_g = np.empty((n_runs, 3)), np.empty((n_runs, 3))
        self._qc = np.empty((n_runs, 12))
        self.set_imu_model(params.imu)
        self._gate = ekf.chi2_gate(params.gate_probability, 3)
        self._gate_heading = ekf.chi2_gate(params.gate_probability, 1)
        self._lat, self._lon = initial.lat_rad.copy(), initial.lon_rad.copy()
        self._h, self._v, self._q = initial.h_m.copy(), initial.v_n_mps.copy(), initial.q_nb.copy()
        self._layout = StateLayout.of_initial(params.initial)
        self._bias = BiasEstimates(n_runs, self._layout)
        self._P = self._layout.initial_covariance(P0, params.initial, n_runs)
        self._e = np.zeros((n_runs, 3))  # fix-error estimate, NED m
        self._C_fix = np.tile(np.eye(3), (n_runs, 1, 1))  # its stationary covariance (GM part)
        self._has_fix = np.zeros(n_runs, dtype=bool)
        self._l_jac = self.lever_arm_n_m  # the fix row's lever arm (ekf.LEVER_JACOBIAN_TAU_S)
        self._track, self._jac_t_s = np.full((n_runs, 4), np.nan), -math.inf  # and its track
        self._runs = np.arange(n_runs) if runs is None else np.asarray(runs)
        self._t_s = float(t0_s)
        self._dth_prev, self._dv_prev = np.zeros((n_runs, 3)), np.zeros((n_runs, 3))
        self._f_n_sum = np.zeros((n_runs, 3))  # ∫ f_n dt since the last covariance epoch
        self._f_lp = np.zeros((n_runs, 3))  # its low-pass (ekf.SPECIFIC_FORCE_TAU_S) for F
        self._f_lp_started = False
        self._steps = 0  # IMU steps since the last covariance epoch
        self._elapsed_s = 0.0  # their duration
        self._nis_ratio = np.full(n_runs, np.nan)
        self.keep_axis_ratios, self._axis_ratios = False, np.full((n_runs, 2), np.nan)
        self._start = (self._lat.copy(), self._h.copy(), self._v.copy(), self._q.copy())
        ekf.check_divergence(self._P, self._t_s, self._runs, self._nav_arrays(), self._layout.names)

    def set_antenna_lever_arm(self, lever_arm_b_m: ArrayLike) -> None:
        """The GNSS antenna's lever arm (3,) from the CG [m, body axes] from the next update on
        (the CG moves as fuel burns: the aircraft's weight-and-balance CG)."""
        arm = np.asarray(lever_arm_b_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(arm)):
            raise ValueError(f"set_antenna_lever_arm: {arm} must be finite")
        self._lever_b_m = arm

    def set_imu_model(self, fused_model: ImuErrorModel) -> None:
        """Use another fused IMU error model from the next covariance step on (e.g. after the
        FDI excluded an IMU: the fused noise grows from K = 3 to K = 2).

        ``fused_model`` is ``cosim.nav.fusion.fused_error_model(model, C_sb, include)``: its
        white-noise densities, Gauss–Markov sigmas and correlation times per body axis, ``(3,)``
        for all runs or ``(R, 3)`` per run (``include (R, K)``). It sets the process-noise PSD
        ``Qc`` and the bias correlation times of each run; the covariance already accumulated is
        kept. An axis without a Gauss–Markov part (σ = 0) has τ = ∞: its bias state then holds
        a turn-on bias as the random constant it is (``cosim.nav.params``).
        """
        n_runs = self._qc.shape[0]
        a, g = fused_model.accel, fused_model.gyro
        shapes = {
            x.shape for t in (g, a) for x in (t.white_density_u_rthz, t.gm_sigma_u, t.gm_tau_s)
        }
        if not shapes <= {(3,), (n_runs, 3)}:
            raise ValueError(
                f"set_imu_model: parameters {sorted(shapes)}; need (3,) or (R={n_runs}, 3)"
            )
        self._qc[:] = np.broadcast_to(ekf.process_noise_psd(fused_model), (n_runs, 12))
        self._tau_a[:] = np.where(a.gm_sigma_u > 0.0, a.gm_tau_s, np.inf)
        self._tau_g[:] = np.where(g.gm_sigma_u > 0.0, g.gm_tau_s, np.inf)
        # the transitions over the last covariance interval: (Δt, e^(−Δt/τ) of the accelerometer
        # and the gyro bias estimates, φ of the fix error), formed again when Δt changes
        self._transitions: tuple[float, Array, Array, float] | None = None

    # --- read-only views ----------------------------------------------------------------------

    @property
    def state(self) -> NavState:
        """The current navigation estimate (a copy), its position the CG's conditional mean ``p̂ +
        (1 − e^{−σ_ψ²/2}) l_h`` (:attr:`antenna_lever_arm_n_m`); ``p̂`` while σ_ψ is small."""
        l_n, var_psi = self.lever_arm_n_m, self._P[:, 8, 8]
        lat, lon, h, _ = estimate.cg_position(self._lat, self._lon, self._h, l_n, var_psi)
        return NavState(lat, lon, h, self._v.copy(), self._q.copy())

    @property
    def raw_state(self) -> tuple[NavState, Array]:
        """The IMU point's estimate ``p̂`` (views, not copies: read before the next step) and the
        antenna lever arm ``l_b`` (3,) [m, body]: what :mod:`cosim.nav.estimate` forms from."""
        return NavState(self._lat, self._lon, self._h, self._v, self._q), self._lever_b_m

    @property
    def jacobian_lever_arm_n_m(self) -> Array:
        """(R, 3) the lever arm of the fix's row ``l_j``, NED m (a view, as :attr:`raw_state`)."""
        return self._l_jac

    @property
    def P(self) -> Array:
        """(R, 15, 15) navigation error covariance as of the last covariance epoch or update,
        the bias rows those of the whole bias removed (``StateLayout.navigation_covariance``)."""
        return self._layout.navigation_covariance(self._P)

    def put_P(self, out: Array) -> None:
        """:attr:`P` written into ``out (R, 15, 15)``, without the copy :attr:`P` returns."""
        self._layout.navigation_covariance(self._P, out)

    @property
    def layout(self) -> StateLayout:
        """The error state's layout (18 states, or with turn-on bias states)."""
        return self._layout

    @property
    def fix_error_ned_m(self) -> Array:
        """(R, 3) estimate of the GBAS fix error (fix − true antenna), NED, m."""
        return self._e.copy()

    @property
    def sigma_ned_m(self) -> Array:
        """(R, 3) CG position σ N, E, D, m: the √ of the diagonal of :attr:`position_mse_ned_m2`."""
        return np.sqrt(np.diagonal(self.position_mse_ned_m2, axis1=1, axis2=2))

    @property
    def position_mse_ned_m2(self) -> Array:
        """(R, 3, 3) mean square error of the CG position of :attr:`state`, the heading error at
        its true (not small-angle) effect on the lever arm (:func:`.ekf.position_mse_cg`)."""
        return estimate.position_mse_ned_m2(self._P, self.lever_arm_n_m, self._l_jac)

    @property
    def antenna_covariance_ned_m2(self) -> Array:
        """(R, 3, 3) covariance of the GBAS antenna's position error, NED, m²: ``H P Hᵀ`` with
        the fix's measurement row ``H = [I₃, 0, −[l_j×]]`` (the lever-arm position measurement of
        Groves 2nd ed. ch. 14, at :attr:`jacobian_lever_arm_n_m`). The fixes measure this point."""
        return estimate.antenna_covariance_ned_m2(self._P, self._l_jac)

    @property
    def sigma_heading_rad(self) -> Array:
        """(R,) one-sigma heading uncertainty (attitude error about the down axis), rad."""
        return np.sqrt(self._P[:, 8, 8])

    @property
    def lever_arm_n_m(self) -> Array:
        """(R, 3) the estimated lever arm ``Ĉ_nb l_b`` from the IMU to the GNSS antenna, NED, m."""
        return estimate.lever_arm_n_m(self._q, self._lever_b_m)

    @property
    def antenna_lever_arm_n_m(self) -> Array:
        """(R, 3) from the CG of :attr:`state` to the antenna ``p̂ + Ĉ l_b``, NED, m: the lever
        arm's conditional mean under the heading error (:func:`cosim.nav.ekf.lever_arm_mean`)."""
        return ekf.lever_arm_mean(self.lever_arm_n_m, self._P[:, 8, 8])

    @property
    def bias_gyro_radps(self) -> Array:
        """(R, 3) gyro bias estimate (Gauss–Markov + turn-on parts), body axes, rad/s."""
        return self._bias.removed()[0].copy()

    @property
    def bias_accel_mps2(self) -> Array:
        """(R, 3) accelerometer bias estimate (Gauss–Markov + turn-on parts), body axes, m/s²."""
        return self._bias.removed()[1].copy()

    @property
    def last_innovation_ratio(self) -> Array:
        """(R,) NIS of the last fix over the χ² gate (≤ 1 passed; NaN before a fix or without one)."""
        return self._nis_ratio.copy()

    @property
    def last_axis_ratios(self) -> Array:
        """(R, 2) the last fix's :func:`ekf.axis_test_ratios` (NaN unless ``keep_axis_ratios``)."""
        return self._axis_ratios.copy()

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
        dth = np.ascontiguousarray(dtheta_b_rad, dtype=np.float64)
        dv = np.ascontiguousarray(dv_b_mps, dtype=np.float64)
        n_runs = self._lat.shape[0]
        if dth.shape != dv.shape or dth.ndim != 3 or dth.shape[0] != n_runs or dth.shape[2] != 3:
            raise ValueError(f"increments must both be (R={n_runs}, T, 3): {dth.shape}, {dv.shape}")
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
            b_g, b_a = self._bias.removed()
            segment = (dth, dv, k, n, b_g, b_a, float(dt_s), self._dth_prev, self._dv_prev)
            self._steps += n
            self._elapsed_s += n * dt_s
            self._t_s += n * dt_s
            k += n
            if self._steps >= per_epoch:  # the segment's strapdown and the epoch in one call
                self._propagate_covariance(segment)
            else:
                nav = (self._lat, self._lon, self._h, self._v, self._q)
                propagate_kernels.strapdown_segment(*nav, *segment, self._f_n_sum)
            if aids and aids[0] == k - 1:
                self.update_heading(hdg[:, aids.pop(0)])

    def _propagate_covariance(self, segment: tuple[Any, ...] = ()) -> None:
        """``P = Φ P Φᵀ + Q`` over the steps since the last epoch; decay the bias and fix-error
        estimates. ``segment``: the strapdown arguments of the segment that ends the interval,
        integrated first in the same kernel call (:meth:`propagate`)."""
        dt = self._elapsed_s
        if self._steps == 0:
            return
        # F at the mid-interval estimate, with ekf.jacobian_specific_force of the low-passed
        # specific force (numba kernel of ekf.error_dynamics + ekf.discretize +
        # ekf.fix_error_discrete + ekf.predict; _kernels.propagate forms the mid-interval state)
        alpha = 1.0 - math.exp(-dt / ekf.SPECIFIC_FORCE_TAU_S) if self._f_lp_started else 1.0
        self._f_lp_started = True
        if self._transitions is None or self._transitions[0] != dt:  # the same Δt each epoch
            phi_f, _ = ekf.fix_error_discrete(0.0, self._params.fix_error_tau_s, dt)
            self._transitions = (dt, np.exp(-dt / self._tau_a), np.exp(-dt / self._tau_g), phi_f)
        _, phi_a, phi_g, phi_f = self._transitions
        b, layout = self._bias, self._layout
        epoch = (
            self._P, self._lat, self._lon, self._h, self._v, self._q, *self._start,
            self._f_n_sum, self._f_lp, alpha, dt, self._tau_a, self._tau_g, self._qc, phi_f,
            self._C_fix, layout.accel_turn_on, layout.gyro_turn_on, self._e,
            b.gm_a, b.gm_g, phi_a, phi_g,
        )  # fmt: skip
        # also decays the bias and fix-error estimates, zeroes the force sum, marks the start
        if segment:
            r, i = propagate_kernels.segment_and_epoch(*segment, *epoch)
        else:
            r, i = propagate_kernels.covariance_epoch(*epoch)
        if r >= 0:
            raise self._divergence(r, i)
        self._steps, self._elapsed_s = 0, 0.0

    def _divergence(self, r: int, i: int) -> Exception:
        return ekf.divergence_error(self._runs, r, self._t_s, i, self._P, self._layout.names)

    def _mark_start(self) -> None:
        """Remember the state at the start of a covariance interval (for the mid-interval F)."""
        for kept, now in zip(self._start, (self._lat, self._h, self._v, self._q), strict=True):
            kept[...] = now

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
        valid, cov, nu, l_j = self._innovation(fix_lat_rad, fix_lon_rad, fix_h_m, cov_ned_m2, valid)
        n_runs = valid.shape[0]
        Rm = np.ascontiguousarray(cov * ekf.FIX_WHITE_FRACTION)  # the white part of the fix error
        x, nis, accepted = (
            np.empty((n_runs, self._layout.n)),
            np.empty(n_runs),
            np.empty(n_runs, dtype=bool),
        )
        if self.keep_axis_ratios:
            S = ekf.innovation_covariance(self._P, l_j, Rm)
            self._axis_ratios = ekf.axis_test_ratios(nu, S, self._params.gate_probability, valid)
        r, i = correct_kernels.correct_position_kernel(
            self._P, nu, l_j, Rm, valid, self._gate, x, nis, accepted
        )
        if r >= 0:
            raise self._divergence(r, i)
        self._feedback(x, accepted)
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
        ok, cov, nu, l_j = self._innovation(fix_lat_rad, fix_lon_rad, fix_h_m, cov_ned_m2, valid)
        S = ekf.innovation_covariance(self._P, l_j, cov * ekf.FIX_WHITE_FRACTION)
        nu[~ok], S[~ok] = np.nan, np.nan
        return FixPrediction(nu, S)

    def update_heading(self, heading_rad: ArrayLike) -> UpdateResult:
        """Heading-aid update (AHRS / magnetic heading), χ²-gated, closed loop.

        The measurement is the yaw angle of ``C_nb``: with ``Ĉ = (I + [ψ×]) C`` its error is
        ``δψ_yaw = ψ_D − C20 (ψ_N C00 + ψ_E C10) / (C00² + C10²)`` (first order,
        :func:`cosim.nav.ekf.heading_row`; kernel ``_kernels.update.correct_heading_kernel``), so
        ``H`` has that row on ψ; the errors are white with ``σ = heading_aid_sigma_rad``.

        Parameters
        ----------
        heading_rad : (R,) measured heading [rad]; NaN: none for that run.

        Returns
        -------
        UpdateResult : ``innovation_ned_m`` holds the wrapped innovation (measured − predicted)
            in its first column [rad].
        """
        self._propagate_covariance()  # bring P to the measurement time
        n_runs = self._lat.shape[0]
        hdg = _per_run(heading_rad, (n_runs,), np.float64)
        x, nis = np.empty((n_runs, self._layout.n)), np.empty(n_runs)
        accepted, nu = np.empty(n_runs, dtype=bool), np.empty(n_runs)
        r_var, gate = self._params.heading_aid_sigma_rad**2, self._gate_heading
        r, i = correct_kernels.correct_heading_kernel(
            self._P, self._q, hdg, r_var, gate, x, nu, nis, accepted
        )
        if r >= 0:
            raise self._divergence(r, i)
        self._feedback(x, accepted)
        out = np.full((n_runs, 3), np.nan)
        out[:, 0] = nu
        return UpdateResult(innovation_ned_m=out, nis=nis, accepted=accepted)

    def _feedback(self, x: Array, accepted: NDArray[np.bool_]) -> None:
        """Closed-loop correction of the accepted runs (``_kernels.navigator.feedback``)."""
        b = self._bias
        state = (self._lat, self._lon, self._h, self._v, self._q, b.gm_a, b.gm_g, self._e)
        update_kernels.feedback(x, accepted, *state, self._lever_b_m, self._l_jac)
        b.correct_turn_on(x, accepted)
        self._mark_start()

    def _innovation(
        self, lat: ArrayLike, lon: ArrayLike, h: ArrayLike, cov_ned_m2: ArrayLike, valid: ArrayLike
    ) -> tuple[NDArray[np.bool_], Array, Array, Array]:
        """Bring P and the fix row's lever arm ``l_j`` to the fix time, start the fix-error states
        at a run's first fix, form the innovation ``ν (R, 3)`` (``_kernels.navigator``); returns
        ``(valid, cov (R, 3, 3), ν, l_j (R, 3))``."""
        self._propagate_covariance()
        n_runs = self._lat.shape[0]
        ok = _per_run(valid, (n_runs,), np.bool_)
        lat_f, lon_f, h_f = (_per_run(a, (n_runs,), np.float64) for a in (lat, lon, h))
        cov = np.broadcast_to(np.asarray(cov_ned_m2, dtype=np.float64), (n_runs, 3, 3))
        self._start_fix_errors(ok, cov)
        nu, l_n, l_b = np.empty((n_runs, 3)), np.empty((n_runs, 3)), self._lever_b_m
        state = (self._lat, self._lon, self._h, self._q, self._e)
        update_kernels.innovation(*state, lat_f, lon_f, h_f, ok, l_b, nu, l_n)
        if self._t_s != self._jac_t_s:
            e, dt = ekf, self._t_s - self._jac_t_s
            update_kernels.jacobian_lever_arm(l_n, self._v, dt, e.LEVER_JACOBIAN_TAU_S, e.TRACK_TAU_S,
                                              e.MIN_TRACK_SPEED_MPS, self._track, self._l_jac)  # fmt: skip
            self._jac_t_s = self._t_s
        return ok, cov, nu, self._l_jac.copy()

    def _start_fix_errors(self, valid: NDArray[np.bool_], cov: Array) -> None:
        """The fix-error model follows the latest fix covariance; at a run's first fix its
        block starts from that stationary covariance, uncorrelated with the INS errors."""
        gm = cov * (1.0 - ekf.FIX_WHITE_FRACTION)
        np.copyto(self._C_fix, gm, where=valid[:, None, None])  # no gather of the valid runs
        first = valid & ~self._has_fix
        if first.any():
            self._P[first, ekf.FIX, :] = 0.0
            self._P[first, :, ekf.FIX] = 0.0
            self._P[first, ekf.FIX, ekf.FIX] = gm[first]
            self._e[first] = 0.0
            self._has_fix |= first


def _per_run(a: ArrayLike, shape: tuple[int, ...], dtype: type) -> NDArray[Any]:
    """``a`` as a C-contiguous array of ``shape`` for the kernels, which only read it: itself
    when it is one already (the simulation loop's per-run arrays), else broadcast and copied."""
    x: NDArray[Any] = np.asarray(a, dtype=dtype)
    if x.shape != shape or not x.flags.c_contiguous:
        x = np.ascontiguousarray(np.broadcast_to(x, shape))
    return x
