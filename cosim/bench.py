"""``cosim bench``: the performance benchmark (docs/contracts.md), measured, never asserted in tests.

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
    """Measure; return ``(the bench JSON of docs/contracts.md, human text)``."""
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
    _ = simulate(warm, truth, np.array([0]))  # compile (or load) the numba kernels first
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
    """The IMU array's and the navigator's own throughput figures."""
    from cosim.sensors.imu import bench_imu

    return {"imu": bench_imu(), "navigator": bench_navigator()}


# --- the navigator alone -----------------------------------------------------------------------


def bench_navigator(seconds_r1: float = 20.0, seconds_r1000: float = 2.0) -> dict[str, float]:
    """Cost of the navigator per IMU step at R = 1 and R = 1000, and the single-run real-time factor.

    A level 70 m/s flight at 100 Hz with 3-IMU fused errors, 10 Hz covariance, 2 Hz fixes, in
    blocks of one fix interval (the loop's calling pattern). Returns
    ``{"step_us_r1", "run_step_us_r1000", "rtf_r1", "run_sim_s_per_s_r1000"}``.
    """
    out: dict[str, float] = {}
    _bench_once(1, 1.0)  # compile (or load) the numba kernels first
    for n_runs, seconds in ((1, seconds_r1), (1000, seconds_r1000)):
        wall, steps = _bench_once(n_runs, seconds)
        if n_runs == 1:
            out["step_us_r1"] = wall / steps * 1e6
            out["rtf_r1"] = seconds / wall
        else:
            out["run_step_us_r1000"] = wall / (steps * n_runs) * 1e6
            out["run_sim_s_per_s_r1000"] = n_runs * seconds / wall
    return out


def _bench_once(n_runs: int, seconds: float) -> tuple[float, int]:
    from cosim import geo
    from cosim.nav.fusion import fused_error_model
    from cosim.nav.navigator import Navigator
    from cosim.nav.params import InitialSigmas, NavigatorParams, initial_state_from_truth
    from cosim.scenario import ImuConfig
    from cosim.sensors.imu_model import ImuErrorModel, mounting_dcms

    dt, block = 0.01, 50
    lat, lon, h = np.radians(52.3), np.radians(10.6), 500.0
    # the default scenario's IMUs (the paper's Table I, cosim.authorities), 3 aligned, fused
    imu = fused_error_model(ImuErrorModel.from_config(ImuConfig()), mounting_dcms("aligned", 3))
    sig = InitialSigmas(
        np.ones(3), np.full(3, 0.1), np.full(3, 1e-3), np.full(3, 6.8e-3), np.full(3, 1e-3)
    )
    params = NavigatorParams(imu, 10.0, 0.9999, np.array([5.0, 0.0, -2.5]), sig)
    state, P0 = initial_state_from_truth(
        lat, lon, h, [70.0, 0.0, 0.0], [1, 0, 0, 0], n_runs, 1, sig
    )
    nav = Navigator(params, state, P0, 0.0)
    w_ie_b = geo.earth_rate_n(lat)  # level, north-bound: body = NED
    dth = np.broadcast_to(w_ie_b * dt, (n_runs, block, 3)).copy()
    dv = np.broadcast_to([0.0, 0.0, -geo.normal_gravity(lat, h) * dt], (n_runs, block, 3)).copy()
    cov = np.diag([0.5, 0.5, 1.0]) ** 2
    valid = np.ones(n_runs, dtype=bool)
    n_blocks = int(round(seconds / (block * dt)))
    t = time.perf_counter()
    R_N, R_E = geo.radii_of_curvature(lat)
    for _ in range(n_blocks):
        nav.propagate(dth, dv, dt)
        s = nav.state  # fix = the estimated antenna position (an accepted update, closed loop)
        l_n = np.einsum("rij,j->ri", geo.quat_to_dcm(s.q_nb), params.lever_arm_b_m)
        nav.update(
            s.lat_rad + l_n[:, 0] / (R_N + h),
            s.lon_rad + l_n[:, 1] / ((R_E + h) * np.cos(lat)),
            s.h_m - l_n[:, 2],
            cov,
            valid,
        )
    return time.perf_counter() - t, n_blocks * block
