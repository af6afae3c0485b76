"""Per-run statistics, the run summary and its verdict, and the ``nav.parquet`` table.

Everything here reduces a :class:`cosim.sim.Series` (every output epoch of ``R`` runs) against
the truth it already holds: errors, protection levels, the Stanford scores of
:mod:`cosim.nav.scoring`, the outages bridged, and the approach errors (NSE, FTE, TSE). One run
(``cosim run``) and a campaign chunk use the same functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim.nav import scoring
from cosim.sim import Series
from cosim.threat_metrics import summarize_threats, threat_statistics

Array = NDArray[np.float64]


def _rms(x: Array, axis: int = -1) -> Array:
    return np.sqrt(np.nanmean(x**2, axis=axis))


def _finite_max(x: Array, axis: int = -1) -> Array:
    return np.max(np.where(np.isfinite(x), x, -np.inf), axis=axis, initial=-np.inf)


def run_statistics(series: Series) -> pd.DataFrame:
    """One row per run: errors, protection levels, integrity scores and outages bridged."""
    s = series
    err_h = np.hypot(s.err_ned_m[..., 0], s.err_ned_m[..., 1])
    err_v = np.abs(s.err_vert_m)
    scores = scoring.score_epochs(s.err_vert_m, s.err_xtrack_m, s.vpl_m, s.lpl_m, s.val_m, s.lal_m)
    code = scores.code
    other = scoring.score_epochs(
        s.err_vert_m, s.err_xtrack_m, s.vpl_other_m, s.lpl_other_m, s.val_m, s.lal_m
    ).code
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
            "mi_epochs": (code == scoring.IntegrityClass.MISLEADING).sum(-1)
            + (code == scoring.IntegrityClass.HAZARDOUS).sum(-1),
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
            "other_mi_epochs": (other == scoring.IntegrityClass.MISLEADING).sum(-1)
            + (other == scoring.IntegrityClass.HAZARDOUS).sum(-1),
            "other_alert_epochs": (~(s.vpl_other_m <= s.val_m) | ~(s.lpl_other_m <= s.lal_m)).sum(
                -1
            ),
            "other_vpl_max_m": _finite_max(s.vpl_other_m),
            "fdi_alarm_s": s.fdi_alarm_s,
            "excluded_imu": s.excluded_imu[:, -1],
            **threat_statistics(s),  # the GBAS threats and the INS monitor of the fix
        }
    df = pd.DataFrame(table)
    df["availability"] = 1.0 - df["unavailable_epochs"] / df["epochs"]
    return df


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
        # the other coasting-PL method on the same runs ([integrity] method, the comparison)
        "other_method_mi_epochs": int(stats["other_mi_epochs"].sum()),
        "other_method_alert_epochs": int(stats["other_alert_epochs"].sum()),
        "other_method_vpl_max_m": float(stats["other_vpl_max_m"].max()),
        **summarize_threats(stats),  # the GBAS threats and the INS monitor of the fix
    }


_PATH_ERRORS = ("tse_vert_rms_m", "tse_xtrack_rms_m", "fte_vert_rms_m", "fte_xtrack_rms_m")


def _nan_to_none(x: float) -> float | None:
    return None if not np.isfinite(x) else x


def nav_table(series: Series) -> pd.DataFrame:
    """``nav.parquet``: the contract's columns first (docs/contracts.md), then ``val_m, lal_m, err_xtrack_m, excluded_imu``
    and the approach errors ``tse_*`` (truth against the FAS) and ``fte_*`` (estimate against it)."""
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
    for i, name in enumerate(("roll_deg", "pitch_deg", "yaw_deg")):
        cols[name] = deg(s.euler_rad[..., i]).ravel()
    for i, axis in enumerate("ned"):
        cols[f"err_{axis}_m"] = s.err_ned_m[..., i].ravel()
    for i, axis in enumerate("ned"):
        cols[f"sigma_{axis}_m"] = s.sigma_ned_m[..., i].ravel()
    cols["gbas_available"] = np.tile(s.gbas_available, n_runs)
    cols["vpl_m"], cols["lpl_m"] = s.vpl_m.ravel(), s.lpl_m.ravel()
    cols["vpl_alert"], cols["lpl_alert"] = s.vpl_alert.ravel(), s.lpl_alert.ravel()
    cols["val_m"], cols["lal_m"] = np.tile(s.val_m, n_runs), np.tile(s.lal_m, n_runs)
    cols["err_xtrack_m"] = s.err_xtrack_m.ravel()
    cols["excluded_imu"] = s.excluded_imu.ravel()
    cols[f"vpl_{s.other_method}_m"] = s.vpl_other_m.ravel()  # the other coasting-PL method
    cols[f"lpl_{s.other_method}_m"] = s.lpl_other_m.ravel()
    cols["tse_vert_m"], cols["tse_xtrack_m"] = s.tse_vert_m.ravel(), s.tse_xtrack_m.ravel()
    cols["fte_vert_m"], cols["fte_xtrack_m"] = s.est_dev_vert_m.ravel(), s.est_dev_xtrack_m.ravel()
    # the INS monitor of the GBAS fix: the fix kept out, the tests' statistic / threshold
    cols["fix_excluded"] = s.fix_excluded.ravel()
    cols["fix_test_ratio"] = s.fix_test_ratio.ravel()
    cols["window_test_ratio"] = s.window_test_ratio.ravel()
    return pd.DataFrame(cols)


def verdict(summary_cfg: dict[str, Any]) -> tuple[bool, str]:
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
