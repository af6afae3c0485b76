"""One IMU against three through one GPS outage: the question of Grosch et al. (2010).

The default EDVE runway 26 approach with a 15 s GBAS outage at 200 s, flown once; RUNS
Monte-Carlo runs of the sensors, the navigator and the monitor for each IMU count (the same
runs: run i uses the same random streams for K = 1 and K = 3). Prints, per count, the largest
horizontal error and VPL of each run's outage (mean ± standard error over the runs), then the
ratio K = 1 / K = 3 of the errors (white accelerometer noise alone would give √3 ≈ 1.7).

    python examples/compare_imu_counts.py [RUNS]
"""

import sys

import cosim

RUNS = int(sys.argv[1]) if len(sys.argv) > 1 else 20
OUTAGE = [{"start_s": 200.0, "duration_s": 15.0}]

err_h_m = {}
for k in (1, 3):
    sc = cosim.load_scenario("edve-rwy26", **{"imu.count": k, "gbas.outages": OUTAGE})
    result = cosim.run(sc, runs=RUNS, progress=False)
    err, vpl = result.runs["coast_err_h_max_m"], result.runs["coast_vpl_max_m"]
    err_h_m[k] = err.mean()
    print(
        f"K = {k}: horizontal error in the outage {err.mean():.2f} ± {err.sem():.2f} m, "
        f"VPL {vpl.mean():.2f} m ({RUNS} runs); {result.verdict}"
    )
print(f"improvement factor K = 1 / K = 3: {err_h_m[1] / err_h_m[3]:.2f}")
