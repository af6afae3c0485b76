"""The executors (cosim.study.executors): the local pool keeps its workers busy without
queueing every chunk at once."""

from __future__ import annotations

import numpy as np
import pandas as pd

from cosim.scenario import load_scenario
from cosim.study import cells, chunk, executors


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
