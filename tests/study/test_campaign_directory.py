"""A campaign's directory and what it honours: the closed loop, faults on IMUs a configuration
lacks, a free-inertial outage that must fit the flight; the directory locked, never shrunk
without --force, every part checked before it is merged."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from support.campaign import assert_same_campaign

from cosim import cli
from cosim.errors import InputError
from cosim.io import directory_lock
from cosim.runner import run_scenario
from cosim.scenario import load_scenario
from cosim.sim import prepare_truth
from cosim.study import campaign as cmp
from cosim.study import cells


@pytest.mark.slow
def test_a_closed_loop_campaign_flies_each_run_on_its_navigator(env):
    """One JSBSim per run, as ``cosim run`` does: the campaign's run i is ``cosim run``'s run i of
    the cell's scenario, and not the open-loop run (which shares one flight)."""
    sc = cells.campaign_base(load_scenario(env.scenario), runs=2, chunk_runs=1).with_updates(
        {
            "aircraft": {"guidance": "navigator"},
            "campaign": {"configurations": [{"name": "orthogonal-3", "imu_count": 3}]},
        }
    )
    closed = cmp.run_campaign(sc, env.root / "closed-loop", workers=2, report=False)
    rows = cmp.read_campaign(env.root / "closed-loop")["campaign"]
    (task, *_) = cells.plan_tasks(sc)
    alone = run_scenario(task.scenario, runs=2).stats
    for col in ("err_h_rms_m", "err_v_max_m", "vpl_max_m"):
        np.testing.assert_array_equal(rows[col].to_numpy(), alone[col].to_numpy())
    open_loop = sc.with_updates({"aircraft": {"guidance": "truth"}})
    opened = cmp.run_campaign(open_loop, env.root / "open-loop", workers=2, report=False)
    (cell,) = closed["cells"]
    assert closed["cells"][cell]["err_v_max_m"] != opened["cells"][cell]["err_v_max_m"]


def test_shipped_scenarios_plan_their_campaign():
    """edve-rwy26-outage30: its free-inertial outage (60 s from 250 s) is moved to end with the
    300 s flight; edve-rwy26-imu-fault: the fault on IMU 1 flies in the K = 3 cells only; the
    summary says both."""
    sc = cells.campaign_base(load_scenario("edve-rwy26-outage30"))
    tasks = cells.plan_tasks(sc)
    starts = {(t.cell.kind, t.scenario.gbas.outages[0].start_s) for t in tasks}
    assert starts == {(cells.CellKind.SWEEP, 250.0), (cells.CellKind.FREE_INERTIAL, 240.0)}
    assert "the 60 s outage starts at 240 s" in cells.plan_notes(sc, tasks)[0]
    sc = cells.campaign_base(load_scenario("edve-rwy26-imu-fault"))
    tasks = cells.plan_tasks(sc)
    faults = {t.cell.imu_count: len(t.scenario.imu.faults) for t in tasks}
    assert faults == {1: 0, 3: 1}
    assert cells.plan_notes(sc, tasks) == [
        "configuration single flies without the [[imu.faults]] on IMU 1: it has IMU(s) 0..0 only"
    ]


def test_an_outage_by_height_is_checked_on_the_flight(env):
    sc = load_scenario(env.scenario)
    truth = prepare_truth(sc)
    h_end = float(truth.h_above_ltp_m[-1])
    late = sc.with_updates({"campaign": {"outage_at_height_m": h_end + 5.0}})
    with pytest.raises(InputError, match="single.sweep-5s: the 5 s outage from .* ends after"):
        cells.plan_tasks(late, truth)
    above = sc.with_updates({"campaign": {"outage_at_height_m": 5000.0}})
    with pytest.raises(InputError, match="outage_at_height_m|at_height_m = 5000: beyond"):
        cells.plan_tasks(above, truth)


@pytest.fixture
def copy_of(reference, tmp_path):
    """A copy of the reference campaign directory to damage."""
    out = tmp_path / "copy"
    shutil.copytree(reference.dir, out)
    return out


