"""The figures of a campaign (paper Fig. 3–7, Stanford diagrams, the approach profile) and of a
single run directory. Each function draws one PNG from the tables a campaign or a run wrote and
returns its path; nothing here simulates.

Mean error curves come from ``curves.parquet``: ``sum_q_um / n_q`` per epoch offset from the
outage's first epoch without a fix (time 0), in metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from cosim import approach
from cosim.nav.scoring import StanfordHistogram, plot_stanford
from cosim.study.cells import CellKind
from cosim.study.chunk import STANFORD_BINS, STANFORD_TOP, UM_PER_M, outage_segments

Array = NDArray[np.float64]
DPI = 110
SQRT3 = float(np.sqrt(3.0))


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def mean_curve(
    curves: pd.DataFrame, configuration: str, kind: str, outage_s: float, q: str
) -> tuple[Array, Array]:
    """``(offset_s, mean [m])`` of quantity ``q`` (``err_pos``, ``vpl``, ``val``, …) of a cell."""
    c = curves[
        (curves["configuration"] == configuration)
        & (curves["kind"] == kind)
        & (curves["outage_s"] == outage_s)
    ].sort_values("offset")
    n = c[f"n_{q}"].to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, c[f"sum_{q}_um"].to_numpy(float) / n / UM_PER_M, np.nan)
    return c["offset_s"].to_numpy(float), mean


def _configs(df: pd.DataFrame) -> list[tuple[str, int]]:
    """(configuration, imu_count) in table order."""
    pairs = df[["configuration", "imu_count"]].drop_duplicates()
    return [(str(a), int(b)) for a, b in pairs.itertuples(index=False)]


def _outage_span(ax: Axes, duration_s: float) -> None:
    ax.axvspan(0.0, duration_s, color="0.9", zorder=0, label="GBAS outage")


def fig3_free_inertial(df: pd.DataFrame, curves: pd.DataFrame, path: Path) -> Path | None:
    """Fig. 3: free-inertial mean position error of each configuration over one long outage,
    and the improvement factor K = 1 / K = 3 over time (against √3 and the paper's 2)."""
    free = df[df["kind"] == CellKind.FREE_INERTIAL.value]
    if free.empty:
        return None
    dur = float(free["outage_s"].iloc[0])
    fig = Figure(figsize=(7.5, 6.5))
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    _outage_span(ax, dur)
    means = {}
    for conf, k in _configs(free):
        t, m = mean_curve(curves, conf, CellKind.FREE_INERTIAL.value, dur, "err_pos")
        means[k] = (t, m)
        ax.plot(t, m, label=f"{conf} (K = {k})")
    ax.set(
        ylabel="mean 3-D position error [m]", title=f"Fig. 3 — free inertial: one {dur:g} s outage"
    )
    ax.legend(loc="upper left")
    if 1 in means and 3 in means:
        t, m1 = means[1]
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = m1 / means[3][1]
        inside = (t > 0) & (t < dur)  # the coast: at t = dur the fix is back
        ax2.plot(t[inside], ratio[inside], "k-", label="K = 1 / K = 3")
        ax2.axhline(SQRT3, color="tab:green", ls="--", label="√3 (independent IMUs)")
        ax2.axhline(2.0, color="tab:red", ls=":", label="paper: ≈ 2")
        ax2.legend(loc="upper right")
    ax2.set(xlabel="time since the outage started [s]", ylabel="improvement factor")
    return _save(fig, path)


def _ci_mean(x: pd.Series) -> tuple[float, float]:
    """Mean and the half-width of its normal 95 % interval."""
    v = x.to_numpy(float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    half = 1.96 * v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else 0.0
    return float(v.mean()), float(half)


def fig4_error_vs_duration(df: pd.DataFrame, curves: pd.DataFrame, path: Path) -> Path:
    """Fig. 4: mean position error through each outage duration (left) and the mean maximum
    error of an outage against its duration with 95 % intervals (right)."""
    sweep = df[df["kind"] == CellKind.SWEEP.value]
    durations = sorted(sweep["outage_s"].unique())
    fig = Figure(figsize=(12.0, 4.8))
    ax, ax2 = fig.subplots(1, 2)
    colours = _colours(len(durations))
    styles = ["-", "--", ":", "-."]
    for ci, (conf, k) in enumerate(_configs(sweep)):
        for d, col in zip(durations, colours, strict=True):
            t, m = mean_curve(curves, conf, CellKind.SWEEP.value, d, "err_pos")
            ax.plot(t, m, styles[ci % 4], color=col, label=f"K={k} Δt={d:g} s")
        stats = [
            _ci_mean(
                sweep[(sweep["configuration"] == conf) & (sweep["outage_s"] == d)][
                    "coast_err_pos_max_m"
                ]
            )
            for d in durations
        ]
        mean, half = np.array(stats).T
        ax2.errorbar(durations, mean, yerr=half, marker="o", capsize=3, label=f"{conf} (K = {k})")
    ax.set(
        xlabel="time since the outage started [s]",
        ylabel="mean 3-D position error [m]",
        title="Fig. 4 — position error through GBAS outages",
    )
    ax.legend(fontsize=7, ncol=2)
    ax2.set(
        xlabel="outage duration Δt [s]",
        ylabel="max 3-D error in the outage [m] (mean, 95 % CI)",
        title="error against outage duration",
    )
    ax2.legend()
    return _save(fig, path)


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, max(n, 1))][:n]


