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
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim import approach, geo
from cosim.errors import InputError
from cosim.flight import Flight, Truth, TruthBlock, cached_truth, concat_blocks
from cosim.nav import scoring as integrity
from cosim.nav.fdi import ParityFdi
from cosim.nav.fusion import fuse, fused_error_model
from cosim.nav.integrity import IntegrityMonitor
from cosim.nav.navigator import Navigator, NavigatorParams, initial_state_from_truth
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

    ``err_lat_m`` is the error right of the FAS course; ``err_vert_m = −err_d``.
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
    err_lat_m: Array  # (R, E)
    sigma_ned_m: Array  # (R, E, 3)
    gbas_available: NDArray[np.bool_]  # (E,) a fix was used at the last GBAS epoch
    vpl_m: Array  # (R, E)
    lpl_m: Array
    val_m: Array  # (E,)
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

    @property
    def err_vert_m(self) -> Array:
        return -self.err_ned_m[..., 2]


def _antenna_positions(
    truth: TruthBlock, idx: NDArray[np.int64], lever_b_m: Array
) -> tuple[Array, Array, Array]:
    """Truth GNSS antenna position at the sample indices (CG + C_nb · lever arm)."""
    r_n = np.einsum("tij,j->ti", geo.quat_to_dcm(truth.q_nb[idx]), lever_b_m)
    return geo.ned_to_lla(r_n, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])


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
    lever = np.asarray(sc.aircraft.gnss_antenna_b_m, dtype=np.float64)
    lat, lon, h = _antenna_positions(truth, idx, lever)
    gbas = GbasEmulator.from_scenario(sc)
    geometry = gbas.geometry(truth.t_s[idx], lat, lon, h, truth.v_n_mps[idx])
    err = gbas.fix_errors(geometry, runs)
    fix_lat, fix_lon, fix_h = geo.ned_to_lla(np.nan_to_num(err), lat, lon, h)
    return GbasFixes(geometry, err, fix_lat, fix_lon, fix_h)


@dataclass
class _Stages:
    """The stateful stages of one batch of runs."""

    imu: ImuArray
    fdi: ParityFdi | None
    nav: Navigator
    monitor: IntegrityMonitor
    fdi_state: Any = None  # the FDI's latest output


def _make_stages(sc: Scenario, truth: TruthBlock, runs: NDArray[np.int64]) -> _Stages:
    imu = ImuArray.from_scenario(sc, runs)
    fused = fused_error_model(imu.models, imu.C_sb, np.ones(imu.count, dtype=bool))
    fdi = ParityFdi.from_scenario(sc, imu, runs.size) if sc.fusion.fdi and imu.count >= 3 else None
    params = NavigatorParams.from_scenario(sc, fused)
    state0, P0 = initial_state_from_truth(
        truth.lat_rad[0], truth.lon_rad[0], truth.h_m[0], truth.v_n_mps[0], truth.q_nb[0],
        runs, sc.scenario.seed, params.initial,
    )  # fmt: skip
    nav = Navigator(params, state0, P0, float(truth.t_s[0]), runs=runs)
    monitor = IntegrityMonitor.from_scenario(sc, fused)
    return _Stages(imu, fdi, nav, monitor)


class _Recorder:
    """Preallocated per-epoch records of the batch (errors are formed after the loop)."""

    def __init__(self, R: int, E: int) -> None:
        self.lat, self.lon, self.h = np.empty((R, E)), np.empty((R, E)), np.empty((R, E))
        self.v, self.q, self.sigma = np.empty((R, E, 3)), np.empty((R, E, 4)), np.empty((R, E, 3))
        self.vpl, self.lpl = np.empty((R, E)), np.empty((R, E))
        self.vpl_alert, self.lpl_alert = np.empty((R, E), bool), np.empty((R, E), bool)
        self.excluded = np.full((R, E), -1, np.int64)
        self.fdi_alarm_s = np.full(R, np.nan)

    def put(self, e: int, stages: _Stages, integ: Any) -> None:
        st = stages.nav.state
        self.lat[:, e], self.lon[:, e], self.h[:, e] = st.lat_rad, st.lon_rad, st.h_m
        self.v[:, e], self.q[:, e] = st.v_n_mps, st.q_nb
        self.sigma[:, e] = stages.nav.sigma_ned_m
        self.vpl[:, e], self.lpl[:, e] = integ.vpl_m, integ.lpl_m
        self.vpl_alert[:, e], self.lpl_alert[:, e] = integ.vpl_alert, integ.lpl_alert


