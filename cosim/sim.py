"""The co-simulation loop: the one module that knows every stage, and the one that owns the clock.

``truth -> IMU array -> FDI + fusion -> navigator (propagate at the IMU rate, update at each GBAS
fix) -> integrity monitor -> series (and telemetry)``. Every stage is batched over ``R`` runs; a
single run is ``R = 1``. The loop steps over navigator output epochs (``[navigator]
output_rate_hz``, default 10 Hz); GBAS epochs (2 Hz) are a subset of them.

Open loop (default): the aircraft flies on truth and all runs share one cached flight (docs/contracts.md,
determinism). Closed loop (``[aircraft] guidance = "navigator"``): the autopilot follows the
navigator's estimate of run 0, one JSBSim per run, flown epoch by epoch inside this loop.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import approach, geo
from cosim.epochs import EpochChunk, chunk_epochs
from cosim.errors import InputError
from cosim.flight import Flight, Truth, TruthBlock, cached_truth, concat_blocks
from cosim.installed import Installed, antenna_positions
from cosim.nav.fdi import FdiState, ParityFdi
from cosim.nav.fix_monitor import FixMonitor, FixMonitorParams, MonitorEpoch, fix_statistics
from cosim.nav.fusion import LeverArmReferral, fuse, fuse_sensor, fused_error_model
from cosim.nav.integrity import IntegrityMonitor
from cosim.nav.navigator import Navigator
from cosim.nav.params import NavigatorParams, initial_state_from_truth
from cosim.rng import Source, generator
from cosim.scenario import Scenario
from cosim.sensors.gbas import GbasEmulator
from cosim.sensors.imu import ImuArray, ImuSamples
from cosim.series import PER_RUN as PER_RUN
from cosim.series import Clock as Clock
from cosim.series import GbasFixes as GbasFixes
from cosim.series import Recorder, form_series
from cosim.series import Series as Series

Array = NDArray[np.float64]


def cache_dir() -> Path:
    """Where flown truths are cached (``$COSIM_CACHE_DIR``, default ``~/.cache/cosim``)."""
    return Path(os.environ.get("COSIM_CACHE_DIR", Path.home() / ".cache" / "cosim"))


def gbas_fixes(sc: Scenario, truth: Truth, clock: Clock, runs: NDArray[np.int64]) -> GbasFixes:
    """GBAS geometry at its epochs (once for all runs) and each run's fixes."""
    idx = clock.gbas_samples
    lat, lon, h = antenna_positions(truth, idx, Installed.from_scenario(sc).antenna_structural_m)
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
    include: NDArray[np.bool_]  # (R, K) the IMUs fused (all until the FDI excludes one)
    referral: LeverArmReferral | None  # IMUs away from the CG: their Δv referred to it
    fix_monitor: FixMonitor | None = None  # the INS monitor of the GBAS fix
    fix_state: MonitorEpoch | None = None  # its latest output
    fdi_state: FdiState | None = None  # the FDI's latest output


def sample_block(stages: Stages, block: TruthBlock) -> ImuSamples:
    """The IMU array's samples of a block of truth (each IMU at its installed place)."""
    increments = stages.installed.imu_increments(block)
    return stages.imu.sample(block.dtheta_b_rad, increments, block.t_s)


def sense_and_propagate(
    stages: Stages,
    samples: ImuSamples,
    cg_structural_m: Array,
    sc: Scenario,
    heading: Array | None = None,
) -> None:
    """One block of IMU samples (:func:`sample_block`) through the inertial chain: the velocity
    increments are referred to the CG (IMUs away from it; ``cg_structural_m`` (3,) the CG at the
    block's last sample), the FDI tests the referred outputs (an exclusion switches the
    navigator to the fused model of the IMUs left), fusion combines the trusted IMUs and the
    navigator propagates (with the heading aid's measurements of the block, if any)."""
    imu, method = stages.imu, sc.fusion.method
    r_b = stages.installed.imu_lever_arms_b_m(cg_structural_m)
    if stages.referral is not None and r_b is not None:  # dv referred with the fused rates
        dth = fuse_sensor(samples.dtheta_s_rad, imu.C_sb, stages.include, method=method)
        referred = replace(samples, dv_s_mps=stages.referral.refer(dth, samples.dv_s_mps, r_b))
        dv = fuse_sensor(referred.dv_s_mps, imu.C_sb, stages.include, method=method)
    else:
        referred = samples
        dth, dv = fuse(
            samples.dtheta_s_rad, samples.dv_s_mps, imu.C_sb, stages.include, method=method
        )
    if stages.fdi is not None:
        fdi = stages.fdi_state = stages.fdi.step(referred, samples.t_s)
        if fdi.include.tobytes() != stages.include.tobytes():  # an IMU excluded: K-1 noise
            stages.nav.set_imu_model(fused_error_model(imu.model, imu.C_sb, fdi.include))
            stages.include = fdi.include  # both fused again from the IMUs left
            dth, dv = fuse(
                samples.dtheta_s_rad, referred.dv_s_mps, imu.C_sb, stages.include, method=method
            )
    stages.nav.propagate(dth, dv, imu.dt_s, heading)


