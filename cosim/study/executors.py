"""Where a campaign's chunks run: a local process pool, or a Dask cluster.

Both executors take the same chunk tasks and yield the same :class:`ChunkResult` /
:class:`ChunkFailure` objects as chunks finish (in completion order; the campaign sorts). At most
``2 × workers`` chunks are in flight, so the memory of a campaign is bounded by about one chunk
per worker however many runs it has. The flown truth is sent to each worker once: to the local
processes through the pool's initializer, to Dask workers by one broadcast ``scatter``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from cosim.errors import CosimError, InputError
from cosim.study.cells import ChunkTask
from cosim.study.chunk import ChunkFailure, ChunkFn, ChunkResult, compute_chunk, execute_chunk

Outcome = ChunkResult | ChunkFailure
IN_FLIGHT_PER_WORKER = 2  # one chunk computing, one queued: workers never wait for the client

_worker: dict[str, Any] = {}  # the truth and chunk function of a local worker process


def default_workers() -> int:
    """All the cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _init_local(truth: Any, chunk_fn: ChunkFn) -> None:
    _worker["truth"] = truth
    _worker["chunk_fn"] = chunk_fn


def _run_local(task: ChunkTask) -> Outcome:
    return execute_chunk(task, _worker["truth"], _worker["chunk_fn"])


def run_local(
    tasks: Sequence[ChunkTask],
    truth: Any,
    workers: int | None = None,
    chunk_fn: ChunkFn = compute_chunk,
) -> Iterator[Outcome]:
    """Run ``tasks`` on a pool of ``workers`` processes (default: all cores), yielding each
    outcome as its chunk finishes. A worker process that dies raises :class:`CosimError`."""
    n = workers or default_workers()
    pending = iter(tasks)
    running: dict[Future[Outcome], ChunkTask] = {}
    with ProcessPoolExecutor(n, initializer=_init_local, initargs=(truth, chunk_fn)) as pool:
        try:
            while True:
                while len(running) < IN_FLIGHT_PER_WORKER * n:
                    task = next(pending, None)
                    if task is None:
                        break
                    running[pool.submit(_run_local, task)] = task
                if not running:
                    return
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = running.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool as exc:
                        raise CosimError(
                            f"a worker process died while running cell {task.cell.cell_id}, runs "
                            f"{int(task.runs[0])}–{int(task.runs[-1])} ({exc}); finished chunks "
                            "are kept: run again with --resume"
                        ) from None
        finally:
            for fut in running:
                fut.cancel()


def _dask_client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """A client of the scheduler at ``scheduler``, or of a new LocalCluster of ``workers``
    single-threaded worker processes; returns ``(client, cluster or None)``."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError(
            "--executor dask needs dask.distributed: pip install 'cosim[dist]'"
        ) from None
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="30s"), None
        except (OSError, TimeoutError) as exc:
            raise InputError(
                f"--scheduler {scheduler}: cannot reach the scheduler ({exc})"
            ) from None
    cluster = LocalCluster(
        n_workers=workers or default_workers(),
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
    )
    return Client(cluster), cluster


def run_dask(
    tasks: Sequence[ChunkTask],
    truth: Any,
    scheduler: str | None = None,
    workers: int | None = None,
    chunk_fn: ChunkFn = compute_chunk,
) -> Iterator[Outcome]:
    """Run ``tasks`` on a Dask cluster (the scheduler at ``scheduler``, or a LocalCluster of
    ``workers`` processes), yielding each outcome as its chunk finishes."""
    from dask.distributed import as_completed

    client, cluster = _dask_client(scheduler, workers)
    try:
        n = max(1, sum(client.nthreads().values()))
        truth_f = client.scatter(truth, broadcast=True, hash=False)
        pending = iter(tasks)
        live = as_completed()

        def submit() -> bool:
            task = next(pending, None)
            if task is None:
                return False
            live.add(client.submit(execute_chunk, task, truth_f, chunk_fn, pure=False))
            return True

        for _ in range(IN_FLIGHT_PER_WORKER * n):
            if not submit():
                break
        for fut in live:
            outcome = fut.result()
            fut.release()
            yield outcome
            submit()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
