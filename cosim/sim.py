"""The co-simulation loop: the one module that knows every stage, and the one that owns the clock.

``truth -> IMU array -> FDI + fusion -> navigator (propagate at the IMU rate, update at each GBAS
fix) -> integrity monitor -> series (and telemetry)``. Every stage is batched over ``R`` runs; a
single run is ``R = 1``. The loop steps over navigator output epochs (``[navigator]
output_rate_hz``, default 10 Hz); GBAS epochs (2 Hz) are a subset of them.

Open loop (default): the aircraft flies on truth and all runs share one cached flight (DESIGN.md
principle 3). Closed loop (``[aircraft] guidance = "navigator"``): the autopilot follows the
navigator's estimate of run 0, one JSBSim per run, flown epoch by epoch inside this loop.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosim import approach, geo
from cosim.errors import InputError
from cosim.flight import Flight, Truth, TruthBlock, cached_truth, concat_blocks, increments_at
from cosim.installation import imu_mounts, structural_to_body_m
from cosim.nav.fdi import ParityFdi
from cosim.nav.fix_monitor import FixMonitor, FixMonitorParams, MonitorEpoch, fix_statistics
from cosim.nav.fusion import fuse, fused_error_model
from cosim.nav.integrity import PL_METHODS, IntegrityMonitor, pl_method
from cosim.nav.navigator import Navigator, NavigatorParams, initial_state_from_truth
from cosim.rng import Source, generator
from cosim.scenario import Scenario
from cosim.sensors.gbas import GbasEmulator, GbasGeometry
from cosim.sensors.imu import ImuArray

Array = NDArray[np.float64]


def cache_dir() -> Path:
    """Where flown truths are cached (``$COSIM_CACHE_DIR``, default ``~/.cache/cosim``)."""
    return Path(os.environ.get("COSIM_CACHE_DIR", Path.home() / ".cache" / "cosim"))


@dataclass(frozen=True)
class Clock:
    """The loop's time grid: IMU samples, output epochs and GBAS epochs, as sample indices."""

    imu_rate_hz: float
    n_samples: int  # T = duration · rate + 1
    epoch_every: int  # IMU intervals per output epoch
    gbas_every: int  # output epochs per GBAS epoch

    @classmethod
    def from_scenario(cls, sc: Scenario) -> Clock:
        rate = sc.imu.rate_hz
        per_epoch = rate / sc.navigator.output_rate_hz
        per_gbas = sc.navigator.output_rate_hz / sc.gbas.update_rate_hz
        if abs(per_epoch - round(per_epoch)) > 1e-9 or abs(per_gbas - round(per_gbas)) > 1e-9:
            raise InputError(
                f"{sc.scenario.name}: imu.rate_hz = {rate:g} must be a whole multiple of "
                f"navigator.output_rate_hz = {sc.navigator.output_rate_hz:g}, and that of "
                f"gbas.update_rate_hz = {sc.gbas.update_rate_hz:g}"
            )
        return cls(
            rate, int(round(sc.scenario.duration_s * rate)) + 1, round(per_epoch), round(per_gbas)
        )

    @property
    def dt_s(self) -> float:
        return 1.0 / self.imu_rate_hz

    @property
    def epoch_samples(self) -> NDArray[np.int64]:
        """Sample index of each output epoch, from 0 to the last whole epoch."""
        return np.arange(0, self.n_samples, self.epoch_every)

    @property
    def gbas_samples(self) -> NDArray[np.int64]:
        return self.epoch_samples[:: self.gbas_every]


