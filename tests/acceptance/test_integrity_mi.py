"""No misleading information on seeded default-scenario runs with the ekf method."""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.nav import scoring as ig

RUNS = 40  # × 3001 epochs (300 s at 10 Hz) = 120 040 run-epochs ≥ 1e5


@pytest.mark.slow
def test_ekf_monitor_gives_no_misleading_information_and_grows_through_the_outage() -> None:
    sc = cosim.load_scenario(**{"integrity.method": "ekf"})
    assert any(o.duration_s >= 10.0 for o in sc.gbas.outages)  # the scheduled 10 s outage
    with np.errstate(all="raise"):
        res = cosim.run(sc, runs=RUNS, progress=False)
    nav = res.nav
    assert len(nav) >= 100_000  # measured: 120 040
    # scored at the protected point (the CG), DO-253 vertical, alert limits at its estimate
    s = ig.score_epochs(
        nav.err_vert_m, nav.err_xtrack_m, nav.vpl_m, nav.lpl_m, nav.val_m, nav.lal_m
    )
    assert s.counts.mi_epochs == 0 and s.counts.hazardous == 0
    assert s.counts.epochs == len(nav)
    # the PL bounds the error with margin: measured max |err|/PL 0.43 vertical, 0.88 lateral
    assert np.max(np.abs(nav.err_vert_m) / nav.vpl_m) < 1.0
    t = nav.t_s.to_numpy().reshape(RUNS, -1)[0]
    avail = nav.gbas_available.to_numpy().reshape(RUNS, -1)
    vpl = nav.vpl_m.to_numpy().reshape(RUNS, -1)
    lpl = nav.lpl_m.to_numpy().reshape(RUNS, -1)
    val = nav.val_m.to_numpy().reshape(RUNS, -1)
    reps = ig.outage_reports(t, avail, vpl, val, min_duration_s=5.0)  # not the 2 Hz fix gaps
    assert len(reps) == RUNS and all(r.bridged for r in reps)  # one 10 s outage per run
    for rep in reps:
        inside = (t >= rep.start_s) & (t < rep.start_s + rep.duration_s)
        assert np.all(np.diff(vpl[rep.run, inside]) >= 0.0)  # eq. (5): monotone while coasting
        assert np.all(np.diff(lpl[rep.run, inside]) >= 0.0)
        assert vpl[rep.run, inside][-1] > vpl[rep.run, inside][0]
