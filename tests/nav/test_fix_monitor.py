"""The airborne INS monitor of the GBAS fix: its statistics and thresholds, the navigator's
prediction it tests against, the window and the latch, and — over 200 seeded runs — its
detection of a ramp fault and its false-alarm rate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2, norm
from support import nav as sup

from cosim import sim
from cosim.metrics import run_statistics
from cosim.nav.fix_monitor import (
    FixMonitor,
    FixMonitorParams,
    FixTest,
    FixTestResult,
    approach_directions,
    axis_statistic,
    nis,
    threshold_for,
)
from cosim.nav.navigator import Navigator
from cosim.nav.params import InitialSigmas, NavigatorParams
from cosim.nav.strapdown import NavState
from cosim.scenario import default_scenario
from cosim.sensors.imu_model import ImuErrorModel, Sensor, SensorErrorModel

# --- statistics and thresholds --------------------------------------------------------------


def test_thresholds_are_the_stated_false_alarm_probability():
    p = 1e-3
    assert threshold_for(FixTest.VERTICAL, p) == pytest.approx(norm.isf(p / 2))
    assert threshold_for(FixTest.VERTICAL_LATERAL, p) == pytest.approx(norm.isf(p / 4))
    assert threshold_for(FixTest.CHI2, p) == pytest.approx(chi2.isf(p, 3))
    assert 2 * norm.sf(threshold_for(FixTest.VERTICAL, p)) == pytest.approx(p)


def test_directions_are_do253_vertical_and_right_of_course():
    gpa, course = math.radians(3.0), math.radians(264.75)
    a_v, a_l = approach_directions(course, gpa)
    up = np.array([0.0, 0.0, -1.0])
    along = np.array([math.cos(course), math.sin(course), 0.0])  # forward on the FAS
    assert a_v @ up == pytest.approx(1.0)
    assert a_v @ along == pytest.approx(math.tan(gpa))  # s_vert = s_v + s_x·tan(GPA)
    right = np.array([-math.sin(course), math.cos(course), 0.0])
    assert a_l @ right == pytest.approx(1.0) and a_l @ along == pytest.approx(0.0, abs=1e-15)


def test_axis_statistic_and_nis_against_hand_values():
    S = np.array([[[4.0, 0.0, 0.0], [0.0, 9.0, 0.0], [0.0, 0.0, 0.25]]])
    nu = np.array([[2.0, -3.0, 1.0]])
    assert axis_statistic(nu, S, [0.0, 0.0, -1.0])[0] == pytest.approx(-2.0)  # −1 / 0.5
    assert axis_statistic(nu, S, [1.0, 1.0, 0.0])[0] == pytest.approx(-1.0 / math.sqrt(13.0))
    assert nis(nu, S)[0] == pytest.approx(1.0 + 1.0 + 4.0)
    assert np.isnan(nis(np.full((1, 3), np.nan), S)[0])


def _params(test=FixTest.VERTICAL, window=4, exclude=True, p=1e-3) -> FixMonitorParams:
    return FixMonitorParams(test, p, window, exclude, math.radians(264.75), math.radians(3.0))


def _result(z_v) -> FixTestResult:
    z = np.asarray(z_v, dtype=float)
    return FixTestResult(z, np.zeros_like(z), z**2)


def test_window_sums_the_last_n_tests_and_a_detection_latches():
    p = _params()
    mon, k = FixMonitor(p, 2), p.threshold  # k = 3.29 at 1e-3
    fix = np.ones(2, dtype=bool)
    z = 0.5 * k  # run 0: half the threshold every epoch; run 1: nothing
    outs = [mon.step(float(i), fix, _result([z, 0.0])) for i in range(4)]
    assert all(o.use.all() for o in outs[:3]) and np.isnan(outs[2].window_ratio).all()
    # the fourth test fills the window: 4 × k/2 / √4 = k → ratio 1, not beyond: no alarm
    assert outs[3].window_ratio[0] == pytest.approx(1.0) and not outs[3].alarm.any()
    o = mon.step(4.0, fix, _result([0.6 * k, 0.0]))  # (3·0.5 + 0.6)/2 = 1.05
    assert o.window_ratio[0] == pytest.approx(1.05) and list(o.alarm) == [True, False]
    assert mon.detect_s[0] == 4.0 and np.isnan(mon.detect_s[1])
    o = mon.step(5.0, fix, _result([0.0, 0.0]))  # run 0 stays out for the rest of the approach
    assert list(o.use) == [False, True] and list(o.excluded) == [True, False]
    assert list(mon.counts()[0]) == [6, 0, 3, 1]  # tests, alarms, window tests, window alarms


def test_observe_only_counts_alarms_but_excludes_nothing():
    mon = FixMonitor(_params(window=0, exclude=False), 1)
    o = mon.step(0.0, np.ones(1, dtype=bool), _result([10.0]))
    assert o.alarm[0] and o.use[0] and not o.excluded[0] and mon.detect_s[0] == 0.0


# --- the navigator's prediction of the fix -----------------------------------------------------


@pytest.fixture(scope="module")
def truth():
    return sup.synthetic_truth(duration_s=20.0)


def _navigator(truth, R=3) -> Navigator:
    one = np.ones(3)
    imu = ImuErrorModel(
        SensorErrorModel(Sensor.GYRO, one * 5e-4, one * 1e-3, one * 300.0),
        SensorErrorModel(Sensor.ACCEL, one * 5.7e-3, one * 6.8e-3, one * 100.0),
    )
    sig = InitialSigmas(one, one * 0.1, one * 1e-3, one * 6.8e-3, one * 1e-3)
    params = NavigatorParams(imu, 10.0, 0.9999, np.array([5.0, 0.0, -2.5]), sig, 100.0)
    k = 0
    arrays = (truth.lat_rad[k], truth.lon_rad[k], truth.h_m[k], truth.v_n_mps[k], truth.q_nb[k])
    state = NavState.from_arrays(*(np.broadcast_to(a, (R, *np.shape(a))) for a in arrays))
    return Navigator(params, state, sig.covariance(), 0.0)


def test_predict_fix_is_the_update_innovation_and_changes_nothing(truth):
    """ν and S of ``predict_fix`` give the update's NIS, and an update after it is bit for bit
    the update alone: the monitor observes without touching the navigation."""
    R, k = 3, 150
    a, b = _navigator(truth, R), _navigator(truth, R)
    for nav in (a, b):
        nav.propagate(
            np.tile(truth.dtheta_b_rad[1 : k + 1], (R, 1, 1)),
            np.tile(truth.dv_b_mps[1 : k + 1], (R, 1, 1)),
            0.01,
        )
    cov = np.diag([0.3, 0.4, 0.6]) ** 2
    rng = np.random.default_rng(7).standard_normal((R, 3))
    fix = sup.antenna_fix(
        truth.lat_rad[k], truth.lon_rad[k], truth.h_m[k], truth.q_nb[k], [5.0, 0.0, -2.5], cov, rng
    )
    ok = np.ones(R, dtype=bool)
    pred = a.predict_fix(*fix, cov, ok)
    res_a, res_b = a.update(*fix, cov, ok), b.update(*fix, cov, ok)
    np.testing.assert_array_equal(pred.innovation_ned_m, res_a.innovation_ned_m)
    np.testing.assert_allclose(nis(pred.innovation_ned_m, pred.S_ned_m2), res_a.nis, rtol=1e-10)
    np.testing.assert_array_equal(res_a.nis, res_b.nis)
    for name in ("lat_rad", "lon_rad", "h_m", "v_n_mps", "q_nb"):
        np.testing.assert_array_equal(getattr(a.state, name), getattr(b.state, name))
    np.testing.assert_array_equal(a.P, b.P)
    S = pred.S_ned_m2
    assert np.all(np.linalg.eigvalsh(S) > 0) and np.allclose(S, np.swapaxes(S, 1, 2))


# --- in the loop --------------------------------------------------------------------------------


def _scenario(count=3, duration_s=300.0, threats=(), gbas=None, **integrity):
    mounting = "single" if count == 1 else "aligned"
    return default_scenario().with_updates(
        {
            "scenario": {"duration_s": duration_s},
            "imu": {"count": count, "mounting": mounting},
            "gbas": {"outages": [], "threats": list(threats), **(gbas or {})},
            "integrity": {"ins_monitor": True, **integrity},
        }
    )


def test_monitor_without_alarms_leaves_the_navigation_bit_identical_and_batch_invariant():
    sc = _scenario(duration_s=40.0)
    truth = sim.prepare_truth(sc)
    on, _ = sim.simulate(sc, truth, np.arange(4))
    off, _ = sim.simulate(
        sc.with_updates({"integrity": {"ins_monitor": False}}), truth, np.arange(4)
    )
    assert on.ins_tests[:, 0].min() == 81 and on.ins_tests[:, 1].sum() == 0
    np.testing.assert_array_equal(on.err_ned_m, off.err_ned_m)
    np.testing.assert_array_equal(on.vpl_m, off.vpl_m)
    alone, _ = sim.simulate(sc, truth, np.array([2]))
    np.testing.assert_array_equal(alone.fix_test_ratio[0], on.fix_test_ratio[2])
    np.testing.assert_array_equal(alone.window_test_ratio[0], on.window_test_ratio[2])


RAMP_MPS = 0.5  # on the highest satellite (s_vert ≈ −1.4): the fix passes the VAL ≈ 64 s later


@pytest.mark.slow
def test_a_ramp_that_reaches_the_val_is_detected_and_alerted_in_time_in_99_percent():
    """K = 3, 200 runs, a 0.5 m/s ramp from 100 s. A run succeeds when the monitor alarms
    before the faulty fix's error passes an alert limit, the alert (PL > AL, coasting) comes
    no later than that, and no epoch is hazardously misleading. Measured: 200 of 200, detected
    0.5–1.0 s after the onset, alerted 24.8–25.3 s after it, the fix beyond the VAL at 63.5 s."""
    ramp = {"kind": "ranging", "satellite": "highest-elevation", "ramp_mps": RAMP_MPS}
    sc = _scenario(duration_s=200.0, threats=[{**ramp, "start_s": 100.0}])
    st = run_statistics(sim.simulate(sc, sim.prepare_truth(sc), np.arange(200))[0])
    assert np.isfinite(st.fix_beyond_al_s).all()  # the fault does reach the alert limit
    in_time = ~(st.threat_alert_s > st.fix_beyond_al_s) & np.isfinite(st.threat_alert_s)
    ok = st.detected_before_al & in_time & (st.threat_hmi_epochs == 0)
    assert ok.mean() >= 0.99
    assert not st.ins_false_alarm.any()
    off = run_statistics(
        sim.simulate(
            sc.with_updates({"integrity": {"ins_monitor": False}}),
            sim.prepare_truth(sc),
            np.arange(20),
        )[0]
    )
    # without the monitor the same ramp is HMI in 17 of 20 runs (the navigator's own χ² gate and
    # its covariance in the PL save the others, by coasting into an alert)
    assert (off.threat_hmi_epochs > 0).mean() >= 0.75


@pytest.mark.slow
def test_fault_free_false_alarm_rate_is_the_stated_probability():
    """K = 3, 200 runs, errors exactly as broadcast (``error_fraction = 1``), observe only, the
    default vertical test at p = 1e-3 per test. The per-fix tests are independent (the
    innovations of the consistent filter are white: lag-1 correlation 0.006), so their count is
    binomial: 120 200 tests, 120.2 expected, σ 11.0, band ±3σ. Window sums overlap, so only
    disjoint windows (every N-th) are counted: 12 000 tests, 12 expected, ±3σ = ±10.4.
    Measured: 102 per-fix alarms (−1.6σ: S is a little conservative, σ ratio 0.99), 12 in
    disjoint windows; K = 1 gives 102 and 14."""
    p = 1e-3
    sc = _scenario(
        ins_monitor_exclude=False, ins_monitor_p_false_alarm=p, gbas={"error_fraction": 1.0}
    )
    s, _ = sim.simulate(sc, sim.prepare_truth(sc), np.arange(200))
    tests, alarms = int(s.ins_tests[:, 0].sum()), int(s.ins_tests[:, 1].sum())
    assert tests == 200 * 601
    assert abs(alarms - p * tests) <= 3 * math.sqrt(tests * p * (1 - p))
    N = sc.integrity.ins_monitor_window_s * sc.gbas.update_rate_hz
    w = np.stack([row[np.isfinite(row)][:: int(N)] for row in s.window_test_ratio])
    n_w, k_w = w.size, int((w > 1.0).sum())
    assert abs(k_w - p * n_w) <= 3 * math.sqrt(n_w * p * (1 - p))


def test_detection_exclusion_and_alert_reach_nav_parquet_and_the_summary():
    """A 1 m/s ramp from 100 s, 2 runs: detected at the first or second fix, every later fix
    kept out (fix_excluded in nav.parquet), and the summary's threat entries say so."""
    from cosim.metrics import nav_table, summarize_runs

    ramp = {"kind": "ranging", "satellite": "highest-elevation", "ramp_mps": 1.0, "start_s": 100.0}
    sc = _scenario(duration_s=160.0, threats=[ramp])
    s, _ = sim.simulate(sc, sim.prepare_truth(sc), np.arange(2))
    nav = nav_table(s)
    assert {"fix_excluded", "fix_test_ratio", "window_test_ratio"} <= set(nav.columns)
    out = nav[nav.fix_excluded]
    assert out.t_s.min() in (100.0, 100.5) and len(out) == 2 * ((160.0 - out.t_s.min()) * 2 + 1)
    assert (nav.fix_test_ratio.notna() == (nav.t_s * 2 % 1 == 0)).all()  # tested at 2 Hz
    summary = summarize_runs(run_statistics(s))
    assert summary["ins_detected_runs"] == 2 and summary["time_to_detect_s"]["max"] <= 0.5
    assert summary["ins_false_alarm_runs"] == 0 and summary["threat_hmi_epochs"] == 0