def _make_stages(sc: Scenario, truth: TruthBlock, runs: NDArray[np.int64]) -> Stages:
    imu = ImuArray.from_scenario(sc, runs)
    installed = Installed.from_scenario(sc)
    cg0 = truth.cg_structural_m[0]
    fused = fused_error_model(imu.model, imu.C_sb, np.ones(imu.count, dtype=bool))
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
    include = np.ones((runs.size, imu.count), dtype=bool)
    referral = (
        None
        if installed.imu_structural_m is None
        else LeverArmReferral(imu.C_sb, runs.size, imu.dt_s, sc.fusion.lever_arm == "full")
    )
    stages = Stages(
        imu, installed, fdi, nav, monitor, AlertLimits.from_scenario(sc), include, referral
    )
    if sc.integrity.ins_monitor:
        stages.fix_monitor = FixMonitor(FixMonitorParams.from_scenario(sc), runs.size)
    return stages


def _monitor_fixes(
    stages: Stages, rec: Recorder, e: int, t_s: float, fix: tuple[Array, Array, Array, Array]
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
    CAT I scaled with height and distance (Annex 10 App. B Tables B-68/B-69), or fixed.

    Only the distance to the LTP and the height above it enter the tables: the approach frame's
    along-track and up components of ``r_e − r_e,LTP`` (ECEF), two fixed rows of ``C_an C_ne,LTP``
    (``cosim.approach.deviations`` in a few element-wise operations per epoch)."""

    fas: approach.Fas
    fixed_m: tuple[float, float] | None
    antenna: bool  # the protected point is the GBAS antenna (else the IMU / CG)
    ltp_e_m: Array  # (3,) the LTP, ECEF
    along_up_e: Array  # (2, 3) the approach frame's x (LTP -> FPAP) and up axes, in ECEF

    @classmethod
    def from_scenario(cls, sc: Scenario) -> AlertLimits:
        i = sc.integrity
        fas = approach.Fas.from_config(sc.approach)
        C_ae = approach.approach_to_ned_matrix(fas).T @ geo.ecef_to_ned_matrix(
            fas.ltp_lat_rad, fas.ltp_lon_rad
        )
        return cls(
            fas,
            (i.val_m, i.lal_m) if i.alert_limits == "fixed" else None,
            i.protected_point == "antenna",
            geo.lla_to_ecef(fas.ltp_lat_rad, fas.ltp_lon_rad, fas.ltp_h_m),
            C_ae[[0, 2]],
        )

    def at(self, nav: Navigator) -> tuple[Array, Array]:
        """``(val_m, lal_m)`` (R,) at the navigator's estimate of the protected point."""
        st = nav.state
        return self.at_point(st.lat_rad, st.lon_rad, st.h_m, nav.antenna_lever_arm_n_m)

    def at_point(
        self, lat_rad: Array, lon_rad: Array, h_m: Array, antenna_lever_arm_n_m: Array
    ) -> tuple[Array, Array]:
        """``(val_m, lal_m)`` at the CG estimates ``lat_rad, lon_rad, h_m (...)`` (or the antenna
        estimates, the CG's plus ``antenna_lever_arm_n_m (..., 3)`` NED): any leading axes."""
        if self.fixed_m is not None:
            return np.full(lat_rad.shape, self.fixed_m[0]), np.full(lat_rad.shape, self.fixed_m[1])
        lat, lon, h = lat_rad, lon_rad, h_m
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        r_e = geo.A_M / np.sqrt(1.0 - geo.E2 * sl * sl)
        x, y, z = (r_e + h) * cl * co, (r_e + h) * cl * so, (r_e * (1.0 - geo.E2) + h) * sl
        if self.antenna:  # the navigator's estimate of the antenna: p̂ + l̄, l̄ to ECEF
            l_n = antenna_lever_arm_n_m
            ln, le, ld = l_n[..., 0], l_n[..., 1], l_n[..., 2]
            x = x - sl * co * ln - so * le - cl * co * ld
            y = y - sl * so * ln + co * le - cl * so * ld
            z = z + cl * ln - sl * ld
        dx, dy, dz = x - self.ltp_e_m[0], y - self.ltp_e_m[1], z - self.ltp_e_m[2]
        (ax, ay, az), (ux, uy, uz) = self.along_up_e
        dist = -(ax * dx + ay * dy + az * dz)  # to go to the LTP along the course
        up = ux * dx + uy * dy + uz * dz
        return approach.cat1_alert_limits(self.fas, dist, up)


class EpochHook(Protocol):
    """An observer of the loop (telemetry, ``cosim.runner``). ``start`` once the stages exist;
    ``epoch`` after each output epoch's update, to read what only the live stages hold (the last
    IMU sample, the fix tests, the FDI); ``chunk`` once epochs ``e0 … e1 − 1`` are recorded in
    ``rec`` (the estimate, its σ and the protection levels, formed a chunk of epochs at a time)."""

    def start(self, stages: Stages, clock: Clock) -> None: ...

    def epoch(self, e: int, stages: Stages, samples: ImuSamples | None) -> None: ...

    def chunk(self, e0: int, e1: int, rec: Recorder, fixes: GbasFixes) -> None: ...


def simulate(
    sc: Scenario,
    truth: Truth,
    runs: ArrayLike,
    *,
    flight: Flight | None = None,
    guidance: NavPositionSource | None = None,
    on_epoch: EpochHook | None = None,
    progress: bool = False,
) -> tuple[Series, TruthBlock]:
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
    on_epoch : an :class:`EpochHook` (telemetry), told of each epoch and each recorded chunk.
    progress : show a progress bar over simulated time.

    Returns
    -------
    series : the :class:`Series` of the ``R`` runs.
    flown : the truth flown (open loop: ``truth`` itself).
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
    epochs, epoch_t = clock.epoch_samples, clock.epoch_t_s
    rec = Recorder(runs.size, epochs.size)
    chunk = EpochChunk(runs.size, chunk_epochs(runs.size, epochs.size))
    heading_aid = HeadingAid.from_scenario(sc, runs, clock)
    imu_ahead = None if flight is not None else _ImuAhead(truth, epochs, runs.size)
    bar = _progress(progress, sc.scenario.duration_s)
    samples = None
    cg = source.first.cg_structural_m[0]  # the CG at the epoch (the fuel burns)
    available = g.available.tolist()
    no_fix = np.zeros(runs.size, dtype=bool)  # read, never written
    if on_epoch is not None:
        on_epoch.start(stages, clock)
    for e, k1 in enumerate(epochs.tolist()):
        t = float(epoch_t[e])
        if e > 0:
            k0, hdg = int(epochs[e - 1]) + 1, None
            if imu_ahead is None or heading_aid is not None:  # a block of truth (or flown now)
                blk = source.block(k0, k1 + 1)
                samples = (
                    sample_block(stages, blk) if imu_ahead is None else imu_ahead.take(stages, e)
                )
                hdg = None if heading_aid is None else heading_aid.block(blk, k0)
                cg = blk.cg_structural_m[-1]
            else:  # open loop: the samples drawn ahead, and the CG
                samples, cg = imu_ahead.take(stages, e), truth.cg_structural_m[k1]
            sense_and_propagate(stages, samples, cg, sc, hdg)
            if stages.fdi_state is not None:
                rec.put_fdi(e, stages.fdi_state)
        j = e // clock.gbas_every  # the latest GBAS epoch
        fix_now = e % clock.gbas_every == 0 and available[j]
        accepted = no_fix
        if fix_now:
            use = np.ones(runs.size, dtype=bool)
            lat, lon, h = source.fix(fixes, j)
            # the weight-and-balance CG at the fix (the CG moves as fuel burns)
            stages.nav.set_antenna_lever_arm(stages.installed.antenna_b_m(cg))
            if stages.fix_monitor is not None:
                use = _monitor_fixes(stages, rec, e, t, (lat, lon, h, g.cov_ned_m2[j]))
            accepted = stages.nav.update(lat, lon, h, g.cov_ned_m2[j], use).accepted
            rec.accepted[:, e] = accepted
        if on_epoch is not None:
            on_epoch.epoch(e, stages, samples)
        if chunk.take(e, t, j, stages.nav, accepted) or e == epochs.size - 1:
            e0 = chunk.e0
            chunk.flush(rec, stages, g)  # the records of the chunk's epochs
            if on_epoch is not None:
                on_epoch.chunk(e0, e + 1, rec, fixes)
        if bar is not None and e % 50 == 0:
            bar.update(t - bar.n)
    if bar is not None:
        bar.update(sc.scenario.duration_s - bar.n)
        bar.close()
    del chunk  # its buffers, before the series' arrays are formed
    flown = source.flown()
    return form_series(sc, flown, clock, runs, rec, fixes, stages.fix_monitor), flown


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
    return simulate(sc, nominal, np.array([run]), flight=flight, guidance=guidance, **kwargs)


class _ImuAhead:
    """Open loop: the IMU array sampled over several output epochs in one call (its state carries
    over, so any block split gives the same samples), handed out epoch by epoch."""

    RUN_EPOCHS = 16  # run·epochs sampled at once (23 kB of samples with K = 3 at 100 Hz)

    def __init__(self, truth: Truth, epochs: NDArray[np.int64], n_runs: int) -> None:
        self._truth, self._epochs = truth, epochs
        self._m = max(1, self.RUN_EPOCHS // n_runs)
        self._k0, self._k1 = 0, 0
        self._samples: ImuSamples | None = None

    def take(self, stages: Stages, e: int) -> ImuSamples:
        """The samples of epoch ``e`` (truth samples after epoch ``e − 1``'s up to its own)."""
        k0, k1 = int(self._epochs[e - 1]) + 1, int(self._epochs[e]) + 1
        if k1 > self._k1 or self._samples is None:
            last = min(e + self._m, self._epochs.size) - 1
            self._k0, self._k1 = k0, int(self._epochs[last]) + 1
            self._samples = sample_block(stages, self._truth.slice(self._k0, self._k1))
        s, a, b = self._samples, k0 - self._k0, k1 - self._k0
        c = np.ascontiguousarray  # each epoch's samples as the sampler returns them (C order)
        return ImuSamples(
            s.t_s[a:b], s.dt_s, c(s.dtheta_s_rad[:, :, a:b]), c(s.dv_s_mps[:, :, a:b])
        )


class _TruthSource:
    """Truth blocks for the loop: slices of a flown truth, or a closed-loop flight flown now."""

    def __init__(self, truth: Truth, flight: Flight | None, clock: Clock, sc: Scenario) -> None:
        self._truth, self._flight = truth, flight
        self._blocks: list[TruthBlock] = []
        self._fix_rows: tuple[GbasFixes, Array, Array, Array] | None = None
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
            if self._fix_rows is None or self._fix_rows[0] is not fixes:  # (J, R): an epoch's
                lat, lon, h = (
                    np.ascontiguousarray(a.T) for a in (fixes.lat_rad, fixes.lon_rad, fixes.h_m)
                )
                self._fix_rows = (fixes, lat, lon, h)  # runs contiguous, not a page apart each
            _, lat, lon, h = self._fix_rows
            return lat[j], lon[j], h[j]
        b = self._blocks[-1]
        lat, lon, h = antenna_positions(b, np.array([len(b) - 1]), self._antenna)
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


def prepare_truth(sc: Scenario, progress: bool = False) -> Truth:
    """The scenario's flight on truth, flown once and cached (``cosim.flight.cached_truth``)."""
    return cached_truth(sc, cache_dir(), progress=progress)