def fig5_improvement(summary: dict[str, Any], path: Path) -> Path | None:
    """Fig. 5: improvement factor K = 1 / K = 3 against outage duration, with its 95 % interval."""
    f, ci = summary.get("improvement_factor", {}), summary.get("improvement_factor_ci95", {})
    if not f:
        return None
    d = np.array([float(k) for k in f])
    v = np.array(list(f.values()), dtype=float)
    lo, hi = np.array([ci[k] for k in f], dtype=float).T
    fig = Figure(figsize=(7.0, 4.5))
    ax = fig.subplots()
    ax.errorbar(d, v, yerr=[v - lo, hi - v], fmt="ko-", capsize=3, label="cosim (95 % CI)")
    ax.axhline(SQRT3, color="tab:green", ls="--", label="√3 (independent IMUs)")
    ax.axhline(2.0, color="tab:red", ls=":", label="paper: ≈ 2")
    ax.set(
        xlabel="outage duration Δt [s]",
        ylabel="mean error K = 1 / K = 3",
        title="Fig. 5 — improvement factor against outage duration",
    )
    ax.legend()
    return _save(fig, path)


def fig_protection_levels(
    df: pd.DataFrame, curves: pd.DataFrame, configuration: str, title: str, path: Path
) -> Path:
    """Fig. 6 / 7: VPL of one configuration through each outage against the VAL (left), and the
    largest coasting VPL against the outage duration (mean, 95th percentile) with the VAL."""
    g = df[(df["kind"] == CellKind.SWEEP.value) & (df["configuration"] == configuration)]
    durations = sorted(g["outage_s"].unique())
    fig = Figure(figsize=(12.0, 4.8))
    ax, ax2 = fig.subplots(1, 2)
    for d, col in zip(durations, _colours(len(durations)), strict=True):
        t, vpl = mean_curve(curves, configuration, CellKind.SWEEP.value, d, "vpl")
        _, val = mean_curve(curves, configuration, CellKind.SWEEP.value, d, "val")
        ax.plot(t, vpl, color=col, label=f"VPL Δt = {d:g} s")
        ax.plot(t, val, color=col, ls=":", lw=1)
    ax.plot([], [], "k:", lw=1, label="VAL")
    ax.set(
        xlabel="time since the outage started [s]",
        ylabel="mean VPL [m]",
        title="VPL through each outage (dotted: VAL)",
    )
    fig.suptitle(title)
    ax.legend(fontsize=8)
    by = g.groupby("outage_s")
    ax2.plot(durations, by["coast_vpl_max_m"].mean(), "o-", label="max VPL in the outage (mean)")
    ax2.plot(durations, by["coast_vpl_max_m"].quantile(0.95), "s--", label="… 95th percentile")
    ax2.plot(durations, by["coast_val_min_m"].min(), "r-", lw=2, label="VAL (lowest in the outage)")
    frac = by["bridged_vert"].mean()
    for d, fr in frac.items():
        ax2.annotate(
            f"{fr:.0%}",
            (d, by["coast_vpl_max_m"].mean()[d]),
            textcoords="offset points",
            xytext=(0, 8),
            ha="center",
            fontsize=7,
        )
    ax2.set(
        xlabel="outage duration Δt [s]",
        ylabel="VPL [m]",
        title="largest VPL of an outage (labels: runs with VPL ≤ VAL)",
    )
    ax2.legend(fontsize=8)
    return _save(fig, path)


