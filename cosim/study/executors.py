"""Where a campaign's chunks run: a local process pool, or a Dask cluster.

Both executors take the same chunk tasks and yield the same :class:`ChunkResult` /
:class:`ChunkFailure` objects as chunks finish (in completion order; the campaign sorts). At most
``2 × workers`` chunks are in flight, so the memory of a campaign is bounded by about one chunk
per worker however many runs it has. The flown truth is sent to each worker once: to the local
processes through the pool's initializer, to Dask workers by one broadcast ``scatter``.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from cosim.errors import CosimError, InputError
from cosim.heap import keep_freed_memory
from cosim.study.cells import ChunkTask
from cosim.study.chunk import ChunkFailure, ChunkFn, ChunkResult, compute_chunk, execute_chunk

Outcome = ChunkResult | ChunkFailure
SCHEDULER_TIMEOUT_S = 30  # how long to try to reach a Dask scheduler
IN_FLIGHT_PER_WORKER = 2  # one chunk computing, one queued: workers never wait for the client

_worker: dict[str, Any] = {}  # the truth and chunk function of a local worker process


def default_workers() -> int:
    """All the cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def plan_workers(options: dict[str, Any]) -> int | None:
    """The workers a campaign's chunks are planned for (``options`` of :func:`execute`): the
    local pool's or the LocalCluster's processes; None for a Dask scheduler of unknown size."""
    if options.get("scheduler") is not None:
        return options.get("workers")
    return options.get("workers") or default_workers()


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent_pid: int) -> None:
    """End this worker process when the campaign that started it dies, even by SIGKILL (which it
    cannot pass on): Linux's parent-death signal, else a thread watching the parent."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    else:

        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent_pid:  # it died before the signal was set
        os._exit(1)


def _init_local(truth: Any, chunk_fn: ChunkFn, parent_pid: int) -> None:
    # Ctrl-C reaches the whole process group: the campaign ends its workers itself (and says
    # "interrupted" once), so a worker ignores it rather than print its own traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    keep_freed_memory()  # each chunk's records reuse the last one's memory (cosim/heap.py)
    _worker["truth"] = truth
    _worker["chunk_fn"] = chunk_fn


def _run_local(task: ChunkTask) -> Outcome:
    return execute_chunk(task, _worker["truth"], _worker["chunk_fn"])


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool at once (an interrupted campaign): cancel what waits, end the workers. The
    chunks they were computing are lost; every chunk already written stays complete."""
    # the executor has no public terminate: its worker processes, taken before the shutdown
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()


def run_local(
    tasks: Iterable[ChunkTask],
    truth: Any,
    workers: int | None = None,
    chunk_fn: ChunkFn = compute_chunk,
) -> Iterator[Outcome]:
    """Run ``tasks`` on a pool of ``workers`` processes (default: all cores), yielding each
    outcome as its chunk finishes. A worker process that dies raises :class:`CosimError`; an
    interrupt (or the consumer closing the iterator) ends the workers at once."""
    n = workers or default_workers()
    pending = iter(tasks)
    running: dict[Future[Outcome], ChunkTask] = {}
    pool = ProcessPoolExecutor(n, initializer=_init_local, initargs=(truth, chunk_fn, os.getpid()))
    finished = False
    try:
        while True:
            while len(running) < IN_FLIGHT_PER_WORKER * n and (task := next(pending, None)):
                running[pool.submit(_run_local, task)] = task
            if not running:
                finished = True
                return
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                task = running.pop(fut)
                try:
                    outcome = fut.result()
                except BrokenProcessPool as exc:
                    raise CosimError(
                        f"a worker process died while running cell {task.cell.cell_id}, runs "
                        f"{int(task.runs[0])}–{int(task.runs[-1])} ({exc}); finished chunks "
                        "are kept: run again with --resume"
                    ) from None
                yield outcome
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:
            _stop(pool)


def check_executor(executor: str, scheduler: str | None) -> None:
    """Refuse an unknown executor, or a scheduler address without the dask executor."""
    if executor not in ("local", "dask"):
        raise InputError(f"--executor {executor!r}: allowed local, dask")
    if executor == "local" and scheduler is not None:
        raise InputError(f"--scheduler {scheduler}: needs --executor dask")
    if executor == "dask" and importlib.util.find_spec("distributed") is None:
        raise InputError("--executor dask needs dask.distributed: pip install 'cosim[dist]'")
    if scheduler is not None and not re.fullmatch(
        r"(tcp|tls|ucx|ws|wss)://[^\s/:]+:\d+", scheduler
    ):
        raise InputError(
            f"--scheduler {scheduler}: not a scheduler address; give PROTOCOL://HOST:PORT, "
            "e.g. tcp://10.0.0.5:8786"
        )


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
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s"), None
        except (OSError, TimeoutError) as exc:
            raise InputError(
                f"--scheduler {scheduler}: cannot reach the scheduler ({exc})"
            ) from None
    cluster = LocalCluster(
        n_workers=workers or default_workers(),
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
    )
    return Client(cluster), cluster


def run_dask(
    tasks: Iterable[ChunkTask],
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
        live, of = as_completed(), {}

        def submit() -> None:
            if (task := next(pending, None)) is not None:
                fut = client.submit(execute_chunk, task, truth_f, chunk_fn, pure=False)
                of[fut.key] = task
                live.add(fut)

        for _ in range(IN_FLIGHT_PER_WORKER * n):
            submit()
        for fut in live:
            task = of.pop(fut.key)
            try:
                outcome = fut.result()
            except Exception as exc:  # the cluster lost the chunk (a worker died, a network)
                raise CosimError(
                    f"dask: cell {task.cell.cell_id}, runs {int(task.runs[0])}–"
                    f"{int(task.runs[-1])} was lost ({type(exc).__name__}: {exc}); finished "
                    "chunks are kept: run again with --resume"
                ) from None
            fut.release()
            yield outcome
            submit()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def execute(
    tasks: Sequence[ChunkTask],
    truth: Any,
    executor: str,
    scheduler: str | None,
    workers: int | None,
    chunk_fn: ChunkFn,
) -> Iterator[ChunkResult | ChunkFailure]:
    """The outcomes of ``tasks`` on the chosen executor (checked by :func:`check_executor`),
    as they finish."""
    if executor == "local":
        return run_local(tasks, truth, workers, chunk_fn)
    return run_dask(tasks, truth, scheduler, workers, chunk_fn)
