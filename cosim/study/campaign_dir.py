"""A campaign's directory: who owns it, its chunk parts, what a resume may trust.

The layout is the one :mod:`cosim.study.campaign` documents; the manifest names the scenario
(by hash) whose campaign the directory holds, so another scenario's campaign is never mixed in,
and a chunk's run table is written last, as its commit mark (docs/contracts.md).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cosim import __version__
from cosim.errors import InputError
from cosim.io import write_json_atomic, write_parquet_atomic
from cosim.scenario import Scenario
from cosim.study.cells import ChunkTask, plan_cells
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


def claim_directory(d: CampaignDir, sc: Scenario, digest: str, resume: bool, force: bool) -> None:
    """Make ``d`` this campaign's directory, or refuse (:class:`InputError`) when it holds
    another scenario's campaign or other files, unless ``force``. Without ``resume`` the
    previous parts of this campaign are removed (a fresh start)."""
    m = read_manifest(d)
    others = d.root.is_dir() and any(d.root.iterdir())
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
    if (others and not mine) or not resume:
        _remove_outputs(d)
    d.root.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        d.manifest,
        {
            "kind": KIND,
            "scenario": sc.scenario.name,
            "scenario_hash": digest,
            "cosim_version": __version__,
            "started_utc": datetime.now(UTC).isoformat(),
            "runs": sc.campaign.runs,
            "chunk_runs": sc.campaign.chunk_runs,
            "cells": [c.cell_id for c in plan_cells(sc)],
            "status": "running",
        },
    )


def _remove_outputs(d: CampaignDir) -> None:
    """Remove what a campaign writes (and nothing else) from ``d``."""
    for name in OUTPUTS:
        (d.root / name).unlink(missing_ok=True)
    for sub in ("parts", "report"):
        if (d.root / sub).is_dir():
            shutil.rmtree(d.root / sub)


def part_complete(d: CampaignDir, task: ChunkTask) -> bool:
    """A chunk is finished when all its parts exist and its run table holds exactly its runs."""
    if not all(d.part(task, k).is_file() for k in PART_KINDS):
        return False
    try:
        runs = pd.read_parquet(d.part(task, "runs"), columns=["run"])["run"].to_numpy()
    except (OSError, ValueError):  # unreadable: compute it again
        return False
    return bool(np.array_equal(runs, task.runs))


def clean_temporaries(d: CampaignDir) -> None:
    """Remove the half-written temporaries of a killed campaign (never read as parts)."""
    parts = d.root / "parts"
    if parts.is_dir():
        for tmp in parts.glob("*/.*.tmp-*"):
            tmp.unlink(missing_ok=True)


def write_chunk(d: CampaignDir, result: ChunkResult) -> None:
    """Stream a finished chunk to its parts (atomic files; the run table last)."""
    tables = {"curves": result.curves, "stanford": result.stanford, "runs": result.runs}
    for kind in PART_KINDS:
        write_parquet_atomic(d.part(result.task, kind), tables[kind])
