"""One scenario end to end (``cosim run``, :func:`cosim.run`): fly, sense, navigate, monitor,
write the run directory.

Open loop: all runs share the cached flight. Closed loop: one JSBSim per run, flown on that run's
navigator (:func:`cosim.sim.simulate_closed_loop`). The run directory is docs/contracts.md's, every file
written atomically and ``summary.json`` last, so a run killed half-way never looks complete.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim import geo
from cosim.errors import InputError
from cosim.flight import Truth, TruthBlock
from cosim.metrics import nav_table, run_statistics, summarize_runs, verdict
from cosim.nav.integrity import IntegrityEpoch
from cosim.scenario import Scenario
from cosim.sensors.gbas import gbas_to_table
from cosim.sensors.imu import ImuSamples
from cosim.sim import (
    GbasFixes,
    Series,
    Stages,
    prepare_truth,
    simulate,
    simulate_closed_loop,
)

Array = NDArray[np.float64]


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
        self._fix_ratio = np.nan

    def __call__(
        self,
        e: int,
        t: float,
        stages: Stages,
        samples: ImuSamples | None,
        integ: IntegrityEpoch,
        fixes: GbasFixes,
        j: int,
    ) -> None:
        r, g, nav, fdi = self._r, fixes.geometry, stages.nav, stages.fdi_state
        st = nav.state
        jl = j if j >= 0 else int(np.searchsorted(g.t_s, t, side="right")) - 1
        available = bool(g.available[jl])
        if j >= 0:
            self._fix = (
                (fixes.lat_rad[r, j], fixes.lon_rad[r, j], fixes.h_m[r, j])
                if available
                else (np.nan, np.nan, np.nan)
            )
        mon = stages.fix_monitor
        if mon is not None and j >= 0 and stages.fix_state is not None:
            self._fix_ratio = float(stages.fix_state.ratio[r])
        roll, pitch, yaw = (float(a[r]) for a in geo.quat_to_euler(st.q_nb))
        if samples is None:
            k = stages.imu.count
            acc, gyr = np.zeros((k, 3)), np.zeros((k, 3))
        else:
            acc = samples.dv_s_mps[r, :, -1] / self._dt_s
            gyr = samples.dtheta_s_rad[r, :, -1] / self._dt_s
        ep = self._epoch_cls(
            t_s=t,
            lat_rad=float(st.lat_rad[r]),
            lon_rad=float(st.lon_rad[r]),
            h_m=float(st.h_m[r]),
            alt_msl_m=float(st.h_m[r]) - self._geoid_m,
            h_above_ltp_m=float(st.h_m[r]) - self._ltp_h_m,
            v_n_mps=st.v_n_mps[r],
            q_nb=st.q_nb[r],
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            w_b_radps=gyr.mean(axis=0),
            sigma_ned_m=nav.sigma_ned_m[r],
            gbas_available=available,
            gbas_lat_rad=float(self._fix[0]),
            gbas_lon_rad=float(self._fix[1]),
            gbas_h_m=float(self._fix[2]),
            gbas_alt_msl_m=float(self._fix[2]) - self._geoid_m,
            gbas_sigma_vert_m=float(g.sigma_vert_m[jl]),
            gbas_sigma_lat_m=float(g.sigma_lat_m[jl]),
            n_sats=int(g.n_sats[jl]),
            gbas_fresh=j >= 0 and available,
            vpl_m=float(integ.vpl_m[r]),
            lpl_m=float(integ.lpl_m[r]),
            val_m=float(g.val_m[jl]),
            lal_m=float(g.lal_m[jl]),
            vpl_alert=bool(integ.vpl_alert[r]),
            lpl_alert=bool(integ.lpl_alert[r]),
            imu_accel_mps2=acc,
            imu_gyro_radps=gyr,
            innovation_ratio=float(nav.last_innovation_ratio[r]),
            fdi_alarm=fdi is not None and bool(fdi.alarm[r]),
            excluded_imu=-1 if fdi is None else int(fdi.isolated_imu[r]),
            fix_excluded=mon is not None and available and bool(mon.latched[r]),
            fix_test_ratio=self._fix_ratio,
        )
        self._stream.emit(ep)


@dataclass(frozen=True)
class RunOutcome:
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


def run_scenario(
    sc: Scenario,
    runs: int = 1,
    out_dir: Path | None = None,
    *,
    mavlink: str | None = None,
    speed: float | None = None,
    telemetry_run: int | None = None,
    progress: bool = False,
) -> RunOutcome:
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
        series, flown = _fly_runs(sc, truth, np.arange(runs), t_run, stream, progress)
    finally:
        if stream is not None:
            stream.close()
    gbas = gbas_to_table(series.gbas, series.gbas_err_ned_m, series.runs)
    stats = run_statistics(series)
    cfg = {
        "imu_count": sc.imu.count,
        "integrity_method": series.method,
        "protected_point": series.protected_point,
        **summarize_runs(stats),
    }
    ok, line = verdict(cfg)
    summary = {
        "scenario": sc.scenario.name,
        "runs": runs,
        "wall_s": time.perf_counter() - t0,
        "verdict": line,
        "integrity_kept": ok,
        "configs": {config_name(sc): cfg},
    }
    result = RunOutcome(sc, flown, series, nav_table(series), gbas, stats, summary, out_dir)
    if out_dir is not None:
        _write_run_dir(result, tlog_tmp)
    return result


def _fly_runs(
    sc: Scenario, truth: Truth, runs: NDArray[np.int64], t_run: int, stream: Any, progress: bool
) -> tuple[Series, TruthBlock]:
    """Open loop: one batch over the shared flight. Closed loop: one flight per run. Telemetry
    (if ``stream``) carries run ``t_run``, selected by its position in the batch."""
    if sc.aircraft.guidance == "truth":
        position = int(np.flatnonzero(runs == t_run)[0])
        hook = None if stream is None else _TelemetryHook(sc, stream, position)
        return simulate(sc, truth, runs, on_epoch=hook, progress=progress)
    parts: list[Series] = []
    flown_t: TruthBlock = truth
    for r in runs:
        hook = None if stream is None or r != t_run else _TelemetryHook(sc, stream, 0)
        s, flown = simulate_closed_loop(sc, truth, int(r), on_epoch=hook, progress=progress)
        parts.append(s)
        flown_t = flown if r == t_run else flown_t
    return Series.concat(parts), flown_t


def _open_telemetry(
    sc: Scenario, out_dir: Path | None, mavlink: str | None, speed: float | None
) -> tuple[Any, Path | None]:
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


def _write_run_dir(result: RunOutcome, tlog_tmp: Path | None) -> None:
    """The run directory of docs/contracts.md, every file written atomically: data only (the figures
    cost more than the rest of a short run; ``cosim report DIR`` draws them into ``report/``)."""
    from cosim.flight import truth_to_table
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
    write_json_atomic(d / "summary.json", result.summary)  # last: its presence means complete


def format_summary(summary: dict[str, Any], out_dir: Path | None) -> str:
    """The short human summary ``cosim run`` prints, from ``summary.json``'s content."""
    s = summary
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
    if out_dir is not None:
        lines.append(
            f"files: {out_dir}/ (nav.parquet, gbas.parquet, truth.parquet, runs.parquet, "
            f"summary.json, telemetry.tlog); figures: cosim report {out_dir}"
        )
    return "\n".join(lines)


_RUN_FILES = {
    "scenario.toml",
    "truth.parquet",
    "gbas.parquet",
    "nav.parquet",
    "runs.parquet",
    "summary.json",
    "telemetry.tlog",
    "profile.png",
    "report",
}


def check_run_dir(out: Path) -> None:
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
