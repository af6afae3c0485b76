"""The threat campaign (``[campaign] study = "threats"``): GBAS faults swept against the INS monitor.

Beyond the paper, which flies only outages. Each ``[[campaign.threat_sweeps]]`` is one threat of
``[[gbas.threats]]``'s form with one parameter swept over ``values``. A cell is one IMU
configuration × one swept value × the INS monitor of the fix off or on
(``[integrity] ins_monitor``, ``docs/gbas-threats.md``); every cell flies the same truth and run
``i`` draws the same random streams in every cell (common random numbers), so the cells differ
by the threat, the IMUs and the monitor only. The chunks run, are kept and resume as the outage
campaign's (:mod:`cosim.study.campaign`); what a chunk keeps is one row per run
(:func:`cosim.metrics.run_statistics`, with the threat columns of :mod:`cosim.threat_metrics`).

Per cell the summary gives the fraction of runs in which the monitor detected the fault before
the faulty fix's error reached an alert limit (VAL or LAL), the time to detect, and the fraction
of runs with a hazardously misleading epoch (HMI: error beyond the AL while the PL is not), each
rate with its Clopper–Pearson 95 % interval. Per configuration and sweep, the smallest fault
detected in time in ≥ :data:`DETECT_FRACTION` of the runs is where that fraction crosses it
(log-linear between the swept values), its 95 % interval where the Clopper–Pearson bounds cross.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.stats import beta

from cosim.errors import CosimError
from cosim.io import write_parquet_atomic
from cosim.scenario import Scenario
from cosim.study.campaign_dir import (
    CampaignDir,
    claim_directory,
    read_manifest,
    read_part,
    set_status,
)
from cosim.study.cells import (
    Cell,
    CellKind,
    ChunkTask,
    chunk_runs,
    scenario_hash,
    with_cell_updates,
)
from cosim.study.chunk import ChunkResult, with_keys
from cosim.study.executors import plan_workers
from cosim.threat_metrics import CAT1_TIME_TO_ALERT_S

Array = NDArray[np.float64]
DETECT_FRACTION = 0.95  # a fault counts as detected in time when this share of runs does
UNITS = {"ramp_mps": "m/s", "step_m": "m", "bias_m": "m", "gradient_mm_per_km": "mm/km"}
THREAT_KEYS = ("configuration", "imu_count", "sweep", "parameter", "value", "monitor")


@dataclass(frozen=True)
class ThreatCell(Cell):
    """One cell of the threat campaign: a configuration, a sweep's value, the monitor off or on."""

    sweep: str = ""
    parameter: str = ""
    value: float = 0.0
    monitor: bool = False

    @property
    def cell_id(self) -> str:
        """``<configuration>.<sweep>-<value>.<monitor|no-monitor>``."""
        on = "monitor" if self.monitor else "no-monitor"
        return f"{self.configuration}.{self.sweep}-{self.value:g}.{on}"

    def keys(self) -> dict[str, Any]:
        """The cell's key columns (:data:`THREAT_KEYS`) as a row."""
        return {
            "configuration": self.configuration,
            "imu_count": self.imu_count,
            "sweep": self.sweep,
            "parameter": self.parameter,
            "value": float(self.value),
            "monitor": self.monitor,
        }


def plan_threat_cells(sc: Scenario) -> list[ThreatCell]:
    """Configurations as listed × sweeps as listed × values ascending × monitor off, on."""
    cells = []
    for conf in sc.campaign.configurations:
        euler = tuple(conf.mounting_euler_deg) if conf.mounting_euler_deg is not None else None
        for sw in sc.campaign.threat_sweeps:
            for v in sorted(sw.values):
                for monitor in (False, True):
                    cells.append(
                        ThreatCell(
                            conf.name,
                            conf.imu_count,
                            conf.mounting,
                            CellKind.THREAT,
                            0.0,
                            euler,
                            sweep=sw.name,
                            parameter=sw.parameter,
                            value=float(v),
                            monitor=monitor,
                        )
                    )
    return cells


def threat_cell_scenario(sc: Scenario, cell: ThreatCell) -> Scenario:
    """The scenario of a cell: ``[imu]`` of its configuration, ``[[gbas.threats]]`` its sweep's
    threat at its value (alone), ``[integrity] ins_monitor`` on or off."""
    sweep = next(s for s in sc.campaign.threat_sweeps if s.name == cell.sweep)
    threat = {**sweep.threat, cell.parameter: cell.value}
    updates = {"gbas": {"threats": [threat]}, "integrity": {"ins_monitor": cell.monitor}}
    return with_cell_updates(sc, cell, updates)