EpochHook = Callable[[int, float, "_Stages", Any, Any, GbasFixes, int], None]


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
    bar = _progress(progress, sc.scenario.duration_s)
    samples = None
    for e, k1 in enumerate(epochs):
        if e > 0:
            blk = source.block(int(epochs[e - 1]) + 1, int(k1) + 1)
            samples = stages.imu.sample(blk.dtheta_b_rad, blk.dv_b_mps, blk.t_s)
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
                samples.dtheta_s_rad, samples.dv_s_mps, stages.imu.C_sb, include,
                lever_arm_b_m=stages.imu.lever_arm_b_m, dt_s=clock.dt_s, method=sc.fusion.method,
            )  # fmt: skip
            stages.nav.propagate(dth, dv, clock.dt_s)
        t = e / sc.navigator.output_rate_hz
        j = e // clock.gbas_every  # the latest GBAS epoch
        fix_now = e % clock.gbas_every == 0 and bool(g.available[j])
        if fix_now:
            lat, lon, h = source.fix(fixes, j)
            stages.nav.update(lat, lon, h, g.cov_ned_m2[j], np.ones(runs.size, dtype=bool))
        integ = stages.monitor.step(
            t, fix_now, g.vpl_m[j], g.lpl_m[j], g.sigma_vert_m[j], g.sigma_lat_m[j],
            stages.nav.P, g.val_m[j], g.lal_m[j],
        )  # fmt: skip
        rec.put(e, stages, integ)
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
    return _series(sc, flown, clock, runs, rec, g)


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
    series = simulate(sc, nominal, np.array([run]), flight=flight, guidance=guidance,
                      flown_out=holder, **kwargs)  # fmt: skip
    return series, holder["flown"]


class _TruthSource:
    """Truth blocks for the loop: slices of a flown truth, or a closed-loop flight flown now."""

    def __init__(self, truth: Truth, flight: Flight | None, clock: Clock, sc: Scenario) -> None:
        self._truth, self._flight = truth, flight
        self._blocks: list[TruthBlock] = []
        self._lever = np.asarray(sc.aircraft.gnss_antenna_b_m, dtype=np.float64)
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
        lat, lon, h = _antenna_positions(b, np.array([len(b) - 1]), self._lever)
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
    g: GbasGeometry,
) -> Series:
    """Errors against the truth, formed once for the whole batch."""
    idx = clock.epoch_samples
    err_ned = geo.lla_to_ned(
        rec.lat, rec.lon, rec.h, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx]
    )
    fas = approach.Fas.from_config(sc.approach)
    dev_true = approach.deviations(fas, truth.lat_rad[idx], truth.lon_rad[idx], truth.h_m[idx])
    dev_est = approach.deviations(fas, rec.lat, rec.lon, rec.h)
    course = fas.course_rad
    u_right = np.array([-np.sin(course), np.cos(course), 0.0])
    gbas_avail = np.repeat(g.available, clock.gbas_every)[: idx.size]
    val = np.repeat(g.val_m, clock.gbas_every)[: idx.size]
    lal = np.repeat(g.lal_m, clock.gbas_every)[: idx.size]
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
        err_lat_m=err_ned @ u_right,
        sigma_ned_m=rec.sigma,
        gbas_available=gbas_avail,
        vpl_m=rec.vpl,
        lpl_m=rec.lpl,
        val_m=val,
        lal_m=lal,
        vpl_alert=rec.vpl_alert,
        lpl_alert=rec.lpl_alert,
        excluded_imu=rec.excluded,
        fdi_alarm_s=rec.fdi_alarm_s,
        tse_vert_m=np.broadcast_to(dev_true.vert_dev_m, rec.lat.shape).copy(),
        tse_lat_m=np.broadcast_to(dev_true.lat_dev_m, rec.lat.shape).copy(),
        est_dev_vert_m=dev_est.vert_dev_m,
        est_dev_lat_m=dev_est.lat_dev_m,
    )


# --- statistics and tables ------------------------------------------------------------------------


def _rms(x: Array, axis: int = -1) -> Array:
    return np.sqrt(np.nanmean(x**2, axis=axis))


