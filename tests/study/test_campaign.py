"""Campaigns end to end (cosim.study.campaign): determinism across chunk sizes and executors,
kill + resume, a failing worker, another scenario's directory.

The end-to-end tests share one short scenario (40 s of approach, a 5 s outage at 20 s, K = 1 and
K = 3, 8 runs) and one reference campaign computed once per module; every other campaign is
compared with it exactly (docs/contracts.md, determinism: run i is bit-identical however it is split).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support.campaign import SCENARIO, assert_same_campaign

from cosim import cli
from cosim.errors import CosimError, InputError
from cosim.scenario import load_scenario
from cosim.study import campaign as cmp
from cosim.study import cells, chunk


@pytest.mark.slow
def test_reference_campaign_is_complete(reference):
    df = reference.tables["campaign"]
    assert len(df) == 2 * 8
    assert list(df.groupby("configuration", sort=False)["run"].apply(list)) == [list(range(8))] * 2
    assert list(df["configuration"].unique()) == ["single", "orthogonal-3"]
    assert df["outage_start_s"].eq(20.0).all() and df["outage_end_s"].eq(25.0).all()
    assert set(reference.summary["cells"]) == {"single.sweep-5s", "orthogonal-3.sweep-5s"}
    manifest = json.loads((reference.dir / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    assert manifest["scenario_hash"] == reference.summary["scenario_hash"]


@pytest.mark.slow
@pytest.mark.parametrize("chunk_runs", [1, 100])
def test_chunk_sizes_give_identical_results(env, reference, chunk_runs):
    sc = cells.campaign_base(load_scenario(env.scenario), chunk_runs=chunk_runs)
    out = env.root / f"chunks-{chunk_runs}"
    cmp.run_campaign(sc, out, workers=2, report=False)
    assert_same_campaign(reference.dir, out)


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_results(env, reference):
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        out = env.root / "dask"
        cmp.run_campaign(
            load_scenario(env.scenario),
            out,
            executor="dask",
            scheduler=cluster.scheduler_address,
            report=False,
        )
    assert_same_campaign(reference.dir, out)


def _wait_for_parts(parts: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> int:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        found = len(list(parts.glob("*/*.runs.parquet"))) if parts.is_dir() else 0
        if found >= n:
            return found
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "exited"
        time.sleep(0.2)
    raise AssertionError(f"no {n} parts after {timeout_s} s")


def _group_gone(pgid: int, timeout_s: float = 20.0) -> bool:
    """True once no process of the group is left (the campaign's workers included)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "SIGINT"])
def test_killed_campaign_resumes_to_identical_results(env, reference, how):
    """SIGKILL and SIGTERM of the campaign's main process alone (its workers must follow), and
    SIGINT to the whole process group as a terminal's Ctrl-C sends it (one line, no traceback)."""
    out = env.root / f"killed-{how}"
    args = [
        sys.executable,
        "-m",
        "cosim",
        "campaign",
        str(env.scenario),
        "--out",
        str(out),
        "--chunk-runs",
        "2",
        "--workers",
        "1",
        "--no-progress",
    ]
    proc = subprocess.Popen(
        args,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
        env=os.environ.copy(),
    )
    try:
        _wait_for_parts(out / "parts", 2, proc)
        if how == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, getattr(signal, how))
        status = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert status == (-9 if how == "SIGKILL" else 130)
    assert _group_gone(proc.pid), "worker processes outlived the campaign"
    if how != "SIGKILL":
        err = proc.stderr.read()
        assert err.strip() == "cosim campaign: interrupted", err
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["status"] == "interrupted"
    done = sorted((out / "parts").glob("*/*.runs.parquet"))
    assert 2 <= len(done) < 8 and not (out / "campaign.parquet").exists()
    # what a kill can leave: a temporary of a part being written; and a damaged part file
    cell_dir = done[0].parent
    (cell_dir / ".runs-0000006-0000007.runs.parquet.tmp-999").write_bytes(b"PAR1 half")
    done[-1].write_bytes(b"not parquet")
    args[args.index("--workers") + 1] = "2"  # resumed on another number of workers
    res = subprocess.run(
        [*args, "--resume"], capture_output=True, text=True, env=os.environ.copy(), timeout=600
    )
    assert res.returncode == 0, res.stderr
    assert not list((out / "parts").glob("*/.*.tmp-*"))
    assert_same_campaign(reference.dir, out)