def plan_threat_tasks(
    sc: Scenario, chunks: Sequence[NDArray[np.int64]] | None = None
) -> list[ChunkTask]:
    """Every chunk of every cell (each cell's scenario validated here, before any run);
    ``chunks`` (default: ``[campaign] chunk_runs`` each) from :func:`cells.plan_chunks`."""
    if chunks is None:
        chunks = chunk_runs(sc.campaign.runs, sc.campaign.chunk_runs)
    tasks: list[ChunkTask] = []
    for cell in plan_threat_cells(sc):
        cell_sc = threat_cell_scenario(sc, cell)
        tasks.extend(ChunkTask(cell, cell_sc, runs) for runs in chunks)
    return tasks


def compute_threat_chunk(task: ChunkTask, truth: Any) -> ChunkResult:
    """Simulate the chunk's runs and keep one row per run (no outage curves, no histograms)."""
    from cosim.metrics import run_statistics
    from cosim.sim import simulate

    t0 = time.perf_counter()
    series, _ = simulate(task.scenario, truth, task.runs)
    empty = with_keys(pd.DataFrame(index=pd.RangeIndex(0)), task)
    runs = with_keys(run_statistics(series), task)
    return ChunkResult(task, runs, empty, empty, time.perf_counter() - t0)


# --- statistics ------------------------------------------------------------------------------------


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper–Pearson) ``level`` interval of a binomial rate, k of n."""
    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi


def _rate(hit: pd.Series) -> dict[str, Any]:
    k, n = int(hit.sum()), int(hit.size)
    return {"k": k, "n": n, "rate": k / n if n else None, "ci95": list(clopper_pearson(k, n))}


def _quantile(x: pd.Series, p: float) -> float | None:
    v = x.to_numpy(dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, p)) if v.size else None


def threat_cell_summary(g: pd.DataFrame) -> dict[str, Any]:
    """The entries of one cell: detection, time to detect and to alert, HMI, false alarms."""
    first = g.iloc[0]
    in_time = g["detected_before_al"].astype(bool)
    tta = g["threat_alert_s"].to_numpy(dtype=np.float64)
    return {
        **{k: first[k].item() if hasattr(first[k], "item") else first[k] for k in THREAT_KEYS},
        "runs": len(g),
        "detected_before_al": _rate(in_time),
        "detected": _rate(np.isfinite(g["time_to_detect_s"])),
        "fix_reached_al": _rate(np.isfinite(g["fix_beyond_al_s"])),
        "hmi_runs": _rate(g["threat_hmi_epochs"] > 0),
        "hmi_epochs": int(g["threat_hmi_epochs"].sum()),
        "mi_epochs": int(g["threat_mi_epochs"].sum()),
        "false_alarm_runs": int(g["ins_false_alarm"].sum()),
        "time_to_detect_s": {
            "median": _quantile(g["time_to_detect_s"], 0.5),
            "p05": _quantile(g["time_to_detect_s"], 0.05),
            "p95": _quantile(g["time_to_detect_s"], 0.95),
        },
        "fix_beyond_al_s": {"median": _quantile(g["fix_beyond_al_s"], 0.5)},
        "time_to_alert_s": {"median": _quantile(g["threat_alert_s"], 0.5)},
        "alert_within_tta_runs": int(np.sum(tta <= CAT1_TIME_TO_ALERT_S)),
    }


def _crossing(values: Array, curve: Array, need: float) -> float | None:
    """Where ``curve`` (over ascending ``values`` > 0) first reaches ``need``: log-linear between
    the two values around it, the first value if it starts there, None if it never does."""
    above = np.flatnonzero(curve >= need)
    if above.size == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(values[0])
    f0, f1 = curve[i - 1], curve[i]
    x0, x1 = math.log(values[i - 1]), math.log(values[i])
    return float(math.exp(x0 + (need - f0) / (f1 - f0) * (x1 - x0)))


def smallest_detected(
    cells: Sequence[dict[str, Any]], need: float = DETECT_FRACTION
) -> dict[str, Any]:
    """The smallest swept value the monitor detects in time in ``need`` of the runs, from the
    monitor-on cells of one configuration and sweep (ascending values); its 95 % interval from
    the Clopper–Pearson bounds' crossings (``None``: beyond the swept range)."""
    values = np.array([c["value"] for c in cells], dtype=np.float64)
    rate = np.array([c["detected_before_al"]["rate"] for c in cells], dtype=np.float64)
    lo = np.array([c["detected_before_al"]["ci95"][0] for c in cells], dtype=np.float64)
    hi = np.array([c["detected_before_al"]["ci95"][1] for c in cells], dtype=np.float64)
    return {
        "value": _crossing(values, rate, need),
        "ci95": [_crossing(values, hi, need), _crossing(values, lo, need)],
        "below_range": bool(rate[0] >= need) if values.size else False,
        "fraction": need,
    }