def stanford_from_counts(counts: pd.DataFrame, axis: str) -> StanfordHistogram:
    """The normalised Stanford histogram of one axis from ``stanford.parquet`` rows."""
    grid = np.zeros((STANFORD_BINS, STANFORD_BINS), dtype=np.int64)
    c = counts[counts["axis"] == axis]
    np.add.at(
        grid, (c["i_pl"].to_numpy(int), c["i_err"].to_numpy(int)), c["count"].to_numpy(np.int64)
    )
    edges = np.linspace(0.0, STANFORD_TOP, STANFORD_BINS + 1)
    return StanfordHistogram(grid, edges, edges.copy(), normalised=True)


def fig_stanford(stanford: pd.DataFrame, configuration: str, axis: str, path: Path) -> Path:
    """Stanford integrity diagram of one configuration, all cells' epochs (normalised by AL)."""
    hist = stanford_from_counts(stanford[stanford["configuration"] == configuration], axis)
    name = {"vert": "vertical (VPL/VAL)", "lat": "lateral (LPL/LAL)"}[axis]
    path.parent.mkdir(parents=True, exist_ok=True)
    return plot_stanford(
        hist, path, f"Stanford diagram — {configuration}, {name}, {hist.counts.sum()} epochs"
    )


def fig_profile(
    truth: pd.DataFrame, fas: approach.Fas, segments: Sequence[tuple[str, float, float]], path: Path
) -> Path:
    """The approach profile (height above the LTP against distance to go, with the glide path),
    the outages shaded on it, and below it one bar per outage segment ``(label, start_s, end_s)``."""
    t = truth["t_s"].to_numpy(float)
    lat, lon = (
        np.radians(truth["lat_deg"].to_numpy(float)),
        np.radians(truth["lon_deg"].to_numpy(float)),
    )
    dev = approach.deviations(fas, lat, lon, truth["h_m"].to_numpy(float))
    d_km = dev.dist_to_ltp_m / 1000.0
    fig = Figure(figsize=(10.0, 6.0))
    ax, bars = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(d_km, dev.h_above_ltp_m, "k-", lw=1.5, label="flown (truth)")
    ax.plot(
        d_km, fas.tch_m + dev.dist_to_ltp_m * np.tan(fas.gpa_rad), "k:", lw=1, label="glide path"
    )
    for row, ((label, t0, t1), col) in enumerate(
        zip(segments, _colours(len(segments)), strict=True)
    ):
        d0, d1 = np.interp([t0, t1], t, d_km)
        ax.axvspan(d1, d0, color=col, alpha=0.15)
        bars.broken_barh([(d1, d0 - d1)], (row - 0.4, 0.8), color=col)
        bars.text(d0, row, f"{label} ", ha="right", va="center", fontsize=8)
    ax.invert_xaxis()
    ax.set(ylabel="height above the LTP [m]", title="approach profile with the GBAS outages")
    ax.legend(fontsize=8)
    bars.set(xlabel="distance to the LTP [km]", yticks=[], ylim=(-0.6, max(len(segments), 1) - 0.4))
    bars.set_ylabel("outages")
    return _save(fig, path)


# --- a single run directory -------------------------------------------------------------------------


def run_spans(nav: pd.DataFrame) -> list[tuple[float, float]]:
    """GBAS outages of a run directory's first run, as ``(start_s, end_s)``."""
    r0 = nav[nav["run"] == nav["run"].min()]
    t = r0["t_s"].to_numpy(float)
    segments = outage_segments(r0["gbas_available"].to_numpy(bool))
    return [(float(t[i0]), float(t[min(i1, t.size - 1)])) for i0, i1 in segments]


def fig_run_errors(nav: pd.DataFrame, path: Path, max_runs: int = 20) -> Path:
    """:func:`draw_run_errors` written to ``path``."""
    return _save(draw_run_errors(nav, max_runs), path)