@dataclass(frozen=True)
class Series:
    """What the loop records at each output epoch ``E`` for ``R`` runs (errors: estimate − truth).

    ``err_ned_m`` is the error of the navigator's reference point (the IMU, at the CG) and
    ``err_ant_ned_m`` that of the GBAS antenna (estimated ``p̂ + Ĉ l_b`` against the true one).
    ``err_vert_m`` and ``err_lat_m`` are those of the *protected point* (``protected_point``,
    ``[integrity]``), the ones the protection levels bound and MI is scored on: DO-253's vertical
    ``e_up + e_along·tan(GPA)`` and the error right of the FAS course.
    """

    runs: NDArray[np.int64]
    t_s: Array  # (E,)
    lat_rad: Array  # (R, E)
    lon_rad: Array
    h_m: Array
    v_n_mps: Array  # (R, E, 3)
    euler_rad: Array  # (R, E, 3)
    err_ned_m: Array  # (R, E, 3)
    err_v_n_mps: Array  # (R, E, 3)
    err_lat_m: Array  # (R, E) protected point, right of the course
    err_vert_m: Array  # (R, E) protected point, DO-253 vertical
    err_ant_ned_m: Array  # (R, E, 3) the GBAS antenna
    protected_point: str  # "cg" or "antenna"
    sigma_ned_m: Array  # (R, E, 3)
    sigma_heading_rad: Array  # (R, E) the navigator's heading σ (√P_ψD)
    gbas_available: NDArray[np.bool_]  # (E,) a fix was available at the last GBAS epoch
    fix_accepted: NDArray[np.bool_]  # (R, E) the navigator applied a fix at this epoch
    vpl_m: Array  # (R, E)
    lpl_m: Array
    val_m: Array  # (R, E) at the protected point's estimated position
    lal_m: Array
    vpl_alert: NDArray[np.bool_]  # (R, E)
    lpl_alert: NDArray[np.bool_]
    excluded_imu: NDArray[np.int64]  # (R, E), −1 none
    fdi_alarm_s: Array  # (R,) first FDI alarm time, NaN none
    # against the FAS (above the glide path, right of the course): total system error (the truth)
    # and the deviations the guidance sees from the estimate; FTE = est dev, NSE = TSE − FTE
    tse_vert_m: Array  # (R, E)
    tse_lat_m: Array
    est_dev_vert_m: Array  # (R, E)
    est_dev_lat_m: Array
    # every coasting-PL method (cosim.nav.integrity.PL_METHODS), the chosen one included
    method: str
    levels_m: dict[str, tuple[Array, Array]]  # method -> (vpl (R, E), lpl (R, E))
    # the airborne INS monitor of the GBAS fix ([integrity] ins_monitor): per epoch the fix was
    # there and kept out, the test ratios (statistic / threshold, NaN where not tested); per run
    # the first alarm [s] and the counts of tests and alarms (per fix, window)
    fix_excluded: NDArray[np.bool_]  # (R, E)
    fix_test_ratio: Array  # (R, E)
    window_test_ratio: Array  # (R, E)
    ins_detect_s: Array  # (R,)
    ins_tests: NDArray[np.int64]  # (R, 4): tests, alarms, window tests, window alarms
    gbas: GbasGeometry  # at the J GBAS epochs, shared by the runs
    gbas_err_ned_m: Array  # (R, J, 3) fix − truth antenna, NaN where no fix
    heading_aid: bool = False  # the navigator had a heading aid


def _antenna_positions(
    truth: TruthBlock, idx: NDArray[np.int64], antenna_structural_m: Array | None
) -> tuple[Array, Array, Array]:
    """Truth GNSS antenna position at the sample indices: CG + C_nb · lever arm, the lever arm
    from the CG of each sample (it moves as fuel burns)."""
    lever_b = antenna_lever_b_m(antenna_structural_m, truth.cg_structural_m[idx])
    r_n = np.einsum("tij,tj->ti", geo.quat_to_dcm(truth.q_nb[idx]), lever_b)
    return geo.ned_to_lla(r_n, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])


