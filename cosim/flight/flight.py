"""The flight stage: JSBSim flies the scenario's final approach segment and records the truth.

:class:`Flight` sets JSBSim up on the extended centreline of the FAS (``start_distance_m`` before
the LTP, on the glide path raised by ``start_height_offset_m``), in landing configuration,
trimmed at the approach speed, and then flies block by block (``advance``). JSBSim integrates at
``jsbsim_steps_per_sample`` times the IMU rate; between two IMU samples the increments are
integrated from JSBSim's own sub-steps in the body frame, consistently with JSBSim's propagation
(docs/truth.md): its attitude step uses the rate at the start of the step, so
``Δθ_k = Σ_j ω_ib^b(t_j) δt`` over the sub-steps ``t_j`` of ``[t_{k-1}, t_k)`` (eq. T1); its
velocity step is second order, so ``Δv_k = Σ_j ½ (f^b(t_j) + f^b(t_j + δt)) δt`` (eq. T2).
The specific force is referred to WGS-84 normal gravity (eq. T3, :mod:`cosim.flight.fdm`).

For IMUs away from the CG (:mod:`cosim.flight.rigid_body`) the same sub-steps give
``Δω_k = Σ_j ω̇_ib^b(t_j) δt`` (eq. T4: JSBSim's rate step is rectangular, so Δω_k is the change
of the sampled rate) and ``W_k = Σ_j ½ (ω ωᵀ(t_j) + ω ωᵀ(t_j + δt)) δt`` (eq. T5, as eq. T2),
and each sample carries the CG in the structural frame (it moves as fuel burns).

The aircraft is the scenario's ``[aircraft] model`` (:mod:`cosim.installation`): its JSBSim
model, approach configuration and guidance gains come from its installation. JSBSim's own output
(it writes on C stdout) never reaches stdout (:func:`cosim.flight.fdm.jsbsim_output`).

The guidance takes its position from a pluggable :data:`PositionSource` (truth by default; the
navigator's estimate in closed loop) and its velocity from the aircraft's own air data/inertial
reference (the truth). Leaving the flight envelope (stall, ground contact before the threshold,
loss of control, non-finite states) raises :class:`FlightEnvelopeError` naming time and state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim import approach, geo
from cosim.errors import InputError
from cosim.flight import fdm as jsb
from cosim.flight import trim
from cosim.flight.autopilot import Airframe, Autopilot
from cosim.flight.truth import Truth, TruthBlock, concat_blocks
from cosim.installation import Installation

if TYPE_CHECKING:
    from cosim.scenario import Scenario

PositionSource = Callable[[float, float, float, float], tuple[float, float, float]]
"""``(t_s, lat_rad, lon_rad, h_m) -> (lat_rad, lon_rad, h_m)``: the position the guidance uses."""

MAX_BANK_RAD = math.radians(60.0)  # beyond: loss of control (airliner normal limit 67°)
MAX_PITCH_RAD = math.radians(30.0)
FULL_SCALE_DOTS = 2.0  # deviation the guidance sees beyond full scale: the path is not held
HOLD_CHECK_ABOVE_M = 200.0 * 0.3048  # ... checked down to the CAT I decision height
SETTLE_S = 10.0  # flaps and gear run to their commanded positions before the trim


class FlightEnvelopeError(InputError):
    """The aircraft left the flight envelope; the message names the time and the state."""


class _PathGeometry:
    """``cosim.approach.deviations`` for one position in plain floats (the guidance hot path).

    The approach frame is linear in ECEF: ``r_a = C_ae (r_e − r_e,LTP)`` with ``C_ae = C_an C_ne``.
    """

    def __init__(self, fas: approach.Fas) -> None:
        r0 = geo.lla_to_ecef(fas.ltp_lat_rad, fas.ltp_lon_rad, fas.ltp_h_m)
        C_ae = approach.approach_to_ned_matrix(fas).T @ geo.ecef_to_ned_matrix(
            fas.ltp_lat_rad, fas.ltp_lon_rad
        )
        self._r0 = [float(x) for x in r0]
        self._C = [[float(x) for x in row] for row in C_ae]
        self._to_gpip_m = fas.gpip_beyond_ltp_m
        self._tan_gpa = math.tan(fas.gpa_rad)
        self._tan_dot = math.tan(math.radians(approach.VERTICAL_DOT_DEG))
        self._garp_at_ltp_m = fas.ltp_to_fpap_m + approach.GARP_BEYOND_FPAP_M
        self._lat_dot_ltp_m = fas.course_width_m / 4.0
        d_e = C_ae.T @ [math.cos(fas.gpa_rad), 0.0, -math.sin(fas.gpa_rad)]
        self._path_e = [float(x) for x in d_e]  # unit vector down the glide path, ECEF

    def deviations(self, lat: float, lon: float, h: float) -> tuple[float, float, float, float]:
        """``(vert_dev_m, xtrack_dev_m, h_above_ltp_m, dist_to_ltp_m)`` of a geodetic position."""
        sl, cl = math.sin(lat), math.cos(lat)
        rn = geo.A_M / math.sqrt(1.0 - geo.E2 * sl * sl)
        d = (
            (rn + h) * cl * math.cos(lon) - self._r0[0],
            (rn + h) * cl * math.sin(lon) - self._r0[1],
            (rn * (1.0 - geo.E2) + h) * sl - self._r0[2],
        )
        x, y, z = (sum(c * di for c, di in zip(row, d, strict=True)) for row in self._C)
        return z - (-x + self._to_gpip_m) * self._tan_gpa, -y, z, -x

    def dots_m(self, dist_to_ltp_m: float) -> tuple[float, float]:
        """Metres of one vertical and one lateral dot at a distance to go (``approach.deviations``)."""
        return (
            abs(dist_to_ltp_m + self._to_gpip_m) * self._tan_dot,
            self._lat_dot_ltp_m * (dist_to_ltp_m + self._garp_at_ltp_m) / self._garp_at_ltp_m,
        )

    def local_path(self, lat: float, lon: float) -> tuple[float, float]:
        """``(course_rad, gamma_rad)`` of the glide path in the local NED frame at a position.

        They differ from the FAS course and −GPA, which hold in the tangent plane at the LTP,
        by the meridian convergence and the earth's curvature: 0.25° and 0.2° 22 km out.
        """
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        dx, dy, dz = self._path_e
        n = -sl * co * dx - sl * so * dy + cl * dz  # rows of C_ne (geo.ecef_to_ned_matrix)
        e = -so * dx + co * dy
        dn = -cl * co * dx - cl * so * dy - sl * dz
        return math.atan2(e, n), -math.asin(max(-1.0, min(1.0, dn)))


def _truth_source(t_s: float, lat_rad: float, lon_rad: float, h_m: float) -> tuple[float, ...]:
    return lat_rad, lon_rad, h_m


class Flight:
    """One JSBSim approach, flown block by block at the IMU rate.

    Parameters
    ----------
    scenario : a :class:`cosim.scenario.Scenario` (sections aircraft, environment, approach,
        imu.rate_hz, scenario.duration_s).
    position_source : the position the guidance flies on (default: the truth).
    """

    def __init__(self, scenario: Scenario, position_source: PositionSource | None = None) -> None:
        ac, env = scenario.aircraft, scenario.environment
        inst = ac.resolved
        self.fas = approach.Fas.from_config(scenario.approach)
        self.dt_s = 1.0 / scenario.imu.rate_hz
        self.n_sub = ac.jsbsim_steps_per_sample
        self.n_total = int(round(scenario.scenario.duration_s * scenario.imu.rate_hz)) + 1
        self._source = position_source or _truth_source
        self._path = _PathGeometry(self.fas)
        self._env = env
        self._stall_alpha_rad = math.radians(inst.approach.stall_alpha_deg)
        self._fdm = jsb.open_fdm(inst, ac.directory, self.dt_s / self.n_sub)
        self._name = Path(ac.model).name
        app = inst.approach
        self._what = (
            f"aircraft {self._name} at {app.speed_kcas:g} KCAS, flaps {app.flaps_norm:g}, "
            f"gear {'down' if app.gear_down else 'up'}"
        )
        with jsb.jsbsim_output():
            airframe = self._start(ac, inst, env)
        self._probe = jsb.Probe(self._fdm)
        self._controls = jsb.Controls(self._fdm)
        self._guide_every = max(1, int(round(scenario.imu.rate_hz / ac.guidance_rate_hz)))
        self._ap = Autopilot(
            airframe,
            self._guide_every * self.dt_s,
            self.dt_s,
            inst.approach.flare_height_m,
            inst.guidance,
        )
        jsb.set_environment(self._fdm, env, env.turbulence_seed)
        self._imu_prev = self._probe.imu()
        self._k = 0
        self._braking = False
        self._established = False  # within one dot on both axes (then the path must be held)
        self._dg_b_prev = np.zeros(3)  # eq. T3 term of the last sample returned

    # --- set-up ------------------------------------------------------------------------------

    def _start(self, ac: Any, inst: Installation, env: Any) -> Airframe:
        """Initial conditions on the extended centreline, configured and trimmed."""
        app = inst.approach
        lat, lon, h = approach.path_point(self.fas, ac.start_distance_m, ac.start_height_offset_m)
        course, gamma = self._path.local_path(float(lat), float(lon))
        ic = (
            float(lat),
            float(lon),
            float(h),
            course,
            app.speed_kcas,
            gamma,
            self.fas.ltp_h_m,
        )
        fdm = self._fdm
        jsb.set_environment(fdm, env.model_copy(update={"turbulence": "none"}), 0)
        jsb.set_initial_conditions(fdm, *ic)
        jsb.configure(fdm, app.flaps_norm, app.gear_down)
        fdm.run_ic()
        jsb.start_engines(fdm)
        for _ in range(int(SETTLE_S / fdm.get_delta_t())):
            fdm.run()
        # back to the start, flaps and gear now in place
        trim.trim(
            fdm,
            lambda alpha: jsb.set_initial_conditions(fdm, *ic, alpha_rad=alpha),
            f"{self._what}, on a {math.degrees(self.fas.gpa_rad):g}° path "
            f"{ac.start_distance_m:g} m before the threshold",
        )
        td_m = _touchdown_height_m(fdm)
        return Airframe(
            theta_trim_rad=fdm["attitude/theta-rad"],
            throttle_trim=fdm["fcs/throttle-cmd-norm[0]"],
            target_kcas=app.speed_kcas,
            td_height_m=td_m,
        )

    # --- flying ------------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        """True once all ``duration_s · rate_hz + 1`` samples have been returned."""
        return self._k >= self.n_total

    @property
    def t_s(self) -> float:
        """Time of the next sample to be returned [s]."""
        return self._k * self.dt_s

    def advance(self, n_samples: int) -> TruthBlock:
        """Fly the next ``n_samples`` IMU intervals (fewer at the end) and return their samples.

        Raises
        ------
        FlightEnvelopeError
            The aircraft stalled, touched the ground before the threshold, lost control or its
            state became non-finite.
        """
        n = min(int(n_samples), self.n_total - self._k)
        first = self._k == 0
        f_start = self._imu_prev
        subs: list[tuple[float, ...]] = []  # every sub-step's probe reading, in order
        with jsb.jsbsim_output():
            rows = [self._step(subs) for _ in range(n)]
        inc = _increments(f_start, subs, self.n_sub, self.dt_s / self.n_sub)
        if first and n:
            inc = np.concatenate([np.zeros((1, inc.shape[1])), inc])  # t_0 has no interval
        block, self._dg_b_prev = _block(rows, inc, self.fas, self._dg_b_prev, self.dt_s, first)
        return block

    def _step(self, subs: list[tuple[float, ...]]) -> tuple[float, ...]:
        """One IMU interval ``(t_{k-1}, t_k]`` (none for k = 0): the state at t_k; the interval's
        sub-step probe readings are appended to ``subs``."""
        k, fdm, probe = self._k, self._fdm, self._probe
        s = probe.state()
        if k > 0:
            if (k - 1) % self._guide_every == 0:
                self._guide((k - 1) * self.dt_s, s)
            self._control(s)
            for _ in range(self.n_sub):
                fdm.run()
                subs.append(probe.imu())
            self._imu_prev = subs[-1]
            s = probe.state()
            if (k - 1) * self.dt_s <= self._env.gust_start_s < k * self.dt_s and (
                self._env.gust_speed_kt > 0.0
            ):  # the gust starts in this interval
                jsb.start_gust(fdm, self._env)
        self._k += 1
        self._check(k * self.dt_s, s)
        return (k * self.dt_s, *s, *self._imu_prev, *probe.cg_m())

    def _guide(self, t_s: float, s: tuple[float, ...]) -> None:
        lat, lon, h = self._source(t_s, s[0], s[1], s[2])
        course, gamma = self._path.local_path(lat, lon)
        dev = self._path.deviations(lat, lon, h)
        self._check_path(t_s, s, *dev)
        self._ap.guide(*dev, course, gamma, s[3], s[4], s[5])

    def _check_path(
        self, t_s: float, s: tuple[float, ...], vert_m: float, lat_m: float, h_m: float, d_m: float
    ) -> None:
        """Raise :class:`FlightEnvelopeError` once the deviation the guidance flies on passes
        full scale (``FULL_SCALE_DOTS``) above the decision height after the aircraft was
        established (within one dot on both axes): the path is not held."""
        if self._ap.flaring or h_m < HOLD_CHECK_ABOVE_M or d_m < 0.0:
            return
        vert_dot, lat_dot = self._path.dots_m(d_m)
        if not self._established:
            self._established = abs(vert_m) < vert_dot and abs(lat_m) < lat_dot
            return
        for axis, dev, dot in (("vertical", vert_m, vert_dot), ("lateral", lat_m, lat_dot)):
            if abs(dev) > FULL_SCALE_DOTS * dot:
                raise FlightEnvelopeError(
                    f"flight: {self._what}: cannot hold the glide path, {axis} deviation "
                    f"{dev:+.1f} m = {dev / dot:+.1f} dots {_where(t_s, s)}"
                )

    def _control(self, s: tuple[float, ...]) -> None:
        fdm, w = self._fdm, self._imu_prev
        self._controls.command(*self._ap.control(s[7], w[4], s[6], w[3], s[9]))
        if self._ap.flaring and s[12] and not self._braking:  # touched down: brakes on
            self._braking = True
            fdm["fcs/left-brake-cmd-norm"] = fdm["fcs/right-brake-cmd-norm"] = 1.0

    def _check(self, t_s: float, s: tuple[float, ...]) -> None:
        """Raise :class:`FlightEnvelopeError` if the state at ``t_s`` left the envelope."""
        check_envelope(t_s, s, self._stall_alpha_rad, self._what)
        if s[12]:  # weight on wheels
            dist = self._path.deviations(s[0], s[1], s[2])[3]
            if dist > 0.0:
                raise FlightEnvelopeError(
                    f"flight: {self._what}: ground contact {dist:.0f} m before the threshold "
                    f"{_where(t_s, s)}"
                )


def _increments(
    f_start: tuple[float, ...], subs: list[tuple[float, ...]], n_sub: int, h_s: float
) -> np.ndarray:
    """(M, 18) increments Δθ, Δv, Δω, W of M intervals from their sub-step readings.

    ``subs`` holds ``M · n_sub`` probe rows ``(f, ω, ω̇)`` (9 values) in time order, and
    ``f_start`` the reading at the start of the first interval. Rectangular sums of the rate and
    of ω̇ (eq. T1, T4: JSBSim's rate and attitude steps), trapezoidal sums of the specific force
    and of ω ωᵀ (eq. T2, T5); ω ωᵀ as its entries xx, yy, zz, xy, xz, yz.
    """
    if not subs:
        return np.zeros((0, 18))
    F = np.asarray(subs, dtype=np.float64).reshape(-1, n_sub, 9)
    starts = np.concatenate([np.asarray(f_start, dtype=np.float64)[None], F[:-1, -1]])
    full = np.concatenate([starts[:, None], F], axis=1)  # (M, n_sub + 1, 9): both ends
    w = full[..., 3:6]
    outer = np.stack(
        [
            w[..., 0] * w[..., 0],
            w[..., 1] * w[..., 1],
            w[..., 2] * w[..., 2],
            w[..., 0] * w[..., 1],
            w[..., 0] * w[..., 2],
            w[..., 1] * w[..., 2],
        ],
        axis=-1,
    )
    left = full[:, :-1].sum(axis=1)  # Σ over the sub-step starts
    trap = left + 0.5 * (full[:, -1] - full[:, 0])  # Σ ½ (start + end)
    ww = outer[:, :-1].sum(axis=1) + 0.5 * (outer[:, -1] - outer[:, 0])
    return h_s * np.concatenate([left[:, 3:6], trap[:, 0:3], left[:, 6:9], ww], axis=1)


def _touchdown_height_m(fdm: Any) -> float:
    """Height of the CG above the lowest gear contact point (structural frame, z up) [m]."""
    names = [p.split(" ")[0] for p in fdm.get_property_catalog() if "/z-position" in p]
    gear_z_in = [fdm[p] for p in names if p.startswith("gear/unit")]
    return (fdm["inertia/cg-z-in"] - min(gear_z_in)) * 0.0254 if gear_z_in else 0.0


def check_envelope(
    t_s: float, s: tuple[float, ...], stall_alpha_rad: float, what: str = "the aircraft"
) -> None:
    """Raise :class:`FlightEnvelopeError` for a non-finite state, a stall or loss of control.

    ``s`` is :meth:`cosim.flight.fdm.Probe.state` at ``t_s``; the message names ``what`` flies
    (aircraft, speed, configuration), the time and the state.
    """
    if not all(map(math.isfinite, s)):
        raise FlightEnvelopeError(f"flight: {what}: non-finite JSBSim state {_where(t_s, s)}")
    if s[10] > stall_alpha_rad and not s[12]:
        raise FlightEnvelopeError(
            f"flight: {what}: stall, alpha above approach.stall_alpha_deg = "
            f"{math.degrees(stall_alpha_rad):g}° {_where(t_s, s)}"
        )
    if abs(s[6]) > MAX_BANK_RAD or abs(s[7]) > MAX_PITCH_RAD:
        raise FlightEnvelopeError(f"flight: {what}: loss of control {_where(t_s, s)}")


def _where(t_s: float, s: tuple[float, ...]) -> str:
    """The time and state for an error message."""
    lat, lon, h, vn, ve, vd, roll, pitch, yaw, kcas, alpha, thr, wow = s
    return (
        f"at t = {t_s:.2f} s (lat {math.degrees(lat):.6f}°, lon {math.degrees(lon):.6f}°, "
        f"h {h:.1f} m, {kcas:.1f} KCAS, alpha {math.degrees(alpha):.1f}°, roll "
        f"{math.degrees(roll):.1f}°, pitch {math.degrees(pitch):.1f}°, sink {vd:.1f} m/s)"
    )


def _block(
    rows: list[tuple[float, ...]],
    inc: np.ndarray,
    fas: approach.Fas,
    dg_b_prev: np.ndarray,
    dt_s: float,
    first: bool,
) -> tuple[TruthBlock, np.ndarray]:
    """Rows of ``Flight._step`` and their increments (:func:`_increments`) -> a
    :class:`TruthBlock`, and the last row's eq. T3 term.

    Vectorised here: the quaternion, the deviations and the normal-gravity reference of the
    specific force (eq. T3), whose increment is integrated by the trapezoid rule from the
    previous sample (``dg_b_prev``; nothing before the first sample of a flight).
    """
    # columns: t, state (13), f ω ω̇ (9), CG (3) | Δθ, Δv, Δω (3 each), W (6)
    a = np.concatenate([np.array(rows, dtype=np.float64).reshape(len(rows), 26), inc], axis=1)
    euler = a[:, 7:10]
    q_nb = geo.euler_to_quat(euler[:, 0], euler[:, 1], euler[:, 2])
    dg_n = jsb.gravity_difference_n(a[:, 1], a[:, 2], a[:, 3])
    dg_b = np.einsum("tji,tj->ti", geo.quat_to_dcm(q_nb), dg_n)  # C_bn (g_J2 − γ), eq. T3
    a[:, 14:17] += dg_b
    prev = np.concatenate([dg_b_prev[None], dg_b[:-1]])
    a[:, 29:32] += 0.5 * dt_s * (prev + dg_b)
    if first:
        a[0, 29:32] = 0.0
    dev = approach.deviations(fas, a[:, 1], a[:, 2], a[:, 3])
    block = TruthBlock(
        t_s=a[:, 0],
        lat_rad=a[:, 1],
        lon_rad=a[:, 2],
        h_m=a[:, 3],
        v_n_mps=a[:, 4:7],
        euler_rad=euler,
        q_nb=q_nb,
        f_b_mps2=a[:, 14:17],
        w_ib_b_radps=a[:, 17:20],
        w_dot_ib_b_radps2=a[:, 20:23],
        dtheta_b_rad=a[:, 26:29],
        dv_b_mps=a[:, 29:32],
        dw_ib_b_radps=a[:, 32:35],
        ww_ib_b_rad2ps=a[:, 35:41],
        cg_structural_m=a[:, 23:26],
        airspeed_kcas=a[:, 10],
        gs_mps=np.hypot(a[:, 4], a[:, 5]),
        alpha_rad=a[:, 11],
        throttle=a[:, 12],
        dist_to_ltp_m=dev.dist_to_ltp_m,
        h_above_ltp_m=dev.h_above_ltp_m,
        vert_dev_m=dev.vert_dev_m,
        xtrack_dev_m=dev.xtrack_dev_m,
        on_ground=a[:, 13] > 0.5,
    )
    return block, (dg_b[-1] if len(rows) else dg_b_prev)


def fly(scenario: Scenario, progress: bool = False) -> Truth:
    """Fly the whole approach (``[scenario] duration_s``) on the truth and return its record."""
    from tqdm import tqdm  # on use: a run whose truth is cached does not import it

    flight = Flight(scenario)
    block = max(1, int(round(scenario.imu.rate_hz)))  # one simulated second per block
    blocks = []
    with tqdm(total=flight.n_total, disable=not progress, unit="sample", desc="flight") as bar:
        while not flight.done:
            blocks.append(flight.advance(block))
            bar.update(len(blocks[-1]))
    return concat_blocks(blocks)
