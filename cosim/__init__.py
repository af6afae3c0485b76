"""cosim — flight-dynamics co-simulation for redundant inertial-aided GBAS.

Reproduces and extends Grosch, Belabbas & Meurer, "Redundant inertial-aided GBAS for civil
aviation" (NAVITEC 2010): JSBSim flies an approach to EDVE runway 26, K virtual MEMS IMUs corrupt
its specific force and angular rate, a GBAS emulator gives 2 Hz fixes with protection levels, and
the onboard navigator (strapdown + error-state EKF + VPL monitor) coasts through GPS outages.

Conventions (every module obeys these)
--------------------------------------
Frames
    ``i`` inertial, ``e`` ECEF (WGS-84), ``n`` local NED at the vehicle, ``b`` body (x forward,
    y right, z down), ``s1 … sK`` IMU sensor frames, ``a`` the approach frame of the FAS
    (x along track forward, y cross track *left*, z up; DO-253 / Annex 10 App. B 3.6.5.5.1).
Approach axes
    ``vert`` is up (above the glide path positive); ``xtrack``, the cross-track axis, is positive
    *right* of the FAS course (``xtrack = −y_a``), in every name that carries it (``err_xtrack_m``,
    ``tse_xtrack_m``, ``xtrack_dev_m``, ``u_xtrack_n``). ``lat`` is latitude only; DO-253's
    lateral quantities keep the standard's names (``sigma_lat_m``, ``lpl_m``, ``lal_m``).
DCMs and quaternions
    ``C_ab`` maps a vector from frame b to frame a (``C_nb``: body -> NED, ``v_n = C_nb @ v_b``).
    Quaternions are Hamilton, scalar first ``[w, x, y, z]``; ``q_nb`` is the rotation of ``C_nb``.
Units
    SI inside the code, angles in radians. A quantity's name ends in its unit (``h_m``,
    ``w_ib_b_radps``, ``f_b_mps2``, ``lat_rad``); degrees, knots, feet and mg appear only at the
    edges (scenario files, tables, telemetry) and are then named so (``lat_deg``, ``sigma_mg``).
    JSBSim's imperial properties are converted in ``cosim.flight`` and nowhere else.
Heights
    ``h_m`` is WGS-84 ellipsoidal height. MSL heights (telemetry) use the scenario's constant geoid
    undulation.
Time
    ``t_s``: simulated seconds since scenario start, the one clock. UTC, UNIX and GPS time are
    derived from the scenario's ``epoch_utc`` in ``cosim.timebase`` only.
Array axes
    Leading axes are the batch: runs ``R``, then IMUs ``K`` where present, then time ``T`` in
    stored series or blocks; the last axis holds vector or matrix components: ``(R, 3)``,
    ``(R, K, T, 3)``, ``(R, 15, 15)``. A single run is ``R = 1``. ``R`` names the run axis in
    shape docs only; in code the run count is ``n_runs`` and ``R`` is a measurement-noise
    covariance (inside the Kalman functions).
Sensor order
    Gyro before accelerometer in every sensor record (``ImuErrorModel(gyro, accel)``, the
    increments ``(dtheta, dv)``, fusion weights, FDI tests; telemetry follows the MAVLink
    messages' field order); the navigator's error state orders its biases as the states they
    drive (``δv`` then ``ψ``, so ``δb_a`` then ``δb_g``), and its process noise the same way.
Inertial increments
    Over the IMU interval ``[t_k, t_k+1]`` an IMU outputs ``dtheta = ∫ w_ib dt`` (rad) and
    ``dv = ∫ f dt`` (m/s), integrated in its own (rotating) sensor frame, as real IMUs do; the
    strapdown applies coning and sculling corrections.
Error state of the navigator (15 states, this order)
    ``[δp_n (N, E, D m), δv_n (m/s), ψ (attitude error, rad), δb_a (m/s²), δb_g (rad/s)]``,
    errors defined as estimate − truth (the navigator's ``P``; its filter adds the GBAS
    fix-error states and, for an IMU with a turn-on bias, turn-on bias states whose sum with
    ``δb_a``, ``δb_g`` these bias rows are: ``cosim.nav.ekf.StateLayout``).
Randomness
    ``cosim.rng.generator(seed, run, source, index)``: one stream per source instance and run.
Errors
    ``cosim.errors.InputError`` (exit status 2) for bad input, ``CosimError`` (exit 1) otherwise.

The public API (``cosim.api``; each heavy module is imported only when a function runs, so
``import cosim`` stays cheap)
    ``load_scenario(name_or_path=None, **overrides)`` -> ``Scenario``;
    ``run(scenario, runs=1, seed=None, out=None, progress=True)`` -> ``RunResult``
    (``.truth``, ``.gbas``, ``.nav``, ``.runs`` DataFrames, ``.summary``, ``.verdict``,
    ``.plot()``, ``.report(dir)``);
    ``campaign(scenario, runs=None, executor="local", scheduler=None, out=None)`` ->
    ``CampaignResult`` (``.cells``, ``.claims``, ``.runs``, ``.figures``, ``.summary``);
    ``replay(tlog, to=URL, speed=1.0)`` -> ``ReplayStats``.

References: Groves, *Principles of GNSS, Inertial and Multisensor Integrated Navigation Systems*,
2nd ed. (2013); RTCA DO-253 / ICAO Annex 10 Vol. I App. B; the paper above.
"""

import os as _os

# numpy's OpenBLAS keeps a thread per core that spins between calls. cosim's matrices are 3 × 3 to
# 24 × 24 and its parallelism is over processes (campaign workers), so those threads only burn
# CPU: a single run at R = 1 took 269 ms wall and 372 ms CPU with them, against 172 ms of each
# with one (docs/performance.md). A user's own setting, or numpy imported before cosim, wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# numpy asks Linux for transparent huge pages on each large array (madvise); where the kernel
# defragments such regions on demand (defrag = madvise, this machine's), a first touch can stall
# in memory compaction, and a campaign allocates its (R, E, …) records afresh each chunk: a
# 250-run chunk spent 167–184 ns system and 990–1110 ns user CPU per run·step with the huge
# pages, 53–86 and 840–1020 without (docs/performance.md). The same precedence as above.
_os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

__version__ = "0.1.0"

from cosim.api import (  # noqa: E402  (after the version: cosim.cli reads it first)
    CampaignResult,
    RunResult,
    campaign,
    load_scenario,
    replay,
    run,
    with_overrides,
)
from cosim.errors import CosimError, InputError  # noqa: E402

__all__ = [
    "CampaignResult",
    "CosimError",
    "InputError",
    "RunResult",
    "__version__",
    "campaign",
    "load_scenario",
    "replay",
    "run",
    "with_overrides",
]
