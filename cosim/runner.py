"""One scenario end to end (``cosim run``, :func:`cosim.run`): fly, sense, navigate, monitor,
write the run directory.

Open loop: all runs share the cached flight. Closed loop: one JSBSim per run, flown on that run's
navigator (:func:`cosim.sim.simulate_closed_loop`). The run directory is docs/contracts.md's, every file
written atomically and ``summary.json`` last, so a run killed half-way never looks complete.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import shutil
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim import geo
from cosim.errors import InputError
from cosim.flight import Truth, TruthBlock
from cosim.io import stored_nav
from cosim.metrics import Verdict, nav_table, run_statistics, summarize_runs, verdict
from cosim.scenario import Scenario
from cosim.sensors.gbas import gbas_to_table
from cosim.sensors.imu import ImuSamples
from cosim.series import Recorder
from cosim.sim import (
    Clock,
    GbasFixes,
    Series,
    Stages,
    prepare_truth,
    simulate,
    simulate_closed_loop,
)
from cosim.study.cells import chunk_runs

Array = NDArray[np.float64]


class _TelemetryHook:
    """The :class:`TelemetryEpoch` s of one run of the batch (a ``cosim.sim.EpochHook``): what
    only the live stages hold is kept at each epoch, and the epochs are formed and emitted from
    the records once a chunk of them is recorded."""

    def __init__(self, sc: Scenario, stream: Any, position: int) -> None:
        from cosim.telemetry.mavlink import TelemetryEpoch

        self._epoch_cls = TelemetryEpoch
        self._stream, self._r = stream, position
        self._geoid_m = sc.approach.geoid_undulation_m
        self._ltp_h_m = sc.approach.ltp_h_m
        self._dt_s = 1.0 / sc.imu.rate_hz
        self._fix = (np.nan, np.nan, np.nan)  # the latest fix, held between GBAS epochs

    def start(self, stages: Stages, clock: Clock) -> None:
        stages.nav.keep_axis_ratios = True  # from the first epoch, before any fix
        n, k = clock.epoch_samples.size, stages.imu.count
        self._t_s, self._gbas_every = clock.epoch_t_s.tolist(), clock.gbas_every
        # before the first IMU interval there is no reading (NaN: no HIGHRES_IMU)
        self._acc, self._gyr = np.full((n, k, 3), np.nan), np.full((n, k, 3), np.nan)
        self._ratios = np.full((n, 2), np.nan)
        self._fdi_alarm, self._isolated = np.zeros(n, bool), np.full(n, -1, np.int64)
        self._latched = np.zeros(n, bool)
        self._fix_ratio = np.full(n, np.nan)  # the INS monitor's latest ratio, held
        self._fix_ratio_now = np.nan

    def epoch(self, e: int, stages: Stages, samples: ImuSamples | None) -> None:
        r = self._r
        if samples is not None:
            self._acc[e] = samples.dv_s_mps[r, :, -1] / self._dt_s
            self._gyr[e] = samples.dtheta_s_rad[r, :, -1] / self._dt_s
        self._ratios[e] = stages.nav.last_axis_ratios[r]
        if (fdi := stages.fdi_state) is not None:
            self._fdi_alarm[e], self._isolated[e] = fdi.alarm[r], fdi.isolated_imu[r]
        if (mon := stages.fix_monitor) is not None:
            self._latched[e] = mon.latched[r]
            if e % self._gbas_every == 0 and stages.fix_state is not None:
                self._fix_ratio_now = float(stages.fix_state.ratio[r])
        self._fix_ratio[e] = self._fix_ratio_now

    def chunk(self, e0: int, e1: int, rec: Recorder, fixes: GbasFixes) -> None:
        r, g = self._r, fixes.geometry
        euler = geo.quat_to_euler(rec.q[r, e0:e1])
        for i, e in enumerate(range(e0, e1)):
            j = e // self._gbas_every  # the latest GBAS epoch
            fresh = e % self._gbas_every == 0
            available = bool(g.available[j])
            if fresh:
                self._fix = (
                    (fixes.lat_rad[r, j], fixes.lon_rad[r, j], fixes.h_m[r, j])
                    if available
                    else (np.nan, np.nan, np.nan)
                )
            gyr = self._gyr[e]
            # the IMUs' mean rate, NaN as 0 (numpy's mean and nan_to_num, on three numbers)
            w_b_radps = np.array([_nan_to_num(w) for w in (gyr.sum(axis=0) / len(gyr)).tolist()])
            h_m = float(rec.h[r, e])
            self._stream.emit(
                self._epoch_cls(
                    t_s=self._t_s[e],
                    lat_rad=float(rec.lat[r, e]),
                    lon_rad=float(rec.lon[r, e]),
                    h_m=h_m,
                    alt_msl_m=h_m - self._geoid_m,
                    h_above_ltp_m=h_m - self._ltp_h_m,
                    v_n_mps=rec.v[r, e],
                    q_nb=rec.q[r, e],
                    roll_rad=float(euler[0][i]),
                    pitch_rad=float(euler[1][i]),
                    yaw_rad=float(euler[2][i]),
                    w_b_radps=w_b_radps,
                    sigma_ned_m=rec.sigma[r, e],
                    gbas_available=available,
                    gbas_lat_rad=float(self._fix[0]),
                    gbas_lon_rad=float(self._fix[1]),
                    gbas_h_m=float(self._fix[2]),
                    gbas_alt_msl_m=float(self._fix[2]) - self._geoid_m,
                    gbas_sigma_vert_m=float(g.sigma_vert_m[j]),
                    gbas_sigma_lat_m=float(g.sigma_lat_m[j]),
                    n_sats=int(g.n_sats[j]),
                    gbas_fresh=fresh and available,
                    vpl_m=float(rec.vpl[r, e]),
                    lpl_m=float(rec.lpl[r, e]),
                    val_m=float(g.val_m[j]),
                    lal_m=float(g.lal_m[j]),
                    vpl_alert=bool(rec.vpl_alert[r, e]),
                    lpl_alert=bool(rec.lpl_alert[r, e]),
                    imu_accel_mps2=self._acc[e],
                    imu_gyro_radps=gyr,
                    pos_horiz_ratio=float(self._ratios[e, 0]),
                    pos_vert_ratio=float(self._ratios[e, 1]),
                    fdi_alarm=bool(self._fdi_alarm[e]),
                    excluded_imu=int(self._isolated[e]),
                    fix_excluded=available and bool(self._latched[e]),
                    fix_test_ratio=self._fix_ratio[e],
                )
            )


def _nan_to_num(x: float) -> float:
    """``numpy.nan_to_num`` of one float: NaN as 0, ±inf as ± the largest float."""
    if math.isfinite(x):
        return x
    return 0.0 if math.isnan(x) else math.copysign(sys.float_info.max, x)


@dataclass(frozen=True)
class RunOutcome:
    """What ``cosim run`` produced: tables, per-run statistics, the summary and the verdict.

    ``nav`` and ``gbas`` are None when the run wrote a directory: their rows went to
    ``nav.parquet`` and ``gbas.parquet`` chunk by chunk and are not held in memory."""

    scenario: Scenario
    truth: TruthBlock
    nav: pd.DataFrame | None
    gbas: pd.DataFrame | None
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
    per_chunk: int | None = None,
) -> RunOutcome:
    """Fly, sense, navigate and monitor ``runs`` Monte-Carlo runs; write the run directory.

    Open loop: all runs share the cached flight. Closed loop (``guidance = "navigator"``): each
    run flies its own JSBSim on its own navigator. Telemetry (``telemetry.tlog``, and the live
    link if ``mavlink``) carries run ``telemetry_run`` (default ``[telemetry] run``).

    The runs are flown in chunks of ``per_chunk`` runs (default ``[campaign] chunk_runs``), as a
    campaign's are, and each chunk is reduced before the next: its ``nav`` and ``gbas`` rows
    are appended to the run directory's files (or kept, without one) and its per-run statistics
    kept, so with a run directory the memory is one chunk's whatever ``runs``. The cyclic
    garbage a chunk leaves (pyarrow's table metadata, tens of kB) is collected before the next
    chunk (a full collection, about 0.1 s): left to Python's collector, its lifetime depends on
    how many objects the loop allocates, and the memory with it. Run ``i`` is
    bit-identical in any chunk, so the files are those of one batch of all the runs.
    """
    t0 = time.perf_counter()
    t_run = check_telemetry_run(sc, runs, telemetry_run)
    truth = prepare_truth(sc, progress=progress)
    chunks = chunk_runs(runs, per_chunk or sc.campaign.chunk_runs)
    bar = _runs_progress(progress and len(chunks) > 1, runs)
    stream, tlog_tmp = _open_telemetry(sc, out_dir, mavlink, speed)
    tables = _Tables(out_dir)
    parts: list[pd.DataFrame] = []
    flown: TruthBlock = truth
    try:
        with tables:
            for k, chunk in enumerate(chunks):
                if k:  # the last chunk's cycles freed now, not when the collector next runs
                    gc.collect()
                series, flown_c = _fly_runs(
                    sc, truth, chunk, t_run, stream, progress and len(chunks) == 1
                )
                flown = flown_c if t_run in chunk else flown
                method, point = series.method, series.protected_point
                parts.append(run_statistics(series))
                tables.add(
                    stored_nav(nav_table(series)),
                    gbas_to_table(series.gbas, series.gbas_err_ned_m, series.runs),
                )
                del series  # before the next chunk is flown
                if bar is not None:
                    bar.update(chunk.size)
            stats = pd.concat(parts, ignore_index=True)
            cfg = {
                "imu_count": sc.imu.count,
                "integrity_method": method,
                "protected_point": point,
                **summarize_runs(stats),
            }
            outcome, line = verdict(cfg)
            summary = {
                "scenario": sc.scenario.name,
                "runs": runs,
                "wall_s": time.perf_counter() - t0,
                "verdict": line,
                "verdict_class": outcome.value,
                "integrity_kept": outcome.integrity_kept,
                "available": outcome is Verdict.KEPT,
                "configs": {config_name(sc): cfg},
            }
            result = RunOutcome(
                sc, flown, tables.kept("nav"), tables.kept("gbas"), stats, summary, out_dir
            )
            if out_dir is not None:
                _write_run_dir(result, tables, tlog_tmp)
    finally:
        if stream is not None:
            stream.close()
        if bar is not None:
            bar.close()
    return result


class _Tables:
    """The ``nav`` and ``gbas`` rows of the chunks: appended to the run directory's files (renamed
    into place by :meth:`commit`; removed if the run fails), or kept in memory without one."""

    NAMES = ("nav", "gbas")

    def __init__(self, out_dir: Path | None) -> None:
        from cosim.io import NAV_DICTIONARY, ParquetParts

        self._files = (
            None
            if out_dir is None
            else {
                "nav": ParquetParts(out_dir / "nav.parquet", NAV_DICTIONARY),
                "gbas": ParquetParts(out_dir / "gbas.parquet"),
            }
        )
        self._kept: dict[str, list[pd.DataFrame]] = {n: [] for n in self.NAMES}

    def add(self, nav: pd.DataFrame, gbas: pd.DataFrame) -> None:
        for name, df in zip(self.NAMES, (nav, gbas), strict=True):
            if self._files is None:
                self._kept[name].append(df)
            else:
                self._files[name].write(df)

    def kept(self, name: str) -> pd.DataFrame | None:
        parts = self._kept[name]
        return None if self._files is not None else pd.concat(parts, ignore_index=True)

    def commit(self) -> None:
        for f in (self._files or {}).values():
            f.commit()

    def __enter__(self) -> _Tables:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is not None:
            for f in (self._files or {}).values():
                f.abort()


def _fly_runs(
    sc: Scenario, truth: Truth, runs: NDArray[np.int64], t_run: int, stream: Any, progress: bool
) -> tuple[Series, TruthBlock]:
    """Open loop: one batch over the shared flight. Closed loop: one flight per run. Telemetry
    (if ``stream`` and ``t_run`` is among ``runs``) carries run ``t_run``, selected by its
    position in the batch."""
    if sc.aircraft.guidance == "truth":
        at = np.flatnonzero(runs == t_run)
        hook = None if stream is None or at.size == 0 else _TelemetryHook(sc, stream, int(at[0]))
        return simulate(sc, truth, runs, on_epoch=hook, progress=progress)
    parts: list[Series] = []
    flown_t: TruthBlock = truth
    for r in runs:
        hook = None if stream is None or r != t_run else _TelemetryHook(sc, stream, 0)
        s, flown = simulate_closed_loop(sc, truth, int(r), on_epoch=hook, progress=progress)
        parts.append(s)
        flown_t = flown if r == t_run else flown_t
    return Series.concat(parts), flown_t


def _runs_progress(enabled: bool, runs: int) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=runs, unit="run", desc="runs", leave=False)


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


def _write_run_dir(result: RunOutcome, tables: _Tables, tlog_tmp: Path | None) -> None:
    """The run directory of docs/contracts.md, every file written atomically: data only (the figures
    cost more than the rest of a short run; ``cosim report DIR`` draws them into ``report/``);
    ``nav.parquet`` and ``gbas.parquet``, written chunk by chunk, renamed into place."""
    from cosim.flight import truth_to_table
    from cosim.io import write_json_atomic, write_parquet_atomic, write_text_atomic
    from cosim.scenario import scenario_to_toml

    d = result.out_dir
    assert d is not None
    clear_earlier_run(d)  # kept until now: a run that fails loses nothing
    write_text_atomic(d / "scenario.toml", scenario_to_toml(result.scenario))
    write_parquet_atomic(d / "truth.parquet", truth_to_table(result.truth))
    tables.commit()
    write_parquet_atomic(d / "runs.parquet", result.stats)
    if tlog_tmp is not None:
        os.replace(tlog_tmp, d / "telemetry.tlog")
    write_json_atomic(d / "summary.json", result.summary)  # last: its presence means complete


def format_summary(summary: dict[str, Any], out_dir: Path | None) -> str:
    """The short human summary ``cosim run`` prints, from ``summary.json``'s content: a table
    whose columns fit their widest value, the IMU fault detector's events, the verdict."""
    s = summary
    lines = [f"cosim run: {s['scenario']}, {s['runs']} run(s), {s['wall_s']:.1f} s wall"]
    columns = {  # header: (key, format)
        "config": (None, "{}"),
        "err_h rms": ("err_h_rms_m", "{:.2f}m"),
        "err_v rms": ("err_v_rms_m", "{:.2f}m"),
        "err_v max": ("err_v_max_m", "{:.2f}m"),
        "VPL max": ("vpl_max_m", "{:.1f}m"),
        "LPL max": ("lpl_max_m", "{:.1f}m"),
        "alerts": ("alert_epochs", "{:d}"),
        "MI": ("mi_epochs", "{:d}"),
        "HMI": ("hmi_epochs", "{:d}"),
        "bridged": ("longest_bridged_outage_s", "{:.1f}s"),
    }
    rows = [
        [fmt.format(name if key is None else c[key]) for key, fmt in columns.values()]
        for name, c in s["configs"].items()
    ]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(columns)]
    align = ["<"] + [">"] * (len(columns) - 1)
    for cells in (list(columns), *rows):
        lines.append("  ".join(f"{v:{a}{w}}" for v, a, w in zip(cells, align, widths, strict=True)))
    for name, c in s["configs"].items():
        if c.get("fdi_alarm_runs"):
            excluded = ", ".join(
                f"IMU {k} in {n} run(s)" for k, n in c.get("excluded_imu_runs", {}).items()
            )
            lines.append(
                f"FDI ({name}): alarm in {c['fdi_alarm_runs']} of {s['runs']} run(s), first at "
                f"{c['fdi_first_alarm_s']:.1f} s; excluded: {excluded or 'none'}"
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


def check_telemetry_run(sc: Scenario, runs: int, telemetry_run: int | None) -> int:
    """The run that telemetry carries (``--telemetry-run``, else ``[telemetry] run``), checked
    against the runs flown; the error names where the number came from."""
    if telemetry_run is None:
        where, t_run = f"{sc.scenario.name}: telemetry.run = {sc.telemetry.run}", sc.telemetry.run
    else:
        where, t_run = f"--telemetry-run {telemetry_run}", telemetry_run
    if t_run >= runs:
        raise InputError(f"{where}: only runs 0..{runs - 1} exist (--runs {runs})")
    return t_run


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


def clear_earlier_run(out: Path) -> None:
    """Remove an earlier run's files from ``out``, ``summary.json`` first: from then on the
    directory does not look complete until the new run's ``summary.json``, so it never mixes
    two runs."""
    for name in ("summary.json", *sorted(_RUN_FILES)):
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink(missing_ok=True)


@contextlib.contextmanager
def run_directory(out: Path) -> Iterator[None]:
    """``out`` held for one run (:func:`cosim.io.directory_lock`; a second run into it is
    refused). The earlier run's files stay until the new run writes its own
    (:func:`clear_earlier_run`); a run that fails or is interrupted leaves no hidden part file,
    and no directory if it created it and wrote nothing."""
    from cosim.io import LOCK_FILE, directory_lock, make_dirs

    check_run_dir(out)
    created = not out.exists() or not any(out.iterdir())  # nothing to lose in it
    make_dirs(out, "--out")
    try:
        with directory_lock(out, "cosim run"):
            try:
                yield
            except BaseException:
                for p in out.glob(".*"):
                    if p.name != LOCK_FILE and (p.name.endswith(".part") or ".tmp-" in p.name):
                        p.unlink(missing_ok=True)
                raise
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
