"""A campaign's directory: who owns it, its chunk parts, what a resume may trust.

The layout is the one :mod:`cosim.study.campaign` documents; the manifest names the scenario
(by hash) whose campaign the directory holds, so another scenario's campaign is never mixed in,
and records the SHA-256 of every part written, as the chunk's commit mark: a resume trusts a
part only if it has those bytes, reads, and holds its cell and runs (docs/contracts.md).
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cosim import __version__
from cosim.errors import InputError
from cosim.io import LOCK_FILE, make_dirs, sha256_file, write_json_atomic, write_parquet_atomic
from cosim.scenario import Scenario
from cosim.study.cells import ChunkTask, plan_cells, plan_chunks
from cosim.study.chunk import ChunkResult

MANIFEST = "manifest.json"
KIND = "cosim-campaign"
PART_KINDS = ("curves", "stanford", "runs")  # written in this order: "runs" commits the chunk
OUTPUTS = (
    "campaign.parquet",
    "curves.parquet",
    "stanford.parquet",
    "summary.json",
    "truth.parquet",
    "scenario.toml",
    MANIFEST,
)


@dataclass(frozen=True)
class CampaignDir:
    """The files of one campaign directory."""

    root: Path

    def part(self, task: ChunkTask, kind: str) -> Path:
        return self.root / "parts" / task.cell.cell_id / f"{task.part_name}.{kind}.parquet"

    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST


def read_manifest(d: CampaignDir) -> dict[str, Any] | None:
    if not d.manifest.is_file():
        return None
    try:
        m = json.loads(d.manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return m if isinstance(m, dict) else {}


def claim_directory(
    d: CampaignDir,
    sc: Scenario,
    digest: str,
    resume: bool,
    force: bool,
    cell_ids: Sequence[str] | None = None,
    workers: int | None = None,
) -> list[NDArray[np.int64]]:
    """Make ``d`` this campaign's directory (its lock held, :func:`cosim.io.directory_lock`), or
    refuse (:class:`InputError`) when it holds another scenario's campaign or other files, or
    this campaign with more runs per cell than asked (shrinking it would delete them), unless
    ``force``. Without ``resume`` the previous parts are removed (a fresh start); with it they are
    kept and the merged tables and the summary are removed until rebuilt from a checked set.

    Returns the chunks of every cell (:func:`cosim.study.cells.plan_chunks` for the cells
    ``cell_ids``, default the outage campaign's, on ``workers``; a resume keeps the chunks the
    manifest recorded), recorded in the manifest."""
    if cell_ids is None:
        cell_ids = [c.cell_id for c in plan_cells(sc)]
    m = read_manifest(d)
    others = d.root.is_dir() and any(p.name != LOCK_FILE for p in d.root.iterdir())
    mine = m is not None and m.get("kind") == KIND and m.get("scenario_hash") == digest
    if others and not mine and not force:
        what = (
            f"the campaign of another scenario ({m.get('scenario', '?')}, hash "
            f"{str(m.get('scenario_hash', '?'))[:12]}…, this one {digest[:12]}…)"
            if m
            else "files that are not a cosim campaign"
        )
        raise InputError(
            f"{d.root}: the directory holds {what}; choose another --out or pass --force"
        )
    had = int(m.get("runs", 0)) if mine and m else 0
    if had > sc.campaign.runs and not force:
        raise InputError(
            f"{d.root}: holds this campaign with {had} runs per cell; --runs {sc.campaign.runs} "
            f"would delete runs {sc.campaign.runs}–{had - 1}: pass --force to shrink it, or "
            f"--runs {had} --resume"
        )
    keep = mine and resume and not force
    if keep:
        for name in OUTPUTS[:4]:  # the merged tables and the summary: rebuilt at the end
            (d.root / name).unlink(missing_ok=True)
        if (d.root / "report").is_dir():
            shutil.rmtree(d.root / "report")
    else:
        _remove_outputs(d)
    starts = (m or {}).get("chunk_starts")
    kept = ([int(x) for x in starts if isinstance(x, int)], had) if keep and starts else None
    chunks = plan_chunks(sc.campaign.runs, sc.campaign.chunk_runs, len(cell_ids), workers, kept)
    make_dirs(d.root)
    write_json_atomic(
        d.manifest,
        {
            "kind": KIND,
            "scenario": sc.scenario.name,
            "scenario_hash": digest,
            "cosim_version": __version__,
            "started_utc": datetime.now(UTC).isoformat(),
            "runs": max(had, sc.campaign.runs) if keep else sc.campaign.runs,
            "chunk_starts": [int(c[0]) for c in chunks],
            "cells": list(cell_ids),
            "status": "running",
            "parts": (m or {}).get("parts", {}) if keep else {},
        },
    )
    return chunks


def set_status(d: CampaignDir, status: str) -> None:
    write_json_atomic(d.manifest, {**(read_manifest(d) or {}), "status": status})


def _remove_outputs(d: CampaignDir) -> None:
    """Remove what a campaign writes (and nothing else) from ``d``."""
    for name in OUTPUTS:
        (d.root / name).unlink(missing_ok=True)
    for sub in ("parts", "report"):
        if (d.root / sub).is_dir():
            shutil.rmtree(d.root / sub)


def read_part(d: CampaignDir, task: ChunkTask, kind: str, sums: dict[str, str]) -> pd.DataFrame:
    """One part of a chunk, checked: the bytes the manifest recorded (SHA-256), readable, and
    holding the chunk's cell (every key column) and, for the run table, exactly its runs.

    Raises
    ------
    ValueError : the part is missing, changed, unreadable or of another cell or runs.
    """
    path = d.part(task, kind)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror}") from None
    if hashlib.sha256(data).hexdigest() != sums.get(str(path.relative_to(d.root))):
        raise ValueError(f"{path}: not the part this campaign wrote (checksum)")
    try:
        df = pd.read_parquet(io.BytesIO(data))
    except Exception as exc:  # noqa: BLE001 — pyarrow raises many kinds for a damaged file
        raise ValueError(f"{path}: unreadable ({type(exc).__name__})") from None
    for key, value in task.cell.keys().items():
        if key not in df.columns or not (df[key] == value).all():
            raise ValueError(f"{path}: holds rows of another cell ({key})")
    if kind == "runs" and not np.array_equal(df["run"].to_numpy(), task.runs):
        raise ValueError(f"{path}: holds other runs than {task.part_name}")
    return df


def part_complete(d: CampaignDir, task: ChunkTask, sums: dict[str, str]) -> bool:
    """A chunk is finished when each of its parts passes :func:`_read_part`."""
    try:
        for kind in PART_KINDS:
            read_part(d, task, kind, sums)
    except ValueError:  # missing, damaged or foreign: compute it again
        return False
    return True


def clean_temporaries(d: CampaignDir) -> None:
    """Remove the half-written temporaries of a killed campaign (never read as parts)."""
    for tmp in [*d.root.glob(".*.tmp-*"), *d.root.glob("parts/*/.*.tmp-*")]:
        tmp.unlink(missing_ok=True)


def write_chunk(d: CampaignDir, result: ChunkResult) -> None:
    """Stream a finished chunk to its parts (atomic files), then record their SHA-256 in the
    manifest: a part the manifest does not vouch for is computed again on resume."""
    tables = {"curves": result.curves, "stanford": result.stanford, "runs": result.runs}
    sums = {}
    for kind in PART_KINDS:
        path = d.part(result.task, kind)
        write_parquet_atomic(path, tables[kind])
        sums[str(path.relative_to(d.root))] = sha256_file(path)
    m = read_manifest(d) or {}
    write_json_atomic(d.manifest, {**m, "parts": {**m.get("parts", {}), **sums}})