@dataclass(frozen=True)
class Installed:
    """Where the scenario's sensors sit (``[aircraft]`` model and imu_set, :mod:`cosim.installation`).

    Attributes
    ----------
    antenna_structural_m : (3,) the GNSS antenna, structural frame (x aft, y right, z up) [m].
    imu_structural_m : (K, 3) the IMUs, structural frame [m]; None: every IMU at the CG.
    """

    antenna_structural_m: Array | None  # None: at the CG ([aircraft] antenna_at_cg)
    imu_structural_m: Array | None

    @classmethod
    def from_scenario(cls, sc: Scenario) -> Installed:
        inst = sc.aircraft.resolved
        mounts = imu_mounts(inst, sc.aircraft.imu_set, sc.imu.count)
        imus = None if mounts is None else np.stack([m.structural_m for m in mounts])
        antenna = None if sc.aircraft.antenna_at_cg else inst.gnss_antenna.structural_m
        return cls(antenna, imus)

    def imu_increments(self, blk: TruthBlock) -> Array:
        """The true velocity increments at each IMU: (T, 3) at the CG, or (K, T, 3)."""
        return (
            blk.dv_b_mps
            if self.imu_structural_m is None
            else increments_at(blk, self.imu_structural_m)
        )

    def imu_lever_arms_b_m(self, cg_structural_m: Array) -> Array | None:
        """(K, 3) IMU positions from the CG, body axes [m] (None: at the CG)."""
        if self.imu_structural_m is None:
            return None
        return structural_to_body_m(self.imu_structural_m, cg_structural_m)

    def antenna_b_m(self, cg_structural_m: Array) -> Array:
        """(3,) the antenna from the CG, body axes [m]."""
        return antenna_lever_b_m(self.antenna_structural_m, cg_structural_m)


def antenna_lever_b_m(antenna_structural_m: Array | None, cg_structural_m: Array) -> Array:
    """(..., 3) the GNSS antenna from the CG, body axes [m] (zero when it is at the CG)."""
    if antenna_structural_m is None:
        return np.zeros(np.shape(cg_structural_m))
    out: Array = structural_to_body_m(antenna_structural_m, cg_structural_m)
    return out


@dataclass(frozen=True)
class GbasFixes:
    """The GBAS output of a batch: geometry shared by the runs, fixes per run ``(R, J)``."""

    geometry: GbasGeometry
    err_ned_m: Array  # (R, J, 3), NaN where unavailable
    lat_rad: Array  # (R, J)
    lon_rad: Array
    h_m: Array


def gbas_fixes(sc: Scenario, truth: Truth, clock: Clock, runs: NDArray[np.int64]) -> GbasFixes:
    """GBAS geometry at its epochs (once for all runs) and each run's fixes."""
    idx = clock.gbas_samples
    lat, lon, h = _antenna_positions(truth, idx, Installed.from_scenario(sc).antenna_structural_m)
    gbas = GbasEmulator.from_scenario(sc)
    geometry = gbas.geometry(truth.t_s[idx], lat, lon, h, truth.v_n_mps[idx])
    err = gbas.fix_errors(geometry, runs)
    fix_lat, fix_lon, fix_h = geo.ned_to_lla(np.nan_to_num(err), lat, lon, h)
    return GbasFixes(geometry, err, fix_lat, fix_lon, fix_h)


@dataclass
class Stages:
    """The stateful stages of one batch of runs."""

    imu: ImuArray
    installed: Installed
    fdi: ParityFdi | None
    nav: Navigator
    monitor: IntegrityMonitor  # every PL method; the chosen one raises the alerts
    alert_limits: AlertLimits
    fix_monitor: FixMonitor | None = None  # the INS monitor of the GBAS fix
    fix_state: MonitorEpoch | None = None  # its latest output
    fdi_state: Any = None  # the FDI's latest output


