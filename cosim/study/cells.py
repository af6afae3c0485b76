"""The plan of a campaign: its cells, their scenario variants and their chunks of runs.

A cell is one IMU configuration with one GBAS outage schedule: the sweep cells are the
configurations × the outage durations of ``[campaign]`` (paper Fig. 4–7), and each configuration
also gets one free-inertial cell with one long outage (paper Fig. 3). Every cell's scenario is the
campaign's scenario with only ``[imu]`` and ``[gbas] outages`` changed, so the flight is the same
in every cell (flown once, ``cosim.flight.cached_truth``) and run ``i`` draws the same random streams in
every cell (common random numbers: the cell-to-cell differences are not sampling noise).

Each counterfactual of ``[campaign] counterfactuals`` (:mod:`cosim.conventions`) repeats every
cell with its change applied: the cell's ``variant`` names it (``"baseline"``: the scenario as
written). A counterfactual may not change the flight (it would need its own truth) and must
change something.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosim.conventions import BASELINE, COUNTERFACTUALS
from cosim.errors import InputError
from cosim.scenario import Outage, Scenario, scenario_to_toml
from cosim.sensors.threats import start_time_s

# the key columns of a cell
CELL_KEYS = ("variant", "configuration", "imu_count", "kind", "outage_s")


class CellKind(StrEnum):
    """What a cell is for."""

    SWEEP = "sweep"  # one outage duration of the sweep (Fig. 4–7)
    FREE_INERTIAL = "free-inertial"  # one long outage: the INS alone (Fig. 3)
    THREAT = "threat"  # one GBAS threat against the INS monitor (cosim.study.threats)


@dataclass(frozen=True)
class Cell:
    """One cell of the campaign: a configuration, an outage duration [s] and the cell's kind."""

    configuration: str
    imu_count: int
    mounting: str
    kind: CellKind
    outage_s: float
    mounting_euler_deg: tuple[tuple[float, float, float], ...] | None = None
    variant: str = BASELINE

    @property
    def cell_id(self) -> str:
        """A stable, file-name-safe name: ``<configuration>.<kind>-<duration>s``, prefixed by
        ``<variant>.`` for a counterfactual."""
        base = f"{self.configuration}.{self.kind.value}-{self.outage_s:g}s"
        return base if self.variant == BASELINE else f"{self.variant}.{base}"

    def keys(self) -> dict[str, Any]:
        """The cell's key columns (:data:`CELL_KEYS`) as a row."""
        return {
            "variant": self.variant,
            "configuration": self.configuration,
            "imu_count": self.imu_count,
            "kind": self.kind.value,
            "outage_s": float(self.outage_s),
        }


@dataclass(frozen=True)
class ChunkTask:
    """One unit of work: runs ``runs`` (consecutive, int64) of one cell's scenario."""

    cell: Cell
    scenario: Scenario
    runs: NDArray[np.int64]

    @property
    def part_name(self) -> str:
        """The file stem of this chunk's parts: ``runs-<first>-<last>``."""
        return f"runs-{int(self.runs[0]):07d}-{int(self.runs[-1]):07d}"


def campaign_base(sc: Scenario, runs: int | None = None, chunk_runs: int | None = None) -> Scenario:
    """The scenario with the command line's overrides and the campaign seed applied."""
    updates: dict[str, Any] = {}
    cmp: dict[str, Any] = {}
    if runs is not None:
        cmp["runs"] = runs
    if chunk_runs is not None:
        cmp["chunk_runs"] = chunk_runs
    if cmp:
        updates["campaign"] = cmp
    if sc.campaign.seed is not None:
        updates["scenario"] = {"seed": sc.campaign.seed}
    return sc.with_updates(updates) if updates else sc


def scenario_hash(sc: Scenario) -> str:
    """SHA-256 of what decides every run's result: the resolved scenario without the number of
    runs and the chunk size (so a campaign can be resumed in other chunks, or extended)."""
    neutral = sc.with_updates({"campaign": {"runs": 1, "chunk_runs": 1}})
    return hashlib.sha256(scenario_to_toml(neutral).encode("utf-8")).hexdigest()