def summarize_threat_campaign(sc: Scenario, df: pd.DataFrame) -> dict[str, Any]:
    """``summary.json`` of a threat campaign: per cell, the smallest fault detected in time per
    configuration and sweep, the HMI runs with and without the monitor, the claims beyond the
    paper."""
    groups = df.groupby(list(THREAT_KEYS), sort=False)
    cells = {
        cell.cell_id: threat_cell_summary(groups.get_group(tuple(cell.keys().values())))
        for cell in plan_threat_cells(sc)
    }
    smallest: dict[str, dict[str, Any]] = {}
    hmi: dict[str, dict[str, Any]] = {}
    for conf in sc.campaign.configurations:
        for sw in sc.campaign.threat_sweeps:
            mine = [c for c in cells.values() if c["configuration"] == conf.name]
            mine = [c for c in mine if c["sweep"] == sw.name]
            on = sorted((c for c in mine if c["monitor"]), key=lambda c: c["value"])
            off = sorted((c for c in mine if not c["monitor"]), key=lambda c: c["value"])
            smallest.setdefault(sw.name, {})[conf.name] = {
                **smallest_detected(on),
                "parameter": sw.parameter,
                "imu_count": conf.imu_count,
            }
            hmi.setdefault(sw.name, {})[conf.name] = {
                "imu_count": conf.imu_count,
                "with_monitor": _pooled(on),
                "without_monitor": _pooled(off),
            }
    claims = beyond_the_paper(sc, smallest, hmi)
    agree = sum(bool(c["agrees"]) for c in claims)
    return {
        "study": "threats",
        "scenario": sc.scenario.name,
        "verdict": f"{agree} of {len(claims)} expectations beyond the paper met",
        "scenario_hash": scenario_hash(sc),
        "runs": sc.campaign.runs,
        "seed": sc.scenario.seed,
        "cells": cells,
        "smallest_detected": smallest,
        "hmi": hmi,
        "claims": claims,
    }


