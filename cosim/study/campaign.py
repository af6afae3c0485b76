"""Monte-Carlo campaigns: the paper's section IV as one command (``cosim campaign``).

The campaign flies the truth once, plans its cells (IMU configurations × outage durations, and
one free-inertial cell per configuration; :mod:`cosim.study.cells`), splits every cell's runs
into chunks and runs them on an executor (a local process pool or a Dask cluster;
:mod:`cosim.study.executors`). Each finished chunk is streamed to its Parquet parts, written
atomically (the run table last, as the chunk's commit mark), so a campaign killed at any moment
resumes with ``--resume`` where it stopped and gives the same results: run ``i`` is bit-identical
whatever its chunk, process or machine (docs/contracts.md, determinism).

Campaign directory::

    manifest.json       scenario hash, cells, status (refuses another scenario's directory)
    scenario.toml       the campaign's resolved scenario
    truth.parquet       the flight all cells share
    parts/<cell>/runs-<first>-<last>.{curves,stanford,runs}.parquet
    campaign.parquet    one row per run × cell: cell keys + run statistics, sorted
    curves.parquet      per cell and epoch offset from the outage start: counts and µm sums
    stanford.parquet    per configuration: Stanford-diagram counts (normalised by the AL)
    summary.json        per cell summaries, improvement factors, bridged outages, claims
    report/             figures and report.html (:mod:`cosim.study.report`)
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm import tqdm

from cosim.conventions import BASELINE, COUNTERFACTUALS
from cosim.errors import CosimError
from cosim.io import (
    directory_lock,
    read_table,
    write_json_atomic,
    write_parquet_atomic,
    write_text_atomic,
)
from cosim.scenario import Scenario, scenario_to_toml
from cosim.study import claims as claims_mod
from cosim.study.campaign_dir import (
    PART_KINDS,
    CampaignDir,
    claim_directory,
    clean_temporaries,
    part_complete,
    read_manifest,
    read_part,
    set_status,
    write_chunk,
)
from cosim.study.cells import (
    CELL_KEYS,
    Cell,
    ChunkTask,
    plan_cells,
    plan_notes,
    plan_tasks,
    scenario_hash,
    variants,
)
from cosim.study.chunk import ChunkFailure, ChunkFn, compute_chunk
from cosim.study.executors import check_executor, execute, plan_workers

# --- execution ------------------------------------------------------------------------------------


def _run_chunks(
    d: CampaignDir, tasks: Sequence[ChunkTask], truth: Any, options: dict[str, Any], progress: bool
) -> list[ChunkFailure]:
    """Run the unfinished chunks, writing each as it finishes; return the failures."""
    sums = (read_manifest(d) or {}).get("parts", {})
    todo = [t for t in tasks if not part_complete(d, t, sums)]
    total = sum(len(t.runs) for t in tasks)
    failures: list[ChunkFailure] = []
    with tqdm(
        total=total,
        initial=total - sum(len(t.runs) for t in todo),
        unit="run",
        desc="campaign",
        disable=not progress,
        smoothing=0.1,
    ) as bar:
        for outcome in execute(todo, truth, **options):
            if isinstance(outcome, ChunkFailure):
                failures.append(outcome)
                bar.write(f"cosim campaign: {outcome.describe()}")
            else:
                write_chunk(d, outcome)
            bar.update(len(outcome.task.runs))
    return failures


# --- merging and the summary ------------------------------------------------------------------------


def _cell_order(cells: Sequence[Cell]) -> dict[str, int]:
    return {c.cell_id: i for i, c in enumerate(cells)}


def _cell_ids(df: pd.DataFrame) -> pd.Series:
    """:attr:`Cell.cell_id` of every row (tables written before variants existed: baseline)."""
    base = df["configuration"] + "." + df["kind"] + "-" + df["outage_s"].map("{:g}".format) + "s"
    if "variant" not in df.columns:
        return base
    return base.where(df["variant"] == BASELINE, df["variant"] + "." + base)


def baseline_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The rows of the campaign's own scenario (not of a counterfactual)."""
    return df if "variant" not in df.columns else df[df["variant"] == BASELINE]