def test_a_campaign_is_not_shrunk_without_force(env, copy_of, capsys):
    args = ["campaign", str(env.scenario), "--out", str(copy_of), "--no-progress"]
    for extra in ([], ["--resume"]):
        assert cli.main([*args, "--runs", "4", *extra]) == 2
        assert "8 runs per cell; --runs 4 would delete runs 4–7" in capsys.readouterr().err
    assert len(list((copy_of / "parts").glob("*/*.runs.parquet"))) == 4  # nothing deleted
    assert json.loads((copy_of / "manifest.json").read_text())["status"] == "complete"


def test_a_directory_in_use_is_refused(env, copy_of, capsys):
    with directory_lock(copy_of, "cosim campaign"):
        status = cli.main(["campaign", str(env.scenario), "--out", str(copy_of), "--force"])
    assert status == 2
    assert "another cosim campaign (pid " in capsys.readouterr().err
    assert (copy_of / "summary.json").is_file() and not (copy_of / ".cosim.lock").exists()


def test_resume_needs_the_directory(env, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["campaign", str(env.scenario), "--resume", "--no-progress"]) == 2
    assert "--resume needs --out DIR" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_resume_recomputes_damaged_and_foreign_parts(env, reference, copy_of):
    """A part with flipped bytes, and a valid part copied over another cell's, are computed again;
    the merged tables are built from the checked set only."""
    single = copy_of / "parts" / "single.sweep-5s"
    triple = copy_of / "parts" / "orthogonal-3.sweep-5s"
    damaged = single / "runs-0000000-0000006.curves.parquet"
    data = bytearray(damaged.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    shutil.copy(single / "runs-0000007-0000007.runs.parquet", triple)
    cmp.run_campaign(load_scenario(env.scenario), copy_of, workers=2, resume=True, report=False)
    assert_same_campaign(reference.dir, copy_of)
    counts = pd.read_parquet(copy_of / "campaign.parquet").groupby("configuration").size()
    assert counts.to_dict() == {"orthogonal-3": 8, "single": 8}


def test_report_refuses_an_unfinished_campaign(copy_of, capsys):
    manifest = json.loads((copy_of / "manifest.json").read_text())
    (copy_of / "manifest.json").write_text(json.dumps({**manifest, "status": "running"}))
    assert cli.main(["report", str(copy_of)]) == 2
    assert "has not finished" in capsys.readouterr().err


@pytest.mark.slow
def test_a_small_campaign_is_chunked_for_both_workers_and_resumes_into_the_same_results(
    env, reference, tmp_path
):
    """One cell of 4 runs, chunks of 7: planned as 4 chunks for 2 workers, the plan recorded;
    grown to 8 runs on 1 worker, its 4 finished chunks are kept (not computed again) and the
    cell's rows equal the reference campaign's, however chunked."""
    single = {"campaign": {"configurations": [{"name": "single", "imu_count": 1}]}}
    sc = cells.campaign_base(load_scenario(env.scenario).with_updates(single), runs=4)
    out = tmp_path / "small"
    cmp.run_campaign(sc, out, workers=2, report=False)
    assert json.loads((out / "manifest.json").read_text())["chunk_starts"] == [0, 1, 2, 3]
    kept = {p: p.stat().st_mtime_ns for p in (out / "parts").glob("*/*.parquet")}
    assert len(kept) == 4 * 3
    cmp.run_campaign(cells.campaign_base(sc, runs=8), out, workers=1, resume=True, report=False)
    assert json.loads((out / "manifest.json").read_text())["chunk_starts"] == [0, 1, 2, 3, 4, 6]
    assert {p: p.stat().st_mtime_ns for p in kept} == kept
    ours = pd.read_parquet(out / "campaign.parquet")
    theirs = reference.tables["campaign"]
    theirs = theirs[theirs["configuration"] == "single"].reset_index(drop=True)
    pd.testing.assert_frame_equal(ours.reset_index(drop=True), theirs, check_exact=True)
