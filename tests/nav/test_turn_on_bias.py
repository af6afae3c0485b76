"""The IMU's turn-on bias as random-constant states of the navigator's filter (cosim.nav.ekf).

An IMU bias is a turn-on constant plus a Gauss–Markov part (paper eq. (1)–(2)). Carried in one
Gauss–Markov state per axis, the constant part of the estimate decays with the GM time while the
INS coasts; as separate random-constant states it is held. These tests fly the navigator on the
exact synthetic flight of ``tests.support.nav`` with the IMU array's own turn-on biases.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from cosim import geo
from cosim.nav import ekf
from cosim.nav.error_state import bias_priors
from cosim.nav.fusion import fused_error_model
from cosim.nav.navigator import Navigator
from cosim.nav.params import NavigatorParams, initial_state_from_truth
from cosim.scenario import default_scenario
from cosim.sensors.imu_model import ImuErrorModel
from tests.support import nav as sup

MG = 1e-3 * 9.80665


@pytest.fixture(scope="module")
def s_turns():
    return sup.synthetic_truth(duration_s=170.0)


def _one_state(params):
    """The filter before turn-on states: one Gauss–Markov state per axis, the GM and turn-on
    sigmas in quadrature as its prior, decaying with the GM time (18 states whatever the IMU).
    An accelerometer without a GM part gets a negligible one (1e-9 of the turn-on sigma), so
    that its state decays with ``gm_tau_s`` as it did then."""
    a, g = params.imu.accel, params.imu.gyro
    a = replace(a, gm_sigma_u=np.maximum(a.gm_sigma_u, 1e-9 * a.bias_sigma_u))
    return replace(
        params,
        imu=replace(params.imu, accel=a),
        initial=replace(
            params.initial,
            accel_bias_mps2=np.hypot(a.gm_sigma_u, a.bias_sigma_u),
            gyro_bias_radps=np.hypot(g.gm_sigma_u, g.bias_sigma_u),
            accel_turn_on_mps2=None,
            gyro_turn_on_radps=None,
        ),
    )


@pytest.mark.parametrize("gm_sigma_mg", [0.01, 0.0])
def test_a_turn_on_accel_bias_is_held_through_an_outage(s_turns, gm_sigma_mg):
    # 5 mg turn-on accelerometer bias (K = 3: 2.9 mg fused), a 30 s outage at 120–150 s. With
    # one Gauss–Markov state per axis the estimate decays exactly by e^(−30/100) = 0.741 (the
    # defect: 26 % of the estimated constant bias, ≈ 0.75 mg, lost); with a turn-on state (21
    # states, the 0.01 mg GM part beside it) or, without a GM part, the bias state at τ = ∞ it
    # is held: only the GM part's estimate, ≈ (0.01/2.9)² of the whole, decays (< 1e-4 mg;
    # the test allows 1e-3 mg). The coasting error of the held estimate is smaller: vertical
    # 18.6 m → 3.6 m and 3-D 61 m → 38 m RMS at 150 s (20 runs, seed 2010).
    sc = default_scenario().with_updates(
        {"imu": {"accel": {"bias_sigma_mg": 5.0, "gm_sigma_mg": gm_sigma_mg}}}
    )
    runs, outage = np.arange(20), (120.0, 150.0)
    kw = dict(scenario=sc, duration_s=160.0, outage_s=outage, block=50, fix_every=1)
    held = sup.fly_navigator(s_turns, runs, 3, **kw)
    decayed = sup.fly_navigator(s_turns, runs, 3, params_hook=_one_state, **kw)
    layout = held.nav.layout
    assert layout.n == (21 if gm_sigma_mg > 0 else 18) and layout.gyro_turn_on == -1
    assert decayed.nav.layout.n == 18
    i0, i1 = (int(np.searchsorted(held.t_s, t - 1e-9)) for t in outage)
    est_held, est_decay = held.bias_est[:, :, :3], decayed.bias_est[:, :, :3]
    np.testing.assert_allclose(est_decay[:, i1] / est_decay[:, i0], math.exp(-0.3), rtol=1e-9)
    assert np.abs(est_held[:, i1] - est_held[:, i0]).max() < 1e-3 * MG
    # before the outage the vertical bias (observed through the fixes) is estimated within its
    # σ: RMS err/σ of 20 runs in [0.5, 1.5] (sd of the RMS ≈ 0.16)
    z = (est_held[:, i0, 2] - held.bias_true[:, i0, 2]) / held.bias_sigma[:, i0, 2]
    assert 0.5 < np.sqrt(np.mean(z**2)) < 1.5
    rms_v = [np.sqrt(np.mean(r.err[:, i1, 2] ** 2)) for r in (held, decayed)]
    rms_3d = [np.sqrt(np.mean(np.sum(r.err[:, i1, :3] ** 2, axis=1))) for r in (held, decayed)]
    assert rms_v[0] < 0.4 * rms_v[1] and rms_3d[0] < rms_3d[1], (rms_v, rms_3d)


def test_the_turn_on_state_converges_as_a_random_constant_observed_through_the_fixes():
    # Level straight flight, turn-on biases only (accelerometer 5 mg, gyro 50 °/h: 24 states),
    # no accelerometer noise, a quiet gyro, the antenna at the CG and white 1.2 m vertical fixes
    # at 2 Hz. The vertical channel is then the linear random-constant problem
    #   δp̈_D = ω² δp_D − δb_z  (ω² = 2γ/r, F_vp),  z_k = δp_D(t_k) + e_k,  e_k ~ N(0, σ²),
    # whose exact posterior is the information form P(T) = (P0⁻¹ + Σ h_k h_kᵀ / σ²)⁻¹ with
    # h_k = [cosh ωt_k, sinh ωt_k / ω, −(cosh ωt_k − 1)/ω²] over (δp_D, δv_D, δb_z) at t0. The
    # navigator's σ of the summed bias must follow it while it falls from 2.9 mg to 0.014 mg
    # (×200). Measured: agreement to 3e-4 at 120 s; the filter's Coriolis and transport-rate
    # couplings to the horizontal channels, which the 3-state model omits, are of order 1e-4
    # (with the Table I gyro noise its tilt couplings add 3 % at 120 s, so the gyro is quiet).
    truth = sup.synthetic_truth(duration_s=125.0, profile=sup.STRAIGHT)
    imu = {
        "accel": {"bias_sigma_mg": 5.0, "gm_sigma_mg": 1e-4, "noise_density_mg_rthz": 0.0},
        "gyro": {"bias_sigma_dph": 50.0, "gm_sigma_dph": 1e-3, "noise_density_dps_rthz": 0.0},
    }
    sc = default_scenario().with_updates({"imu": imu})
    rec = sup.fly_navigator(
        truth,
        np.arange(4),
        3,
        scenario=sc,
        duration_s=120.0,
        antenna_b_m=np.zeros(3),
        fix_tau_s=0.0,
        filter_fix_tau_s=0.0,
        block=50,
        fix_every=1,
    )
    assert rec.nav.layout == ekf.StateLayout.of(accel=True, gyro=True)
    lat, h = truth.lat_rad[0], truth.h_m[0]
    R_N, R_E = geo.radii_of_curvature(lat)
    w2 = 2.0 * geo.normal_gravity(lat, h) / (np.sqrt(R_N * R_E) + h)
    w = np.sqrt(w2)
    idx = [2, 5, 11]  # δp_D, δv_D, δb_z (body z is down in level flight)
    info0 = np.linalg.inv(rec.P[0][np.ix_(idx, idx)])
    assert np.sqrt(rec.P[0, 11, 11]) == pytest.approx(5.0 * MG / np.sqrt(3), rel=1e-3)
    fix_t = rec.t_s[1:]  # a fix at each record after the first (0.5 s)
    for T in (5.0, 20.0, 60.0, 120.0):
        tk = fix_t[fix_t <= T + 1e-9]
        H = np.stack([np.cosh(w * tk), np.sinh(w * tk) / w, -(np.cosh(w * tk) - 1.0) / w2], 1)
        var_b = np.linalg.inv(info0 + H.T @ H / sup.COV_NED_M2[2, 2])[2, 2]
        e = int(np.searchsorted(rec.t_s, T - 1e-9))
        assert np.sqrt(rec.P[e, 11, 11] / var_b) == pytest.approx(1.0, abs=1e-3), T
    # and the estimate converges to the true bias within its σ (4σ: 4 runs)
    err = rec.bias_est[:, -1, 2] - rec.bias_true[:, -1, 2]
    assert np.all(np.abs(err) < 4.0 * rec.bias_sigma[:, -1, 2]), err / rec.bias_sigma[:, -1, 2]


TURN_ON = {"accel": {"bias_sigma_mg": 5.0}, "gyro": {"bias_sigma_dph": 100.0}}


def test_consistency_with_turn_on_biases_beside_the_gauss_markov_ones():
    # Table I Gauss–Markov biases plus turn-on biases of 5 mg and 100 °/h (24 states), K = 3,
    # S-turns, GBAS-like fixes correlated over 100 s (as the filter models them), a 30 s outage
    # at 100–130 s; 100 seeded runs. The antenna (what the fixes measure,
    # Navigator.antenna_covariance_ned_m2) and the summed bias estimates must be consistent.
    # The errors are correlated over ~30 s, so the 150 s hold ≈ 5 independent looks per run:
    # - the 3-D antenna NEES averaged over runs and epochs in [2.6, 3.4] (E = 3; ≈ 500
    #   samples, sd ≈ √(6/500) = 0.11: 3.6 sd), and the run-averaged NEES inside its two-sided
    #   95 % band χ²(3R)/R at ≥ 80 % of the epochs (95 % expected; one of the 5 looks out);
    # - RMS err/σ of each antenna axis over the flight in [0.85, 1.15] (sd ≈ 1/√(2·500) =
    #   0.03: 5 sd);
    # - RMS err/σ of each bias axis (accelerometer, gyro) over each 50 s third in [0.75, 1.25]:
    #   a bias error is correlated over the whole third, ≈ 100 samples, sd ≈ 0.07 (3.5 sd).
    truth = sup.synthetic_truth(duration_s=155.0)
    R = 100
    sc = default_scenario().with_updates({"imu": TURN_ON})
    rec = sup.fly_navigator(
        truth,
        np.arange(R),
        3,
        scenario=sc,
        duration_s=150.0,
        outage_s=(100.0, 130.0),
        block=50,  # a fix at every 0.5 s block
        fix_every=1,
    )
    assert rec.nav.layout.n == 24
    e = rec.ant_err
    nees = np.einsum("rei,rei->re", e, np.linalg.solve(rec.ant_cov, e[..., None])[..., 0])
    lo, hi = chi2.ppf([0.025, 0.975], 3 * R) / R
    m = nees.mean(axis=0)
    assert 2.6 < m.mean() < 3.4 and np.mean((m >= lo) & (m <= hi)) >= 0.80, (m.mean(), lo, hi)
    z = e / np.sqrt(np.diagonal(rec.ant_cov, axis1=2, axis2=3))
    rms = np.sqrt(np.mean(z**2, axis=(0, 1)))
    assert np.all((rms > 0.85) & (rms < 1.15)), rms
    zb = (rec.bias_est - rec.bias_true) / rec.bias_sigma
    for a in (0.0, 50.0, 100.0):
        third = (rec.t_s > a) & (rec.t_s <= a + 50.0)
        rms_b = np.sqrt(np.mean(zb[:, third] ** 2, axis=(0, 1)))
        assert np.all((rms_b > 0.75) & (rms_b < 1.25)), (a, rms_b)


def test_run_i_is_bit_identical_alone_and_in_a_batch_with_turn_on_states(s_turns):
    sc = default_scenario().with_updates({"imu": TURN_ON})
    kw = dict(scenario=sc, duration_s=20.0, outage_s=(8.0, 13.0))
    batch = sup.fly_navigator(s_turns, np.arange(200), 3, **kw)
    assert batch.nav.layout.n == 24
    for i in (0, 137, 199):
        alone = sup.fly_navigator(s_turns, np.array([i]), 3, **kw)
        assert np.array_equal(alone.err[0], batch.err[i])
        assert np.array_equal(alone.nav.P[0], batch.nav.P[i])
        assert np.array_equal(alone.bias_est[0], batch.bias_est[i])
    # any block split of the increments: blocks of 7 and one of 210 agree bit for bit
    model = ImuErrorModel.from_config(sc.imu)
    params = NavigatorParams.from_scenario(
        sc, fused_error_model(model, np.eye(3)[None]), antenna_b_m=[5.0, 0.0, -2.5]
    )
    t = s_turns
    start = (t.lat_rad[0], t.lon_rad[0], t.h_m[0], t.v_n_mps[0], t.q_nb[0])
    rng = np.random.default_rng(8)
    dth = t.dtheta_b_rad[1:211] + rng.normal(0.0, 1e-6, (3, 210, 3))
    dv = t.dv_b_mps[1:211] + rng.normal(0.0, 1e-4, (3, 210, 3))
    navs = [Navigator(params, *initial_state_from_truth(*start, 3, 1, params.initial), 0.0)]
    navs.append(Navigator(params, *initial_state_from_truth(*start, 3, 1, params.initial), 0.0))
    navs[0].propagate(dth, dv, 0.01)
    for k in range(0, 210, 7):
        navs[1].propagate(dth[:, k : k + 7], dv[:, k : k + 7], 0.01)
    assert navs[0].layout.n == 24
    assert np.array_equal(navs[0].P, navs[1].P)
    assert np.array_equal(navs[0].state.q_nb, navs[1].state.q_nb)


def test_the_public_covariance_is_that_of_the_summed_biases():
    # P (15 × 15) of the navigator is T P Tᵀ: the bias rows carry Var(δb + δb0) with the cross
    # terms, what the IMU correction's error is and what the integrity monitor's seed reads.
    sc = default_scenario().with_updates({"imu": TURN_ON})
    model = ImuErrorModel.from_config(sc.imu)
    ba, ba0 = bias_priors(model.accel)  # (3,): the GM state's σ, and the turn-on states'
    assert np.all(ba == model.accel.gm_sigma_u) and np.all(ba0 == model.accel.bias_sigma_u)
    layout = ekf.StateLayout.of(accel=True, gyro=True)
    rng = np.random.default_rng(1)
    A = rng.normal(size=(24, 24))
    P = A @ A.T
    S = layout.summing() @ P @ layout.summing().T
    BA, BG, A0, G0 = ekf.BA, ekf.BG, slice(18, 21), slice(21, 24)
    for rows, b, b0 in ((slice(0, 9), BA, A0), (slice(0, 9), BG, G0)):  # p, v, ψ with a bias
        np.testing.assert_allclose(S[rows, b], P[rows, b] + P[rows, b0], rtol=1e-12)
    for b, b0 in ((BA, A0), (BG, G0)):  # Var(δb + δb0) = P_bb + P_b,b0 + P_b0,b + P_b0b0
        want = P[b, b] + P[b, b0] + P[b0, b] + P[b0, b0]
        np.testing.assert_allclose(S[b, b], want, rtol=1e-12)
    want = P[BA, BG] + P[BA, G0] + P[A0, BG] + P[A0, G0]
    np.testing.assert_allclose(S[BA, BG], want, rtol=1e-12)
    assert layout.names[18:] == ekf.TURN_ON_NAMES[0] + ekf.TURN_ON_NAMES[1]
    assert ekf.StateLayout.of(accel=False, gyro=True).names[18:] == ekf.TURN_ON_NAMES[1]
    # without a turn-on bias the prior is the 18-state filter's: hypot(gm, 0) = gm exactly
    plain = ImuErrorModel.from_config(default_scenario().imu)
    prior, turn_on = bias_priors(plain.accel)
    assert np.all(prior == plain.accel.gm_sigma_u) and turn_on is None


def test_the_integrity_monitor_takes_the_prior_of_the_summed_bias():
    # The ekf PL's ρ = λmax(P_ba) / σ_prior² measures how much of the bias the updates have
    # removed; P_ba is the summed bias's, so its prior is hypot(Gauss–Markov, turn-on).
    from cosim.nav.integrity import IntegrityMonitor

    sc = default_scenario().with_updates({"imu": TURN_ON})
    fused = fused_error_model(ImuErrorModel.from_config(sc.imu), np.tile(np.eye(3), (3, 1, 1)))
    a = fused.accel
    monitor = IntegrityMonitor.from_scenario(sc, fused)
    assert monitor.ba_prior_var == pytest.approx(float(np.max(a.gm_sigma_u**2 + a.bias_sigma_u**2)))
    plain = default_scenario()
    fused = fused_error_model(ImuErrorModel.from_config(plain.imu), np.tile(np.eye(3), (3, 1, 1)))
    assert (
        IntegrityMonitor.from_scenario(plain, fused).ba_prior_var
        == float(np.max(fused.accel.gm_sigma_u)) ** 2
    )