def merge_parts(
    d: CampaignDir, tasks: Sequence[ChunkTask], cells: Sequence[Cell]
) -> dict[str, pd.DataFrame]:
    """Combine every chunk's parts: the run rows sorted by (cell order, run); the curves and the
    Stanford counts summed exactly (integers) per cell and offset / bin."""
    order = _cell_order(cells)
    sums = (read_manifest(d) or {}).get("parts", {})
    try:
        tables = {
            k: pd.concat([read_part(d, t, k, sums) for t in tasks], ignore_index=True)
            for k in PART_KINDS
        }
    except ValueError as exc:
        raise CosimError(
            f"a part changed while the campaign ran ({exc}); run again with --resume"
        ) from None
    runs = tables["runs"]
    runs = runs.assign(_o=_cell_ids(runs).map(order)).sort_values(["_o", "run"], kind="stable")
    runs = runs.drop(columns="_o").reset_index(drop=True)
    curves = tables["curves"]
    keys = [*CELL_KEYS, "offset", "offset_s"]
    agg = {c: ("max" if c.startswith("max_") else "sum") for c in curves.columns if c not in keys}
    curves = curves.groupby(keys, sort=False).agg(agg).reset_index()
    curves = curves.assign(_o=_cell_ids(curves).map(order)).sort_values(["_o", "offset"])
    stanford = (
        tables["stanford"]
        .groupby(["variant", "configuration", "imu_count", "axis", "i_pl", "i_err"], sort=True)[
            "count"
        ]
        .sum()
        .reset_index()
    )
    return {
        "campaign": runs,
        "curves": curves.drop(columns="_o").reset_index(drop=True),
        "stanford": stanford,
    }


def _cell_summary(g: pd.DataFrame) -> dict[str, Any]:
    from cosim.metrics import summarize_runs

    first = g.iloc[0]
    entry = {
        "variant": first.get("variant", BASELINE),
        "configuration": first["configuration"],
        "imu_count": int(first["imu_count"]),
        "kind": first["kind"],
        "outage_s": float(first["outage_s"]),
    }
    entry.update(summarize_runs(g))
    entry.update(
        {
            "runs": len(g),
            "bridged_fraction": float(g["bridged"].mean()),
            "bridged_vert_fraction": float(g["bridged_vert"].mean()),
            "coast_err_pos_max_mean_m": float(g["coast_err_pos_max_m"].mean()),
            "coast_vpl_max_mean_m": float(g["coast_vpl_max_m"].mean()),
            "coast_val_min_m": float(g["coast_val_min_m"].min()),
            "coast_mi_epochs": int(g["coast_mi_epochs"].sum()),
            "coast_hmi_epochs": int(g["coast_hmi_epochs"].sum()),
        }
    )
    return entry


def summarize_campaign(
    sc: Scenario, df: pd.DataFrame, cells: Sequence[Cell], notes: Sequence[str] = ()
) -> dict[str, Any]:
    """``summary.json`` (docs/contracts.md): per cell, improvement factors, bridged outages,
    claims, and the ``notes`` on what the cells changed beyond their IMUs and outages."""
    ids = _cell_ids(df)
    cell_entries = {c.cell_id: _cell_summary(df[ids == c.cell_id]) for c in cells}
    need, samples = sc.campaign.bridged_min_fraction, sc.campaign.bootstrap_samples
    criterion = sc.campaign.bridged_criterion
    base = baseline_rows(df)
    claims, details = claims_mod.build_claims(base, need, samples, criterion)
    names = variants(sc)
    explanations = (
        claims_mod.explain_claims(
            {v: df[df["variant"] == v] for v in names}, need, samples, criterion, BASELINE
        )
        if len(names) > 1
        else []
    )
    by_count: dict[str, float] = {}
    for conf in sc.campaign.configurations:  # keyed by IMU count: the first configuration of it
        if conf.name in details["max_bridged"][criterion]:
            value = details["max_bridged"][criterion][conf.name]["value"]
            by_count.setdefault(str(conf.imu_count), value)
    factor = details["improvement_factor"]
    ratios = details["improvement_factor_mean_of_ratios"]
    agree = sum(bool(c["agrees"]) for c in claims)
    return {
        "scenario": sc.scenario.name,
        "verdict": f"{agree} of {len(claims)} claims of the paper reproduced",
        "scenario_hash": scenario_hash(sc),
        "runs": sc.campaign.runs,
        "seed": sc.scenario.seed,
        "cells": cell_entries,
        "improvement_factor": {k: v["value"] for k, v in factor.get("by_duration", {}).items()},
        "improvement_factor_ci95": {k: v["ci95"] for k, v in factor.get("by_duration", {}).items()},
        "improvement_factor_mean_of_ratios": {
            k: v["value"] for k, v in ratios.get("by_duration", {}).items()
        },
        "improvement_factor_mean_of_ratios_ci95": {
            k: v["ci95"] for k, v in ratios.get("by_duration", {}).items()
        },
        "improvement_factor_mean": {
            "ratio_of_means": factor.get("mean"),
            "mean_of_ratios": ratios.get("mean"),
        },
        "max_bridged_outage_s": by_count,
        "bridged_criterion": criterion,
        "max_bridged": details["max_bridged"],
        "free_inertial": details["free_inertial"],
        "free_inertial_mean_of_ratios": details["free_inertial_mean_of_ratios"],
        "integrity_during_outages": details["integrity"],
        "integrity_by_method": details["integrity_by_method"],
        "claims": claims,
        "variants": {v: _variant_text(v) for v in names},
        "explanations": explanations,
        "notes": list(notes),
    }


