"""`cosim run` streams its runs in chunks, as a campaign does: the files are those of one batch of
all the runs, and the memory is one chunk's whatever the number of runs (docs/performance.md)."""

import json
import tracemalloc

import pandas as pd
import pytest

import cosim
import cosim.epochs
from cosim import runner
from cosim.runner import run_scenario

TABLES = ("nav", "gbas", "runs", "truth")


@pytest.fixture(scope="module")
def short():
    sc = cosim.load_scenario(
        None,
        **{"scenario.duration_s": 30.0, "gbas.outages": [{"start_s": 12.0, "duration_s": 4.0}]},
    )
    run_scenario(sc, 1)  # the flight cached and the kernels loaded before anything is measured
    return sc


def _summary(d):
    s = json.loads((d / "summary.json").read_text())
    s.pop("wall_s")
    return s


def test_chunked_run_writes_the_files_of_one_batch(short, tmp_path):
    # 5 runs in chunks of 2 (the telemetry run 3 in the second chunk, at position 1) against one
    # batch of 5: every table, the summary and the telemetry log are the same
    one, chunked = tmp_path / "one", tmp_path / "chunked"
    run_scenario(short, 5, one, telemetry_run=3, per_chunk=5)
    run_scenario(short, 5, chunked, telemetry_run=3, per_chunk=2)
    for name in TABLES:
        pd.testing.assert_frame_equal(
            pd.read_parquet(chunked / f"{name}.parquet"), pd.read_parquet(one / f"{name}.parquet")
        )
    assert _summary(chunked) == _summary(one)
    assert (chunked / "telemetry.tlog").read_bytes() == (one / "telemetry.tlog").read_bytes()
    assert not [p.name for p in chunked.iterdir() if p.name.startswith(".")]  # no partial file


def test_chunked_run_in_memory_equals_the_files(short, tmp_path):
    kept = run_scenario(short, 3, None, per_chunk=2)
    written = run_scenario(short, 3, tmp_path / "r", per_chunk=2)
    assert written.nav is None and written.gbas is None  # streamed to the files, not kept
    pd.testing.assert_frame_equal(kept.nav, pd.read_parquet(tmp_path / "r" / "nav.parquet"))
    pd.testing.assert_frame_equal(kept.gbas, pd.read_parquet(tmp_path / "r" / "gbas.parquet"))


def _peak_mib(sc, runs, per_chunk, out):
    tracemalloc.start()  # numpy's and pandas' buffers are traced, so the peak sees the tables
    try:
        run_scenario(sc, runs, out, per_chunk=per_chunk)
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def test_memory_of_a_run_is_one_chunks_whatever_the_runs(short, tmp_path, monkeypatch):
    sc = short.with_updates({"scenario": {"duration_s": 10.0}, "gbas": {"outages": []}})
    # the loop's epoch chunk (cosim.epochs, at most CHUNK_RUN_EPOCHS run·epochs: independent of
    # the runs by construction) is as large as these 10 s tables at the default (1.1 MB for 4
    # runs); the telemetry run's chunk holds one epoch, the others a whole run, so it would be
    # charged to `streamed` alone: at 64 run·epochs the peaks see the tables
    monkeypatch.setattr(cosim.epochs, "CHUNK_RUN_EPOCHS", 64)
    # a first run outside the measurement: the first run of a process allocates once what every
    # later run reuses (caches, compiled kernels' buffers; 9 MiB measured when this test ran first
    # in its worker), which would be charged to `small` alone
    run_scenario(sc, 4, tmp_path / "warm", per_chunk=4)
    small = _peak_mib(sc, 4, 4, tmp_path / "a")
    streamed = _peak_mib(sc, 16, 4, tmp_path / "b")  # four chunks of the same size
    one_batch = _peak_mib(sc, 16, 16, tmp_path / "c")
    # measured 1.09, 1.18 and 2.31 MiB: one batch of 16 holds four times the tables of 4, so the
    # peak sees the tables (the rest is the flight, the GBAS geometry and per-epoch temporaries);
    # four chunks of 4 peak as one chunk, only the per-run statistics rows grow (~5 % of what one
    # batch adds). Deterministic allocations, the cyclic garbage of each chunk collected before
    # the next (cosim.runner), so the bound is not statistical.
    assert one_batch > 1.5 * small
    assert streamed - small < 0.1 * (one_batch - small)


def test_a_failed_chunk_leaves_the_earlier_run_intact(short, tmp_path, monkeypatch):
    out = tmp_path / "r"
    run_scenario(short, 2, out, per_chunk=1)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    simulate, calls = runner.simulate, []

    def second_chunk_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("the second chunk failed")
        return simulate(*args, **kwargs)

    monkeypatch.setattr(runner, "simulate", second_chunk_fails)
    with pytest.raises(RuntimeError, match="second chunk"):
        run_scenario(short, 2, out, per_chunk=1)
    after = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".telemetry")}
    assert after == before  # the earlier run's files as they were, no partial table left