def draw_run_errors(nav: pd.DataFrame, max_runs: int = 20) -> Figure:
    """Errors N, E, D (estimate − truth) of the first runs with the first run's ±σ band."""
    fig = Figure(figsize=(10.0, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    every = sorted(nav["run"].unique())
    runs = every[:max_runs]
    spans = run_spans(nav)
    for ax, axis in zip(axes, "ned", strict=True):
        for t0, t1 in spans:
            ax.axvspan(t0, t1, color="0.9", zorder=0)
        for r in runs[1:]:
            g = nav[nav["run"] == r]
            ax.plot(g["t_s"], g[f"err_{axis}_m"], color="0.6", lw=0.5)
        g = nav[nav["run"] == runs[0]]
        s = g[f"sigma_{axis}_m"].to_numpy(float)
        ax.fill_between(g["t_s"], -s, s, color="tab:blue", alpha=0.2, label=f"±σ run {runs[0]}")
        ax.plot(g["t_s"], g[f"err_{axis}_m"], color="tab:blue", lw=1, label=f"run {runs[0]}")
        ax.set(ylabel=f"error {axis.upper()} [m]")
    axes[0].legend(loc="upper left", fontsize=8)
    shown = (
        f"{len(runs)} run(s)"
        if len(runs) == len(every)
        else f"first {len(runs)} of {len(every)} runs"
    )
    axes[0].set_title(f"navigation error, {shown} (grey: outages)")
    axes[-1].set(xlabel="t [s]")
    return fig


def fig_run_protection(nav: pd.DataFrame, path: Path) -> Path:
    """:func:`draw_run_protection` written to ``path``."""
    return _save(draw_run_protection(nav), path)


def draw_run_protection(nav: pd.DataFrame) -> Figure:
    """VPL against VAL and LPL against LAL of the first run, with its |error|."""
    g = nav[nav["run"] == nav["run"].min()]
    fig = Figure(figsize=(10.0, 6.5))
    axes = fig.subplots(2, 1, sharex=True)
    err_v = np.abs(g["err_d_m"].to_numpy(float))
    err_l = np.abs(g["err_xtrack_m"].to_numpy(float)) if "err_xtrack_m" in g else None
    for ax, pl, al, err, name in (
        (axes[0], "vpl_m", "val_m", err_v, "vertical"),
        (axes[1], "lpl_m", "lal_m", err_l, "lateral"),
    ):
        for t0, t1 in run_spans(nav):
            ax.axvspan(t0, t1, color="0.9", zorder=0)
        ax.plot(g["t_s"], g[pl], "tab:blue", label=pl.split("_")[0].upper())
        for method in ("ekf", "analytic"):  # the coasting-PL method not chosen, for comparison
            if (col := f"{pl.split('_')[0]}_{method}_m") in g:
                ax.plot(
                    g["t_s"],
                    g[col],
                    "tab:green",
                    ls="--",
                    lw=0.9,
                    label=f"{pl.split('_')[0].upper()} ({method} method)",
                )
        if al in g:
            ax.plot(g["t_s"], g[al], "r-", label=al.split("_")[0].upper())
        if err is not None:
            ax.plot(g["t_s"], err, "k-", lw=0.7, label="|error|")
        ax.set(ylabel=f"{name} [m]")
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_title("protection levels and alert limits (grey: outages)")
    axes[-1].set(xlabel="t [s]")
    return fig


def fig_run_path_errors(nav: pd.DataFrame, path: Path) -> Path | None:
    """:func:`draw_run_path_errors` written to ``path``, or None when the table has no TSE."""
    return None if "tse_vert_m" not in nav else _save(draw_run_path_errors(nav), path)


def draw_run_path_errors(nav: pd.DataFrame) -> Figure:
    """Total system error = flight technical error + navigation system error, first run.

    Against the FAS (above the glide path, right of the course): TSE is the truth's deviation,
    FTE the deviation of the estimate the guidance flies, NSE = TSE − FTE = truth − estimate.
    In closed loop the autopilot nulls the FTE and the NSE shows up in the TSE.
    """
    if "tse_vert_m" not in nav:
        raise ValueError("the navigation table has no tse_vert_m / fte_vert_m columns")
    g = nav[nav["run"] == nav["run"].min()]
    fig = Figure(figsize=(10.0, 6.5))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, axis, name in (
        (axes[0], "vert", "vertical (up)"),
        (axes[1], "xtrack", "cross track (right)"),
    ):
        tse, fte = g[f"tse_{axis}_m"].to_numpy(float), g[f"fte_{axis}_m"].to_numpy(float)
        for t0, t1 in run_spans(nav):
            ax.axvspan(t0, t1, color="0.9", zorder=0)
        ax.plot(g["t_s"], tse, "k-", lw=1.0, label="TSE (truth vs FAS)")
        ax.plot(g["t_s"], fte, "tab:blue", lw=0.8, label="FTE (estimate vs FAS)")
        ax.plot(g["t_s"], tse - fte, "tab:orange", lw=0.8, label="NSE (truth − estimate)")
        ax.set(ylabel=f"{name} [m]")
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_title("approach errors: TSE = FTE + NSE (grey: outages)")
    axes[-1].set(xlabel="t [s]")
    return fig