def _pooled(cells: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """HMI runs over every value of a sweep: k of n, the rate and its 95 % interval."""
    k = sum(c["hmi_runs"]["k"] for c in cells)
    n = sum(c["hmi_runs"]["n"] for c in cells)
    return {"k": k, "n": n, "rate": k / n if n else None, "ci95": list(clopper_pearson(k, n))}


def _claim(claim: str, measured: Any, ci95: Any, unit: str, agrees: bool) -> dict[str, Any]:
    return {
        "claim": claim,
        "paper": "not studied",
        "measured": measured,
        "ci95": ci95,
        "theory": None,
        "unit": unit,
        "agrees": bool(agrees),
        "section": "beyond the paper",
    }


def beyond_the_paper(
    sc: Scenario, smallest: dict[str, Any], hmi: dict[str, Any]
) -> list[dict[str, Any]]:
    """The rows of the claims table's section "beyond the paper": per sweep, the smallest fault
    detected before it reaches an alert limit per configuration (expected: within the swept
    range, and smaller or equal with more IMUs), and the HMI runs with the monitor against
    without it (expected: fewer, or none in both)."""
    rows = []
    confs = sorted(sc.campaign.configurations, key=lambda c: c.imu_count)
    for sw in sc.campaign.threat_sweeps:
        found = smallest[sw.name]
        unit = UNITS.get(sw.parameter, "")
        for conf in confs:
            f = found[conf.name]
            rows.append(
                _claim(
                    f"{sw.name}: smallest {sw.parameter} detected before the fix reaches the AL "
                    f"in {f['fraction']:.0%} of runs, K = {conf.imu_count} ({conf.name})",
                    f["value"],
                    f["ci95"],
                    unit,
                    f["value"] is not None,
                )
            )
        if len(confs) > 1:
            small, big = found[confs[0].name]["value"], found[confs[-1].name]["value"]
            ratio = None if small is None or big is None else small / big
            rows.append(
                _claim(
                    f"{sw.name}: K = {confs[0].imu_count} / K = {confs[-1].imu_count} smallest "
                    f"{sw.parameter} detected in time (redundancy's gain)",
                    ratio,
                    None,
                    "ratio",
                    ratio is not None and ratio >= 1.0,
                )
            )
        for conf in confs:
            h = hmi[sw.name][conf.name]
            w, wo = h["with_monitor"], h["without_monitor"]
            rows.append(
                _claim(
                    f"{sw.name}: runs with HMI with the INS monitor (without: {wo['k']} of "
                    f"{wo['n']}, {wo['rate']:.3g}), K = {conf.imu_count}",
                    w["rate"],
                    w["ci95"],
                    "fraction",
                    w["k"] < wo["k"] or w["k"] == wo["k"] == 0,
                )
            )
    return rows


# --- the campaign ----------------------------------------------------------------------------------


def run_threat_campaign(
    sc: Scenario,
    out_dir: Path,
    options: dict[str, Any],
    resume: bool = False,
    force: bool = False,
    progress: bool = False,
    report: bool = True,
) -> dict[str, Any]:
    """Run (or resume) a threat campaign into ``out_dir`` and return its summary
    (``options``: executor, scheduler, workers of :func:`cosim.study.executors.execute`)."""
    t0 = time.perf_counter()
    d = CampaignDir(Path(out_dir))
    cells, digest = plan_threat_cells(sc), scenario_hash(sc)
    plan_threat_tasks(sc)  # a bad cell is refused before the directory is touched
    ids = [c.cell_id for c in cells]
    chunks = claim_directory(d, sc, digest, resume, force, ids, plan_workers(options))
    tasks = plan_threat_tasks(sc, chunks)
    try:
        return _threat_campaign_in(d, sc, tasks, options, progress, report, t0)
    except BaseException as exc:  # never left "running": it is not
        set_status(d, "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed")
        raise


def _threat_campaign_in(
    d: CampaignDir,
    sc: Scenario,
    tasks: Sequence[ChunkTask],
    options: dict[str, Any],
    progress: bool,
    report: bool,
    t0: float,
) -> dict[str, Any]:
    """The threat campaign in its claimed directory: the chunks still to do, the merged run
    table, the summary, the report and the manifest's "complete"."""
    from cosim.sim import prepare_truth
    from cosim.study.campaign import compute_chunks, finish

    options = {**options, "chunk_fn": compute_threat_chunk}
    compute_chunks(d, sc, prepare_truth(sc), tasks, options, progress)
    sums = (read_manifest(d) or {}).get("parts", {})
    try:  # the parts as the manifest vouches for them (the outage campaign's merge_parts check)
        runs = pd.concat([read_part(d, t, "runs", sums) for t in tasks], ignore_index=True)
    except ValueError as exc:
        raise CosimError(f"{exc}; run again with --resume to compute it again") from None
    write_parquet_atomic(d.root / "campaign.parquet", runs)
    for name in ("curves", "stanford"):  # a threat campaign has neither: empty, with the keys
        write_parquet_atomic(d.root / f"{name}.parquet", runs.iloc[:0][list(THREAT_KEYS)])
    return finish(d, summarize_threat_campaign(sc, runs), t0, report)


def format_threat_summary(summary: dict[str, Any], out_dir: Path) -> str:
    """The human summary: one line per cell, then the claims beyond the paper."""
    lines = [
        f"threat campaign {summary['scenario']}: {summary['runs']} runs per cell, "
        f"{len(summary['cells'])} cells, {summary.get('wall_s', 0.0):.1f} s → {out_dir}",
        f"  {'cell':<44} {'in time':>8} {'detect p50':>10} {'HMI runs':>9}",
    ]
    for cid, c in summary["cells"].items():
        ttd = c["time_to_detect_s"]["median"]
        lines.append(
            f"  {cid:<44} {c['detected_before_al']['rate']:8.0%} "
            f"{'—' if ttd is None else f'{ttd:.1f} s':>10} {c['hmi_runs']['rate']:9.0%}"
        )
    for c in summary["claims"]:
        m = "—" if c["measured"] is None else f"{c['measured']:.3g}"
        ci = "–".join("—" if x is None else f"{x:.3g}" for x in (c["ci95"] or []))
        lines.append(f"  [{'met' if c['agrees'] else 'not met'}] {c['claim']}: {m} ({ci})")
    lines.append(f"  verdict: {summary['verdict']}")
    return "\n".join(lines)
