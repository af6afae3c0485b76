"""Campaign test helpers: the short test scenario, the chunk under floating-point traps, and
the exact comparison of two campaign directories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cosim.study import campaign as cmp
from cosim.study import cells, chunk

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
