"""Campaign plan (cosim.study.cells): cells vary only the IMU configuration and the outage,
outage starts, chunks cover the runs once and the scenario hash ignores the split."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.scenario import load_scenario
from cosim.study import cells


def test_cells_vary_only_imu_and_outages(env):
    sc = load_scenario(env.scenario).with_updates(
        {"campaign": {"outage_durations_s": [10.0, 1.0], "free_inertial_s": 15.0}}
    )
    plan = cells.plan_cells(sc)
    assert [c.cell_id for c in plan] == [
        "single.sweep-1s",
        "single.sweep-10s",
        "single.free-inertial-15s",
        "orthogonal-3.sweep-1s",
        "orthogonal-3.sweep-10s",
        "orthogonal-3.free-inertial-15s",
    ]
    for cell in plan:
        v = cells.cell_scenario(sc, cell)
        assert v.imu.count == cell.imu_count
        assert [(o.start_s, o.duration_s) for o in v.gbas.outages] == [(20.0, cell.outage_s)]
        # common random numbers and one flight: everything but [imu] and [gbas] outages is equal
        for section in (
            "scenario",
            "approach",
            "aircraft",
            "environment",
            "navigator",
            "integrity",
        ):
            assert getattr(v, section) == getattr(sc, section)
        assert v.gbas.model_dump(exclude={"outages"}) == sc.gbas.model_dump(exclude={"outages"})


def test_outage_start_from_the_campaign_and_bad_starts(env):
    sc = load_scenario(env.scenario)
    assert cells.outage_starts(sc) == [{"start_s": 20.0}]
    by_height = sc.with_updates({"campaign": {"outage_at_height_m": 300.0}})
    assert cells.outage_starts(by_height) == [{"at_height_m": 300.0}]
    listed = sc.with_updates({"campaign": {"outage_starts_s": [10.0, 25.0]}})
    assert [
        o.start_s for o in cells.cell_scenario(listed, cells.plan_cells(listed)[0]).gbas.outages
    ] == [10.0, 25.0]
    with pytest.raises(InputError, match="at most one of"):
        sc.with_updates({"campaign": {"outage_start_s": 5.0, "outage_at_height_m": 300.0}})
    # a free-inertial outage that would run past the flight ends with it (20 + 30 s > 40 s) …
    late = sc.with_updates({"campaign": {"free_inertial_s": 30.0}})
    tasks = cells.plan_tasks(late)
    fi = [t.scenario.gbas.outages for t in tasks if t.cell.kind is cells.CellKind.FREE_INERTIAL]
    assert {(o.start_s, o.duration_s) for (o,) in fi} == {(10.0, 30.0)}
    assert cells.plan_notes(late, tasks) == [
        "free-inertial cells: the 30 s outage starts at 10 s, to end with the 40 s flight "
        "(from the campaign's outage start it would run past the end)"
    ]
    # … but a sweep outage past the end, or a free-inertial one longer than the flight, is refused
    with pytest.raises(InputError, match="single.sweep-25s: the 25 s outage from 20 s ends after"):
        cells.plan_tasks(sc.with_updates({"campaign": {"outage_durations_s": [25.0]}}))
    with pytest.raises(InputError, match=r"free_inertial_s ≤ 20 s \(or 0"):
        cells.plan_tasks(sc.with_updates({"campaign": {"free_inertial_s": 45.0}}))
    with pytest.raises(InputError, match="no outage start"):
        cells.outage_starts(sc.with_updates({"gbas": {"outages": []}}))


def test_chunks_cover_the_runs_once_and_hash_ignores_the_split(env):
    for n, per in ((8, 7), (8, 1), (8, 100), (101, 25)):
        parts = cells.chunk_runs(n, per)
        assert np.array_equal(np.concatenate(parts), np.arange(n))
        assert max(len(p) for p in parts) == min(per, n)
    sc = load_scenario(env.scenario)
    h = cells.scenario_hash(sc)
    assert cells.scenario_hash(cells.campaign_base(sc, runs=50, chunk_runs=3)) == h
    assert cells.scenario_hash(sc.with_updates({"scenario": {"seed": 12}})) != h
    assert cells.campaign_base(sc.with_updates({"campaign": {"seed": 99}})).scenario.seed == 99


def test_a_small_campaign_is_split_for_every_worker_and_a_resume_keeps_its_chunks():
    def covers(chunks, lo, hi):
        return np.array_equal(np.concatenate(chunks), np.arange(lo, hi))

    # one cell of 10 runs in chunks of 250 would leave one of two workers idle: 4 chunks
    small = cells.plan_chunks(10, 250, cells=1, workers=2)
    assert len(small) == cells.CHUNKS_PER_WORKER * 2 and covers(small, 0, 10)
    # enough chunks already (2 cells × 2 chunks for 2 workers), or no worker count: as configured
    assert [len(c) for c in cells.plan_chunks(8, 7, cells=2, workers=2)] == [7, 1]
    assert [len(c) for c in cells.plan_chunks(10, 250, cells=1, workers=None)] == [10]
    assert [len(c) for c in cells.plan_chunks(1000, 250, cells=1, workers=2)] == [250] * 4
    # a resume keeps the chunks its manifest recorded and plans only the runs after them
    grown = cells.plan_chunks(500, 250, cells=1, workers=2, kept=([0, 3, 6, 9], 10))
    assert all(np.array_equal(a, b) for a, b in zip(grown[:4], small, strict=True))
    assert covers(grown, 0, 500) and len(grown) == 4 + 4
    # … and ignores a record no plan could have written (not from 0, not ascending, past the runs)
    for starts in ([1, 3], [0, 3, 3], [0, 12]):
        fresh = cells.plan_chunks(500, 250, cells=1, workers=2, kept=(starts, 10))
        assert [len(c) for c in fresh] == [125] * 4, starts
