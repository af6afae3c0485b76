"""Strapdown mechanization: earth model, invariants and exact-increment truth consistency."""

from __future__ import annotations

import numpy as np
import pytest
from support import nav as sup
from support.nav import mechanize

from cosim import geo
from cosim.nav.strapdown import NavState


@pytest.fixture(scope="module")
def truth():
    return sup.synthetic_truth(duration_s=120.0)


def _errors(s: NavState, tr, k):
    dp = sup.ned_error(s.lat_rad, s.lon_rad, s.h_m, tr.lat_rad[k], tr.lon_rad[k], tr.h_m[k])
    return dp, s.v_n_mps - tr.v_n_mps[k], sup.attitude_error(s.q_nb, tr.q_nb[k])


def test_at_rest_on_the_earth_stays_at_rest_for_an_hour():
    # At rest, an IMU aligned with NED reads dθ = ω_ie^n dt and dv = −γ dt e_D exactly (normal
    # gravity includes the centrifugal term). One hour at 100 Hz must stay put: the only error
    # sources are rounding and the unstable vertical channel (which amplifies 1e-11 m/s²).
    lat, lon, h, dt, T = np.radians(52.3), np.radians(10.5), 150.0, 0.01, 360_000
    s = NavState.from_arrays(lat, lon, h, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    dth = np.broadcast_to(geo.earth_rate_n(lat) * dt, (1, T, 3))
    dv = np.broadcast_to([0.0, 0.0, -geo.normal_gravity(lat, h) * dt], (1, T, 3))
    with np.errstate(all="raise"):
        end = mechanize(s, dth, dv, dt)
    dp = sup.ned_error(end.lat_rad, end.lon_rad, end.h_m, lat, lon, h)[0]
    assert np.all(np.abs(dp[:2]) < 1e-3) and abs(dp[2]) < 1e-2, dp
    assert np.all(np.abs(end.v_n_mps) < 1e-5)
    assert np.all(np.abs(sup.attitude_error(end.q_nb, s.q_nb)) < 1e-9)


def test_exact_increments_of_a_manoeuvring_flight_reproduce_the_truth(truth):
    # 120 s of S-turns (bank ±20°), descent and deceleration, exact increments: the coning,
    # sculling, Coriolis, transport-rate and gravity terms must all be right. Measured 0.4 mm
    # horizontally, 1.3 mm vertically, 6e-9 rad; a missing term gives metres (e.g. Coriolis
    # 2Ω×v ≈ 0.01 m/s² is 70 m after 120 s, sculling ~cm, coning ~mm in this flight).
    s0 = NavState.from_arrays(
        truth.lat_rad[0], truth.lon_rad[0], truth.h_m[0], truth.v_n_mps[0], truth.q_nb[0]
    )
    with np.errstate(all="raise"):
        end = mechanize(s0, truth.dtheta_b_rad[None, 1:], truth.dv_b_mps[None, 1:], 0.01)
    dp, dv, psi = _errors(end, truth, -1)
    assert np.hypot(dp[0, 0], dp[0, 1]) < 0.005
    assert abs(dp[0, 2]) < 0.005
    assert np.all(np.abs(dv) < 1e-4)
    assert np.all(np.abs(psi) < 1e-7)


def test_blocks_with_previous_increments_equal_one_call(truth):
    s0 = NavState.from_arrays(
        truth.lat_rad[0], truth.lon_rad[0], truth.h_m[0], truth.v_n_mps[0], truth.q_nb[0]
    )
    dth, dv = truth.dtheta_b_rad[None, 1:1001], truth.dv_b_mps[None, 1:1001]
    one = mechanize(s0, dth, dv, 0.01)
    half = mechanize(s0, dth[:, :500], dv[:, :500], 0.01)
    two = mechanize(half, dth[:, 500:], dv[:, 500:], 0.01, dth[:, 499], dv[:, 499])
    for a, b in zip(
        (one.lat_rad, one.lon_rad, one.h_m, one.v_n_mps, one.q_nb),
        (two.lat_rad, two.lon_rad, two.h_m, two.v_n_mps, two.q_nb),
        strict=True,
    ):
        assert np.array_equal(a, b)


def test_batch_of_runs_equals_each_run_alone(truth):
    # 13 runs: runs 0-7 integrate in 8 vector lanes, 8-12 in 5 (cosim.lanes), a run
    # alone one at a time; odd runs turn at 0.3 rad/s, beyond the rotation vector's series
    # (|dθ| ≥ 1e-3 rad a step), in some steps, so a block mixes both branches lane by lane
    rng = np.random.default_rng(7)
    R, T = 13, 300
    s0 = NavState.from_arrays(
        truth.lat_rad[0] + rng.normal(0, 1e-6, R),
        truth.lon_rad[0],
        truth.h_m[0],
        truth.v_n_mps[0],
        truth.q_nb[0],
    )
    dth = truth.dtheta_b_rad[1 : T + 1] + rng.normal(0, 1e-5, (R, T, 3))
    dth[1::2, ::3, 2] += 0.3 * 0.01
    assert (np.linalg.norm(dth, axis=-1) >= 1e-3).any(axis=1)[1::2].all()
    dv = truth.dv_b_mps[1 : T + 1] + rng.normal(0, 1e-4, (R, T, 3))
    batch = mechanize(s0, dth, dv, 0.01)
    for i in range(R):
        alone = mechanize(s0.take([i]), dth[i : i + 1], dv[i : i + 1], 0.01)
        for a, b in zip(
            (alone.lat_rad, alone.lon_rad, alone.h_m, alone.v_n_mps, alone.q_nb),
            (batch.lat_rad, batch.lon_rad, batch.h_m, batch.v_n_mps, batch.q_nb),
            strict=True,
        ):
            assert np.array_equal(a, b[i : i + 1])


def test_input_state_is_not_changed_and_shapes_are_checked(truth):
    s0 = NavState.from_arrays(
        truth.lat_rad[0], truth.lon_rad[0], truth.h_m[0], truth.v_n_mps[0], truth.q_nb[0]
    )
    lat0 = s0.lat_rad.copy()
    mechanize(s0, truth.dtheta_b_rad[None, 1:11], truth.dv_b_mps[None, 1:11], 0.01)
    assert np.array_equal(s0.lat_rad, lat0)
    with pytest.raises(ValueError, match="shape"):
        mechanize(s0, truth.dtheta_b_rad[1:11], truth.dv_b_mps[1:11], 0.01)


@pytest.mark.slow
def test_jsbsim_truth_increments_through_the_strapdown_alone_stay_on_the_truth():
    # Truth consistency: the default 300 s approach flown by JSBSim (cosim.flight),
    # its error-free increments through mechanize alone, no aiding, must stay within 1 m
    # horizontally and 0.5 m vertically. Measured at 300 s: 0.5 mm horizontal, 3.0 mm vertical
    # (velocity 3e-6 m/s, attitude 6e-9 rad): the flight adapter and the mechanization agree on
    # frames, gravity, earth rate and the increment convention.
    from cosim.flight import fly
    from cosim.scenario import default_scenario

    tr = fly(default_scenario())
    dt = float(tr.t_s[1] - tr.t_s[0])
    assert tr.t_s[-1] >= 300.0 - 1e-9
    s0 = NavState.from_arrays(tr.lat_rad[0], tr.lon_rad[0], tr.h_m[0], tr.v_n_mps[0], tr.q_nb[0])
    with np.errstate(all="raise"):
        end = mechanize(s0, tr.dtheta_b_rad[None, 1:], tr.dv_b_mps[None, 1:], dt)
    dp, dv, psi = _errors(end, tr, -1)
    horizontal, vertical = float(np.hypot(dp[0, 0], dp[0, 1])), float(abs(dp[0, 2]))
    assert horizontal < 1.0 and vertical < 0.5, (horizontal, vertical)
    # far tighter in fact; a regression in either adapter or mechanization shows here first
    assert horizontal < 0.01 and vertical < 0.05, (horizontal, vertical)
