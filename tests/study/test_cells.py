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
    too_long = sc.with_updates({"campaign": {"free_inertial_s": 30.0}})  # 20 + 30 s > 40 s
    with pytest.raises(InputError, match="campaign cell single.free-inertial-30s"):
        cells.plan_tasks(too_long)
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