def _make_stages(sc: Scenario, truth: TruthBlock, runs: NDArray[np.int64]) -> Stages:
    imu = ImuArray.from_scenario(sc, runs)
    installed = Installed.from_scenario(sc)
    cg0 = truth.cg_structural_m[0]
    fused = fused_error_model(imu.models, imu.C_sb, np.ones(imu.count, dtype=bool))
    fdi = (
        ParityFdi.from_scenario(sc, imu, runs.size, lever_arm_b_m=installed.imu_lever_arms_b_m(cg0))
        if sc.fusion.fdi and imu.count >= 3
        else None
    )
    params = NavigatorParams.from_scenario(sc, fused, antenna_b_m=installed.antenna_b_m(cg0))
    state0, P0 = initial_state_from_truth(
        truth.lat_rad[0],
        truth.lon_rad[0],
        truth.h_m[0],
        truth.v_n_mps[0],
        truth.q_nb[0],
        runs,
        sc.scenario.seed,
        params.initial,
        draw=sc.navigator.init_errors,
    )
    nav = Navigator(params, state0, P0, float(truth.t_s[0]), runs=runs)
    monitor = IntegrityMonitor.from_scenario(sc, fused)
    stages = Stages(imu, installed, fdi, nav, monitor, AlertLimits.from_scenario(sc))
    if sc.integrity.ins_monitor:
        stages.fix_monitor = FixMonitor(FixMonitorParams.from_scenario(sc), runs.size)
    return stages


def _monitor_fixes(
    stages: Stages, rec: _Recorder, e: int, t_s: float, fix: tuple[Array, Array, Array, Array]
) -> NDArray[np.bool_]:
    """The INS monitor's tests of this epoch's fixes against the navigator's prediction;
    returns which runs use their fix (and records the tests)."""
    mon = stages.fix_monitor
    assert mon is not None
    present = np.ones(rec.fix_excluded.shape[0], dtype=bool)
    pred = stages.nav.predict_fix(*fix, present)
    out = mon.step(t_s, present, fix_statistics(mon.params, pred.innovation_ned_m, pred.S_ned_m2))
    stages.fix_state = out
    rec.fix_excluded[:, e], rec.fix_ratio[:, e] = out.excluded, out.ratio
    rec.window_ratio[:, e] = out.window_ratio
    return out.use


@dataclass(frozen=True)
class AlertLimits:
    """VAL and LAL at the protected point's *estimated* position (what the aircraft knows):
    CAT I scaled with height and distance (Annex 10 App. B Tables B-68/B-69), or fixed."""

    fas: approach.Fas
    fixed_m: tuple[float, float] | None
    antenna: bool  # the protected point is the GBAS antenna (else the IMU / CG)

    @classmethod
    def from_scenario(cls, sc: Scenario) -> AlertLimits:
        i = sc.integrity
        return cls(
            approach.Fas.from_config(sc.approach),
            (i.val_m, i.lal_m) if i.alert_limits == "fixed" else None,
            i.protected_point == "antenna",
        )

    def at(self, nav: Navigator) -> tuple[Array, Array]:
        """``(val_m, lal_m)`` (R,) at the navigator's estimate of the protected point."""
        st = nav.state
        R = st.lat_rad.shape[0]
        if self.fixed_m is not None:
            return np.full(R, self.fixed_m[0]), np.full(R, self.fixed_m[1])
        lat, lon, h = st.lat_rad, st.lon_rad, st.h_m
        if self.antenna:  # the navigator's estimate of the antenna: p̂ + Ĉ l_b
            lat, lon, h = geo.ned_to_lla(nav.lever_arm_n_m, lat, lon, h)
        dev = approach.deviations(self.fas, lat, lon, h)
        return approach.cat1_alert_limits(self.fas, dev.dist_to_ltp_m, dev.h_above_ltp_m)