def outage_starts(sc: Scenario) -> list[dict[str, float]]:
    """Where each outage of a cell starts, as ``[[gbas.outages]]`` start keys.

    The campaign's own start if it gives one, else the scenario's first outage's start.
    """
    c = sc.campaign
    if c.outage_starts_s is not None:
        return [{"start_s": s} for s in c.outage_starts_s]
    for key, value in (
        ("start_s", c.outage_start_s),
        ("at_height_m", c.outage_at_height_m),
        ("at_distance_m", c.outage_at_distance_m),
    ):
        if value is not None:
            return [{key: value}]
    if sc.gbas.outages:
        first = sc.gbas.outages[0].model_dump()
        return [{k: v for k, v in first.items() if k != "duration_s" and v is not None}]
    raise InputError(
        f"{sc.scenario.name}: campaign: no outage start; give one of campaign.outage_start_s, "
        "outage_at_height_m, outage_at_distance_m, outage_starts_s, or a [[gbas.outages]]"
    )


def variants(sc: Scenario) -> list[str]:
    """The campaign's variants: the baseline, then its counterfactuals as listed."""
    return [BASELINE, *sc.campaign.counterfactuals]


def variant_scenario(sc: Scenario, variant: str) -> Scenario:
    """The campaign's scenario under one counterfactual (the baseline: itself).

    Raises
    ------
    InputError : the counterfactual changes nothing here, or changes the flight.
    """
    if variant == BASELINE:
        return sc
    cf = COUNTERFACTUALS[variant]
    # a counterfactual may flip one of the paper's conventions: the flag that guards them is
    # off in the variant (the paper-conventions counterfactual sets it again)
    updates = {
        **cf.updates,
        "integrity": {"paper_conventions": False, **cf.updates.get("integrity", {})},
    }
    try:
        out = sc.with_updates(updates)
    except InputError as exc:
        raise InputError(f"campaign.counterfactuals: {variant!r}: {exc}") from None
    if out.model_dump(exclude={"integrity": {"paper_conventions"}}) == sc.model_dump(
        exclude={"integrity": {"paper_conventions"}}
    ):
        raise InputError(
            f"{sc.scenario.name}: campaign.counterfactuals: {variant!r} ({cf.description}) "
            f"changes nothing in this scenario; remove it or choose another"
        )
    if _flight(out) != _flight(sc):
        raise InputError(
            f"{sc.scenario.name}: campaign.counterfactuals: {variant!r} changes the flight; "
            "a counterfactual may change the sensors, the navigator and the monitor only"
        )
    return out


def _flight(sc: Scenario) -> tuple[Any, ...]:
    """What the flight depends on (where the GNSS antenna sits is the navigator's and the GBAS
    receiver's, not JSBSim's)."""
    return (
        sc.approach,
        sc.environment,
        sc.aircraft.model_dump(exclude={"antenna_at_cg", "installation"}),
        sc.aircraft.resolved.model_dump(exclude={"gnss_antenna", "imu_sets", "description"}),
        sc.scenario.duration_s,
        sc.imu.rate_hz,
    )


def plan_cells(sc: Scenario) -> list[Cell]:
    """The cells of the campaign, in their deterministic order: variant by variant (the
    baseline first), configurations as listed, the sweep durations ascending, then the
    free-inertial cell."""
    cells = []
    for variant in variants(sc):
        for conf in sc.campaign.configurations:
            euler = tuple(conf.mounting_euler_deg) if conf.mounting_euler_deg is not None else None
            common = (conf.name, conf.imu_count, conf.mounting)
            for d in sorted(sc.campaign.outage_durations_s):
                cells.append(Cell(*common, CellKind.SWEEP, float(d), euler, variant))
            if sc.campaign.free_inertial_s > 0:
                cells.append(
                    Cell(
                        *common,
                        CellKind.FREE_INERTIAL,
                        sc.campaign.free_inertial_s,
                        euler,
                        variant,
                    )
                )
    return cells


