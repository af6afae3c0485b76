"""The navigator stage: statistical consistency, coasting, batch invariance, guard, lever arm."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2
from support import nav as sup

from cosim import geo
from cosim.bench import bench_navigator
from cosim.errors import CosimError
from cosim.nav._kernels.navigator import feedback as _feedback_kernel
from cosim.nav._kernels.navigator import innovation as _innovation_kernel
from cosim.nav.navigator import Navigator
from cosim.nav.params import InitialSigmas, NavigatorParams, initial_state_from_truth
from cosim.nav.strapdown import NavState
from cosim.scenario import default_scenario
from cosim.sensors.imu_model import ImuErrorModel, Sensor, SensorErrorModel


@pytest.fixture(scope="module")
def truth():
    return sup.synthetic_truth(duration_s=125.0)


def _params(lever=(5.0, 0.0, -2.5)) -> NavigatorParams:
    one = np.ones(3)
    imu = ImuErrorModel(
        SensorErrorModel(Sensor.GYRO, one * 5e-4, one * 1e-3, one * 300.0),
        SensorErrorModel(Sensor.ACCEL, one * 5.7e-3, one * 6.8e-3, one * 100.0),
    )
    sig = InitialSigmas(one, one * 0.1, one * 1e-3, one * 6.8e-3, one * 1e-3)
    return NavigatorParams(imu, 10.0, 0.9999, np.asarray(lever, dtype=float), sig)


def _truth_state(truth, k, R=1) -> NavState:
    return NavState.from_arrays(
        *(
            np.broadcast_to(a, (R, *np.shape(a)))
            for a in (
                truth.lat_rad[k],
                truth.lon_rad[k],
                truth.h_m[k],
                truth.v_n_mps[k],
                truth.q_nb[k],
            )
        )
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fix_tau_s", "measured"),
    [(100.0, "NEES 5.71, RMS(error/σ) 0.92 … 1.01"), (0.0, "NEES 6.08, RMS(error/σ) 1.00 … 1.01")],
)
def test_filter_is_consistent_over_200_seeded_runs(truth, fix_tau_s, measured):
    # 200 runs, 120 s of S-turns, one IMU with the paper's Table I errors (cosim.sensors.imu),
    # 2 Hz fixes of the antenna with σ 0.6/0.6/1.2 m, Gauss–Markov in time with the GBAS
    # emulator's 100 s correlation (or white), the filter modelling the same (fix_error_tau_s),
    # seeded initial errors. The NEES of the 6 position/velocity states averaged over the 200 runs
    # at one epoch is χ²(6·200)/200 if the filter is consistent; its time average has the same
    # mean and no more spread, so the 95 % band of χ²(1200)/200, [5.53, 6.49], is a valid
    # (conservative) band. Measured: see ``measured``.
    N = 200
    rec = sup.fly_navigator(
        truth, np.arange(N), 1, duration_s=120.0, fix_tau_s=fix_tau_s, filter_fix_tau_s=fix_tau_s
    )
    lo, hi = chi2.ppf([0.025, 0.975], 6 * N) / N
    assert lo < rec.nees.mean() < hi, (rec.nees.mean(), lo, hi, measured)
    rms = np.sqrt(np.mean((rec.err / rec.sigma) ** 2, axis=(0, 1)))
    assert np.all((rms > 0.8) & (rms < 1.25)), (rms, measured)


@pytest.mark.slow
def test_white_fix_model_is_overconfident_on_correlated_gbas_errors(truth):
    # Why the filter models the fix errors: with the GBAS errors correlated over 100 s but
    # assumed white, the filter averages 2 Hz fixes as if independent: NEES 38 instead of 6,
    # vertical RMS(error/σ) 2.7 (measured, 200 runs).
    rec = sup.fly_navigator(
        truth, np.arange(200), 1, duration_s=120.0, fix_tau_s=100.0, filter_fix_tau_s=0.0
    )
    assert rec.nees.mean() > 20.0
    assert np.sqrt(np.mean((rec.err[..., 2] / rec.sigma[..., 2]) ** 2)) > 2.0


def _rms(x):
    return float(np.sqrt(np.mean(x**2)))


@pytest.mark.slow
def test_coasting_from_an_aligned_state_grows_sqrt3_slower_with_three_imus(truth):
    # Free-inertial coasting for 10 s from the truth (no initial navigation error), 2000 runs:
    # every IMU error of the fused triple is 1/√3 of one IMU's (white noise and Gauss–Markov
    # biases, aligned and independent), so the vertical error growth must be √3 = 1.73 times
    # smaller, within 10 %. Measured: 1.15 m / 0.668 m, ratio 1.720 = 0.993 √3 (2000 runs; other
    # seeds give 1.65 … 1.76 with 1000 runs). The paper claims an average position-error improvement of "a factor of two"
    # (abstract, section IV.A); the sensor-level averaging of independent errors gives √3.
    runs = np.arange(2000)
    growth = {}
    for K in (1, 3):
        rec = sup.fly_navigator(
            truth, runs, K, k0=2000, duration_s=10.0, init_errors=False, outage_s=(0.0, 1e9)
        )
        growth[K] = _rms(rec.err[:, -1, 2] - rec.err[:, 0, 2])
    ratio = growth[1] / growth[3]
    assert abs(ratio / np.sqrt(3.0) - 1.0) < 0.10, (growth, ratio)


@pytest.mark.slow
def test_coasting_through_a_10s_outage_after_gbas_aiding_matches_the_filter(truth):
    # 500 runs aided by 2 Hz fixes (GM errors, 100 s) for 60 s, then a 10 s outage. The vertical
    # error growth e(70 s) − e(60 s) has variance P1 + P0 − 2 [Φ P0] from the filter's own
    # covariance and the error transition along the truth; measured and predicted agree within
    # 10 % for K = 1 and K = 3 (measured 1.26 m / 0.94 m, predicted 1.31 m / 0.98 m). The
    # K = 1 / K = 3 ratio is then 1.33 (predicted 1.34), less than √3 = 1.73 and the paper's
    # factor 2: after GBAS aiding both start from velocity and bias errors partly set by the same
    # GBAS errors, which do not shrink with K (the free-inertial test above shows the √3 of the
    # IMU part alone). With white fixes the same test gives 1.46.
    runs, k_out, k_end = np.arange(500), 6000, 7000
    measured, predicted = {}, {}
    Phi = sup.error_transition(truth, k_out, k_end)
    for K in (1, 3):
        rec = sup.fly_navigator(truth, runs, K, duration_s=70.0, outage_s=(60.0, 70.0))
        i0, i1 = np.searchsorted(rec.t_s, [60.0 - 1e-9, 70.0 - 1e-9])
        measured[K] = _rms(rec.err[:, i1, 2] - rec.err[:, i0, 2])
        P0, P1 = rec.P[i0], rec.P[i1]
        predicted[K] = float(np.sqrt(P1[2, 2] + P0[2, 2] - 2.0 * (Phi @ P0)[2, 2]))
        assert abs(measured[K] / predicted[K] - 1.0) < 0.10, (K, measured, predicted)
    ratio, ratio_pred = measured[1] / measured[3], predicted[1] / predicted[3]
    assert abs(ratio / ratio_pred - 1.0) < 0.10, (ratio, ratio_pred)
    assert 1.0 < ratio < np.sqrt(3.0)


def test_run_i_is_bit_identical_alone_and_in_a_batch_of_1000(truth):
    # IMU array, fusion, navigator (strapdown, covariance, updates, an outage): run i alone
    # and inside R = 1000 give the same bits (each kernel loops over runs one by one).
    kw = dict(duration_s=20.0, outage_s=(8.0, 13.0))
    batch = sup.fly_navigator(truth, np.arange(1000), 3, **kw)
    for i in (0, 137, 999):
        alone = sup.fly_navigator(truth, np.array([i]), 3, **kw)
        assert np.array_equal(alone.err[0], batch.err[i])
        assert np.array_equal(alone.nav.P[0], batch.nav.P[i])
        assert np.array_equal(alone.nav.bias_gyro_radps[0], batch.nav.bias_gyro_radps[i])
        assert np.array_equal(alone.nav.fix_error_ned_m[0], batch.nav.fix_error_ned_m[i])


def test_divergence_stops_the_run_naming_run_time_and_state(truth):
    R = 4
    nav = Navigator(
        _params(),
        _truth_state(truth, 0, R),
        _params().initial.covariance(),
        0.0,
        runs=np.array([20, 21, 22, 23]),
    )
    dth = np.tile(truth.dtheta_b_rad[1:26], (R, 1, 1))
    dv = np.tile(truth.dv_b_mps[1:26], (R, 1, 1))
    dv[2, 13, 1] = np.nan
    with (
        np.errstate(invalid="ignore"),
        pytest.raises(CosimError, match=r"run 22 at t = 0\.200 s: the navigation state"),
    ):
        nav.propagate(dth, dv, 0.01)
    P0 = _params().initial.covariance()
    P0[0, 1] = P0[1, 0] = 2.0  # |ρ| > 1 between δp_N and δp_E
    with pytest.raises(CosimError, match=r"run 0 at t = 5\.000 s.*not positive definite.*dp_E_m"):
        Navigator(_params(), _truth_state(truth, 0), P0, 5.0)


def test_lever_arm_innovation_vanishes_on_a_perfect_ins(truth):
    # INS on the truth, error-free increments, fixes exactly at the antenna: the innovation is
    # the mechanization error only (< 1 mm). With the lever arm's sign or frame wrong it would be
    # up to 2 |l| ≈ 11 m (the aircraft banks and turns).
    nav = Navigator(_params(), _truth_state(truth, 0), _params().initial.covariance(), 0.0)
    for k in range(0, 3000, 50):
        nav.propagate(
            truth.dtheta_b_rad[None, k + 1 : k + 51], truth.dv_b_mps[None, k + 1 : k + 51], 0.01
        )
        fix = sup.antenna_fix(
            truth.lat_rad[k + 50],
            truth.lon_rad[k + 50],
            truth.h_m[k + 50],
            truth.q_nb[k + 50],
            _params().lever_arm_b_m,
            np.eye(3),
            np.zeros((1, 3)),
        )
        res = nav.update(*fix, np.eye(3) * 0.01, np.array([True]))
        assert res.accepted[0]
        assert np.all(np.abs(res.innovation_ned_m) < 1e-3), (k, res.innovation_ned_m)


def test_gate_rejects_an_outlier_and_invalid_fixes_change_nothing(truth):
    R = 3
    nav = Navigator(_params(), _truth_state(truth, 0, R), _params().initial.covariance(), 0.0)
    nav.propagate(
        np.tile(truth.dtheta_b_rad[1:51], (R, 1, 1)), np.tile(truth.dv_b_mps[1:51], (R, 1, 1)), 0.01
    )
    before, P_before = nav.state, nav.P
    lat, lon, h = sup.antenna_fix(
        truth.lat_rad[50],
        truth.lon_rad[50],
        truth.h_m[50],
        truth.q_nb[50],
        _params().lever_arm_b_m,
        np.eye(3),
        np.zeros((R, 3)),
    )
    lat = lat + np.array([0.0, 1000.0 / geo.A_M, 0.0])  # run 1: 1 km north
    lat[2] = np.nan  # run 2: no fix
    res = nav.update(lat, lon, h, np.eye(3), np.array([True, True, False]))
    assert list(res.accepted) == [True, False, False]
    assert res.nis[1] > 1e4 and np.isnan(res.nis[2]) and np.isnan(res.innovation_ned_m[2]).all()
    after = nav.state
    for r in (1, 2):
        assert after.lat_rad[r] == before.lat_rad[r] and np.array_equal(
            after.q_nb[r], before.q_nb[r]
        )
        assert np.array_equal(nav.P[r], P_before[r])
    assert np.trace(nav.P[0]) < np.trace(P_before[0])
    assert nav.last_innovation_ratio[1] > 1.0 and np.isnan(nav.last_innovation_ratio[2])


def test_initial_errors_are_seeded_per_run_with_the_configured_sigmas(truth):
    # 4000 runs: the sample std of each of the 9 drawn errors is within 5 % of its sigma (the
    # std of a sample std is 1/√(2·4000) = 1.1 %, so 5 % is 4.5 of those).
    sig = InitialSigmas(
        np.array([1.0, 2.0, 3.0]),
        np.array([0.1, 0.2, 0.3]),
        np.radians([0.05, 0.05, 0.2]),
        np.full(3, 1e-2),
        np.full(3, 1e-3),
    )
    args = (truth.lat_rad[0], truth.lon_rad[0], truth.h_m[0], truth.v_n_mps[0], truth.q_nb[0])
    s, P0 = initial_state_from_truth(*args, 4000, 2010, sig)
    dp = sup.ned_error(s.lat_rad, s.lon_rad, s.h_m, *args[:3])
    e = np.concatenate([dp, s.v_n_mps - args[3], sup.attitude_error(s.q_nb, args[4])], axis=1)
    want = np.concatenate([sig.pos_ned_m, sig.vel_ned_mps, sig.att_rad])
    np.testing.assert_allclose(e.std(axis=0), want, rtol=0.05)
    np.testing.assert_allclose(np.sqrt(np.diag(P0)[:9]), want, rtol=1e-12)
    one, _ = initial_state_from_truth(*args, [1234], 2010, sig)
    many, _ = initial_state_from_truth(*args, np.arange(1230, 1240), 2010, sig)
    assert np.array_equal(one.q_nb[0], many.q_nb[4]) and one.h_m[0] == many.h_m[4]


def test_params_from_the_default_scenario_and_the_fused_model():
    from cosim.nav.fusion import fused_error_model

    sc = default_scenario()
    model = ImuErrorModel.from_config(sc.imu)
    fused = fused_error_model(model, np.tile(np.eye(3), (3, 1, 1)))
    p = NavigatorParams.from_scenario(sc, fused, antenna_b_m=[5.0, 0.0, -2.5])
    np.testing.assert_allclose(p.imu.accel.gm_sigma_u, 1.2e-3 * 9.80665 / np.sqrt(3))
    np.testing.assert_allclose(p.imu.gyro.white_density_u_rthz, np.radians(0.05) / np.sqrt(3))
    np.testing.assert_allclose(p.imu.gyro.gm_tau_s, 300.0)
    np.testing.assert_allclose(p.initial.att_rad, np.radians(sc.navigator.init_att_sigma_deg))
    np.testing.assert_allclose(p.initial.gyro_bias_radps, np.radians(0.1) / np.sqrt(3))
    assert p.lever_arm_b_m.tolist() == [5.0, 0.0, -2.5]
    assert p.covariance_rate_hz == sc.navigator.covariance_rate_hz


def test_bench_reports_cost_per_step_and_real_time_factor():
    out = bench_navigator(seconds_r1=1.0, seconds_r1000=0.5)
    assert set(out) == {"step_us_r1", "rtf_r1", "run_step_us_r1000", "run_sim_s_per_s_r1000"}
    assert all(np.isfinite(v) and v > 0 for v in out.values())


def _noisy_increments(truth, R, T, seed=9):
    rng = np.random.default_rng(seed)
    dth = truth.dtheta_b_rad[1 : T + 1] + rng.normal(0, 1e-5, (R, T, 3))
    dv = truth.dv_b_mps[1 : T + 1] + rng.normal(0, 1e-3, (R, T, 3))
    return dth, dv


def test_any_block_split_gives_the_same_result(truth):
    # The loop may hand over blocks of any length: covariance epochs stay on whole IMU steps
    # (every 10 at 100 Hz / 10 Hz), so blocks of 7 and one block of 210 agree bit for bit.
    R, T = 3, 210
    dth, dv = _noisy_increments(truth, R, T)
    navs = [
        Navigator(_params(), _truth_state(truth, 0, R), _params().initial.covariance(), 0.0)
        for _ in range(2)
    ]
    navs[0].propagate(dth, dv, 0.01)
    for k in range(0, T, 7):
        navs[1].propagate(dth[:, k : k + 7], dv[:, k : k + 7], 0.01)
    assert navs[0].t_s == pytest.approx(2.1) and navs[1].t_s == pytest.approx(2.1)
    assert np.array_equal(navs[0].P, navs[1].P)
    assert np.array_equal(navs[0].state.q_nb, navs[1].state.q_nb)


def test_covariance_rate_is_independent_of_the_strapdown_rate(truth):
    # 10 Hz and 100 Hz covariance propagation over 20 s of coasting give the same σ within 1 %
    # (second-order discretization along a manoeuvring flight); the strapdown is the same.
    R, T = 1, 2000
    dth, dv = _noisy_increments(truth, R, T)
    sig = []
    for rate in (10.0, 100.0):
        p = _params()
        p = NavigatorParams(p.imu, rate, p.gate_probability, p.lever_arm_b_m, p.initial)
        nav = Navigator(p, _truth_state(truth, 0, R), p.initial.covariance(), 0.0)
        nav.propagate(dth, dv, 0.01)
        sig.append(np.sqrt(np.diagonal(nav.P[0])))
    np.testing.assert_allclose(sig[0], sig[1], rtol=0.01)
    assert sig[0][2] > 3.0  # the vertical has grown from 1 m to 3.5 m: the rates matter here


def _perturbed(truth, k, dx):
    """The estimate ``truth + dx`` for each row of ``dx (R, 18)`` as the feedback defines the
    error (estimate − truth): curvilinear δp, δv, ``Ĉ = exp([ψ×]) C``; biases and fix error as is."""
    R = dx.shape[0]
    R_N, R_E = geo.radii_of_curvature(truth.lat_rad[k])
    lat = truth.lat_rad[k] + dx[:, 0] / (R_N + truth.h_m[k])
    lon = truth.lon_rad[k] + dx[:, 1] / ((R_E + truth.h_m[k]) * np.cos(truth.lat_rad[k]))
    h = truth.h_m[k] - dx[:, 2]
    v = truth.v_n_mps[k] + dx[:, 3:6]
    q = geo.quat_normalize(
        geo.quat_multiply(geo.rotvec_to_quat(dx[:, 6:9]), np.broadcast_to(truth.q_nb[k], (R, 4)))
    )
    return lat, lon, h, v, q, np.ascontiguousarray(dx[:, 15:18])


def test_measurement_jacobian_with_the_lever_arm_equals_finite_differences(truth):
    # Central differences of the navigator's own predicted antenna fix (innovation kernel: p̂ +
    # Ĉ l_b + ê) for each of the 18 error states, perturbed the way the feedback defines them,
    # at a 20°-banked turn with the 5.6 m lever arm: they equal the columns of the H of the
    # update, [I₃, 0, −[l_n×], 0, 0, I₃], to 1e-6 (the curvature terms of ±5 mm / ±1e-4 rad
    # steps are O(ε²) and cancel in central differences). A wrong sign or frame of the lever-arm
    # column (e.g. +[l_n×], or l_b for l_n) is off by up to 2 |l| per rad. Then feeding the
    # perturbation back with the row at l_n returns the truth to 1e-9 (the position to 1e-7: the
    # feedback moves the antenna by δp + ψ × l_n, the CG by that minus the rotated lever arm,
    # O(ε_ψ² |l|) = 6e-8 m), so H, the kernel and the feedback share one ψ.
    k = 4500  # mid-turn
    eps = np.array([5e-3] * 3 + [1e-2] * 3 + [1e-4] * 3 + [1e-3] * 6 + [5e-3] * 3)
    dx = np.concatenate([np.diag(eps), -np.diag(eps)])  # (36, 18): +ε then −ε per state
    lat, lon, h, v, q, e = _perturbed(truth, k, dx)
    lever = np.array([5.0, 0.0, -2.5])
    R = dx.shape[0]
    fix = sup.antenna_fix(
        truth.lat_rad[k],
        truth.lon_rad[k],
        truth.h_m[k],
        truth.q_nb[k],
        lever,
        np.eye(3),
        np.zeros((1, 3)),
    )
    fix = [np.full(R, a[0]) for a in fix]
    nu, l_n = np.empty((R, 3)), np.empty((R, 3))
    _innovation_kernel(lat, lon, h, q, e, *fix, np.ones(R, dtype=bool), lever, nu, l_n)
    predicted_minus_fix = -nu
    H_fd = (predicted_minus_fix[:18] - predicted_minus_fix[18:]).T / (2 * eps)  # (3, 18)
    l_true = geo.quat_to_dcm(truth.q_nb[k]) @ lever
    H = np.zeros((3, 18))
    H[:, 0:3], H[:, 6:9], H[:, 15:18] = np.eye(3), -geo.skew(l_true), np.eye(3)
    np.testing.assert_allclose(H_fd, H, rtol=0, atol=1e-6)
    assert np.hypot(H[0, 8], H[1, 8]) > 4.9  # the heading column is there (5 m ahead)
    b_a, b_g = dx[:, 9:12].copy(), dx[:, 12:15].copy()
    _feedback_kernel(
        np.ascontiguousarray(dx),
        np.ones(R, dtype=bool),
        lat,
        lon,
        h,
        v,
        q,
        b_a,
        b_g,
        e,
        lever,
        l_n,
    )
    back = np.concatenate(
        [
            sup.ned_error(lat, lon, h, truth.lat_rad[k], truth.lon_rad[k], truth.h_m[k]),
            v - truth.v_n_mps[k],
            sup.attitude_error(q, truth.q_nb[k]),
            b_a,
            b_g,
            e,
        ],
        axis=1,
    )
    np.testing.assert_allclose(back[:, :3], 0.0, atol=1e-7)
    np.testing.assert_allclose(back[:, 3:], 0.0, atol=1e-9)


@pytest.fixture(scope="module")
def straight():
    return sup.synthetic_truth(duration_s=301.0, profile=sup.STRAIGHT)


@pytest.mark.slow
def test_heading_stays_consistent_on_a_straight_flight_with_a_lever_arm(straight):
    # 100 seeded runs, 300 s straight and level-attitude at 70 m/s on a constant track (the
    # runway-26 approach without its manoeuvres), 3 fused IMUs with the paper's errors: the
    # heading error is the integral of the fused 208 °/h, τ = 300 s gyro bias, unobservable here
    # but through tiny Coriolis terms. 2 Hz fixes of the antenna 5 m ahead and 2.5 m above the
    # IMU. The filter's heading sigma must follow the free drift (σ² = σ0² + 2σ_b²τ²(t/τ − 1 +
    # e^(−t/τ)): 14.7° at 300 s) and the errors must match it.
    # Tolerances: the RMS of error/σ of a consistent filter over 100 runs has a sampling spread
    # of 1/√(2·100) = 7 % per epoch, and the heading errors are correlated over the whole run,
    # so ±21 % is 3σ; [0.7, 1.4] adds the second-order terms of a 15° heading error (~ψ²/2 = 3 %).
    # N/E/D position errors, correlated over ~100 s (3 independent samples a run, ~300 in all),
    # must be within [0.8, 1.25]. Measured: heading 1.045 over t > 150 s (1.043 at 300 s), σ
    # 14.8° at 300 s; N/E/D 0.998, 1.055, 1.041 (the fix row at the smoothed lever arm l_j; at
    # the estimate with the covariance re-referenced after each correction 1.048, 14.8°). With
    # neither, nor the Jacobian specific force: heading 2.7 at 300 s with σ 7.5°, north 1.34.
    rec = sup.fly_navigator(straight, np.arange(100), 3, duration_s=300.0)
    late = rec.t_s > 150.0
    yaw = np.sqrt(np.mean((rec.att_err[:, late, 2] / rec.att_sigma[:, late, 2]) ** 2))
    assert 0.7 < yaw < 1.4, yaw
    ned = np.sqrt(np.mean((rec.err[..., :3] / rec.sigma[..., :3]) ** 2, axis=(0, 1)))
    assert np.all((ned > 0.8) & (ned < 1.25)), ned
    sc = default_scenario()
    s_b = np.radians(sc.imu.gyro.gm_sigma_dph / 3600.0) / np.sqrt(3.0)
    tau, t = sc.imu.gyro.gm_tau_s, rec.t_s[-1]
    free = np.sqrt(
        np.radians(sc.navigator.init_att_sigma_deg[2]) ** 2
        + 2 * s_b**2 * tau**2 * (t / tau - 1 + np.exp(-t / tau))
    )
    # the lever arm must not make heading observable: σ at 300 s is the free drift, 0.99 of it
    # on average and ≥ 0.92 in every run (measured; the Coriolis force, 0.008 m/s² across the
    # track, is a real if weak heading sensor where its estimate passes the shrink)
    ratio = rec.att_sigma[:, -1, 2] / free
    assert ratio.mean() > 0.95 and ratio.min() > 0.9, (np.degrees(free), ratio.mean(), ratio.min())


def _model(scale):
    """The _params() IMU model with every noise and bias sigma times ``scale``."""
    m = _params().imu
    return ImuErrorModel(
        *(
            replace(
                sm,
                white_density_u_rthz=sm.white_density_u_rthz * scale,
                gm_sigma_u=sm.gm_sigma_u * scale,
            )
            for sm in (m.gyro, m.accel)
        )
    )


def test_set_imu_model_changes_the_process_noise_per_run_from_the_next_step(truth):
    # Runs 0 and 1 start alike; after 1 s the FDI "excludes" an IMU of run 1 only: its fused
    # sigmas grow by √(3/2). From then on run 0 equals a navigator that kept the K = 3 model
    # and run 1 one built with the K = 2 model and the same covariance, bit for bit.
    R, T = 2, 300
    dth, dv = _noisy_increments(truth, R, T)
    k3, k2 = _model(1.0), _model(np.sqrt(1.5))
    params = _params()
    navs = {
        name: Navigator(
            replace(params, imu=m), _truth_state(truth, 0, R), params.initial.covariance(), 0.0
        )
        for name, m in (("switch", k3), ("k3", k3), ("k2", k2))
    }
    for nav in navs.values():
        nav.propagate(dth[:, :100], dv[:, :100], 0.01)
    navs["k2"]._P[:] = navs["switch"]._P  # the same covariance at the switch
    per_run = ImuErrorModel(
        *(
            SensorErrorModel(
                s3.sensor,
                np.stack([s3.white_density_u_rthz, s2.white_density_u_rthz]),
                np.stack([s3.gm_sigma_u, s2.gm_sigma_u]),
                np.stack([s3.gm_tau_s, s2.gm_tau_s]),
            )
            for s3, s2 in ((k3.gyro, k2.gyro), (k3.accel, k2.accel))
        )
    )
    navs["switch"].set_imu_model(per_run)
    for nav in navs.values():
        nav.propagate(dth[:, 100:], dv[:, 100:], 0.01)
    assert np.array_equal(navs["switch"].P[0], navs["k3"].P[0])
    assert np.array_equal(navs["switch"].P[1], navs["k2"].P[1])
    assert not np.array_equal(navs["switch"].P[1], navs["k3"].P[1])
    # the vertical velocity variance grows faster with the larger noise
    assert navs["switch"].P[1][5, 5] > navs["switch"].P[0][5, 5]


def test_set_imu_model_takes_the_fused_model_of_fdi_exclusions_and_checks_shapes(truth):
    from cosim.nav.fusion import fused_error_model

    sc = default_scenario()
    model = ImuErrorModel.from_config(sc.imu)
    C_sb = np.tile(np.eye(3), (3, 1, 1))
    include = np.array([[True, True, True], [True, False, True]])
    nav = Navigator(_params(), _truth_state(truth, 0, 2), _params().initial.covariance(), 0.0)
    nav.set_imu_model(fused_error_model(model, C_sb, include))  # (R, 3) fields
    nav.propagate(*_noisy_increments(truth, 2, 50), 0.01)
    P = nav.P
    assert P[1][8, 8] > P[0][8, 8]  # K = 2: more heading noise
    with pytest.raises(ValueError, match=r"\(R=2, 3\)"):
        nav.set_imu_model(fused_error_model(model, C_sb, np.ones((5, 3), dtype=bool)))
    with pytest.raises(ValueError, match="gm_tau_s"):  # the model itself refuses τ = 0
        replace(_params().imu.gyro, gm_tau_s=np.zeros(3))


@pytest.mark.slow
def test_consistency_through_the_loop():
    # The navigator as cosim.sim.simulate runs it: the default scenario's JSBSim approach, IMU
    # array, FDI, fusion and GBAS emulator, with fix errors exactly as broadcast (error_fraction
    # = 1; the default 0.7 makes them smaller than σ on purpose). 60 runs × 120 s after a 30 s
    # settling. Measured RMS(error/σ) N, E, D: 1.02, 1.10, 0.94. The GBAS errors are correlated
    # over ~100 s, so each run gives one or two independent samples per axis: N_eff ≈ 90 and
    # the RMS has a relative sd ≈ 1/√(2 N_eff) ≈ 0.075; the band 0.75 … 1.30 is ±3.5 sd.
    from cosim.sim import prepare_truth, simulate

    sc = default_scenario().with_updates(
        {"scenario": {"duration_s": 150.0}, "gbas": {"outages": [], "error_fraction": 1.0}}
    )
    series, _ = simulate(sc, prepare_truth(sc), np.arange(60))
    late = series.t_s >= 30.0
    z = series.err_ned_m[:, late] / series.sigma_ned_m[:, late]
    rms = np.sqrt(np.mean(z**2, axis=(0, 1)))
    assert np.all((rms > 0.75) & (rms < 1.30)), rms