def _finite_max(x: Array, axis: int = -1) -> Array:
    return np.max(np.where(np.isfinite(x), x, -np.inf), axis=axis, initial=-np.inf)


def run_statistics(sc: Scenario, series: Series) -> pd.DataFrame:
    """One row per run: errors, protection levels, integrity scores and outages bridged."""
    s = series
    err_h = np.hypot(s.err_ned_m[..., 0], s.err_ned_m[..., 1])
    err_v = np.abs(s.err_vert_m)
    scores = integrity.score_epochs(s.err_vert_m, s.err_lat_m, s.vpl_m, s.lpl_m, s.val_m, s.lal_m)
    code = scores.code
    coast = ~s.gbas_available
    reports = integrity.outage_reports(
        s.t_s, np.broadcast_to(s.gbas_available, code.shape), s.vpl_m, s.val_m, s.lpl_m, s.lal_m
    )
    bridged = np.ones(s.runs.size, dtype=bool)
    tta = np.full(s.runs.size, np.nan)
    for rep in reports:
        bridged[rep.run] &= rep.bridged
        if np.isfinite(rep.time_to_alert_s):
            tta[rep.run] = np.fmin(tta[rep.run], rep.time_to_alert_s)
    coast_or_nan = np.where(coast, 1.0, np.nan)
    with np.errstate(invalid="ignore"):
        table = {
            "run": s.runs,
            "err_h_rms_m": _rms(err_h),
            "err_v_rms_m": _rms(err_v),
            "err_h_max_m": err_h.max(axis=-1),
            "err_v_max_m": err_v.max(axis=-1),
            "vpl_max_m": _finite_max(s.vpl_m),
            "lpl_max_m": _finite_max(s.lpl_m),
            "epochs": np.full(s.runs.size, s.t_s.size),
            "mi_epochs": (code == integrity.IntegrityClass.MISLEADING).sum(-1)
            + (code == integrity.IntegrityClass.HAZARDOUS).sum(-1),
            "hmi_epochs": (code == integrity.IntegrityClass.HAZARDOUS).sum(-1),
            "alert_epochs": (s.vpl_alert | s.lpl_alert).sum(-1),
            "unavailable_epochs": (code == integrity.IntegrityClass.UNAVAILABLE).sum(-1),
            "longest_bridged_outage_s": integrity.longest_bridged_outage_s(
                s.t_s,
                np.broadcast_to(s.gbas_available, code.shape),
                s.vpl_m,
                s.val_m,
                s.lpl_m,
                s.lal_m,
            ),
            "bridged": bridged,
            "time_to_alert_s": tta,
            "coast_err_h_max_m": np.nan_to_num(
                np.nanmax(err_h * coast_or_nan, axis=-1, initial=0.0)
            ),
            "coast_err_v_max_m": np.nan_to_num(
                np.nanmax(err_v * coast_or_nan, axis=-1, initial=0.0)
            ),
            "coast_vpl_max_m": _finite_max(np.where(coast, s.vpl_m, -np.inf)).clip(0.0),
            "tse_vert_rms_m": _rms(s.tse_vert_m),
            "tse_lat_rms_m": _rms(s.tse_lat_m),
            "fte_vert_rms_m": _rms(s.est_dev_vert_m),
            "fte_lat_rms_m": _rms(s.est_dev_lat_m),
            "fdi_alarm_s": s.fdi_alarm_s,
            "excluded_imu": s.excluded_imu[:, -1],
        }
    df = pd.DataFrame(table)
    df["availability"] = 1.0 - df["unavailable_epochs"] / df["epochs"]
    return df


