"""Acceptance tests driven by the shipped scenario files."""

import warnings

import numpy as np
import pytest
from support.scenarios import squeezed

import cosim
from cosim import approach
from cosim.metrics import run_statistics
from cosim.runner import run_scenario
from cosim.scenario import load_scenario, shipped_scenarios
from cosim.sim import prepare_truth, simulate

SMOKE_S = 4.0  # simulated seconds of each shipped scenario in the smoke test


@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_every_shipped_scenario_runs_a_few_seconds_cleanly(path):
    """A few simulated seconds of each scenario, its outages and faults inside them, with
    floating-point traps on and warnings as errors."""
    short = squeezed(load_scenario(path), SMOKE_S)
    with np.errstate(all="raise"), warnings.catch_warnings():
        warnings.simplefilter("error")
        result = cosim.run(short, runs=2, progress=False)
    assert result.nav["t_s"].max() == pytest.approx(SMOKE_S)
    assert np.isfinite(result.nav[["err_n_m", "err_e_m", "err_d_m"]].to_numpy()).all()
    if short.gbas.outages:  # the outages were flown: no fix in them, the navigator coasted
        gbas = result.gbas[result.gbas.run == 0]
        inside = (gbas.t_s >= 1.0) & (gbas.t_s < 1.5)
        assert not gbas.available[inside].any() and gbas.available[gbas.t_s < 1.0].all()


@pytest.mark.slow
def test_30s_outage_alerts_before_the_vertical_error_reaches_val():
    sc = load_scenario("edve-rwy26-outage30")
    truth = prepare_truth(sc)
    series, _ = simulate(sc, truth, np.arange(20))
    stats = run_statistics(series)
    t = series.t_s
    coast = (t >= 250.0) & (t < 280.0)
    for r in range(series.runs.size):
        alert = np.flatnonzero(series.vpl_alert[r] & coast)
        assert alert.size, f"run {r}: no VPL alert in a 30 s outage"
        over = np.flatnonzero((np.abs(series.err_vert_m[r]) > series.val_m[r]) & coast)
        t_alert = t[alert[0]]
        if over.size:
            assert t_alert < t[over[0]], f"run {r}: alert at {t_alert} s after error > VAL"
    tta = stats["time_to_alert_s"]
    assert tta.notna().all() and (tta > 0).all()
    print(f"time to alert after the outage start: {tta.min():.1f}–{tta.max():.1f} s")


@pytest.mark.slow
def test_imu_fault_is_isolated_and_integrity_kept():
    sc = load_scenario("edve-rwy26-imu-fault")
    result = cosim.run(sc, runs=10, progress=False)
    stats = result.runs
    # detected within 1 s of the step at 100 s, IMU 1 isolated in every run
    assert ((stats["fdi_alarm_s"] >= 100.0) & (stats["fdi_alarm_s"] <= 101.0)).all()
    assert (stats["excluded_imu"] == 1).all()
    (cfg,) = result.summary["configs"].values()
    assert cfg["mi_epochs"] == 0 and cfg["hmi_epochs"] == 0
    assert (stats["bridged"]).all()


@pytest.mark.slow
def test_closed_loop_stays_stabilized():
    sc = load_scenario("edve-rwy26-closed-loop")
    result = run_scenario(sc, runs=1)  # the flown truth block: airspeed and attitude too
    flown = result.truth
    fas = approach.Fas.from_config(sc.approach)
    dev = approach.deviations(fas, flown.lat_rad, flown.lon_rad, flown.h_m)
    low = (dev.h_above_ltp_m < 1000 * 0.3048) & (dev.dist_to_ltp_m > 0.0)  # to the threshold
    assert low.any()
    # stabilized below 1000 ft: within one dot vertically and laterally, speed ±10 kt, bank ±15°
    assert np.all(np.abs(dev.vert_dev_m[low]) <= dev.vert_dot_m[low])
    assert np.all(np.abs(dev.xtrack_dev_m[low]) <= dev.xtrack_dot_m[low])
    assert np.all(
        np.abs(flown.airspeed_kcas[low] - sc.aircraft.resolved.approach.speed_kcas) <= 10.0
    )
    assert np.all(np.abs(np.degrees(flown.euler_rad[low, 0])) <= 15.0)
    (cfg,) = result.summary["configs"].values()
    assert cfg["mi_epochs"] == 0
