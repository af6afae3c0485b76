"""`cosim bench`'s measurements are well formed (what they measure is never asserted)."""

import os

import pytest

from cosim.bench import stage_costs, whole_run
from cosim.errors import CosimError
from cosim.scenario import default_scenario
from cosim.sim import prepare_truth


def test_stage_costs_account_for_the_loop():
    sc = default_scenario().with_updates({"scenario": {"duration_s": 3.0}, "gbas": {"outages": []}})
    costs = stage_costs(sc, prepare_truth(sc), runs=4, duration_s=2.0)
    stages = {k: v for k, v in costs.items() if k != "total"}
    # every stage was seen (no fix monitor in the default scenario), none costs more than the
    # loop, and the stages and the rest add up to it
    assert all(v > 0.0 for k, v in stages.items() if k != "fix_monitor"), costs
    assert max(stages.values()) < costs["total"]
    assert sum(stages.values()) == pytest.approx(costs["total"])


def test_a_failed_whole_run_names_its_error(tmp_path):
    with pytest.raises(CosimError, match="no such scenario file"):
        whole_run([str(tmp_path / "missing.toml")], dict(os.environ), tmp_path)