class _Recorder:
    """Preallocated per-epoch records of the batch (errors are formed after the loop)."""

    def __init__(self, R: int, E: int) -> None:
        self.lat, self.lon, self.h = np.empty((R, E)), np.empty((R, E)), np.empty((R, E))
        self.v, self.q, self.sigma = np.empty((R, E, 3)), np.empty((R, E, 4)), np.empty((R, E, 3))
        self.sigma_heading = np.empty((R, E))
        self.vpl, self.lpl = np.empty((R, E)), np.empty((R, E))
        self.levels = np.empty((R, E, len(PL_METHODS), 2))
        self.vpl_alert, self.lpl_alert = np.empty((R, E), bool), np.empty((R, E), bool)
        self.val, self.lal = np.empty((R, E)), np.empty((R, E))
        self.accepted = np.zeros((R, E), bool)
        self.excluded = np.full((R, E), -1, np.int64)
        self.fdi_alarm_s = np.full(R, np.nan)
        self.fix_excluded = np.zeros((R, E), bool)
        self.fix_ratio, self.window_ratio = np.full((R, E), np.nan), np.full((R, E), np.nan)

    def put(self, e: int, stages: Stages, integ: Any, val: Array, lal: Array) -> None:
        st = stages.nav.state
        self.lat[:, e], self.lon[:, e], self.h[:, e] = st.lat_rad, st.lon_rad, st.h_m
        self.v[:, e], self.q[:, e] = st.v_n_mps, st.q_nb
        self.sigma[:, e] = stages.nav.sigma_ned_m
        self.sigma_heading[:, e] = stages.nav.sigma_heading_rad
        self.vpl[:, e], self.lpl[:, e] = integ.vpl_m, integ.lpl_m
        self.levels[:, e] = integ.levels
        self.vpl_alert[:, e], self.lpl_alert[:, e] = integ.vpl_alert, integ.lpl_alert
        self.val[:, e], self.lal[:, e] = val, lal


EpochHook = Callable[[int, float, "Stages", Any, Any, GbasFixes, int], None]


