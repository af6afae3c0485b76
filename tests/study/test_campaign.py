"""Campaigns (issue 9): the plan, the exact reductions, the claims statistics, and the campaign
end to end — determinism across chunk sizes and executors, kill + resume, a failing worker,
another scenario's directory.

The end-to-end tests share one short scenario (40 s of approach, a 5 s outage at 20 s, K = 1 and
K = 3, 8 runs) and one reference campaign computed once per module; every other campaign is
compared with it exactly (DESIGN.md principle 4: run i is bit-identical however it is split).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from cosim import cli
from cosim.errors import CosimError, InputError
from cosim.scenario import load_scenario
from cosim.study import campaign as cmp
from cosim.study import cells, chunk, claims, executors

SCENARIO = """
[scenario]
name = "campaign-test"
description = "test: 40 s of the EDVE approach, one 5 s outage at 20 s"
duration_s = 40.0
seed = 11

[[gbas.outages]]
start_s = 20.0
duration_s = 5.0

[campaign]
outage_durations_s = [5.0]
free_inertial_s = 0.0
runs = 8
chunk_runs = 7
bootstrap_samples = 200

[[campaign.configurations]]
name = "single"
imu_count = 1

[[campaign.configurations]]
name = "orthogonal-3"
imu_count = 3
"""


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory):
    """A private truth cache (also for subprocesses) and the test scenario file."""
    root = tmp_path_factory.mktemp("campaign")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("COSIM_CACHE_DIR", str(root / "cache"))
        path = root / "campaign-test.toml"
        path.write_text(SCENARIO, encoding="utf-8")
        yield SimpleNamespace(root=root, scenario=path)


@pytest.fixture(scope="module")
def reference(env):
    """The uninterrupted campaign every other one must reproduce exactly."""
    out = env.root / "reference"
    sc = load_scenario(env.scenario)
    summary = cmp.run_campaign(sc, out, workers=2, chunk_fn=strict_chunk, report=False)
    return SimpleNamespace(dir=out, summary=summary, tables=cmp.read_campaign(out))


def strict_chunk(task: cells.ChunkTask, truth) -> chunk.ChunkResult:
    """The real chunk under floating-point traps (in the worker process, where it runs)."""
    with np.errstate(all="raise"):
        return chunk.compute_chunk(task, truth)


def assert_same_campaign(a: Path, b: Path) -> None:
    """Identical merged tables (exact) and summaries (but for the wall time)."""
    ta, tb = cmp.read_campaign(a), cmp.read_campaign(b)
    for name in ("campaign", "curves", "stanford"):
        pd.testing.assert_frame_equal(ta[name], tb[name], check_exact=True)
    sa, sb = (
        {k: v for k, v in t["summary"].items() if k not in ("wall_s", "report")} for t in (ta, tb)
    )
    assert sa == sb


# --- the plan (fast) ---------------------------------------------------------------------------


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


# --- the reductions (fast, synthetic series) -------------------------------------------------------


def synthetic_series(runs: np.ndarray, seed: int = 0) -> SimpleNamespace:
    """A Series-shaped record: 10 Hz, 30 s, outage from 10 s to 15 s, errors growing as t²."""
    t = np.round(np.arange(301) * 0.1, 9)
    avail = ~((t >= 10.0) & (t < 15.0))
    rng = np.random.default_rng(seed)
    R = runs.size
    coast_t = np.clip(t - 10.0, 0.0, None) * ~avail
    err = rng.normal(0.0, 0.3, (R, t.size, 3)) + (0.1 * coast_t**2)[None, :, None] * [
        1.0,
        0.5,
        -0.2,
    ]
    vpl = 3.0 + 0.5 * coast_t[None, :] ** 2 + 0.01 * rng.random((R, t.size))
    return SimpleNamespace(
        runs=runs,
        t_s=t,
        err_ned_m=err,
        err_vert_m=-err[..., 2],
        err_lat_m=err[..., 1],
        gbas_available=avail,
        vpl_m=vpl,
        lpl_m=2 * vpl,
        val_m=np.full((R, t.size), 10.0),
        lal_m=np.full((R, t.size), 40.0),
        levels_m={"ekf": (vpl, 2 * vpl), "analytic_paper": (0.5 * vpl, vpl)},
    )


def test_coast_statistics_against_the_errors():
    s = synthetic_series(np.arange(4, dtype=np.int64))
    c = chunk.coast_statistics(s)
    coast = ~s.gbas_available
    pos = np.linalg.norm(s.err_ned_m, axis=-1)[:, coast]
    assert list(c["outage_start_s"]) == [10.0] * 4 and list(c["outage_end_s"]) == [15.0] * 4
    np.testing.assert_allclose(c["coast_err_pos_max_m"], pos.max(axis=1), rtol=1e-15)
    np.testing.assert_allclose(c["coast_err_pos_mean_m"], pos.mean(axis=1), rtol=1e-14)
    np.testing.assert_allclose(c["coast_err_pos_end_m"], pos[:, -1], rtol=1e-15)
    assert (c["coast_epochs"] == 50).all()
    # VPL = 3 + 0.5 t² passes VAL = 10 m at t = √14 ≈ 3.74 s: epochs 3.8 … 4.9 s alert
    assert (c["coast_alert_epochs"] == 12).all()
    assert (c["coast_val_min_m"] == 10.0).all()
    # every PL method scored: VPL/2 = 1.5 + 0.25 t² passes 10 m at t = √34 ≈ 5.8 s (after
    # the 5 s outage): bridged; its lower PL is below the t² error (MI) from t ≈ 4 s on
    assert c["bridged_vert_analytic_paper"].all() and not c["bridged_vert_ekf"].any()
    assert (c["coast_mi_epochs_ekf"] <= c["coast_mi_epochs_analytic_paper"]).all()


def _runs_of(s: SimpleNamespace, idx: slice) -> SimpleNamespace:
    shared = ("t_s", "gbas_available")
    out = {k: (v if k in shared else v[idx]) for k, v in vars(s).items() if k != "levels_m"}
    out["levels_m"] = {m: (v[idx], l_[idx]) for m, (v, l_) in s.levels_m.items()}
    return SimpleNamespace(**out)


def test_run_rows_do_not_depend_on_the_batch():
    whole = synthetic_series(np.arange(7, dtype=np.int64))
    alone = pd.concat([chunk.coast_statistics(_runs_of(whole, slice(i, i + 1))) for i in range(7)])
    pd.testing.assert_frame_equal(
        alone.reset_index(drop=True), chunk.coast_statistics(whole), check_exact=True
    )


def test_curves_of_chunks_add_up_exactly_to_the_curves_of_all_runs():
    runs = np.arange(9, dtype=np.int64)
    whole = synthetic_series(runs)
    parts = []
    for idx in (slice(0, 2), slice(2, 7), slice(7, 9)):
        parts.append(chunk.outage_curves(_runs_of(whole, idx), 5.0))
    keys = ["offset", "offset_s"]
    agg = {c: ("max" if c.startswith("max_") else "sum") for c in parts[0].columns if c not in keys}
    combined = pd.concat(parts).groupby(keys, sort=True).agg(agg).reset_index()
    pd.testing.assert_frame_equal(combined, chunk.outage_curves(whole, 5.0), check_exact=True)
    c = chunk.outage_curves(whole, 5.0)
    assert c["offset_s"].iloc[0] == -chunk.CURVE_PRE_S and c["offset_s"].iloc[-1] == 5.0 + 15.0
    at0 = c[c["offset"] == 0].iloc[0]
    err_h = np.hypot(whole.err_ned_m[:, 100, 0], whole.err_ned_m[:, 100, 1])
    assert at0["n_err_h"] == 9
    assert abs(at0["sum_err_h_um"] / 9e6 - err_h.mean()) < 1e-6  # µm rounding of 9 values


def test_stanford_counts_every_epoch_once():
    s = synthetic_series(np.arange(3, dtype=np.int64))
    st = chunk.stanford_counts(s)
    for axis in ("vert", "lat"):
        assert st.loc[st["axis"] == axis, "count"].sum() == 3 * s.t_s.size


# --- the claims statistics (fast) ------------------------------------------------------------------


def claims_table(factor: float, n: int = 40) -> pd.DataFrame:
    """K = 3 errors e, K = 1 errors factor · e; bridged up to 10 s (K = 3) and 5 s (K = 1)."""
    rng = np.random.default_rng(3)
    rows = []
    for d in (1.0, 5.0, 10.0, 15.0):
        e = rng.lognormal(0.0, 0.3, n) * d
        for conf, k, scale, bridged_to in (
            ("single", 1, factor, 5.0),
            ("orthogonal-3", 3, 1.0, 10.0),
        ):
            rows.append(
                pd.DataFrame(
                    {
                        "configuration": conf,
                        "imu_count": k,
                        "kind": "sweep",
                        "outage_s": d,
                        "run": np.arange(n),
                        "coast_err_pos_max_m": scale * e,
                        "bridged": d <= bridged_to,
                        "bridged_vert": d <= bridged_to,
                        "coast_epochs": 10 * int(d),
                        "coast_mi_epochs": 0,
                        "coast_hmi_epochs": 0,
                    }
                )
            )
    return pd.concat(rows, ignore_index=True)


def test_improvement_factor_and_bridged_outages_of_a_known_table():
    df = claims_table(2.0)
    f = claims.improvement_factors(df, 500)
    for v in f["by_duration"].values():  # K=1 errors are exactly twice K=3's, run by run
        assert v["value"] == pytest.approx(2.0, rel=1e-12)
        assert v["ci95"] == pytest.approx([2.0, 2.0], rel=1e-12)
    assert claims.max_bridged(df, "orthogonal-3", 0.95, 500)["value"] == 10.0
    assert claims.max_bridged(df, "single", 0.95, 500)["value"] == 5.0
    table, _ = claims.build_claims(df, 0.95, 500)
    ids = [c["id"] for c in table]
    assert ids == [
        "factor-sweep-ratio-of-means",
        "factor-sweep-mean-of-ratios",
        "trend",
        "bridged-vertical-k3",
        "bridged-vertical-k1",
        "bridged-both-k3",
        "bridged-both-k1",
        "integrity",
    ]
    # both factor statistics are 2 run by run; trend (equal factors: the difference is 0, not
    # > 0); 10 s and 5 s for both criteria; integrity (no per-method columns: one row)
    assert [c["agrees"] for c in table] == [True, True, False, True, True, True, True, True]
    assert table[2]["measured"] == pytest.approx(0.0, abs=1e-12)
    assert table[0]["theory"] == pytest.approx(np.sqrt(3.0))


def test_mean_of_ratios_is_the_mean_of_each_runs_ratio():
    """The two statistics differ (Jensen): errors K = 1 = 2 · K = 3 · u with u = 0.5 or 1.5 in
    alternate runs: ratio of means 2 · mean(u e) / mean(e), mean of ratios 2 · mean(u) = 2."""
    df = claims_table(2.0, 40)
    one = df["imu_count"] == 1
    u = np.where(df.loc[one, "run"] % 2 == 0, 0.5, 1.5)
    df.loc[one, "coast_err_pos_max_m"] *= u
    mor = claims.improvement_factors(df, 300, statistic="mean_of_ratios")["by_duration"]
    rom = claims.improvement_factors(df, 300, statistic="ratio_of_means")["by_duration"]
    for d in mor:
        assert mor[d]["value"] == pytest.approx(2.0, rel=1e-12)
        g = df[(df["outage_s"] == float(d))]
        e1 = g[g["imu_count"] == 1]["coast_err_pos_max_m"].to_numpy()
        e3 = g[g["imu_count"] == 3]["coast_err_pos_max_m"].to_numpy()
        assert rom[d]["value"] == pytest.approx(e1.mean() / e3.mean(), rel=1e-12)
        assert mor[d]["ci95"][0] <= 2.0 <= mor[d]["ci95"][1]
    with pytest.raises(ValueError, match="statistic"):
        claims.improvement_factors(df, 300, statistic="median")


def test_explanations_have_one_row_per_claim_and_every_variant():
    base = claims_table(1.4)
    better = claims_table(2.0)
    rows = claims.explain_claims({"baseline": base, "perfect-gbas": better}, 0.95, 300)
    assert [r["id"] for r in rows] == [c["id"] for c in claims.build_claims(base, 0.95, 300)[0]]
    first = rows[0]
    assert set(first["values"]) == {"baseline", "perfect-gbas"}
    assert first["values"]["perfect-gbas"]["measured"] == pytest.approx(2.0)
    assert not first["values"]["baseline"]["agrees"] and first["closest"] == "perfect-gbas"


def test_bootstrap_interval_covers_the_true_ratio():
    # noisy pairs with a true ratio of 1.7: the 95 % interval of 200 runs contains it and is
    # narrower than ±0.3 (the ratio's standard error here is ≈ 0.06)
    rng = np.random.default_rng(8)
    df = claims_table(1.0, 200)
    one = df["imu_count"] == 1
    df.loc[one, "coast_err_pos_max_m"] = df.loc[one, "coast_err_pos_max_m"] * rng.lognormal(
        np.log(1.7), 0.3, one.sum()
    )
    f = claims.improvement_factors(df, 2000)["by_duration"]["10"]
    assert f["ci95"][0] < 1.7 * np.exp(0.045) < f["ci95"][1]  # E[lognormal] = 1.7·e^(σ²/2)
    assert f["ci95"][1] - f["ci95"][0] < 0.6


def test_clopper_pearson_against_closed_forms():
    lo, hi = claims.clopper_pearson(0, 40)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 40), rel=1e-9)
    lo, hi = claims.clopper_pearson(40, 40)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 40), rel=1e-9)


def test_max_bridged_stops_at_the_first_duration_not_bridged():
    d = np.array([1.0, 5.0, 10.0, 15.0])
    frac = np.array([[1.0, 0.96, 0.5, 1.0], [0.9, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]])
    assert list(claims._max_bridged(d, frac, 0.95)) == [5.0, 0.0, 15.0]


def trivial_chunk(task: cells.ChunkTask, truth) -> chunk.ChunkResult:
    """A chunk that simulates nothing: its run rows only."""
    return chunk.ChunkResult(
        task, pd.DataFrame({"run": task.runs}), pd.DataFrame(), pd.DataFrame(), 0.0
    )


def test_local_executor_keeps_at_most_two_chunks_per_worker_in_flight(env):
    sc = load_scenario(env.scenario)
    cell = cells.plan_cells(sc)[0]
    pulled: list[int] = []

    def tasks():  # handed out lazily: the executor takes a task only when it can start it
        for i in range(30):
            pulled.append(i)
            yield cells.ChunkTask(cell, sc, np.array([i], dtype=np.int64))

    runs = []
    for outcome in executors.run_local(tasks(), None, workers=2, chunk_fn=trivial_chunk):
        runs.append(int(outcome.runs["run"].iloc[0]))
        assert len(pulled) - len(runs) < executors.IN_FLIGHT_PER_WORKER * 2
    assert sorted(runs) == list(range(30))


# --- campaigns end to end ---------------------------------------------------------------------------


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
@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_killed_campaign_resumes_to_identical_results(env, reference, how):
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
        start_new_session=True,
        env=os.environ.copy(),
    )
    try:
        _wait_for_parts(out / "parts", 2, proc)
        if how == "SIGKILL":
            os.killpg(proc.pid, signal.SIGKILL)  # the campaign and its worker process at once
        else:
            os.kill(proc.pid, signal.SIGTERM)  # the campaign alone: it must stop its workers
        status = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert status == (-9 if how == "SIGKILL" else 130)
    assert _group_gone(proc.pid), "worker processes outlived the campaign"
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
    from cosim.sim import prepare_truth

    sc = load_scenario(env.scenario).with_updates({"campaign": {"chunk_runs": 2}})
    rate = cmp.campaign_throughput(sc, prepare_truth(sc), runs=4, workers=2)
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