def summarize_runs(stats: pd.DataFrame) -> dict[str, Any]:
    """The per-configuration entry of ``summary.json`` (DESIGN.md) from :func:`run_statistics`.

    RMS errors are over all runs' epochs; maxima over all runs; counts summed; availability the
    mean; ``longest_bridged_outage_s`` the smallest over the runs (what every run bridged).
    """
    return {
        "err_h_rms_m": float(np.sqrt(np.mean(stats["err_h_rms_m"] ** 2))),
        "err_v_rms_m": float(np.sqrt(np.mean(stats["err_v_rms_m"] ** 2))),
        "err_v_max_m": float(stats["err_v_max_m"].max()),
        "vpl_max_m": float(stats["vpl_max_m"].max()),
        "lpl_max_m": float(stats["lpl_max_m"].max()),
        "epochs": int(stats["epochs"].sum()),
        "mi_epochs": int(stats["mi_epochs"].sum()),
        "hmi_epochs": int(stats["hmi_epochs"].sum()),
        "alert_epochs": int(stats["alert_epochs"].sum()),
        "availability": float(stats["availability"].mean()),
        "longest_bridged_outage_s": float(stats["longest_bridged_outage_s"].min()),
        "time_to_alert_s": _nan_to_none(float(stats["time_to_alert_s"].min())),
        # flight technical error (estimate vs FAS), total system error (truth vs FAS); the
        # navigation system error is err_*: TSE = FTE − NSE (estimate − truth)
        **{k: float(np.sqrt(np.mean(stats[k] ** 2))) for k in _PATH_ERRORS},
    }


_PATH_ERRORS = ("tse_vert_rms_m", "tse_lat_rms_m", "fte_vert_rms_m", "fte_lat_rms_m")


def _nan_to_none(x: float) -> float | None:
    return None if not np.isfinite(x) else x


def nav_table(series: Series) -> pd.DataFrame:
    """``nav.parquet``: DESIGN.md's columns first, then ``val_m, lal_m, err_lat_m, excluded_imu``
    and the approach errors ``tse_*`` (truth against the FAS) and ``fte_*`` (estimate against it)."""
    s = series
    R, E = s.lat_rad.shape
    deg = np.degrees
    cols: dict[str, Any] = {
        "run": np.repeat(s.runs, E),
        "t_s": np.tile(s.t_s, R),
        "lat_deg": deg(s.lat_rad).ravel(),
        "lon_deg": deg(s.lon_rad).ravel(),
        "h_m": s.h_m.ravel(),
    }
    for i, name in enumerate(("vn_mps", "ve_mps", "vd_mps")):
        cols[name] = s.v_n_mps[..., i].ravel()
    for i, name in enumerate(("roll_deg", "pitch_deg", "yaw_deg")):
        cols[name] = deg(s.euler_rad[..., i]).ravel()
    for i, axis in enumerate("ned"):
        cols[f"err_{axis}_m"] = s.err_ned_m[..., i].ravel()
    for i, axis in enumerate("ned"):
        cols[f"sigma_{axis}_m"] = s.sigma_ned_m[..., i].ravel()
    cols["gbas_available"] = np.tile(s.gbas_available, R)
    cols["vpl_m"], cols["lpl_m"] = s.vpl_m.ravel(), s.lpl_m.ravel()
    cols["vpl_alert"], cols["lpl_alert"] = s.vpl_alert.ravel(), s.lpl_alert.ravel()
    cols["val_m"], cols["lal_m"] = np.tile(s.val_m, R), np.tile(s.lal_m, R)
    cols["err_lat_m"] = s.err_lat_m.ravel()
    cols["excluded_imu"] = s.excluded_imu.ravel()
    cols["tse_vert_m"], cols["tse_lat_m"] = s.tse_vert_m.ravel(), s.tse_lat_m.ravel()
    cols["fte_vert_m"], cols["fte_lat_m"] = s.est_dev_vert_m.ravel(), s.est_dev_lat_m.ravel()
    return pd.DataFrame(cols)


# --- telemetry ------------------------------------------------------------------------------------


