"""``cosim bench``: the performance benchmark (docs/contracts.md), measured, never asserted in tests.

Figures for the default scenario on this machine (docs/performance.md says what each measures):
``cosim warmup`` and ``cosim run`` as whole processes (the install's warm-up, the first run after
it, a warm run, a first run without the warm-up, and the peak memory at R = 1000 and 10,000), truth generation time (JSBSim, uncached), the single-run real-time factor
(K = 3, full navigator and monitor, no telemetry), Monte-Carlo throughput (run·simulated-seconds
per wall second, truth flown once, all cores) with its CPU cost per run·IMU step, each stage's
CPU cost per run·step at R = 1000, peak memory; plus the IMU array's and the navigator's own
throughput.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.errors import CosimError

if TYPE_CHECKING:
    from cosim.scenario import Scenario

MEMORY_RUNS = (1000, 10_000)  # `cosim run --runs N` whose peak memory is measured
STAGE_RUNS, STAGE_DURATION_S = 1000, 30.0  # the profiled batch of the stage costs
WARM_REPEATS = 3  # warm `cosim run`s, their median reported (one varies by 30 % on a shared VM)
SINGLE_REPEATS = 3  # the single run's steady state: the best of this many after the first


def _peak_rss_mib() -> float:
    """Peak resident memory of this process and of its finished children [MiB] (Linux: KiB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024.0


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def campaign_throughput(sc: Scenario, truth: Any, runs: int, workers: int) -> float:
    """Monte-Carlo throughput of ``sc`` as it stands: ``runs × duration_s / wall time``
    [run · simulated s per wall s] of its runs on a local pool of ``workers`` processes, in the
    chunks a one-cell campaign would plan, pool start included; nothing is written."""
    from cosim.study.cells import Cell, CellKind, ChunkTask, plan_chunks
    from cosim.study.chunk import ChunkFailure
    from cosim.study.executors import run_local

    outage_s = sc.gbas.outages[0].duration_s if sc.gbas.outages else 0.0
    cell = Cell("bench", sc.imu.count, sc.imu.mounting, CellKind.SWEEP, outage_s)
    chunks = plan_chunks(runs, sc.campaign.chunk_runs, 1, workers)
    t0 = time.perf_counter()
    for outcome in run_local([ChunkTask(cell, sc, c) for c in chunks], truth, workers):
        if isinstance(outcome, ChunkFailure):
            raise CosimError(f"benchmark: {outcome.describe()}")
    return runs * sc.scenario.duration_s / (time.perf_counter() - t0)


def run_bench(runs: int = 1000, duration_s: float | None = None) -> tuple[dict[str, Any], str]:
    """Measure; return ``(the bench JSON of docs/contracts.md, human text)``."""
    from cosim.flight import fly
    from cosim.scenario import default_scenario
    from cosim.sim import simulate
    from cosim.warmup import warm_kernels

    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        start = bench_start(Path(tmp))  # first, while this process has no child yet

    sc = default_scenario()
    if duration_s is not None:
        sc = sc.with_updates({"scenario": {"duration_s": duration_s}, "gbas": {"outages": []}})
    t0 = time.perf_counter()
    truth = fly(sc)
    truth_s = time.perf_counter() - t0

    warm_kernels()  # every kernel compiled (or loaded) first, as `cosim warmup` does: a shorter
    # run misses the FDI's steady-state kernel (its baseline is full after 11 s), whose compile
    # then fell in the measured run (98x instead of 300x on a 2 GHz AVX2 machine)
    single_s = []  # the process's first run, then SINGLE_REPEATS more (the steady state): the
    for _ in range(1 + SINGLE_REPEATS):  # first pays each memoised window variance, each
        t0 = time.perf_counter()  # kernel's first dispatch and numpy's first allocations
        simulate(sc, truth, np.array([0]))
        single_s.append(time.perf_counter() - t0)

    workers = os.cpu_count() or 1
    cpu0, t0 = _children_cpu_s(), time.perf_counter()
    throughput = campaign_throughput(sc, truth, runs, workers)
    campaign_s, campaign_cpu_s = time.perf_counter() - t0, _children_cpu_s() - cpu0
    steps = runs * round(sc.scenario.duration_s * sc.imu.rate_hz)
    out: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        **start,
        "truth_s": truth_s,
        "single_run_rtf": sc.scenario.duration_s / min(single_s[1:]),
        "single_run_first_rtf": sc.scenario.duration_s / single_s[0],
        "campaign_runs": runs,
        "campaign_run_sim_s_per_s": throughput,
        "campaign_wall_s": campaign_s,
        "campaign_cpu_ns_per_run_step": campaign_cpu_s / steps * 1e9,
        "peak_rss_mib": _peak_rss_mib(),
        "duration_s": sc.scenario.duration_s,
        "stages_ns_per_run_step": stage_costs(sc, truth),
    }
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        out["run_peak_rss_mib"] = bench_run_memory(Path(tmp))
    out.update(_stage_benches())
    stages = ", ".join(f"{k} {v:.0f}" for k, v in out["stages_ns_per_run_step"].items())
    memory = ", ".join(f"R = {k}: {v:.0f} MiB" for k, v in out["run_peak_rss_mib"].items())
    text = "\n".join(
        [
            f"cosim bench on {out['cpu_count']} cores, default scenario ({sc.scenario.duration_s:g} s, "
            f"K = {sc.imu.count}, IMU {sc.imu.rate_hz:g} Hz)",
            f"  cosim warmup (install)        {out['warmup_s']:8.2f} s wall",
            f"  cosim run, first after it     {out['cold_run_s']:8.2f} s wall",
            f"  cosim run, warm               {out['warm_run_s']:8.2f} s wall",
            f"  cosim run, no warmup          {out['uncached_run_s']:8.2f} s wall",
            f"  truth (JSBSim, uncached)      {truth_s:8.2f} s",
            f"  single run                    {out['single_run_rtf']:8.0f} x real time "
            f"(the process's first: {out['single_run_first_rtf']:.0f} x)",
            f"  campaign, {runs} runs       {throughput:8.0f} run·sim-s per wall s ({campaign_s:.1f} s, "
            f"{out['campaign_cpu_ns_per_run_step']:.0f} ns CPU per run·step)",
            f"  peak memory                   {out['peak_rss_mib']:8.0f} MiB",
            f"  cosim run peak memory         {memory}",
            f"  stages at R = {STAGE_RUNS} [ns CPU per run·step]: {stages}",
        ]
    )
    return out, text


