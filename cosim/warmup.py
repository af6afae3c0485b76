"""``cosim warmup``: every numba kernel of a run compiled into numba's on-disk cache, the last
step of an install (README, docs/performance.md).

numba compiles a kernel the first time a process calls it (about 20 s of CPU for all of them, the
first ``cosim run`` on a fresh install without this step) and caches the machine code on disk,
beside the package or in ``$NUMBA_CACHE_DIR``, keyed on the SHA-256 of the kernel's source file,
numba's version and this CPU; later processes load it (about 35 ms a kernel). So a checkout that
leaves a kernel file unchanged keeps its cache, and an edited one is compiled again on first use.

The warm-up flies a short approach through every stage a shipped scenario uses: the default
scenario shortened to :data:`DURATION_S`, with a GBAS outage (the coasting and the fix's return)
and the heading aid switched on (its update kernel). A test checks that a ``cosim run`` of the
default and of the heading-aid scenario compiles nothing after it. The truth it flies is not
cached, so the first ``cosim run`` still flies its own approach in JSBSim.
"""

from __future__ import annotations

import sys
import time
from typing import Any

DURATION_S = 12.0  # simulated seconds: two GBAS fixes before the outage and several after
OUTAGE = {"start_s": 4.0, "duration_s": 4.0}


def warm_kernels() -> dict[str, Any]:
    """Compile, or load from the cache, every kernel a run uses; return ``{"compiled", "loaded",
    "wall_s"}``: how many kernel signatures this process compiled (and cached; a kernel's callees
    count apart) and how many it loaded from the cache (callees come with their caller), and its
    wall time [s]."""
    import numpy as np

    from cosim.flight import fly
    from cosim.scenario import default_scenario
    from cosim.sim import simulate

    t0 = time.perf_counter()
    sc = default_scenario().with_updates(
        {
            "scenario": {"duration_s": DURATION_S},
            "gbas": {"outages": [OUTAGE]},
            "navigator": {"heading_aid_rate_hz": 1.0, "heading_aid_sigma_deg": 2.0},
        }
    )
    simulate(sc, fly(sc), np.array([0]))
    compiled, loaded = _cache_counts()
    return {
        "compiled": compiled,
        "loaded": loaded,
        "wall_s": time.perf_counter() - t0,
    }


def _cache_counts() -> tuple[int, int]:
    """(signatures compiled, signatures loaded from the cache) over every kernel of the ``cosim``
    modules this process imported: numba counts a cache miss per compiled signature."""
    from numba.core.registry import CPUDispatcher

    kernels = {
        id(v): v
        for name, mod in list(sys.modules.items())
        if name.startswith("cosim.")
        for v in vars(mod).values()
        if isinstance(v, CPUDispatcher)
    }
    compiled = sum(sum(k.stats.cache_misses.values()) for k in kernels.values())
    loaded = sum(sum(k.stats.cache_hits.values()) for k in kernels.values())
    return compiled, loaded


def format_warmup(summary: dict[str, Any]) -> str:
    """The human line of ``cosim warmup``."""
    return (
        f"numba kernels ready: {summary['compiled']} compiled and cached, {summary['loaded']} "
        f"loaded from the cache ({summary['wall_s']:.1f} s)"
    )