def failing_chunk(task: cells.ChunkTask, truth) -> chunk.ChunkResult:
    """The real chunk, but run 5 raises (a fault in one worker's chunk)."""
    if 5 in task.runs:
        raise FloatingPointError("injected: the navigator diverged")
    return chunk.compute_chunk(task, truth)


@pytest.mark.slow
def test_a_failing_chunk_names_its_run_keeps_the_rest_and_resumes(env, reference):
    out = env.root / "failing"
    sc = cells.campaign_base(load_scenario(env.scenario), chunk_runs=4)
    with pytest.raises(CosimError) as err:
        cmp.run_campaign(sc, out, workers=2, chunk_fn=failing_chunk, report=False)
    msg = str(err.value)
    assert "2 of 4 chunks failed" in msg
    assert "cell single.sweep-5s, chunk runs 4–7: run 5 failed: FloatingPointError: injected" in msg
    assert "cell orthogonal-3.sweep-5s, chunk runs 4–7: run 5" in msg
    kept = sorted(p.name for p in (out / "parts").glob("*/*.runs.parquet"))
    assert kept == ["runs-0000000-0000003.runs.parquet"] * 2
    assert not (out / "campaign.parquet").exists()
    cmp.run_campaign(sc, out, workers=2, resume=True, report=False)
    assert_same_campaign(reference.dir, out)


@pytest.mark.slow
def test_another_scenarios_directory_is_refused_unless_forced(env, reference, capsys):
    other = env.root / "other.toml"
    other.write_text(SCENARIO.replace("seed = 11", "seed = 12"), encoding="utf-8")
    status = cli.main(["campaign", str(other), "--out", str(reference.dir), "--no-progress"])
    err = capsys.readouterr().err
    assert status == 2
    assert (
        str(reference.dir) in err and "another scenario (campaign-test" in err and "--force" in err
    )
    assert (reference.dir / "campaign.parquet").exists()  # nothing touched
    stranger = env.root / "stranger"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    sc = load_scenario(other)
    with pytest.raises(InputError, match="not a cosim campaign"):
        cmp.claim_directory(cmp.CampaignDir(stranger), sc, cells.scenario_hash(sc), False, False)
    forced = env.root / "forced"
    cmp.claim_directory(cmp.CampaignDir(forced), load_scenario(env.scenario), "x", False, False)
    (forced / "campaign.parquet").write_bytes(b"old")
    cmp.claim_directory(cmp.CampaignDir(forced), sc, cells.scenario_hash(sc), False, True)
    manifest = json.loads((forced / "manifest.json").read_text())
    assert manifest["scenario_hash"] == cells.scenario_hash(sc) and manifest["status"] == "running"
    assert not (forced / "campaign.parquet").exists()


@pytest.mark.slow
def test_throughput_is_positive_and_counts_simulated_time(env):
    from cosim.bench import campaign_throughput
    from cosim.sim import prepare_truth

    sc = load_scenario(env.scenario).with_updates({"campaign": {"chunk_runs": 2}})
    rate = campaign_throughput(sc, prepare_truth(sc), runs=4, workers=2)
    assert np.isfinite(rate) and rate > 0


def test_bad_executor_options_exit_2_before_anything_is_written(env, tmp_path, capsys):
    out = tmp_path / "never"
    assert (
        cli.main(
            [
                "campaign",
                str(env.scenario),
                "--out",
                str(out),
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "needs --executor dask" in capsys.readouterr().err and not out.exists()
    with pytest.raises(InputError, match="allowed local, dask"):
        cmp.run_campaign(load_scenario(env.scenario), out, executor="slurm")
