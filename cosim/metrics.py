"""Per-run statistics, the run summary and its verdict, and the ``nav.parquet`` table.

Everything here reduces a :class:`cosim.sim.Series` (every output epoch of ``R`` runs) against
the truth it already holds: errors, protection levels, the Stanford scores of
:mod:`cosim.nav.scoring`, the outages bridged, and the approach errors (NSE, FTE, TSE). One run
(``cosim run``) and a campaign chunk use the same functions.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim import geo
from cosim.nav import scoring
from cosim.sim import Series
from cosim.threat_metrics import summarize_threats, threat_statistics

Array = NDArray[np.float64]


def _rms(x: Array, axis: int = -1) -> Array:
    return np.sqrt(np.nanmean(x**2, axis=axis))


def _finite_max(x: Array, axis: int = -1) -> Array:
    return np.max(np.where(np.isfinite(x), x, -np.inf), axis=axis, initial=-np.inf)


def _mi(code: NDArray[np.int8]) -> NDArray[np.int64]:
    """Misleading epochs (MI + HMI) per run."""
    return (
        (code == scoring.IntegrityClass.MISLEADING) | (code == scoring.IntegrityClass.HAZARDOUS)
    ).sum(-1)


def _protected_and_other(s: Series) -> tuple[Array, Array]:
    """(R, E, 3) errors of the protected point and of the other one."""
    if s.protected_point == "cg":
        return s.err_ned_m, s.err_ant_ned_m
    return s.err_ant_ned_m, s.err_ned_m


def min_pl_ratio(err_m: Array, pl_m: Array, al_m: Array) -> Array:
    """Per run, the smallest ``PL / |error|`` over the epochs with ``PL ≤ AL`` (where MI is
    possible; > 1 means the PL bounded the error everywhere; inf without such an epoch)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(pl_m <= al_m, pl_m / np.abs(err_m), np.inf)
    return np.min(np.where(np.isnan(ratio), np.inf, ratio), axis=-1)


def run_statistics(series: Series) -> pd.DataFrame:
    """One row per run: errors, protection levels, integrity scores and outages bridged.

    Errors and scores are those of the protected point (``series.protected_point``); the
    ``other_point_*`` columns give the other point's errors beside them. ``mi_epochs_<method>``
    and ``min_ratio_<axis>_<method>`` score every PL method (``cosim.nav.integrity.PL_METHODS``).
    """
    s = series
    err_p, err_o = _protected_and_other(s)
    err_h = np.hypot(err_p[..., 0], err_p[..., 1])
    err_v = np.abs(s.err_vert_m)
    scores = scoring.score_epochs(s.err_vert_m, s.err_xtrack_m, s.vpl_m, s.lpl_m, s.val_m, s.lal_m)
    code = scores.code
    per_method: dict[str, Any] = {}
    for m, (vpl, lpl) in s.levels_m.items():
        sc_m = scoring.score_epochs(s.err_vert_m, s.err_xtrack_m, vpl, lpl, s.val_m, s.lal_m)
        per_method[f"mi_epochs_{m}"] = _mi(sc_m.code)
        per_method[f"hmi_epochs_{m}"] = (sc_m.code == scoring.IntegrityClass.HAZARDOUS).sum(-1)
        per_method[f"alert_epochs_{m}"] = (~(vpl <= s.val_m) | ~(lpl <= s.lal_m)).sum(-1)
        per_method[f"vpl_max_m_{m}"] = _finite_max(vpl)
        per_method[f"min_ratio_vert_{m}"] = min_pl_ratio(s.err_vert_m, vpl, s.val_m)
        per_method[f"min_ratio_lat_{m}"] = min_pl_ratio(s.err_xtrack_m, lpl, s.lal_m)
    coast = ~s.gbas_available
    reports = scoring.outage_reports(
        s.t_s, np.broadcast_to(s.gbas_available, code.shape), s.vpl_m, s.val_m, s.lpl_m, s.lal_m
    )
    bridged = np.ones(s.runs.size, dtype=bool)
    longest = np.zeros(s.runs.size)  # the longest outage with PL ≤ AL throughout, per run
    tta = np.full(s.runs.size, np.nan)
    for rep in reports:
        bridged[rep.run] &= rep.bridged
        if rep.bridged:
            longest[rep.run] = max(longest[rep.run], rep.duration_s)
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
            "mi_epochs": _mi(code),
            "mi_vert_epochs": _mi(scores.vert_code),
            "mi_lat_epochs": _mi(scores.lat_code),
            "hmi_epochs": (code == scoring.IntegrityClass.HAZARDOUS).sum(-1),
            "alert_epochs": (s.vpl_alert | s.lpl_alert).sum(-1),
            "unavailable_epochs": (code == scoring.IntegrityClass.UNAVAILABLE).sum(-1),
            "longest_bridged_outage_s": longest,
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
            "tse_xtrack_rms_m": _rms(s.tse_xtrack_m),
            "fte_vert_rms_m": _rms(s.est_dev_vert_m),
            "fte_xtrack_rms_m": _rms(s.est_dev_xtrack_m),
            "min_ratio_vert": min_pl_ratio(s.err_vert_m, s.vpl_m, s.val_m),
            "min_ratio_lat": min_pl_ratio(s.err_xtrack_m, s.lpl_m, s.lal_m),
            **per_method,
            "other_point_err_h_rms_m": _rms(np.hypot(err_o[..., 0], err_o[..., 1])),
            "other_point_err_h_max_m": np.hypot(err_o[..., 0], err_o[..., 1]).max(axis=-1),
            "other_point_err_v_max_m": np.abs(err_o[..., 2]).max(axis=-1),
            "sigma_heading_max_deg": np.degrees(s.sigma_heading_rad).max(axis=-1),
            "sigma_heading_end_deg": np.degrees(s.sigma_heading_rad[:, -1]),
            "lpl_mean_m": np.mean(np.where(np.isfinite(s.lpl_m), s.lpl_m, np.nan), axis=-1),
            "heading_aid": np.full(s.runs.size, s.heading_aid),
            "fixes_rejected": (
                np.broadcast_to(_fix_epochs(s), s.fix_accepted.shape) & ~s.fix_accepted
            ).sum(-1),
            "fdi_alarm_s": s.fdi_alarm_s,
            "excluded_imu": s.excluded_imu[:, -1],
            **threat_statistics(s),  # the GBAS threats and the INS monitor of the fix
        }
    df = pd.DataFrame(table)
    df["availability"] = 1.0 - df["unavailable_epochs"] / df["epochs"]
    return df


