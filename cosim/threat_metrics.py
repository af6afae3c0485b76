"""Per-run statistics of the GBAS threats and of the INS monitor that watches for them.

Reduces a :class:`cosim.sim.Series` against the truth it holds. Threats are those of
``[[gbas.threats]]`` (the onset is the first threat's start). The quantities:

- when the faulty *fix* would first have been hazardous: its error (fix − truth, DO-253
  vertical and cross-track) beyond VAL or LAL at a GBAS epoch with a fix;
- when the INS monitor first alarmed (``time_to_detect_s`` from the onset; an alarm before the
  onset, or without a threat, is a false alarm);
- when the first alert (PL > AL) came after the onset. CAT I's time to alert is 6 s
  (:data:`CAT1_TIME_TO_ALERT_S`);
- the misleading and hazardously misleading epochs from the onset on, scored against the
  navigator's protection levels as in :mod:`cosim.nav.scoring`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosim.nav import scoring
from cosim.sensors.gbas import approach_errors

Array = NDArray[np.float64]

CAT1_TIME_TO_ALERT_S = 6.0  # Annex 10 Vol. I Table 3.7.2.4-1, CAT I [R]


def _first_time(t_s: Array, hit: NDArray[np.bool_]) -> Array:
    """Per row of ``hit (R, T)``: ``t_s`` of its first True, NaN without one."""
    any_hit = hit.any(axis=-1)
    return np.where(any_hit, t_s[np.argmax(hit, axis=-1)], np.nan)


def fix_beyond_limits(series: Any) -> NDArray[np.bool_]:
    """``(R, J)`` the GBAS fix's error is beyond VAL (vertical) or LAL (cross-track)."""
    g = series.gbas
    e_vert, e_xtrack = approach_errors(g, series.gbas_err_ned_m)
    with np.errstate(invalid="ignore"):
        return (np.abs(e_vert) > g.val_m) | (np.abs(e_xtrack) > g.lal_m)


def threat_statistics(series: Any) -> dict[str, Any]:
    """Per-run columns (each ``(R,)``) of the threats and the INS monitor.

    ``threat_onset_s`` (NaN: no threat); ``ins_detect_s`` first monitor alarm;
    ``time_to_detect_s`` (from the onset; NaN if not detected after it); ``ins_false_alarm``
    (an alarm before the onset, or without a threat); ``fix_beyond_al_s`` (from the onset, the
    fix's error first beyond an alert limit); ``detected_before_al`` (detected, and before the
    fix was beyond an alert limit, if it ever was); ``threat_alert_s`` (first PL > AL from the
    onset); ``threat_mi_epochs``, ``threat_hmi_epochs`` (from the onset); ``fix_excluded_epochs``;
    ``ins_tests, ins_alarms, ins_window_tests, ins_window_alarms``.
    """
    s = series
    n_runs = s.runs.size
    starts = s.gbas.threats.start_s
    onset = float(starts.min()) if starts.size else np.nan
    detect = np.asarray(s.ins_detect_s, dtype=np.float64)
    after = (
        np.isfinite(detect) & (detect >= onset) if np.isfinite(onset) else np.zeros(n_runs, bool)
    )
    out: dict[str, Any] = {
        "threat_onset_s": np.full(n_runs, onset),
        "ins_detect_s": detect,
        "time_to_detect_s": np.where(after, detect - onset, np.nan),
        "ins_false_alarm": np.isfinite(detect) & ~after,
    }
    t_fix, t_nav = s.gbas.t_s, s.t_s
    if np.isfinite(onset):
        beyond = fix_beyond_limits(s) & (t_fix >= onset)
        fix_al = _first_time(t_fix, beyond) - onset
        alert = (s.vpl_alert | s.lpl_alert) & (t_nav >= onset)
        code = scoring.score_epochs(
            s.err_vert_m, s.err_xtrack_m, s.vpl_m, s.lpl_m, s.val_m, s.lal_m
        ).code[:, t_nav >= onset]
        mi = (code == scoring.IntegrityClass.MISLEADING) | (
            code == scoring.IntegrityClass.HAZARDOUS
        )
        hmi = code == scoring.IntegrityClass.HAZARDOUS
        out["fix_beyond_al_s"] = fix_al
        out["detected_before_al"] = after & ~(out["time_to_detect_s"] >= fix_al)
        out["threat_alert_s"] = _first_time(t_nav, alert) - onset
        out["threat_mi_epochs"], out["threat_hmi_epochs"] = mi.sum(-1), hmi.sum(-1)
    else:
        nan = np.full(n_runs, np.nan)
        out["fix_beyond_al_s"], out["threat_alert_s"] = nan, nan.copy()
        out["detected_before_al"] = np.zeros(n_runs, dtype=bool)
        out["threat_mi_epochs"] = out["threat_hmi_epochs"] = np.zeros(n_runs, dtype=np.int64)
    out["fix_excluded_epochs"] = s.fix_excluded.sum(-1)
    for i, name in enumerate(("ins_tests", "ins_alarms", "ins_window_tests", "ins_window_alarms")):
        out[name] = s.ins_tests[:, i]
    return out


def summarize_threats(stats: Any) -> dict[str, Any]:
    """The threat / INS-monitor entries of a configuration's ``summary.json`` (from the per-run
    table of :func:`threat_statistics` columns)."""
    ttd = stats["time_to_detect_s"].to_numpy(dtype=np.float64)
    tta = stats["threat_alert_s"].to_numpy(dtype=np.float64)
    threat = np.isfinite(stats["threat_onset_s"].to_numpy(dtype=np.float64))

    def q(x: Array, p: float) -> float | None:
        x = x[np.isfinite(x)]
        return float(np.quantile(x, p)) if x.size else None

    return {
        "threat_runs": int(threat.sum()),
        "ins_detected_runs": int(np.isfinite(ttd).sum()),
        "ins_detected_before_al_runs": int(stats["detected_before_al"].sum()),
        "ins_false_alarm_runs": int(stats["ins_false_alarm"].sum()),
        "time_to_detect_s": {"median": q(ttd, 0.5), "p95": q(ttd, 0.95), "max": q(ttd, 1.0)},
        "threat_time_to_alert_s": {"median": q(tta, 0.5), "max": q(tta, 1.0)},
        "threat_alert_within_tta_runs": int(np.sum(tta <= CAT1_TIME_TO_ALERT_S)),
        "threat_mi_epochs": int(stats["threat_mi_epochs"].sum()),
        "threat_hmi_epochs": int(stats["threat_hmi_epochs"].sum()),
        "threat_hmi_runs": int((stats["threat_hmi_epochs"] > 0).sum()),
        "fix_excluded_epochs": int(stats["fix_excluded_epochs"].sum()),
        "ins_tests": [int(stats[c].sum()) for c in ("ins_tests", "ins_window_tests")],
        "ins_alarms": [int(stats[c].sum()) for c in ("ins_alarms", "ins_window_alarms")],
    }