def _variant_text(name: str) -> str:
    return "the campaign's scenario" if name == BASELINE else COUNTERFACTUALS[name].description


# --- the campaign ---------------------------------------------------------------------------------------


def run_campaign(
    sc: Scenario,
    out_dir: Path,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = False,
    chunk_fn: ChunkFn = compute_chunk,
    report: bool = True,
) -> dict[str, Any]:
    """Run (or resume) the campaign of ``sc`` into ``out_dir`` and return its summary.

    Parameters
    ----------
    sc : the campaign's scenario (``[campaign]`` declares the sweep; overrides already applied,
        :func:`cosim.study.cells.campaign_base`).
    out_dir : the campaign directory (module docstring).
    executor : "local" (a process pool) or "dask"; scheduler : a Dask scheduler address (dask
        only; None: a LocalCluster of ``workers`` processes); workers : processes (None: all
        cores).
    resume : keep the finished chunks of this campaign; force : take over a directory that
        holds another scenario's campaign or other files (the campaign's own files are replaced).
    progress : a tqdm bar on stderr (runs done, rate, ETA).
    chunk_fn : what a worker does with a chunk (default :func:`cosim.study.chunk.compute_chunk`).
    report : draw ``report/`` at the end.

    Returns
    -------
    The ``summary.json`` object (plus ``wall_s`` and ``report``, the HTML path).

    Raises
    ------
    InputError : a bad campaign section, or a directory that holds another campaign (no force).
    CosimError : some chunks failed (the message names each cell, run and error; the finished
        chunks are kept, so ``resume`` finishes the campaign once the cause is fixed).
    """
    from cosim.sim import prepare_truth

    options = {
        "executor": executor,
        "scheduler": scheduler,
        "workers": workers,
        "chunk_fn": chunk_fn,
    }
    t0 = time.perf_counter()
    check_executor(executor, scheduler)
    if sc.campaign.study == "threats":  # GBAS threats against the INS monitor
        from cosim.study.threats import run_threat_campaign

        where = {"executor": executor, "scheduler": scheduler, "workers": workers}
        with directory_lock(Path(out_dir), "cosim campaign"):
            return run_threat_campaign(sc, out_dir, where, resume, force, progress, report)
    d = CampaignDir(Path(out_dir))
    cells, digest = plan_cells(sc), scenario_hash(sc)
    plan_tasks(sc)  # a bad cell is refused before the flight
    truth = prepare_truth(sc)  # one flight for every cell
    plan_tasks(sc, truth)  # and an outage by height or distance checked on it, before any change
    with directory_lock(d.root, "cosim campaign"):
        ids = [c.cell_id for c in cells]
        chunks = claim_directory(d, sc, digest, resume, force, ids, plan_workers(options))
        tasks = plan_tasks(sc, truth, chunks)
        try:
            summary = _campaign_in(d, sc, truth, cells, tasks, options, progress, report, t0)
        except BaseException as exc:  # never left "running": it is not
            set_status(d, "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed")
            raise
    return summary


def _campaign_in(
    d: CampaignDir,
    sc: Scenario,
    truth: Any,
    cells: Sequence[Cell],
    tasks: Sequence[ChunkTask],
    options: dict[str, Any],
    progress: bool,
    report: bool,
    t0: float,
) -> dict[str, Any]:
    """The campaign in its claimed directory: the chunks still to do, then the merged tables,
    the summary, the report and the manifest's "complete"."""
    compute_chunks(d, sc, truth, tasks, options, progress)
    tables = merge_parts(d, tasks, cells)
    for name, df in tables.items():
        write_parquet_atomic(d.root / f"{name}.parquet", df)
    summary = summarize_campaign(sc, tables["campaign"], cells, plan_notes(sc, list(tasks)))
    return finish(d, summary, t0, report)


