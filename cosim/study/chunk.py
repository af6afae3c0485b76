"""One chunk of a campaign: simulate its runs and reduce them to what the campaign keeps.

A chunk's :class:`~cosim.sim.Series` (every epoch of every run) never leaves the worker. What
leaves it is small and combines exactly across chunks, whatever their size or order:

- one row per run (``cosim.metrics.run_statistics`` plus the coasting columns of this module);
- the outage curves: per epoch offset from an outage's start, the count and the *integer* sums
  (in micrometres) of the position errors and protection levels over runs, so that the mean
  error curves of paper Fig. 3, 4, 6 and 7 are exact sums, not floating-point sums that depend
  on the order of addition;
- the Stanford-diagram histogram counts (vertical and lateral, normalised by the alert limit).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim.nav.scoring import IntegrityClass, score_epochs, stanford_histogram
from cosim.study.cells import ChunkTask

Array = NDArray[np.float64]

CURVE_PRE_S = 5.0  # outage curves start this long before the outage …
CURVE_POST_S = 15.0  # … and end this long after it (the filter re-converging)
STANFORD_BINS = 100  # histogram bins per axis, over 0 … 2 AL
STANFORD_TOP = 2.0  # upper edge of both normalised axes [AL]
UM_PER_M = 1_000_000  # curve sums are integers in micrometres
_NO_MAX = np.iinfo(np.int64).min


@dataclass(frozen=True)
class ChunkResult:
    """What one finished chunk returns (all tables carry the cell's key columns)."""

    task: ChunkTask
    runs: pd.DataFrame  # one row per run
    curves: pd.DataFrame  # one row per epoch offset
    stanford: pd.DataFrame  # one row per non-empty histogram bin
    wall_s: float


@dataclass(frozen=True)
class ChunkFailure:
    """A chunk that raised: which run (if one run alone reproduces it) and why."""

    task: ChunkTask
    run: int | None
    error: str
    traceback: str

    def describe(self) -> str:
        """One line: the cell, the chunk and the run that failed, and the error."""
        where = f"run {self.run}" if self.run is not None else "the chunk as a whole"
        r = self.task.runs
        return (
            f"cell {self.task.cell.cell_id}, chunk runs {int(r[0])}–{int(r[-1])}: "
            f"{where} failed: {self.error}"
        )


ChunkFn = Callable[[ChunkTask, Any], ChunkResult]


def outage_segments(gbas_available: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Epoch index ranges ``[i0, i1)`` without a GBAS fix (``gbas_available`` is ``(E,)``)."""
    no_fix = np.concatenate(([0], (~np.asarray(gbas_available, dtype=bool)).astype(np.int8), [0]))
    edges = np.diff(no_fix)
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


def _position_errors(series: Any) -> tuple[Array, Array, Array]:
    """(R, E) horizontal, vertical (absolute) and 3-D position errors [m] (element-wise, so a
    run's values do not depend on the batch it was computed in)."""
    n, e, d = (series.err_ned_m[..., i] for i in range(3))
    return np.hypot(n, e), np.abs(d), np.sqrt(n * n + e * e + d * d)


def _row_means(x: Array) -> Array:
    """Mean of each row, exactly rounded (``math.fsum``): independent of the batch's shape."""
    return (
        np.array([math.fsum(row) / row.size for row in x])
        if x.shape[1]
        else np.full(len(x), np.nan)
    )


def coast_statistics(series: Any) -> pd.DataFrame:
    """Per run: the first outage's times and what happened while coasting through all outages.

    Columns: ``run, outages, outage_start_s, outage_end_s`` (first outage; end = first epoch with
    a fix again), ``coast_epochs, coast_mi_epochs, coast_hmi_epochs, coast_alert_epochs``
    (Stanford classes of the coasting epochs, vertical and lateral together), ``bridged_vert``
    (VPL ≤ VAL at every coasting epoch: the paper's criterion; ``bridged`` adds LPL ≤ LAL),
    ``coast_err_pos_max_m, coast_err_pos_mean_m, coast_err_pos_end_m`` (3-D error: maximum,
    time mean, at the last coasting epoch of the last outage), ``coast_lpl_max_m,
    coast_val_min_m, coast_lal_min_m``.
    """
    t = np.asarray(series.t_s, dtype=np.float64)
    segs = outage_segments(series.gbas_available)
    n_runs = len(series.runs)
    coast = np.zeros(t.shape, dtype=bool)
    for i0, i1 in segs:
        coast[i0:i1] = True
    _, _, err_pos = _position_errors(series)
    out: dict[str, Any] = {
        "run": np.asarray(series.runs, dtype=np.int64),
        "outages": np.full(n_runs, len(segs), dtype=np.int64),
    }
    if segs:
        i0, i1 = segs[0]
        end_s = t[i1] if i1 < t.size else t[-1] + (t[-1] - t[-2])
        out["outage_start_s"] = np.full(n_runs, t[i0])
        out["outage_end_s"] = np.full(n_runs, end_s)
    else:
        out["outage_start_s"] = out["outage_end_s"] = np.full(n_runs, np.nan)

    def coast_scores(vpl: Array, lpl: Array) -> Any:
        return score_epochs(
            series.err_vert_m[:, coast],
            series.err_xtrack_m[:, coast],
            vpl[:, coast],
            lpl[:, coast],
            series.val_m[:, coast],
            series.lal_m[:, coast],
        )

    def mi(code: Any) -> Any:
        hit = (code == IntegrityClass.MISLEADING) | (code == IntegrityClass.HAZARDOUS)
        return np.sum(hit, axis=1).astype(np.int64)

    scores = coast_scores(series.vpl_m, series.lpl_m)
    code = scores.code
    out["coast_epochs"] = np.full(n_runs, int(coast.sum()), dtype=np.int64)
    out["coast_mi_epochs"] = mi(code)
    out["coast_hmi_epochs"] = np.sum(code == IntegrityClass.HAZARDOUS, axis=1).astype(np.int64)
    out["coast_alert_epochs"] = np.sum(code == IntegrityClass.UNAVAILABLE, axis=1).astype(np.int64)
    out["bridged_vert"] = ~np.any(scores.vert_code == IntegrityClass.UNAVAILABLE, axis=1)
    for m, (vpl, lpl) in series.levels_m.items():  # every PL method, for the claims table
        sm = coast_scores(vpl, lpl)
        out[f"coast_mi_epochs_{m}"] = mi(sm.code)
        out[f"coast_hmi_epochs_{m}"] = np.sum(sm.code == IntegrityClass.HAZARDOUS, axis=1)
        out[f"bridged_vert_{m}"] = ~np.any(sm.vert_code == IntegrityClass.UNAVAILABLE, axis=1)
        out[f"bridged_{m}"] = ~np.any(sm.code == IntegrityClass.UNAVAILABLE, axis=1)
    has = coast.any()
    ep = err_pos[:, coast]
    out["coast_err_pos_max_m"] = ep.max(axis=1) if has else np.full(n_runs, np.nan)
    out["coast_err_pos_mean_m"] = _row_means(ep)
    out["coast_err_pos_end_m"] = ep[:, -1] if has else np.full(n_runs, np.nan)
    out["coast_lpl_max_m"] = series.lpl_m[:, coast].max(axis=1) if has else np.full(n_runs, np.nan)
    out["coast_val_min_m"] = series.val_m[:, coast].min(axis=1) if has else np.full(n_runs, np.nan)
    out["coast_lal_min_m"] = series.lal_m[:, coast].min(axis=1) if has else np.full(n_runs, np.nan)
    return pd.DataFrame(out)


def _um(x: Array) -> NDArray[np.int64]:
    """Metres to whole micrometres (finite values only)."""
    return np.rint(x * UM_PER_M).astype(np.int64)


def _window_sums(values: Array, idx: NDArray[np.int64]) -> tuple[NDArray[np.int64], ...]:
    """Over runs, at epochs ``idx`` (−1: outside the series): count, µm sum and µm max (int64
    minimum where there is no value) of the finite values of ``values (R, E)``."""
    inside = idx >= 0
    v = values[:, np.where(inside, idx, 0)]
    ok = np.isfinite(v) & inside[None, :]
    q = _um(np.where(ok, v, 0.0))
    top = np.where(ok, q, _NO_MAX).max(axis=0)
    return ok.sum(axis=0).astype(np.int64), q.sum(axis=0), top


def outage_curves(series: Any, outage_s: float) -> pd.DataFrame:
    """The outage curves of a chunk: one row per epoch offset ``k`` from each outage's first
    no-fix epoch, from −:data:`CURVE_PRE_S` to ``outage_s`` + :data:`CURVE_POST_S`.

    Columns ``offset, offset_s``, and for each quantity ``q`` of ``err_h, err_v, err_pos, vpl,
    lpl, val, lal``: ``n_q`` (runs × outages with a finite value), ``sum_q_um`` and ``max_q_um``.
    """
    t = np.asarray(series.t_s, dtype=np.float64)
    dt = float(np.median(np.diff(t)))
    offsets = np.arange(-round(CURVE_PRE_S / dt), round((outage_s + CURVE_POST_S) / dt) + 1)
    err_h, err_v, err_pos = _position_errors(series)
    n_runs = len(series.runs)
    quantities = {
        "err_h": err_h,
        "err_v": err_v,
        "err_pos": err_pos,
        "vpl": series.vpl_m,
        "lpl": series.lpl_m,
        "val": np.broadcast_to(series.val_m, (n_runs, t.size)),
        "lal": np.broadcast_to(series.lal_m, (n_runs, t.size)),
    }
    cols: dict[str, Any] = {
        "offset": offsets.astype(np.int64),
        "offset_s": np.round(offsets * dt, 9),
    }
    for q in quantities:
        cols[f"n_{q}"] = np.zeros(offsets.size, dtype=np.int64)
        cols[f"sum_{q}_um"] = np.zeros(offsets.size, dtype=np.int64)
        cols[f"max_{q}_um"] = np.full(offsets.size, _NO_MAX, dtype=np.int64)
    for i0, _ in outage_segments(series.gbas_available):
        idx = i0 + offsets
        idx = np.where((idx >= 0) & (idx < t.size), idx, -1)
        for q, values in quantities.items():
            n, total, top = _window_sums(values, idx)
            cols[f"n_{q}"] += n
            cols[f"sum_{q}_um"] += total
            cols[f"max_{q}_um"] = np.maximum(cols[f"max_{q}_um"], top)
    for q in quantities:  # no value at an offset: max 0 (its n says so)
        cols[f"max_{q}_um"] = np.where(cols[f"n_{q}"] > 0, cols[f"max_{q}_um"], 0)
    return pd.DataFrame(cols)


def stanford_counts(series: Any) -> pd.DataFrame:
    """Stanford-diagram counts of every epoch of the chunk, normalised by the alert limits.

    Rows ``axis`` ("vert" | "lat"), ``i_pl, i_err`` (bin indices over 0 … 2 AL) and ``count``.
    """
    rows = []
    for axis, err, pl, al in (
        ("vert", series.err_vert_m, series.vpl_m, series.val_m),
        ("lat", series.err_xtrack_m, series.lpl_m, series.lal_m),
    ):
        pl_all = np.where(np.isfinite(pl), pl, np.inf)  # an infinite PL lands in the last bin
        h = stanford_histogram(err, pl_all, al, bins=STANFORD_BINS, max_value=STANFORD_TOP)
        i, j = np.nonzero(h.counts)
        rows.append(
            pd.DataFrame(
                {
                    "axis": axis,
                    "i_pl": i.astype(np.int64),
                    "i_err": j.astype(np.int64),
                    "count": h.counts[i, j],
                }
            )
        )
    return pd.concat(rows, ignore_index=True)


def with_keys(df: pd.DataFrame, task: ChunkTask) -> pd.DataFrame:
    """``df`` with the cell's key columns in front."""
    keys = pd.DataFrame({k: [v] * len(df) for k, v in task.cell.keys().items()}, index=df.index)
    return pd.concat([keys, df], axis=1)


def compute_chunk(task: ChunkTask, truth: Any) -> ChunkResult:
    """Simulate the chunk's runs and reduce them: open loop one batch over the shared flight
    (``cosim.sim.simulate``), closed loop one JSBSim per run flown on its own navigator
    (``cosim.sim.simulate_closed_loop``, as ``cosim run`` does)."""
    from cosim.metrics import run_statistics
    from cosim.sim import Series, simulate, simulate_closed_loop

    t0 = time.perf_counter()
    sc = task.scenario
    if sc.aircraft.guidance == "truth":
        series, _ = simulate(sc, truth, task.runs)
    else:
        series = Series.concat([simulate_closed_loop(sc, truth, int(r))[0] for r in task.runs])
    stats = run_statistics(series)
    coast = coast_statistics(series)
    extra = [c for c in coast.columns if c not in stats.columns or c == "run"]
    runs = stats.merge(coast[extra], on="run", how="left", validate="one_to_one")
    return ChunkResult(
        task=task,
        runs=with_keys(runs, task),
        curves=with_keys(outage_curves(series, task.cell.outage_s), task),
        stanford=with_keys(stanford_counts(series), task),
        wall_s=time.perf_counter() - t0,
    )


def execute_chunk(
    task: ChunkTask, truth: Any, chunk_fn: ChunkFn = compute_chunk
) -> ChunkResult | ChunkFailure:
    """Run ``chunk_fn``; if it raises, find the run that reproduces the error on its own
    (each run alone, in order) and return a :class:`ChunkFailure` naming it."""
    try:
        return chunk_fn(task, truth)
    except Exception as exc:  # noqa: BLE001 — a worker's error is reported, not propagated
        error, tb = f"{type(exc).__name__}: {exc}", traceback.format_exc()
    if len(task.runs) > 1:
        for run in task.runs:
            single = ChunkTask(task.cell, task.scenario, task.runs[task.runs == run])
            try:
                chunk_fn(single, truth)
            except Exception as exc:  # noqa: BLE001
                return ChunkFailure(
                    task, int(run), f"{type(exc).__name__}: {exc}", traceback.format_exc()
                )
        return ChunkFailure(task, None, error, tb)
    return ChunkFailure(task, int(task.runs[0]), error, tb)