def _fix_epochs(s: Series) -> NDArray[np.bool_]:
    """(E,) epochs at which a GBAS fix was available and offered to the navigator."""
    return np.isin(s.t_s, s.gbas.t_s[s.gbas.available])  # the same truth sample times


def summarize_runs(stats: pd.DataFrame) -> dict[str, Any]:
    """The per-configuration entry of ``summary.json`` (docs/contracts.md) from :func:`run_statistics`.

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
        "mi_vert_epochs": int(stats["mi_vert_epochs"].sum()),
        "mi_lat_epochs": int(stats["mi_lat_epochs"].sum()),
        "min_pl_error_ratio_vert": float(stats["min_ratio_vert"].min()),
        "min_pl_error_ratio_lat": float(stats["min_ratio_lat"].min()),
        "fixes_rejected": int(stats["fixes_rejected"].sum()),
        # the IMU fault detector: runs that alarmed, the first alarm, runs per IMU excluded
        "fdi_alarm_runs": int(stats["fdi_alarm_s"].notna().sum()),
        "fdi_first_alarm_s": _nan_to_none(float(stats["fdi_alarm_s"].min())),
        "excluded_imu_runs": {
            str(k): int(n)
            for k, n in stats["excluded_imu"].value_counts().sort_index().items()
            if k >= 0
        },
        "other_point_err_h_rms_m": float(np.sqrt(np.mean(stats["other_point_err_h_rms_m"] ** 2))),
        "other_point_err_h_max_m": float(stats["other_point_err_h_max_m"].max()),
        "sigma_heading_max_deg": float(stats["sigma_heading_max_deg"].max()),
        # every coasting-PL method on the same runs (the chosen one raised the alerts)
        "by_method": {
            m: {
                "mi_epochs": int(stats[f"mi_epochs_{m}"].sum()),
                "hmi_epochs": int(stats[f"hmi_epochs_{m}"].sum()),
                "alert_epochs": int(stats[f"alert_epochs_{m}"].sum()),
                "vpl_max_m": float(stats[f"vpl_max_m_{m}"].max()),
                "min_pl_error_ratio_vert": float(stats[f"min_ratio_vert_{m}"].min()),
                "min_pl_error_ratio_lat": float(stats[f"min_ratio_lat_{m}"].min()),
            }
            for m in _methods(stats)
        },
        **summarize_threats(stats),  # the GBAS threats and the INS monitor of the fix
    }


def _methods(stats: pd.DataFrame) -> list[str]:
    return [c.removeprefix("mi_epochs_") for c in stats.columns if c.startswith("mi_epochs_")]


_PATH_ERRORS = ("tse_vert_rms_m", "tse_xtrack_rms_m", "fte_vert_rms_m", "fte_xtrack_rms_m")


def _nan_to_none(x: float) -> float | None:
    return None if not np.isfinite(x) else x


def nav_table(series: Series) -> pd.DataFrame:
    """``nav.parquet``: the contract's columns first (docs/contracts.md) (``err_*`` of the IMU/CG), then ``val_m, lal_m``
    (at the protected point's estimate), the protected point's ``err_xtrack_m, err_vert_m``, the
    antenna's ``err_ant_*``, the heading σ, the fixes applied, ``excluded_imu``, the other PL
    methods' ``vpl_<method>_m``, and the approach errors ``tse_*`` (truth against the FAS) and
    ``fte_*`` (estimate against it)."""
    s = series
    n_runs, E = s.lat_rad.shape
    deg = np.degrees
    cols: dict[str, Any] = {
        "run": np.repeat(s.runs, E),
        "t_s": np.tile(s.t_s, n_runs),
        "lat_deg": deg(s.lat_rad).ravel(),
        "lon_deg": deg(s.lon_rad).ravel(),
        "h_m": s.h_m.ravel(),
    }
    for i, name in enumerate(("vn_mps", "ve_mps", "vd_mps")):
        cols[name] = s.v_n_mps[..., i].ravel()
    cols["roll_deg"] = deg(s.euler_rad[..., 0]).ravel()
    cols["pitch_deg"] = deg(s.euler_rad[..., 1]).ravel()
    cols["yaw_deg"] = geo.heading_deg(s.euler_rad[..., 2]).ravel()
    for i, axis in enumerate("ned"):
        cols[f"err_{axis}_m"] = s.err_ned_m[..., i].ravel()
    for i, axis in enumerate("ned"):
        cols[f"sigma_{axis}_m"] = s.sigma_ned_m[..., i].ravel()
    cols["gbas_available"] = np.tile(s.gbas_available, n_runs)
    cols["vpl_m"], cols["lpl_m"] = s.vpl_m.ravel(), s.lpl_m.ravel()
    cols["vpl_alert"], cols["lpl_alert"] = s.vpl_alert.ravel(), s.lpl_alert.ravel()
    cols["val_m"], cols["lal_m"] = s.val_m.ravel(), s.lal_m.ravel()
    # the protected point's errors (DO-253 vertical, right of course) and the antenna's
    cols["err_xtrack_m"], cols["err_vert_m"] = s.err_xtrack_m.ravel(), s.err_vert_m.ravel()
    for i, axis in enumerate("ned"):
        cols[f"err_ant_{axis}_m"] = s.err_ant_ned_m[..., i].ravel()
    cols["sigma_heading_deg"] = np.degrees(s.sigma_heading_rad).ravel()
    cols["fix_accepted"] = s.fix_accepted.ravel()
    cols["excluded_imu"] = s.excluded_imu.ravel()
    for m, (vpl, lpl) in s.levels_m.items():  # every coasting-PL method
        if m != s.method:
            cols[f"vpl_{m}_m"], cols[f"lpl_{m}_m"] = vpl.ravel(), lpl.ravel()
    cols["tse_vert_m"], cols["tse_xtrack_m"] = s.tse_vert_m.ravel(), s.tse_xtrack_m.ravel()
    cols["fte_vert_m"], cols["fte_xtrack_m"] = s.est_dev_vert_m.ravel(), s.est_dev_xtrack_m.ravel()
    # the INS monitor of the GBAS fix: the fix kept out, the tests' statistic / threshold
    cols["fix_excluded"] = s.fix_excluded.ravel()
    cols["fix_test_ratio"] = s.fix_test_ratio.ravel()
    cols["window_test_ratio"] = s.window_test_ratio.ravel()
    return pd.DataFrame(cols)


class Verdict(StrEnum):
    """The outcome of a run directory, from the worst epoch of any run (Annex 10 App. B
    3.6.5.5: an alert (PL > AL) makes the approach unavailable; misleading information (error >
    PL, PL ≤ AL) is the integrity failure)."""

    KEPT = "kept"  # integrity kept and the approach available throughout
    UNAVAILABLE = "unavailable"  # integrity kept, but PL > AL at some epochs
    MISLEADING = "misleading"  # error > PL while PL ≤ AL
    HAZARDOUS = "hazardous"  # error > AL while PL ≤ AL

    @property
    def integrity_kept(self) -> bool:
        """No misleading or hazardously misleading information at any epoch."""
        return self in (Verdict.KEPT, Verdict.UNAVAILABLE)


def verdict(summary_cfg: dict[str, Any]) -> tuple[Verdict, str]:
    """The verdict of a configuration's summary and its one line (the one source of
    ``summary.json``'s ``verdict``, ``integrity_kept`` and ``available``)."""
    s = summary_cfg
    if s["hmi_epochs"]:
        return (
            Verdict.HAZARDOUS,
            f"HAZARDOUSLY MISLEADING: error > AL while PL ≤ AL at {s['hmi_epochs']} epochs",
        )
    if s["mi_epochs"]:
        return Verdict.MISLEADING, f"MISLEADING: error > PL ≤ AL at {s['mi_epochs']} epochs"
    if s["alert_epochs"]:
        return Verdict.UNAVAILABLE, (
            f"integrity kept (no misleading information), but PL > AL at {s['alert_epochs']} "
            f"epochs: the approach was not available throughout"
        )
    return Verdict.KEPT, "approach flown, integrity kept: VPL ≤ VAL and LPL ≤ LAL at every epoch"