class _TelemetryHook:
    """Builds the :class:`TelemetryEpoch` of one run of the batch at each output epoch."""

    def __init__(self, sc: Scenario, stream: Any, position: int) -> None:
        from cosim.telemetry.mavlink import TelemetryEpoch

        self._epoch_cls = TelemetryEpoch
        self._stream, self._r = stream, position
        self._geoid_m = sc.approach.geoid_undulation_m
        self._ltp_h_m = sc.approach.ltp_h_m
        self._dt_s = 1.0 / sc.imu.rate_hz
        self._fix = (np.nan, np.nan, np.nan)

    def __call__(self, e: int, t: float, stages: _Stages, samples: Any, integ: Any,
                 fixes: GbasFixes, j: int) -> None:  # fmt: skip
        r, g, nav, fdi = self._r, fixes.geometry, stages.nav, stages.fdi_state
        st = nav.state
        jl = j if j >= 0 else int(np.searchsorted(g.t_s, t, side="right")) - 1
        available = bool(g.available[jl])
        if j >= 0:
            self._fix = (
                (fixes.lat_rad[r, j], fixes.lon_rad[r, j], fixes.h_m[r, j]) if available
                else (np.nan, np.nan, np.nan)
            )  # fmt: skip
        roll, pitch, yaw = (float(a[r]) for a in geo.quat_to_euler(st.q_nb))
        if samples is None:
            k = stages.imu.count
            acc, gyr = np.zeros((k, 3)), np.zeros((k, 3))
        else:
            acc = samples.dv_s_mps[r, :, -1] / self._dt_s
            gyr = samples.dtheta_s_rad[r, :, -1] / self._dt_s
        ep = self._epoch_cls(
            t_s=t, lat_rad=float(st.lat_rad[r]), lon_rad=float(st.lon_rad[r]), h_m=float(st.h_m[r]),
            alt_msl_m=float(st.h_m[r]) - self._geoid_m, h_above_ltp_m=float(st.h_m[r]) - self._ltp_h_m,
            v_n_mps=st.v_n_mps[r], q_nb=st.q_nb[r], roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
            w_b_radps=gyr.mean(axis=0), sigma_ned_m=nav.sigma_ned_m[r],
            gbas_available=available, gbas_lat_rad=float(self._fix[0]), gbas_lon_rad=float(self._fix[1]),
            gbas_h_m=float(self._fix[2]), gbas_alt_msl_m=float(self._fix[2]) - self._geoid_m,
            gbas_sigma_vert_m=float(g.sigma_vert_m[jl]), gbas_sigma_lat_m=float(g.sigma_lat_m[jl]),
            n_sats=int(g.n_sats[jl]), gbas_fresh=j >= 0 and available,
            vpl_m=float(integ.vpl_m[r]), lpl_m=float(integ.lpl_m[r]), val_m=float(g.val_m[jl]),
            lal_m=float(g.lal_m[jl]), vpl_alert=bool(integ.vpl_alert[r]),
            lpl_alert=bool(integ.lpl_alert[r]), imu_accel_mps2=acc, imu_gyro_radps=gyr,
            innovation_ratio=float(nav.last_innovation_ratio[r]),
            fdi_alarm=fdi is not None and bool(fdi.alarm[r]),
            excluded_imu=-1 if fdi is None else int(fdi.isolated_imu[r]),
        )  # fmt: skip
        self._stream.emit(ep)


# --- one scenario end to end ----------------------------------------------------------------------


def prepare_truth(sc: Scenario, progress: bool = False) -> Truth:
    """The scenario's flight on truth, flown once and cached (DESIGN.md principle 3)."""
    return cached_truth(sc, cache_dir(), progress=progress)


@dataclass(frozen=True)
class RunResult:
    """What ``cosim run`` produced: tables, per-run statistics, the summary and the verdict."""

    scenario: Scenario
    truth: TruthBlock
    series: Series
    nav: pd.DataFrame
    gbas: pd.DataFrame
    stats: pd.DataFrame
    summary: dict[str, Any]
    out_dir: Path | None


def config_name(sc: Scenario) -> str:
    """The name of the scenario's IMU configuration in summaries (``K3-aligned``)."""
    return f"K{sc.imu.count}-{sc.imu.mounting}"


def verdict(sc: Scenario, summary_cfg: dict[str, Any]) -> tuple[bool, str]:
    """``(integrity kept and approach available, one-line verdict)``."""
    s = summary_cfg
    if s["hmi_epochs"]:
        return (
            False,
            f"HAZARDOUSLY MISLEADING: error > AL while PL ≤ AL at {s['hmi_epochs']} epochs",
        )
    if s["mi_epochs"]:
        return False, f"MISLEADING: error > PL ≤ AL at {s['mi_epochs']} epochs"
    if s["alert_epochs"]:
        return False, (
            f"integrity kept (no misleading information), but PL > AL at {s['alert_epochs']} "
            f"epochs: the approach was not available throughout"
        )
    return True, "approach flown, integrity kept: VPL ≤ VAL and LPL ≤ LAL at every epoch"