def cell_scenario(sc: Scenario, cell: Cell, truth: Any = None) -> Scenario:
    """The scenario of one cell: its variant's changes, then ``[imu] count, mounting`` and
    ``[gbas] outages`` replaced, and only the ``[[imu.faults]]`` on IMUs the cell has.

    The sweep cells' outages must end within the flight; a free-inertial outage that would not
    starts earlier, so that it ends with the flight (:func:`fitted_starts`). With ``truth`` (the
    flight, ``cosim.sim.prepare_truth``) starts by height or distance are checked too.
    """
    sc = variant_scenario(sc, cell.variant)
    starts = fitted_starts(sc, cell, truth)
    outages = [{**start, "duration_s": cell.outage_s} for start in starts]
    return with_cell_updates(sc, cell, {"gbas": {"outages": outages}})


def with_cell_updates(sc: Scenario, cell: Any, updates: dict[str, Any]) -> Scenario:
    """``sc`` flown in ``cell``'s IMU configuration (its ``imu_count``, ``mounting`` and
    ``mounting_euler_deg``; only the ``[[imu.faults]]`` on IMUs it has) with ``updates``; a bad
    result is refused naming the cell (``cell.cell_id``)."""
    euler = [list(r) for r in cell.mounting_euler_deg] if cell.mounting_euler_deg else None
    imu = {
        "count": cell.imu_count,
        "mounting": cell.mounting,
        "mounting_euler_deg": euler,
        "faults": [f.model_dump() for f in sc.imu.faults if f.imu < cell.imu_count],
    }
    try:
        return sc.with_updates({"imu": imu, **updates})
    except InputError as exc:
        raise InputError(f"campaign cell {cell.cell_id}: {exc}") from None


def _start_s(start: dict[str, float], truth: Any) -> float | None:
    """When an outage given by ``start`` begins [s]; None for a height or distance without the
    flight to find it on."""
    if "start_s" in start:
        return start["start_s"]
    if truth is None:
        return None
    spec = Outage(**start, duration_s=1.0)
    where = f"campaign (outage start {', '.join(f'{k} = {v:g}' for k, v in start.items())})"
    return start_time_s(spec, where, truth.t_s, truth.dist_to_ltp_m, truth.h_above_ltp_m)


def fitted_starts(sc: Scenario, cell: Cell, truth: Any = None) -> list[dict[str, float]]:
    """The outage starts of ``cell``, each checked to end within ``scenario.duration_s``.

    A sweep cell that runs past the end is refused; the one outage of a free-inertial cell
    (paper Fig. 3: the INS alone, wherever it is) is moved to end with the flight.

    Raises
    ------
    InputError : a sweep outage past the end, or a free-inertial outage that cannot fit.
    """
    starts, end_s = outage_starts(sc), sc.scenario.duration_s
    times = [_start_s(s, truth) for s in starts]
    t0 = next((t for t in times if t is not None and t + cell.outage_s > end_s), None)
    if t0 is None:
        return starts
    what = (
        f"campaign cell {cell.cell_id}: the {cell.outage_s:g} s outage from {t0:g} s ends after "
        f"scenario.duration_s = {end_s:g} s"
    )
    if cell.kind is CellKind.SWEEP:
        raise InputError(
            f"{what}; give campaign.outage_durations_s ≤ {end_s - t0:g} s or an earlier start"
        )
    if len(starts) > 1 or cell.outage_s > end_s:
        raise InputError(
            f"{what}; give campaign.free_inertial_s ≤ {end_s - t0:g} s (or 0: no such cell)"
        )
    return [{"start_s": end_s - cell.outage_s}]


