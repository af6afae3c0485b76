"""``cosim bench``: the performance benchmark of DESIGN.md, measured, never asserted in tests.

Figures for the default scenario on this machine: truth generation time (JSBSim, uncached),
single-run real-time factor (K = 3, full navigator and monitor, no telemetry), Monte-Carlo
throughput (run·simulated-seconds per wall second, truth flown once, all cores), peak memory;
plus the IMU array's and the navigator's own throughput.
"""

from __future__ import annotations

import os
import resource
import time
from typing import Any

import numpy as np


def _peak_rss_mib() -> float:
    """Peak resident memory of this process and of its finished children [MiB] (Linux: KiB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024.0


def run_bench(runs: int = 1000, duration_s: float | None = None) -> tuple[dict[str, Any], str]:
    """Measure; return ``(DESIGN.md's bench JSON, human text)``."""
    from cosim.flight import fly
    from cosim.scenario import default_scenario
    from cosim.sim import simulate
    from cosim.study.campaign import campaign_throughput

    sc = default_scenario()
    if duration_s is not None:
        sc = sc.with_updates({"scenario": {"duration_s": duration_s}, "gbas": {"outages": []}})
    t0 = time.perf_counter()
    truth = fly(sc)
    truth_s = time.perf_counter() - t0

    warm = sc.with_updates({"scenario": {"duration_s": 10.0}, "gbas": {"outages": []}})
    simulate(warm, truth, np.array([0]))  # compile (or load) the numba kernels first
    t0 = time.perf_counter()
    simulate(sc, truth, np.array([0]))
    single_s = time.perf_counter() - t0

    workers = os.cpu_count() or 1
    t0 = time.perf_counter()
    throughput = campaign_throughput(sc, truth, runs, workers)
    campaign_s = time.perf_counter() - t0
    out: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "truth_s": truth_s,
        "single_run_rtf": sc.scenario.duration_s / single_s,
        "campaign_runs": runs,
        "campaign_run_sim_s_per_s": throughput,
        "campaign_wall_s": campaign_s,
        "peak_rss_mib": _peak_rss_mib(),
        "duration_s": sc.scenario.duration_s,
    }
    out.update(_stage_benches())
    text = "\n".join(
        [
            f"cosim bench on {out['cpu_count']} cores, default scenario ({sc.scenario.duration_s:g} s, "
            f"K = {sc.imu.count}, IMU {sc.imu.rate_hz:g} Hz)",
            f"  truth (JSBSim, uncached)      {truth_s:8.2f} s",
            f"  single run                    {out['single_run_rtf']:8.0f} x real time",
            f"  campaign, {runs} runs       {throughput:8.0f} run·sim-s per wall s ({campaign_s:.1f} s)",
            f"  peak memory                   {out['peak_rss_mib']:8.0f} MiB",
        ]
    )
    return out, text


def _stage_benches() -> dict[str, Any]:
    """The stages' own throughput figures, where a stage offers one."""
    out: dict[str, Any] = {}
    try:
        from cosim.sensors.imu import bench_imu

        out["imu"] = bench_imu()
    except ImportError:
        pass
    try:
        from cosim.nav.navigator import bench_navigator

        out["navigator"] = bench_navigator()
    except ImportError:
        pass
    return out