def run_scenario(
    sc: Scenario,
    runs: int = 1,
    out_dir: Path | None = None,
    *,
    mavlink: str | None = None,
    speed: float | None = None,
    telemetry_run: int | None = None,
    progress: bool = False,
) -> RunResult:
    """Fly, sense, navigate and monitor ``runs`` Monte-Carlo runs; write the run directory.

    Open loop: all runs share the cached flight. Closed loop (``guidance = "navigator"``): each
    run flies its own JSBSim on its own navigator. Telemetry (``telemetry.tlog``, and the live
    link if ``mavlink``) carries run ``telemetry_run`` (default ``[telemetry] run``).
    """
    t0 = time.perf_counter()
    t_run = sc.telemetry.run if telemetry_run is None else telemetry_run
    if t_run >= runs:
        raise InputError(f"--telemetry-run {t_run}: only runs 0..{runs - 1} exist (--runs {runs})")
    truth = prepare_truth(sc, progress=progress)
    stream, tlog_tmp = _open_telemetry(sc, out_dir, mavlink, speed)
    try:
        hook = None if stream is None else _TelemetryHook(sc, stream, 0)
        series, flown = _fly_runs(sc, truth, np.arange(runs), t_run, hook, progress)
    finally:
        if stream is not None:
            stream.close()
    geometry_fixes = gbas_fixes(sc, truth, Clock.from_scenario(sc), np.arange(runs))
    from cosim.sensors.gbas import gbas_to_table

    gbas = gbas_to_table(geometry_fixes.geometry, geometry_fixes.err_ned_m, np.arange(runs))
    stats = run_statistics(sc, series)
    cfg = {"imu_count": sc.imu.count, **summarize_runs(stats)}
    ok, line = verdict(sc, cfg)
    summary = {
        "scenario": sc.scenario.name, "runs": runs, "wall_s": time.perf_counter() - t0,
        "verdict": line, "integrity_kept": ok, "configs": {config_name(sc): cfg},
    }  # fmt: skip
    result = RunResult(sc, flown, series, nav_table(series), gbas, stats, summary, out_dir)
    if out_dir is not None:
        _write_run_dir(result, tlog_tmp)
    return result


def _fly_runs(sc: Scenario, truth: Truth, runs: NDArray[np.int64], t_run: int, hook: Any,
              progress: bool) -> tuple[Series, TruthBlock]:  # fmt: skip
    """Open loop: one batch over the shared flight. Closed loop: one flight per run."""
    if sc.aircraft.guidance == "truth":
        order = np.concatenate([[t_run], np.delete(runs, t_run)])  # the streamed run first
        series = simulate(sc, truth, order, on_epoch=hook, progress=progress)
        return _reorder(series, np.argsort(order)), truth
    parts: list[Series] = []
    flown_t: TruthBlock = truth
    for r in runs:
        s, flown = simulate_closed_loop(sc, truth, int(r), on_epoch=hook if r == t_run else None,
                                        progress=progress)  # fmt: skip
        parts.append(s)
        flown_t = flown if r == t_run else flown_t
    return _concat_series(parts), flown_t


def _reorder(s: Series, idx: NDArray[np.int64]) -> Series:
    per_run = {f: getattr(s, f)[idx] for f in _PER_RUN_FIELDS}
    return Series(**{**{f: getattr(s, f) for f in _ALL_FIELDS}, **per_run})


def _concat_series(parts: list[Series]) -> Series:
    first = parts[0]
    per_run = {f: np.concatenate([getattr(p, f) for p in parts]) for f in _PER_RUN_FIELDS}
    return Series(**{**{f: getattr(first, f) for f in _ALL_FIELDS}, **per_run})


_ALL_FIELDS = tuple(Series.__dataclass_fields__)
_PER_RUN_FIELDS = tuple(
    f for f in _ALL_FIELDS if f not in ("t_s", "gbas_available", "val_m", "lal_m")
)


def _open_telemetry(sc: Scenario, out_dir: Path | None, mavlink: str | None,
                    speed: float | None) -> tuple[Any, Path | None]:  # fmt: skip
    if out_dir is None and mavlink is None:
        return None, None
    from cosim.telemetry.sinks import TelemetryStream, load_signing_key

    key = (
        None
        if sc.telemetry.signing_key_file is None
        else load_signing_key(sc.telemetry.signing_key_file)
    )
    tmp = (out_dir or Path(".")) / ".telemetry.tlog.part"
    if out_dir is None:
        tmp = Path(os.devnull)
    stream = TelemetryStream(sc.telemetry, sc.scenario.epoch_utc, tmp, mavlink, speed, key)
    return stream, (tmp if out_dir is not None else None)