def compute_chunks(
    d: CampaignDir,
    sc: Scenario,
    truth: Any,
    tasks: Sequence[ChunkTask],
    options: dict[str, Any],
    progress: bool,
) -> None:
    """A study's start in its directory: a killed run's temporaries out, ``scenario.toml`` and
    ``truth.parquet`` in, the chunks to do computed (CosimError names each that failed)."""
    from cosim.flight.truth import truth_to_table

    clean_temporaries(d)
    write_text_atomic(d.root / "scenario.toml", scenario_to_toml(sc))
    if not (d.root / "truth.parquet").is_file():
        write_parquet_atomic(d.root / "truth.parquet", truth_to_table(truth))
    failures = _run_chunks(d, tasks, truth, options, progress)
    if failures:
        lines = "\n".join(f"  {f.describe()}" for f in failures)
        raise CosimError(
            f"{len(failures)} of {len(tasks)} chunks failed; the other chunks are kept in "
            f"{d.root / 'parts'} (fix the cause, then run again with --resume):\n{lines}"
        )


def finish(d: CampaignDir, summary: dict[str, Any], t0: float, report: bool) -> dict[str, Any]:
    """A study's end: ``summary.json`` (wall time since ``t0``), the report, "complete"."""
    summary["wall_s"] = time.perf_counter() - t0
    write_json_atomic(d.root / "summary.json", summary)
    if report:
        from cosim.study.report import build_campaign_report

        summary["report"] = str(build_campaign_report(d.root))
    set_status(d, "complete")
    return summary


def format_summary(summary: dict[str, Any], out_dir: Path) -> str:
    """The human summary of a campaign: one line per cell, the factors, the claims."""
    if summary.get("study") == "threats":
        from cosim.study.threats import format_threat_summary

        return format_threat_summary(summary, out_dir)
    lines = [
        f"campaign {summary['scenario']}: {summary['runs']} runs per cell, "
        f"{len(summary['cells'])} cells, {summary.get('wall_s', 0.0):.1f} s → {out_dir}"
    ]
    # one criterion for the column and the line below it: the campaign's (the paper's VPL ≤ VAL)
    vertical = summary.get("bridged_criterion", "both") == "vertical"
    column, label = (
        ("bridged_vert_fraction", "bridged V") if vertical else ("bridged_fraction", "bridged V+L")
    )
    lines.append(f"  {'cell':<40} {'err_h_rms':>9} {'err_v_rms':>9} {'VPL max':>8} {label:>12}")
    for cid, c in summary["cells"].items():
        lines.append(
            f"  {cid:<40} {c['err_h_rms_m']:9.2f} {c['err_v_rms_m']:9.2f} "
            f"{c['vpl_max_m']:8.2f} {c[column]:12.0%}"
        )
    for key, name in (
        ("improvement_factor", "ratio of mean errors"),
        ("improvement_factor_mean_of_ratios", "mean of per-run ratios"),
    ):
        if summary.get(key):
            f = ", ".join(f"{k} s: {v:.2f}" for k, v in summary[key].items())
            lines.append(f"  improvement factor K=1/K=3 ({name}): {f}")
    b = ", ".join(f"K={k}: {v:g} s" for k, v in summary["max_bridged_outage_s"].items())
    what = "VPL ≤ VAL" if vertical else "VPL ≤ VAL and LPL ≤ LAL"
    lines.append(f"  longest bridged outage ({what} throughout): {b}")
    for c in summary["claims"]:
        ci = "–".join(f"{x:.3g}" for x in c["ci95"])
        lines.append(
            f"  [{'agrees' if c['agrees'] else 'differs'}] {c['claim']}: paper "
            f"{c['paper']}, cosim {c['measured']:.3g} (95 % CI {ci})"
        )
    for row in summary.get("explanations", []):
        vals = ", ".join(
            f"{v} {x['measured']:.3g}"
            for v, x in row["values"].items()
            if x["measured"] is not None
        )
        lines.append(f"  why ({row['id']}): paper {row['paper']}; {vals}")
    lines.extend(f"  note: {n}" for n in summary.get("notes", []))
    lines.append(f"  verdict: {summary['verdict']}")
    return "\n".join(lines)


def read_campaign(directory: Path) -> dict[str, Any]:
    """The merged tables and the summary of a finished campaign directory."""
    d = Path(directory)
    out: dict[str, Any] = {
        n: read_table(d / f"{n}.parquet") for n in ("campaign", "curves", "stanford")
    }
    out["summary"] = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    return out