def plan_notes(sc: Scenario, tasks: list[ChunkTask]) -> list[str]:
    """What the cells change beyond their IMUs and outages, one line each (for the summary and
    the report): IMU faults left out of a configuration without that IMU, a free-inertial
    outage moved to fit the flight."""
    notes: dict[tuple[str, str], str] = {}
    planned = outage_starts(sc)[0].get("start_s")
    for task in tasks:
        cell, csc = task.cell, task.scenario
        dropped = sorted({f.imu for f in sc.imu.faults} - {f.imu for f in csc.imu.faults})
        if dropped:
            notes[("faults", cell.configuration)] = (
                f"configuration {cell.configuration} flies without the [[imu.faults]] on IMU "
                f"{', '.join(map(str, dropped))}: it has IMU(s) 0..{cell.imu_count - 1} only"
            )
        flown = csc.gbas.outages[0].start_s
        if cell.kind is CellKind.FREE_INERTIAL and flown != planned:
            notes[("free-inertial", "")] = (
                f"free-inertial cells: the {cell.outage_s:g} s outage starts at {flown:g} s, "
                f"to end with the {sc.scenario.duration_s:g} s flight (from the campaign's "
                "outage start it would run past the end)"
            )
    return list(notes.values())


def chunk_runs(n_runs: int, per_chunk: int, first: int = 0) -> list[NDArray[np.int64]]:
    """Runs ``first … n_runs − 1`` in consecutive chunks of ``per_chunk`` (the last one shorter)."""
    runs = np.arange(first, n_runs, dtype=np.int64)
    return [runs[i : i + per_chunk] for i in range(0, len(runs), per_chunk)]


CHUNKS_PER_WORKER = 2  # as many chunks in flight per worker as the executors keep


def plan_chunks(
    n_runs: int,
    per_chunk: int,
    cells: int,
    workers: int | None,
    kept: tuple[Sequence[int], int] | None = None,
) -> list[NDArray[np.int64]]:
    """The chunks every cell's runs ``0 … n_runs − 1`` are split into.

    Chunks hold ``per_chunk`` runs (``[campaign] chunk_runs``), fewer when ``cells`` × the chunks
    would give any of the ``workers`` less than two (a small campaign uses every core; None: no
    such split, e.g. a Dask scheduler of unknown size). ``kept`` is ``(chunk starts, runs)`` of the
    campaign being resumed, as its manifest recorded them: its chunks are kept as they were, so no
    finished chunk is computed again, and only the runs after them are planned afresh. The plan
    changes no result: run ``i`` is bit-identical whatever its chunk.
    """
    starts, had = kept if kept is not None else ((), 0)
    had = min(had, n_runs)
    bounds = [*starts, had]
    if not starts or starts[0] != 0 or any(b <= a for a, b in pairwise(bounds)):
        bounds, had = [], 0  # nothing kept (or a plan this campaign could not have written)
    old = [np.arange(a, b, dtype=np.int64) for a, b in pairwise(bounds)]
    fresh, need = n_runs - had, CHUNKS_PER_WORKER * (workers or 0)
    if cells * -(-fresh // per_chunk) < need:  # split to CHUNKS_PER_WORKER × workers in all
        per_chunk = max(1, -(-fresh // -(-need // cells)))
    return old + chunk_runs(n_runs, per_chunk, first=had)


def plan_tasks(
    sc: Scenario, truth: Any = None, chunks: Sequence[NDArray[np.int64]] | None = None
) -> list[ChunkTask]:
    """Every chunk of every cell, cell by cell (cell scenarios validated here, up front; with
    ``truth``, the outages by height or distance checked on the flight); ``chunks`` (default:
    ``[campaign] chunk_runs`` each) from :func:`plan_chunks`."""
    if chunks is None:
        chunks = chunk_runs(sc.campaign.runs, sc.campaign.chunk_runs)
    for v in variants(sc):
        variant_scenario(sc, v)  # a counterfactual that changes nothing is refused before any run
    tasks: list[ChunkTask] = []
    for cell in plan_cells(sc):
        cell_sc = cell_scenario(sc, cell, truth)
        tasks.extend(ChunkTask(cell, cell_sc, runs) for runs in chunks)
    return tasks