def _write_run_dir(result: RunResult, tlog_tmp: Path | None) -> None:
    """The run directory of DESIGN.md, every file written atomically."""
    from cosim.flight import plot_profile, truth_to_table
    from cosim.io import write_json_atomic, write_parquet_atomic, write_text_atomic
    from cosim.scenario import scenario_to_toml

    d = result.out_dir
    assert d is not None
    d.mkdir(parents=True, exist_ok=True)
    write_text_atomic(d / "scenario.toml", scenario_to_toml(result.scenario))
    write_parquet_atomic(d / "truth.parquet", truth_to_table(result.truth))
    write_parquet_atomic(d / "gbas.parquet", result.gbas)
    write_parquet_atomic(d / "nav.parquet", result.nav)
    write_parquet_atomic(d / "runs.parquet", result.stats)
    if tlog_tmp is not None:
        os.replace(tlog_tmp, d / "telemetry.tlog")
    plot_profile(
        result.truth, approach.Fas.from_config(result.scenario.approach), d / "profile.png"
    )
    write_json_atomic(d / "summary.json", result.summary)  # last: its presence means complete


def format_summary(result: RunResult) -> str:
    """The short human summary ``cosim run`` prints."""
    s = result.summary
    lines = [f"cosim run: {s['scenario']}, {s['runs']} run(s), {s['wall_s']:.1f} s wall"]
    head = f"{'config':<14}{'err_h rms':>10}{'err_v rms':>10}{'err_v max':>10}{'VPL max':>9}{'LPL max':>9}{'alerts':>8}{'MI':>5}{'HMI':>5}{'bridged':>9}"
    lines.append(head)
    for name, c in s["configs"].items():
        lines.append(
            f"{name:<14}{c['err_h_rms_m']:>9.2f}m{c['err_v_rms_m']:>9.2f}m{c['err_v_max_m']:>9.2f}m"
            f"{c['vpl_max_m']:>8.1f}m{c['lpl_max_m']:>8.1f}m{c['alert_epochs']:>8d}{c['mi_epochs']:>5d}"
            f"{c['hmi_epochs']:>5d}{c['longest_bridged_outage_s']:>8.1f}s"
        )
    lines.append(("verdict: " if s["integrity_kept"] else "VERDICT: ") + s["verdict"])
    if result.out_dir is not None:
        lines.append(
            f"files: {result.out_dir}/ (nav.parquet, gbas.parquet, truth.parquet, summary.json, telemetry.tlog)"
        )
    return "\n".join(lines)


def run_command(
    scenario: str | None,
    out_dir: str | None = None,
    runs: int = 1,
    seed: int | None = None,
    mavlink: str | None = None,
    speed: float | None = None,
    telemetry_run: int | None = None,
    progress: bool = True,
) -> tuple[dict[str, Any], str, bool]:
    """``cosim run``: load, check the output directory, run, write; ``(summary, text, ok)``."""
    from cosim.io import default_run_dir
    from cosim.scenario import default_scenario, load_scenario

    sc = default_scenario() if scenario is None else load_scenario(scenario)
    if seed is not None:
        sc = sc.with_updates({"scenario": {"seed": seed}})
    out = Path(out_dir) if out_dir else default_run_dir(sc.scenario.name)
    _check_out_dir(out)
    result = run_scenario(sc, runs, out, mavlink=mavlink, speed=speed, telemetry_run=telemetry_run,
                          progress=progress)  # fmt: skip
    return result.summary, format_summary(result), bool(result.summary["integrity_kept"])


_RUN_FILES = {"scenario.toml", "truth.parquet", "gbas.parquet", "nav.parquet", "runs.parquet",
              "summary.json", "telemetry.tlog", "profile.png", "report"}  # fmt: skip


def _check_out_dir(out: Path) -> None:
    """Refuse a directory that holds anything but an earlier run's files (nothing is lost)."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    if out.is_dir():
        foreign = sorted(
            p.name for p in out.iterdir() if p.name not in _RUN_FILES and not p.name.startswith(".")
        )
        if foreign:
            raise InputError(
                f"--out {out}: holds files that are not a cosim run's ({', '.join(foreign[:5])}); "
                "choose another directory"
            )