def simulate(
    sc: Scenario,
    truth: Truth,
    runs: NDArray[np.int64] | Any,
    *,
    flight: Flight | None = None,
    guidance: NavPositionSource | None = None,
    on_epoch: EpochHook | None = None,
    progress: bool = False,
    flown_out: dict[str, TruthBlock] | None = None,
) -> Series:
    """Run the navigator and monitor of ``R`` runs over one flight.

    Parameters
    ----------
    sc : the scenario (its IMU, GBAS, navigator and integrity sections are used).
    truth : the flight on truth, at least ``duration_s`` long at the IMU rate (open loop: the
        flight itself; closed loop: the nominal flight along which the GBAS geometry is formed).
    runs : (R,) run indices; run i is bit-identical whatever else is in the batch.
    flight : closed loop: a :class:`Flight` guided by this batch's navigator (R = 1), flown
        epoch by epoch here; its truth replaces ``truth`` for the sensors and the errors. The
        GBAS geometry and fix errors stay those of the nominal flight, applied at the flown
        antenna position (metres of path difference change the geometry negligibly).
    guidance : closed loop: the flight's position source, pointed at this batch's navigator.
    on_epoch : called after each output epoch (telemetry): ``(e, t_s, stages, imu_samples,
        integrity, fixes, gbas_index)``.
    progress : show a progress bar over simulated time.
    flown_out : if given, receives the flown truth under ``"flown"``.
    """
    runs = np.atleast_1d(np.asarray(runs, dtype=np.int64))
    clock = Clock.from_scenario(sc)
    if len(truth) < clock.n_samples:
        raise InputError(
            f"{sc.scenario.name}: the flight has {len(truth)} samples, fewer than the "
            f"{clock.n_samples} of scenario.duration_s = {sc.scenario.duration_s:g} s"
        )
    fixes = gbas_fixes(sc, truth, clock, runs)
    g = fixes.geometry
    source = _TruthSource(truth, flight, clock, sc)
    stages = _make_stages(sc, source.first, runs)
    if guidance is not None:
        guidance.nav = stages.nav
    epochs = clock.epoch_samples
    rec = _Recorder(runs.size, epochs.size)
    include = np.ones((runs.size, stages.imu.count), dtype=bool)
    heading_aid = HeadingAid.from_scenario(sc, runs, clock)
    bar = _progress(progress, sc.scenario.duration_s)
    samples = None
    for e, k1 in enumerate(epochs):
        if e > 0:
            blk = source.block(int(epochs[e - 1]) + 1, int(k1) + 1)
            samples = stages.imu.sample(
                blk.dtheta_b_rad, stages.installed.imu_increments(blk), blk.t_s
            )
            if stages.fdi is not None:
                fdi = stages.fdi_state = stages.fdi.step(samples, blk.t_s)
                if not np.array_equal(fdi.include, include):  # an IMU excluded: K-1 noise
                    stages.nav.set_imu_model(
                        fused_error_model(stages.imu.models, stages.imu.C_sb, fdi.include)
                    )
                include = fdi.include
                rec.excluded[:, e] = fdi.isolated_imu
                new = np.isnan(rec.fdi_alarm_s) & fdi.alarm
                rec.fdi_alarm_s[new] = blk.t_s[-1]
            dth, dv = fuse(
                samples.dtheta_s_rad,
                samples.dv_s_mps,
                stages.imu.C_sb,
                include,
                lever_arm_b_m=stages.installed.imu_lever_arms_b_m(blk.cg_structural_m[-1]),
                dt_s=clock.dt_s,
                method=sc.fusion.method,
            )
            hdg = None if heading_aid is None else heading_aid.block(blk, int(epochs[e - 1]) + 1)
            stages.nav.propagate(dth, dv, clock.dt_s, hdg)
        t = e / sc.navigator.output_rate_hz
        j = e // clock.gbas_every  # the latest GBAS epoch
        fix_now = e % clock.gbas_every == 0 and bool(g.available[j])
        use = np.full(runs.size, fix_now)
        accepted = np.zeros(runs.size, dtype=bool)
        if fix_now:
            lat, lon, h = source.fix(fixes, j)
            # the weight-and-balance CG at the fix (the CG moves as fuel burns)
            cg = source.first.cg_structural_m[0] if e == 0 else blk.cg_structural_m[-1]
            stages.nav.set_antenna_lever_arm(stages.installed.antenna_b_m(cg))
            if stages.fix_monitor is not None:
                use = _monitor_fixes(stages, rec, e, t, (lat, lon, h, g.cov_ned_m2[j]))
            res = stages.nav.update(lat, lon, h, g.cov_ned_m2[j], use)
            accepted = res.accepted
        rec.accepted[:, e] = accepted
        val, lal = stages.alert_limits.at(stages.nav)
        integ = stages.monitor.step(
            t,
            accepted,  # the monitor re-seeds only on a fix the EKF applied (after its χ² gate)
            g.vpl_m[j],
            g.lpl_m[j],
            g.sigma_vert_m[j],
            g.sigma_lat_m[j],
            stages.nav.P,
            stages.nav.lever_arm_n_m,
            val,
            lal,
        )
        rec.put(e, stages, integ, val, lal)
        if on_epoch is not None:
            on_epoch(e, t, stages, samples, integ, fixes, j if e % clock.gbas_every == 0 else -1)
        if bar is not None and e % 50 == 0:
            bar.update(t - bar.n)
    if bar is not None:
        bar.update(sc.scenario.duration_s - bar.n)
        bar.close()
    flown = source.flown()
    if flown_out is not None:
        flown_out["flown"] = flown
    return _series(sc, flown, clock, runs, rec, fixes, stages.fix_monitor)


