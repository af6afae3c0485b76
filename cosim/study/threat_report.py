"""The report of a threat campaign (:mod:`cosim.study.threats`): per configuration and sweep one
figure — the time from the fault's onset to the INS monitor's detection and to the faulty fix
reaching an alert limit, and the runs with hazardously misleading information with and without
the monitor, against the swept value — and the claims table's section "beyond the paper"."""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from cosim.study.figures import _save
from cosim.study.report import _table, write_html
from cosim.study.threats import DETECT_FRACTION, UNITS
from cosim.threat_metrics import CAT1_TIME_TO_ALERT_S


def _series(cells: list[dict[str, Any]], path: tuple[str, ...]) -> np.ndarray:
    out = []
    for c in cells:
        v: Any = c
        for p in path:
            v = v[p]
        out.append(np.nan if v is None else v)
    return np.array(out, dtype=np.float64)


def threat_figure(summary: dict[str, Any], configuration: str, sweep: str, path: Path) -> Path:
    """Detection time and HMI runs against the swept value, one configuration and sweep."""
    mine = [
        c
        for c in summary["cells"].values()
        if c["configuration"] == configuration and c["sweep"] == sweep
    ]
    on = sorted((c for c in mine if c["monitor"]), key=lambda c: c["value"])
    off = sorted((c for c in mine if not c["monitor"]), key=lambda c: c["value"])
    parameter, k = on[0]["parameter"], on[0]["imu_count"]
    x = _series(on, ("value",))
    fig = Figure(figsize=(12.0, 4.6))
    ax1, ax2 = fig.subplots(1, 2)
    med = _series(on, ("time_to_detect_s", "median"))
    lo, hi = _series(on, ("time_to_detect_s", "p05")), _series(on, ("time_to_detect_s", "p95"))
    ax1.fill_between(x, lo, hi, alpha=0.25, label="monitor detects: 5–95 % of runs")
    ax1.plot(x, med, "o-", label="monitor detects (median)")
    ax1.plot(
        x, _series(off, ("fix_beyond_al_s", "median")), "s--", label="fix reaches the AL (median)"
    )
    ax1.plot(x, _series(on, ("time_to_alert_s", "median")), "^:", label="alert, PL > AL (median)")
    ax1.axhline(CAT1_TIME_TO_ALERT_S, color="k", lw=0.8, ls="--", label="CAT I time to alert, 6 s")
    times = np.concatenate([np.ravel(line.get_ydata()) for line in ax1.get_lines()[:-1]])
    timed = bool(np.any(np.isfinite(times) & (times > 0)))  # nothing detected: no log axes
    ax1.set(
        xscale="log" if timed else "linear",
        yscale="log" if timed else "linear",
        xlabel=f"{parameter} [{UNITS.get(parameter, '')}]",
        ylabel="time from the onset [s]",
        title=f"{sweep}, K = {k}: time to detect",
    )
    ax1.legend(fontsize=8)
    for cells, label, mark in ((off, "without the INS monitor", "s--"), (on, "with it", "o-")):
        rate = _series(cells, ("hmi_runs", "rate"))
        ci = np.array([c["hmi_runs"]["ci95"] for c in cells], dtype=np.float64)
        ax2.errorbar(
            x, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], fmt=mark, capsize=3, label=label
        )
    inside = _series(on, ("detected_before_al", "rate"))
    ax2.plot(x, inside, "d-.", label="detected before the fix reaches the AL")
    ax2.axhline(DETECT_FRACTION, color="grey", lw=0.8, ls=":")
    ax2.set(
        xscale="log",
        ylim=(-0.03, 1.03),
        xlabel=f"{parameter} [{UNITS.get(parameter, '')}]",
        ylabel="fraction of runs (95 % Clopper–Pearson)",
        title=f"{sweep}, K = {k}: runs with HMI",
    )
    ax2.legend(fontsize=8)
    for a in (ax1, ax2):
        a.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def _claims_html(claims: list[dict[str, Any]]) -> str:
    rows = [
        [c["claim"], c["paper"], c["measured"], c["ci95"], c["unit"], c["agrees"]] for c in claims
    ]
    return (
        "<h2>Beyond the paper: GBAS threats against the redundant INS</h2>"
        "<p>The paper studies outages only. Each row is an expectation cosim tests; "
        "<i>met</i> says whether the campaign bears it out.</p>"
        + _table(
            ["claim", "paper", "cosim", "95 % CI", "unit", "met"],
            rows,
            ["yes" if c["agrees"] else "no" for c in claims],
        )
    )


def _cells_html(summary: dict[str, Any]) -> str:
    rows = []
    for cid, c in summary["cells"].items():
        rows.append(
            [
                cid,
                c["runs"],
                c["fix_reached_al"]["rate"],
                c["detected_before_al"]["rate"],
                c["detected_before_al"]["ci95"],
                c["time_to_detect_s"]["median"],
                c["time_to_alert_s"]["median"],
                c["hmi_runs"]["rate"],
                c["hmi_runs"]["ci95"],
                c["false_alarm_runs"],
            ]
        )
    header = [
        "cell",
        "runs",
        "fix reaches AL",
        "detected in time",
        "95 % CI",
        "detect [s] p50",
        "alert [s] p50",
        "HMI runs",
        "95 % CI",
        "false alarms",
    ]
    return "<h2>Cells</h2>" + _table(header, rows)


def threat_report(directory: Path) -> Path:
    """Draw the figures and write ``report/report.html`` of a threat campaign directory."""
    d = Path(directory)
    summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    confs = dict.fromkeys(c["configuration"] for c in summary["cells"].values())
    sweeps = dict.fromkeys(c["sweep"] for c in summary["cells"].values())
    figs = []
    for conf in confs:
        for sweep in sweeps:
            png = threat_figure(summary, conf, sweep, d / "report" / f"threat-{sweep}-{conf}.png")
            figs.append((f"{sweep}, configuration {conf}: time to detect and runs with HMI", png))
    intro = (
        f"<p>Scenario <b>{html.escape(summary['scenario'])}</b> (hash "
        f"{html.escape(summary['scenario_hash'][:16])}…), {summary['runs']} runs per cell, "
        f"seed {summary['seed']}: GBAS threats flown against the INS monitor of the fix "
        "(docs/gbas-threats.md).</p>"
        f"<p><b>{html.escape(summary['verdict'])}</b>.</p>"
    )
    sections = [intro, _claims_html(summary["claims"]), _cells_html(summary)]
    title = f"cosim threat campaign — {summary['scenario']}"
    return write_html(d / "report" / "report.html", title, sections, figs)