# --- cosim run as whole processes ----------------------------------------------------------------


def whole_run(args: list[str], env: dict[str, str], workdir: Path) -> dict[str, float]:
    """``python -m cosim run ARGS`` as a whole process (with its progress bar, as the README's
    command runs): :func:`whole_command`."""
    return whole_command(["run", *args], env, workdir)


def whole_command(args: list[str], env: dict[str, str], workdir: Path) -> dict[str, float]:
    """``python -m cosim ARGS`` as a whole process: wall [s], CPU (user + sys) [s] and its peak
    resident memory [MiB], from the operating system's accounting of that child alone."""

    err = workdir / "stderr.txt"
    cmd = [sys.executable, "-m", "cosim", *args]
    with err.open("wb") as stderr:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        last = (err.read_text(errors="replace").strip().splitlines() or ["?"])[-1]
        raise CosimError(f"benchmark: cosim {' '.join(args)} failed: {last}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "rss_mib": ru.ru_maxrss / 1024.0}


def _env(tmp: Path) -> dict[str, str]:
    """This environment with numba's and cosim's caches in ``tmp`` (empty until a run fills them)."""
    return {
        **os.environ,
        "NUMBA_CACHE_DIR": str(tmp / "numba"),
        "COSIM_CACHE_DIR": str(tmp / "cosim"),
    }


def bench_start(tmp: Path) -> dict[str, float]:
    """The start as a new user sees it (docs/performance.md): an install ends with ``cosim
    warmup`` (README), here on an empty kernel cache; then the first default ``cosim run``
    (the truth cache empty: JSBSim flown) and the same again (both caches warm); and, apart, a
    first ``cosim run`` without the warm-up (both caches empty: every kernel compiled in it)."""
    installed, bare = _env(tmp / "installed"), _env(tmp / "bare")
    figures = {
        "warmup": whole_command(["warmup"], installed, tmp),
        "cold_run": whole_run(["--out", str(tmp / "cold")], installed, tmp),
    }
    warm = [whole_run(["--out", str(tmp / "warm")], installed, tmp) for _ in range(WARM_REPEATS)]
    figures["uncached_run"] = whole_run(["--out", str(tmp / "uncached")], bare, tmp)
    out = {}
    for name, f in figures.items():
        out[f"{name}_s"], out[f"{name}_cpu_s"] = f["wall_s"], f["cpu_s"]
    out["warm_run_s"] = float(np.median([f["wall_s"] for f in warm]))
    out["warm_run_cpu_s"] = float(np.median([f["cpu_s"] for f in warm]))
    return out


def bench_run_memory(tmp: Path, runs: tuple[int, ...] = MEMORY_RUNS) -> dict[str, float]:
    """Peak resident memory [MiB] of ``cosim run --runs N`` (default scenario, warm caches)."""
    env = _env(tmp)
    whole_run(["--out", str(tmp / "warm-up")], env, tmp)
    out = {}
    for n in runs:
        d = tmp / f"runs-{n}"
        out[str(n)] = whole_run(["--runs", str(n), "--out", str(d)], env, tmp)["rss_mib"]
        for f in d.iterdir():  # the run's files (GBs at 10,000 runs) go before the next
            f.unlink()
    return out


# --- where a batch's time goes ---------------------------------------------------------------------

# stage: the (file suffix, function) pairs whose cumulative CPU times add up to the stage's
_STAGES = {
    "imu": [("sensors/imu.py", "sample")],
    "fdi": [("nav/fdi.py", "step")],
    "fusion": [  # + lever arms
        ("nav/fusion.py", "fuse"),
        ("nav/fusion.py", "fuse_sensor"),
        ("nav/fusion.py", "refer"),
    ],
    "propagate": [("nav/navigator.py", "propagate")],  # strapdown + covariance
    "covariance": [("nav/navigator.py", "_propagate_covariance")],
    "update": [("nav/navigator.py", "update")],
    "fix_monitor": [("cosim/sim.py", "_monitor_fixes")],
    "alert_limits": [("cosim/sim.py", "at_point")],
    "integrity": [("nav/integrity.py", "steps")],
    "record": [("cosim/epochs.py", "take"), ("cosim/epochs.py", "flush")],  # less the two above
    "errors": [("cosim/series.py", "form_series")],
    # once per run, not per step: amortized over the profiled duration
    "setup": [("cosim/sim.py", "_make_stages"), ("cosim/sim.py", "gbas_fixes")],
}


def stage_costs(
    sc: Any, truth: Any, runs: int = STAGE_RUNS, duration_s: float = STAGE_DURATION_S
) -> dict[str, float]:
    """CPU time per run·IMU step [ns] of each stage of the loop for ``runs`` runs of ``sc``
    shortened to ``duration_s`` (a stage's cost per run·step does not depend on the duration):
    the cumulative CPU time of the stage's function under a profiler (whose overhead is per
    call, negligible at R = 1000); a stage's function called by another of the same stage counts
    once. ``strapdown`` is ``propagate`` less ``covariance``; the strapdown of the segment that
    ends a covariance interval, which the navigator runs in the covariance epoch's kernel call
    (``segment_and_epoch``), is profiled as its two kernels and counted as strapdown. ``other``
    the rest of the loop (the truth blocks, the heading aid, the per-epoch glue); ``setup`` (the
    stages and the GBAS fixes of each run) is per run, amortized over ``duration_s``."""
    from cosim.nav._kernels import propagate as kernels
    from cosim.sim import simulate

    short = sc.with_updates({"scenario": {"duration_s": duration_s}, "gbas": {"outages": []}})
    simulate(short.with_updates({"scenario": {"duration_s": 1.0}}), truth, np.arange(runs))
    prof = cProfile.Profile(time.process_time)
    one_call = kernels.segment_and_epoch  # profiled as its two kernels (the same arithmetic)
    kernels.segment_and_epoch = _segment_then_epoch  # type: ignore[assignment]  # two calls
    try:
        prof.runcall(simulate, short, truth, np.arange(runs))
    finally:
        kernels.segment_and_epoch = one_call
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    steps = runs * round(duration_s * sc.imu.rate_hz)
    cum: dict[str, float] = dict.fromkeys(_STAGES, 0.0)
    total = 0.0
    for (path, _, name), (_, _, _, ct, callers) in stats.items():
        for stage, functions in _STAGES.items():
            if _listed(functions, path, name):
                nested = sum(
                    c[3] for (cp, _, cn), c in callers.items() if _listed(functions, cp, cn)
                )
                cum[stage] += ct - nested
        if name == "strapdown_segment":  # within the covariance epoch's call: strapdown
            cum["covariance"] -= sum(
                c[3] for (_, _, cn), c in callers.items() if cn == "_segment_then_epoch"
            )
        if name == "simulate" and path.endswith("cosim/sim.py"):
            total = ct
    cum["strapdown"] = cum["propagate"] - cum["covariance"]
    cum["record"] -= cum["alert_limits"] + cum["integrity"]  # formed within the chunk's flush
    del cum["propagate"]
    cum["other"] = total - sum(cum.values())
    cum["total"] = total
    return {k: v / steps * 1e9 for k, v in cum.items()}


def _listed(functions: list[tuple[str, str]], path: str, name: str) -> bool:
    return any(name == fn and path.endswith(suffix) for suffix, fn in functions)


def _segment_then_epoch(*args: Any) -> tuple[int, int]:
    """``propagate.segment_and_epoch`` as its two kernels, for :func:`stage_costs`."""
    from cosim.nav._kernels import propagate as kernels

    segment, epoch = args[:9], args[9:]
    nav, f_n_sum = epoch[1:6], epoch[10]  # lat … q, the specific-force sum
    kernels.strapdown_segment(*nav, *segment, f_n_sum)  # type: ignore[call-arg]
    r, i = kernels.covariance_epoch(*epoch)
    return int(r), int(i)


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
        l_n = nav.antenna_lever_arm_n_m
        nav.update(
            s.lat_rad + l_n[:, 0] / (R_N + h),
            s.lon_rad + l_n[:, 1] / ((R_E + h) * np.cos(lat)),
            s.h_m - l_n[:, 2],
            cov,
            valid,
        )
    return time.perf_counter() - t, n_blocks * block