@dataclass(frozen=True)
class HeadingAid:
    """The heading aid's measurements (``[navigator] heading_aid_*``): the true heading (yaw of
    the body w.r.t. local NED) plus white errors of σ ``heading_aid_sigma_deg``, one every
    ``every`` IMU samples (sample 0 excluded: the navigator starts aligned). Run r draws its
    errors from ``generator(seed, r, Source.HEADING_AID)`` up front: the same whatever the batch.
    A civil AHRS / magnetic heading is of order 1–2° (1σ) in straight flight; its slowly varying
    part (deviation, anomalies) is not modelled."""

    every: int
    sigma_rad: float
    errors_rad: Array  # (R, n) the error of aid measurement i (at sample i · every)

    @classmethod
    def from_scenario(
        cls, sc: Scenario, runs: NDArray[np.int64], clock: Clock
    ) -> HeadingAid | None:
        rate = sc.navigator.heading_aid_rate_hz
        if rate <= 0.0:
            return None
        every = int(round(clock.imu_rate_hz / rate))
        n = clock.n_samples // every + 1
        z = np.stack(
            [
                generator(sc.scenario.seed, int(r), Source.HEADING_AID).standard_normal(n)
                for r in runs
            ]
        )
        sigma = float(np.radians(sc.navigator.heading_aid_sigma_deg))
        return cls(every, sigma, sigma * z)

    def block(self, blk: TruthBlock, k0: int) -> Array:
        """(R, T) measurements at the block's samples ``k0 … k0 + T − 1`` (NaN where none)."""
        k = k0 + np.arange(len(blk))
        out = np.full((self.errors_rad.shape[0], k.size), np.nan)
        hit = (k % self.every == 0) & (k > 0)
        if hit.any():
            yaw = blk.euler_rad[hit, 2]
            out[:, hit] = yaw[None, :] + self.errors_rad[:, k[hit] // self.every]
        return out


class NavPositionSource:
    """Closed-loop guidance: the position of the batch's first run as its navigator estimates it.

    Until the navigator exists (the first sample) the guidance flies on the truth it is given.
    """

    def __init__(self) -> None:
        self.nav: Navigator | None = None

    def __call__(
        self, t_s: float, lat_rad: float, lon_rad: float, h_m: float
    ) -> tuple[float, float, float]:
        if self.nav is None:
            return lat_rad, lon_rad, h_m
        st = self.nav.state
        return float(st.lat_rad[0]), float(st.lon_rad[0]), float(st.h_m[0])


def simulate_closed_loop(
    sc: Scenario, nominal: Truth, run: int, **kwargs: Any
) -> tuple[Series, TruthBlock]:
    """One closed-loop run: its own JSBSim flown on its navigator; returns the series and the flight."""
    guidance = NavPositionSource()
    flight = Flight(sc, position_source=guidance)
    holder: dict[str, TruthBlock] = {}
    series = simulate(
        sc, nominal, np.array([run]), flight=flight, guidance=guidance, flown_out=holder, **kwargs
    )
    return series, holder["flown"]


class _TruthSource:
    """Truth blocks for the loop: slices of a flown truth, or a closed-loop flight flown now."""

    def __init__(self, truth: Truth, flight: Flight | None, clock: Clock, sc: Scenario) -> None:
        self._truth, self._flight = truth, flight
        self._blocks: list[TruthBlock] = []
        self._antenna = Installed.from_scenario(sc).antenna_structural_m
        self._gbas_idx = clock.gbas_samples
        if flight is not None:
            self._blocks.append(flight.advance(1))
        self.first = self._blocks[0] if self._blocks else truth

    def block(self, k0: int, k1: int) -> TruthBlock:
        """Samples ``k0 … k1 − 1``."""
        if self._flight is None:
            return self._truth.slice(k0, k1)
        b = self._flight.advance(k1 - k0)
        self._blocks.append(b)
        return b

    def fix(self, fixes: GbasFixes, j: int) -> tuple[Array, Array, Array]:
        """The fixes of GBAS epoch j: nominal fix, or the nominal error at the flown antenna."""
        if self._flight is None:
            return fixes.lat_rad[:, j], fixes.lon_rad[:, j], fixes.h_m[:, j]
        b = self._blocks[-1]
        lat, lon, h = _antenna_positions(b, np.array([len(b) - 1]), self._antenna)
        return geo.ned_to_lla(fixes.err_ned_m[:, j], lat[0], lon[0], h[0])

    def flown(self) -> TruthBlock:
        """The truth actually flown."""
        return self._truth if self._flight is None else concat_blocks(self._blocks)


def _progress(enabled: bool, total_s: float) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total_s,
        unit="sim-s",
        desc="flying",
        leave=False,
        bar_format=("{desc} {bar} {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]"),
    )


def _series(
    sc: Scenario,
    truth: TruthBlock,
    clock: Clock,
    runs: NDArray[np.int64],
    rec: _Recorder,
    fixes: GbasFixes,
    fm: FixMonitor | None = None,
) -> Series:
    """Errors against the truth, formed once for the whole batch."""
    g = fixes.geometry
    idx = clock.epoch_samples
    err_ned = geo.lla_to_ned(
        rec.lat, rec.lon, rec.h, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx]
    )
    fas = approach.Fas.from_config(sc.approach)
    dev_true = approach.deviations(fas, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])
    dev_est = approach.deviations(fas, rec.lat, rec.lon, rec.h)
    course = fas.course_rad
    u_right = np.array([-np.sin(course), np.cos(course), 0.0])
    u_along = np.array([np.cos(course), np.sin(course), 0.0])
    w_vert = np.array([0.0, 0.0, -1.0]) + np.tan(fas.gpa_rad) * u_along  # DO-253 s_vert
    # the antenna's lever arm at each epoch (the CG moves as fuel burns), and (Ĉ − C) l_b
    lever = antenna_lever_b_m(
        Installed.from_scenario(sc).antenna_structural_m, truth.cg_structural_m[idx]
    )
    dl = ((geo.quat_to_dcm(rec.q) - geo.quat_to_dcm(truth.q_nb[idx])) @ lever[..., None])[..., 0]
    err_ant = err_ned + dl
    point = sc.integrity.protected_point
    err_p = err_ned if point == "cg" else err_ant
    gbas_avail = np.repeat(g.available, clock.gbas_every)[: idx.size]
    chosen = pl_method(sc.integrity.method, sc.integrity.analytic_seed)
    levels = {m: (rec.levels[:, :, i, 0], rec.levels[:, :, i, 1]) for i, m in enumerate(PL_METHODS)}
    return Series(
        runs=runs,
        t_s=truth.t_s[idx].copy(),
        lat_rad=rec.lat,
        lon_rad=rec.lon,
        h_m=rec.h,
        v_n_mps=rec.v,
        euler_rad=np.stack(geo.quat_to_euler(rec.q), axis=-1),
        err_ned_m=err_ned,
        err_v_n_mps=rec.v - truth.v_n_mps[idx],
        err_lat_m=err_p @ u_right,
        err_vert_m=err_p @ w_vert,
        err_ant_ned_m=err_ant,
        protected_point=point,
        sigma_ned_m=rec.sigma,
        sigma_heading_rad=rec.sigma_heading,
        gbas_available=gbas_avail,
        fix_accepted=rec.accepted,
        vpl_m=rec.vpl,
        lpl_m=rec.lpl,
        val_m=rec.val,
        lal_m=rec.lal,
        vpl_alert=rec.vpl_alert,
        lpl_alert=rec.lpl_alert,
        excluded_imu=rec.excluded,
        fdi_alarm_s=rec.fdi_alarm_s,
        tse_vert_m=np.broadcast_to(dev_true.vert_dev_m, rec.lat.shape).copy(),
        tse_lat_m=np.broadcast_to(dev_true.lat_dev_m, rec.lat.shape).copy(),
        est_dev_vert_m=dev_est.vert_dev_m,
        est_dev_lat_m=dev_est.lat_dev_m,
        method=chosen,
        levels_m=levels,
        fix_excluded=rec.fix_excluded,
        fix_test_ratio=rec.fix_ratio,
        window_test_ratio=rec.window_ratio,
        ins_detect_s=(np.full(runs.size, np.nan) if fm is None else fm.detect_s.copy()),
        ins_tests=(np.zeros((runs.size, 4), np.int64) if fm is None else fm.counts()),
        gbas=fixes.geometry,
        gbas_err_ned_m=fixes.err_ned_m,
        heading_aid=sc.navigator.heading_aid_rate_hz > 0.0,
    )


def prepare_truth(sc: Scenario, progress: bool = False) -> Truth:
    """The scenario's flight on truth, flown once and cached (DESIGN.md principle 3)."""
    return cached_truth(sc, cache_dir(), progress=progress)
