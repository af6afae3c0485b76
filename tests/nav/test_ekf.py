"""EKF functions: filterpy oracle, error model against the strapdown, discretization, guard."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.linalg import expm
from support import nav as sup
from support.consistency import cg_model_statistics

from cosim import geo
from cosim.errors import CosimError
from cosim.nav import ekf
from cosim.nav._kernels import ekf as ekf_kernels
from cosim.nav._kernels import update as update_kernels
from cosim.nav._kernels.strapdown import mechanize_in_place
from cosim.sensors.imu_model import ImuErrorModel, Sensor, SensorErrorModel

TAU_A, TAU_G = np.full(3, 100.0), np.full(3, 300.0)
IMU = ImuErrorModel(
    SensorErrorModel(Sensor.GYRO, np.full(3, 8.7e-4), np.full(3, 1.7e-3), TAU_G),
    SensorErrorModel(Sensor.ACCEL, np.full(3, 9.8e-3), np.full(3, 1.2e-2), TAU_A),
)
QC = np.diag(ekf.process_noise_psd(IMU))  # (12, 12): diag(N_a², N_g², 2σ_a²/τ_a, 2σ_g²/τ_g)


def _random_spd(rng, R, n):
    A = rng.normal(size=(R, n, n))
    return A @ np.swapaxes(A, 1, 2) + n * np.eye(n)


def test_batched_predict_and_correct_equal_filterpy():
    # a 2-D constant-velocity target with a position sensor, 4 runs with their own data
    rng = np.random.default_rng(1)
    dt, R, steps = 0.5, 4, 40
    Phi = np.eye(4)
    Phi[0, 2] = Phi[1, 3] = dt
    Q = 0.01 * np.array(
        [
            [dt**3 / 3, 0, dt**2 / 2, 0],
            [0, dt**3 / 3, 0, dt**2 / 2],
            [dt**2 / 2, 0, dt, 0],
            [0, dt**2 / 2, 0, dt],
        ]
    )
    H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    Rm = np.array([[4.0, 0.5], [0.5, 2.0]])
    x, P = rng.normal(size=(R, 4)), _random_spd(rng, R, 4)
    oracle = []
    for r in range(R):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = x[r].copy(), P[r].copy(), Phi, Q, H, Rm
        oracle.append(kf)
    for _ in range(steps):
        z = rng.normal(size=(R, 2)) * 3
        x = x @ Phi.T  # x = Φ x (the error state of cosim's closed loop is reset, not propagated)
        P = ekf.predict(P, np.broadcast_to(Phi, (R, 4, 4)), Q)
        x, P, nis = ekf.correct(x, P, z, H, Rm)
        for r, kf in enumerate(oracle):
            kf.predict()
            kf.update(z[r])
            np.testing.assert_allclose(x[r], kf.x, rtol=0, atol=1e-10)
            np.testing.assert_allclose(P[r], kf.P, rtol=0, atol=1e-10)
            np.testing.assert_allclose(nis[r], kf.y @ kf.SI @ kf.y, rtol=1e-10)


def test_nis_is_chi2_on_a_consistent_linear_filter():
    # 2000 runs of a random-walk position filter on data from its own model: the mean NIS
    # must be 2 (m = 2) within the 99.9 % band of χ²(2·2000)/2000, i.e. ±0.15.
    rng = np.random.default_rng(2)
    R, dt = 2000, 1.0
    Phi = np.broadcast_to(np.eye(2), (R, 2, 2))
    Q, Rm = 0.3 * np.eye(2), np.diag([1.0, 2.0])
    x_true = rng.normal(size=(R, 2))
    x, P = np.zeros((R, 2)), np.broadcast_to(np.eye(2), (R, 2, 2))
    nis_all = []
    for _ in range(20):
        x_true = x_true + rng.normal(size=(R, 2)) * np.sqrt(0.3 * dt)
        z = x_true + rng.normal(size=(R, 2)) * np.sqrt([1.0, 2.0])
        P = ekf.predict(P, Phi, Q)
        x, P, nis = ekf.correct(x, P, z, np.eye(2), Rm)
        nis_all.append(nis)
    assert abs(np.mean(nis_all[-1]) - 2.0) < 0.15
    assert abs(np.mean(nis_all) - 2.0) < 0.15
    assert np.allclose(P, np.swapaxes(P, 1, 2), atol=0)


def _random_nav(rng, R):
    lat = np.radians(rng.uniform(-70, 70, R))
    h = rng.uniform(0, 3000, R)
    v = rng.normal(0, 60, (R, 3))
    q = geo.quat_normalize(rng.normal(size=(R, 4)))
    f_n = rng.normal(0, 3, (R, 3)) + [0, 0, -9.8]
    return lat, h, v, q, f_n


def _per_run(R):
    """``tau_a, tau_g (R, 3)`` and ``qc (R, 12)`` of the kernel: the same model in every run."""
    return (
        np.tile(TAU_A, (R, 1)),
        np.tile(TAU_G, (R, 1)),
        np.ascontiguousarray(np.tile(np.diagonal(QC), (R, 1))),
    )


def _block_diag(A, B):
    R, n, m = A.shape[0], A.shape[1], B.shape[-1]
    out = np.zeros((R, n + m, n + m))
    out[:, :n, :n], out[:, n:, n:] = A, B
    return out


LAYOUTS = {
    "18": ekf.StateLayout(),
    "24": ekf.StateLayout.of(accel=True, gyro=True),
    "21-gyro": ekf.StateLayout.of(accel=False, gyro=True),
}


@pytest.mark.parametrize("layout", LAYOUTS.values(), ids=LAYOUTS.keys())
@pytest.mark.parametrize("tau_f", [100.0, 0.0])
def test_fused_kernel_equals_the_numpy_equations(tau_f, layout):
    # The 15 navigation states of error_dynamics/discretize, the decoupled GBAS fix-error block
    # of fix_error_discrete (GM, or white for τ_f = 0) and any turn-on bias states
    # (StateLayout.with_turn_on: random constants driving δv, ψ), predicted together.
    rng = np.random.default_rng(3)
    R, dt, n = 50, 0.1, layout.n
    lat, h, v, q, f_n = _random_nav(rng, R)
    P = _random_spd(rng, R, n) * 1e-3
    C_fix = _random_spd(rng, R, 3) * 0.2
    f_n[::2, :2] *= 1e-3  # half the runs straight (f_h shrunk), half turning (kept)
    T = layout.summing()  # F_vψ's specific-force error carries the summed accelerometer bias
    f_jac = ekf.jacobian_specific_force(
        f_n, T @ P @ T.T, geo.normal_gravity(lat, h), np.diagonal(QC)[:3].mean() * np.ones(R)
    )
    assert np.all(f_jac[::2, :2] == 0.0) and np.any(f_jac[1::2, :2] != 0.0)
    F, G = layout.with_turn_on(
        *ekf.error_dynamics(lat, h, v, geo.quat_to_dcm(q), f_jac, TAU_A, TAU_G)
    )
    Phi, Q = ekf.discretize(F, G, QC, dt)
    phi_f, Q_f = ekf.fix_error_discrete(C_fix, tau_f, dt)
    Phi[:, ekf.FIX, ekf.FIX], Q[:, ekf.FIX, ekf.FIX] = phi_f * np.eye(3), Q_f
    expected = ekf.predict(P, Phi, Q)
    got, f_lp = P.copy(), np.zeros((R, 3))
    bad = ekf_kernels.propagate_covariance_kernel(
        got,
        lat,
        np.zeros(R),
        h,
        v,
        q,
        f_n * dt,
        f_lp,
        1.0,
        dt,
        *_per_run(R),
        phi_f,
        C_fix,
        layout.accel_turn_on,
        layout.gyro_turn_on,
    )
    assert bad == (-1, -1)
    np.testing.assert_allclose(f_lp, f_n, rtol=1e-15)  # alpha = 1: the low-pass starts at f_n
    # rtol 1e-9: a shrink factor 1 − kσ²/|f_h|² near 0 amplifies the 1e-16 differences of the two
    # gravity formulas (numpy and scalar); elsewhere they agree to 1e-13
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)
    if tau_f == 0.0:  # white fixes: the fix-error block forgets everything each epoch
        np.testing.assert_allclose(got[:, 15:18, 15:18], C_fix, rtol=1e-14)
        assert not got[:, :15, 15:18].any() and not got[:, 18:, 15:18].any()
    if n > 18:  # the turn-on states: no process noise, so their own block only gains from Φ
        assert not Q[:, 18:, 18:].any()


def _van_loan(F, G, Qc, dt):
    """Exact Φ and Q from expm([[−F, Qg], [0, Fᵀ]] Δt) (Van Loan 1978)."""
    Qg = G @ Qc @ G.T
    M = expm(np.block([[-F, Qg], [np.zeros_like(F), F.T]]) * dt)
    Phi = M[15:, 15:].T
    return Phi, Phi @ M[:15, 15:]


def test_second_order_discretization_converges_to_van_loan_at_third_order():
    # The second-order series of Φ and Q has a local error O(Δt³): halving Δt divides the error
    # by 8 (7 … 9 allows for the next-order term). At the default 0.1 s the largest Q error is the
    # missing q Δt³/3 white-noise position term (1e-7 m², nothing beside GBAS's ~1 m²); the largest Φ error is
    # the third-order gyro-bias -> attitude -> velocity -> position chain (|f| Δt³ / 6 ≈ 2e-3 m
    # per rad/s of bias here, i.e. micrometres for the paper's gyro bias).
    rng = np.random.default_rng(4)
    lat, h, v, q, f_n = _random_nav(rng, 3)
    F, G = ekf.error_dynamics(lat, h, v, geo.quat_to_dcm(q), f_n, TAU_A, TAU_G)
    for r in range(3):
        err = []
        for dt in (0.1, 0.05):
            Phi, Q = ekf.discretize(F[r : r + 1], G[r : r + 1], QC, dt)
            Phi_x, Q_x = _van_loan(F[r], G[r], QC, dt)
            err.append((np.abs(Phi[0] - Phi_x).max(), np.abs(Q[0] - Q_x).max()))
        for coarse, fine in zip(err[0], err[1], strict=True):
            assert 7.0 < coarse / fine < 9.0
        assert err[0][0] < 5e-3 and err[0][1] < 1e-6


@pytest.fixture(scope="module")
def flight():
    return sup.synthetic_truth(duration_s=40.0)


def test_error_model_predicts_how_the_strapdown_propagates_errors(flight):
    # Perturb the start of the exact synthetic flight (S-turn, 20° bank) one error state at a
    # time, fly the strapdown for 3 s on exact increments (bias errors as wrongly removed
    # biases, held constant here, so τ = ∞ in F), and compare the resulting error with Φ δx0
    # from error_dynamics along the truth.
    # Any sign or frame error in F moves a column by 100 %; the neglected O(v/R) and second-order
    # terms are < 1e-3 of each response with these sizes.
    k0, segments, per, dt = 1000, 30, 10, 0.01
    CONST = np.full(3, np.inf)
    eps = np.array([5, 5, 5, 0.2, 0.2, 0.2, 2e-3, 2e-3, 2e-3, 0.02, 0.02, 0.02, 1e-4, 1e-4, 1e-4])
    R = 16  # run 0: truth; run 1 + i: state i perturbed
    lat = np.full(R, flight.lat_rad[k0])
    lon, h = np.full(R, flight.lon_rad[k0]), np.full(R, flight.h_m[k0])
    v, q = np.tile(flight.v_n_mps[k0], (R, 1)), np.tile(flight.q_nb[k0], (R, 1))
    x0 = np.zeros((R, 15))
    x0[1:] = np.diag(eps)
    R_N, R_E = geo.radii_of_curvature(lat[0])
    lat += x0[:, 0] / (R_N + h)
    lon += x0[:, 1] / ((R_E + h) * np.cos(lat[0]))
    h -= x0[:, 2]
    v += x0[:, 3:6]
    q = geo.quat_multiply(geo.rotvec_to_quat(x0[:, 6:9]), q)
    n = segments * per
    dth = flight.dtheta_b_rad[k0 + 1 : k0 + 1 + n] - x0[:, None, 12:15] * dt
    dv = flight.dv_b_mps[k0 + 1 : k0 + 1 + n] - x0[:, None, 9:12] * dt
    prev_th, prev_v = np.zeros((R, 3)), np.zeros((R, 3))
    Phi_total = np.eye(15)
    for s in range(segments):
        f = np.zeros((R, 3))
        sl = slice(s * per, (s + 1) * per)
        mechanize_in_place(
            lat,
            lon,
            h,
            v,
            q,
            np.ascontiguousarray(dth[:, sl]),
            np.ascontiguousarray(dv[:, sl]),
            prev_th,
            prev_v,
            dt,
            f,
        )
        m = k0 + s * per + per // 2  # F along the truth (run 0), mid-segment
        C = geo.quat_to_dcm(flight.q_nb[m : m + 1])
        F, G = ekf.error_dynamics(
            flight.lat_rad[m : m + 1],
            flight.h_m[m : m + 1],
            flight.v_n_mps[m : m + 1],
            C,
            f[:1] / (per * dt),
            CONST,
            CONST,
        )
        Phi, _ = ekf.discretize(F, G, QC, per * dt)
        Phi_total = Phi[0] @ Phi_total
    dp = sup.ned_error(lat, lon, h, lat[0], lon[0], h[0])
    measured = np.concatenate([dp, v - v[0], sup.attitude_error(q, q[:1])], axis=1)[1:]
    predicted = (Phi_total @ x0[1:].T).T[:, :9]
    for i in range(15):
        scale = np.abs(predicted[i]).max()
        assert np.max(np.abs(measured[i] - predicted[i])) < 2e-3 * scale, (
            ekf.STATE_NAMES[i],
            measured[i],
            predicted[i],
        )
    assert np.all(measured[0, 0] > 4.99)  # sanity: the perturbation is there


def test_chi2_gate_is_the_published_quantile():
    # χ²(3) upper 1e-4 quantile 21.108 (tables, e.g. NIST/SEMATECH handbook 1.3.6.7.4)
    assert ekf.chi2_gate(0.9999, 3) == pytest.approx(21.108, abs=1e-3)


def test_divergence_guard_names_run_time_and_state():
    P = np.broadcast_to(np.eye(15), (4, 15, 15)).copy()
    runs = np.array([10, 11, 12, 13])
    ekf.check_divergence(P, 1.0, runs)  # fine
    P[2, 7, 7] = np.nan
    with pytest.raises(CosimError, match=r"run 12 at t = 12\.500 s.*psi_E_rad"):
        ekf.check_divergence(P, 12.5, runs)
    P[2, 7, 7] = 1.0
    P[3, 9, 10] = P[3, 10, 9] = 2.0  # diagonal positive, but not positive definite
    with pytest.raises(CosimError, match=r"run 13 at t = 3\.000 s.*not positive definite.*dba_y"):
        ekf.check_divergence(P, 3.0, runs)
    with pytest.raises(CosimError, match=r"run 11 .*navigation state"):
        ekf.check_divergence(
            np.broadcast_to(np.eye(15), (4, 15, 15)),
            0.0,
            runs,
            {"h_m": np.array([0.0, np.inf, 0.0, 0.0])},
        )


def test_kernel_flags_a_non_finite_state():
    rng = np.random.default_rng(5)
    lat, h, v, q, f_n = _random_nav(rng, 3)
    v[1, 0] = np.nan
    P = _random_spd(rng, 3, 18)
    bad = ekf_kernels.propagate_covariance_kernel(
        P,
        lat,
        np.zeros(3),
        h,
        v,
        q,
        f_n * 0.1,
        f_n.copy(),
        0.5,
        0.1,
        *_per_run(3),
        0.99,
        np.tile(np.eye(3), (3, 1, 1)),
        -1,
        -1,
    )
    assert bad[0] == 1


@pytest.mark.parametrize("n", [18, 24])
def test_position_update_kernel_equals_correct_with_the_lever_arm_h(n):
    # z = estimate − fix = −ν and H = [I, 0, −[l_n×], 0, 0, I]: the kernel's x, P and NIS equal the
    # readable Joseph-form correct(); a run beyond the gate and an invalid run are left alone.
    # n = 24: six turn-on bias states after the 18, which H does not touch (P couples them).
    rng = np.random.default_rng(6)
    R = 40
    P = _random_spd(rng, R, n) * 0.05
    nu = rng.normal(0, 1.0, (R, 3))
    nu[7] = [300.0, 0.0, 0.0]  # far beyond the gate
    l_n = rng.normal(0, 4.0, (R, 3))
    Rm = _random_spd(rng, R, 3) * 0.3
    valid = np.ones(R, dtype=bool)
    valid[11] = False
    H = np.zeros((R, 3, n))
    H[:, :, 0:3] = np.eye(3)
    H[:, :, 6:9] = -geo.skew(l_n)
    H[:, :, 15:18] = np.eye(3)
    x_ref, P_ref, nis_ref = ekf.correct(np.zeros((R, n)), P, -nu, H, Rm)
    gate = ekf.chi2_gate(0.9999, 3)
    Pk, x, nis, acc = P.copy(), np.empty((R, n)), np.empty(R), np.empty(R, dtype=bool)
    assert update_kernels.correct_position_kernel(Pk, nu, l_n, Rm, valid, gate, x, nis, acc) == (
        -1,
        -1,
    )
    want = valid & (nis_ref <= gate)
    assert not want[7] and not want[11] and want.sum() == R - 2
    assert np.array_equal(acc, want)
    np.testing.assert_allclose(nis[valid], nis_ref[valid], rtol=1e-10)
    assert np.isnan(nis[11])
    np.testing.assert_allclose(x[want], x_ref[want], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Pk[want], P_ref[want], rtol=1e-9, atol=1e-12)
    assert np.array_equal(Pk[~want], P[~want]) and not x[~want].any()


def test_feedback_moves_the_antenna_estimate_by_the_correction_the_update_computed():
    # The update computes the antenna error's correction δp + ψ × l_j with its row at l_j; the
    # feedback rotates Ĉ by −ψ, which turns the estimated lever arm l̂ = Ĉ l_b, and moves p̂ so
    # that p̂ + Ĉ l_b moves by exactly −(δp + ψ × l_j) (curvilinear to 1e-9 m over metres). With
    # l_j = l̂ and l_b = 0 it is the plain p̂ −= δp. A run not accepted is untouched.
    from cosim.nav._kernels.navigator import feedback

    rng = np.random.default_rng(11)
    R, lever_b = 4, np.array([5.6, 0.2, -1.1])
    lat, lon, h = np.radians(52.3 + np.arange(R)), np.full(R, np.radians(10.5)), np.full(R, 1e3)
    yaw = np.radians(263.0 + 20.0 * np.arange(R))
    q = geo.euler_to_quat(np.full(R, np.radians(1.0)), np.full(R, np.radians(2.0)), yaw)
    v, b_a, b_g, e = (np.zeros((R, 3)) for _ in range(4))
    x = np.zeros((R, 18))
    x[:, 0:3] = rng.normal(0.0, 1.0, (R, 3))
    x[:, 6:9] = rng.normal(0.0, np.radians(2.0), (R, 3))
    l_hat = (geo.quat_to_dcm(q) @ lever_b[:, None])[..., 0]
    turn = np.radians(10.0)  # l_j: the estimate turned by 10° about the down axis
    c, s_ = np.cos(turn), np.sin(turn)
    l_j = l_hat @ np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])
    accepted = np.array([True, True, True, False])
    ant0 = _antenna_ned(lat, lon, h, l_hat, lat, lon, h)
    args = [lat.copy(), lon.copy(), h.copy(), v, q.copy(), b_a, b_g, e]
    feedback(x, accepted, *args, lever_b, l_j)
    l_after = (geo.quat_to_dcm(args[4]) @ lever_b[:, None])[..., 0]
    ant1 = _antenna_ned(*args[:3], l_after, lat, lon, h)
    want = -(x[:, 0:3] + np.cross(x[:, 6:9], l_j))
    np.testing.assert_allclose((ant1 - ant0)[accepted], want[accepted], atol=1e-6)
    np.testing.assert_array_equal(ant1[~accepted], ant0[~accepted])
    assert np.abs(l_after - l_hat)[accepted].max() > 0.05  # the attitude did turn the lever arm


def _antenna_ned(lat, lon, h, l_n, lat_ref, lon_ref, h_ref):
    """The antenna p̂ + l_n in each run's local NED frame at its reference (metres; the feedback's
    curvilinear step, to 1e-7 of the metre-sized steps)."""
    RN, RE = geo.radii_of_curvature(lat_ref)
    return (
        np.stack(
            [
                (lat - lat_ref) * (RN + h_ref),
                (lon - lon_ref) * (RE + h_ref) * np.cos(lat_ref),
                h_ref - h,
            ],
            -1,
        )
        + l_n
    )


def test_jacobian_specific_force_drops_its_own_error_and_keeps_manoeuvres():
    # Straight flight: f̂_h is tilt error × g + noise, ~ N(0, σ²) per axis with σ² from P. Then
    # |f_h|²/σ² ~ χ²(2) and s = max(0, 1 − 6σ²/|f_h|²) > 0 only where χ²(2) > 6, i.e. in
    # e^{−3} = 5 % of the runs, and then s < 0.5 in all but e^{−6} = 0.25 % (|f_h|² > 12 σ²).
    # In a 20° banked turn (|f_h| = 3.6 m/s²) the shrink changes f by 6σ²/|f_h|² = 1.5e-4.
    rng = np.random.default_rng(12)
    R = 20000
    P = np.zeros((R, 15, 15))
    P[:, 6, 6] = P[:, 7, 7] = np.radians(0.1) ** 2
    P[:, 9, 9] = P[:, 10, 10] = P[:, 11, 11] = 5e-3**2
    gamma, q_a = np.full(R, 9.81), np.full(R, 5.7e-3**2)
    sigma2 = 9.81**2 * np.radians(0.1) ** 2 + 5e-3**2 + q_a[0] / (2 * ekf.SPECIFIC_FORCE_TAU_S)
    f = np.zeros((R, 3))
    f[:, :2] = rng.normal(0, np.sqrt(sigma2), (R, 2))
    f[:, 2] = -9.81
    out = ekf.jacobian_specific_force(f, P, gamma, q_a)
    s = out[:, 0] / f[:, 0]
    assert abs(np.mean(s > 0) - np.exp(-3)) < 0.006  # binomial σ = 0.0015
    assert np.mean(s > 0.5) < 0.005
    np.testing.assert_array_equal(out[:, 2], f[:, 2])
    turn = np.array([[3.6 * np.cos(1.0), 3.6 * np.sin(1.0), -10.4]])
    got = ekf.jacobian_specific_force(turn, P[:1], gamma[:1], q_a[:1])
    np.testing.assert_allclose(got, turn, rtol=2e-4)


@pytest.mark.parametrize("jac_turn_deg", [0.0, 12.0])
def test_cg_position_mse_is_the_second_moment_about_the_conditional_mean(jac_turn_deg):
    # Given the estimate (l̂, the fix row's l_j and P), draw [δp, ψ_D] from P: the antenna error
    # the fixes see is y = δp + ψ m_j (m_j = e_D × l_j, the filter's row), the true lever arm
    # l = l̂ − (1 − cos ψ) l̂ − sin ψ m (m = e_D × l̂), and the CG estimate is the antenna's minus
    # the lever arm's conditional mean l̄ (lever_arm_mean), so the CG error is e = y − (l̄ − l).
    # l_j is l̂ or l̂ turned by 12° (the smoothed row lags the estimate by a few degrees).
    # 4·10⁵ draws: an element of the MC mean has an sd ≤ 0.2 % of √trace and of E[eeᵀ] ≤ 0.3 %
    # of its trace (at σ_ψ = 60°); the tolerances are 1 %. The analytic l̄ is the MC mean of l;
    # from 15° on, the second moment about l̂ itself (the EKF's point) is outside the tolerance.
    rng = np.random.default_rng(5)
    lever = np.array([-0.68, -5.56, 0.0])  # 5.6 m ahead of the CG, heading 263° (RWY 26)
    m = np.array([-lever[1], lever[0], 0.0])
    c, s = np.cos(np.radians(jac_turn_deg)), np.sin(np.radians(jac_turn_deg))
    l_j = np.array([c * lever[0] - s * lever[1], s * lever[0] + c * lever[1], 0.0])
    m_j = np.array([-l_j[1], l_j[0], 0.0])
    for sigma_psi in (np.radians(2.0), np.radians(15.0), np.radians(60.0)):
        A = rng.normal(size=(4, 4)) * [0.3, 0.3, 0.3, 0.1]
        C = A @ A.T
        d = np.array([1.0, 1.0, 1.0, sigma_psi / np.sqrt(C[3, 3])])
        C = d[:, None] * C * d[None, :]  # ψ_D of σ_ψ, correlated with δp
        P = np.zeros((1, 9, 9))
        idx = [0, 1, 2, 8]
        P[0][np.ix_(idx, idx)] = C
        x = rng.multivariate_normal(np.zeros(4), C, size=400_000)
        psi = x[:, 3]
        y = x[:, :3] + psi[:, None] * m_j
        l_true = lever - (1 - np.cos(psi))[:, None] * lever - np.sin(psi)[:, None] * m
        l_bar = ekf.lever_arm_mean(lever[None], P[:, 8, 8])[0]
        np.testing.assert_allclose(l_bar, l_true.mean(axis=0), atol=1e-2 * np.linalg.norm(lever))
        e = y - (l_bar - l_true)
        mc = e.T @ e / len(e)
        got = ekf.position_mse_cg(P, lever[None], l_j[None])[0]
        np.testing.assert_allclose(e.mean(axis=0), 0.0, atol=1e-2 * np.sqrt(np.trace(mc)))
        np.testing.assert_allclose(got, mc, atol=1e-2 * np.trace(mc))
        e_hat = y - (lever - l_true)
        off = np.abs(e_hat.T @ e_hat / len(e) - got).max() / np.trace(mc)
        assert off > 1e-2 or sigma_psi < np.radians(15.0), (np.degrees(sigma_psi), off)
        if jac_turn_deg:  # the row's lever arm matters: the formula at l_j = l̂ misses it
            at_hat = ekf.position_mse_cg(P, lever[None], lever[None])[0]
            assert np.abs(at_hat - mc).max() > 2e-2 * np.trace(mc) or sigma_psi < 0.1
    # σ → 0: the filter's P_pp, and the conditional mean is l̂
    P[0, 8, :] = P[0, :, 8] = 0.0
    P[0, 8, 8] = 1e-14
    np.testing.assert_allclose(
        ekf.position_mse_cg(P, lever[None], lever[None])[0], P[0, :3, :3], atol=1e-12
    )
    np.testing.assert_allclose(ekf.lever_arm_mean(lever[None], P[:, 8, 8])[0], lever, atol=1e-12)


def test_cg_mse_at_a_fixed_true_heading_holds_per_axis_to_order_sigma_squared():
    # The per-axis check of docs/integrity.md, "Consistency": the MSE is conditional on the
    # estimated lever arm l̂ = R_D(ψ) l, which each run's heading error turns; the runs share one
    # true heading. GBAS pins the antenna (y = δp + ψ m̂ known, δp = −ψ m̂). Averaged over the
    # runs, the predicted MSE of the conditional-mean CG is, along the track (u = l/|l|),
    # r_l E cos²ψ + E sin²ψ · E sin²ψ = 1.5σ⁴ − 3σ⁶ (× |l|²) and the true one
    # E(c̄ cos ψ − 1)² = 1 − 1.5 e^{−σ²} + 0.5 e^{−3σ²} = 1.5σ⁴ − 2σ⁶: they agree to
    # 1 − 2σ²/3 (0.97 at 12°); across, c̄² E sin²ψ against the same to O(σ⁴). The EKF's point
    # p̂_a − l̂ with its MSE predicted 1.8x the true along-track MSE and 4 % short across.
    # 2·10⁵ draws: the ratios have an sd < 0.5 %.
    rng = np.random.default_rng(6)
    sigma_psi = np.radians(12.0)
    v = sigma_psi**2
    lever = np.array([-0.68, -5.56, 0.0])
    L2 = lever @ lever
    psi = rng.normal(0.0, sigma_psi, 200_000)
    c, s = np.cos(psi), np.sin(psi)
    lhat = np.stack([c * lever[0] - s * lever[1], s * lever[0] + c * lever[1], 0 * c], -1)
    mhat = np.stack([-lhat[:, 1], lhat[:, 0], 0 * c], -1)
    P = np.zeros((psi.size, 9, 9))
    P[:, 8, 8] = v
    P[:, :3, :3] = v * mhat[:, :, None] * mhat[:, None, :]
    P[:, :3, 8] = P[:, 8, :3] = -v * mhat
    err = ekf.lever_arm_mean(lhat, P[:, 8, 8]) - lever  # the CG error: l̄ − l (antenna pinned)
    u = lever / np.sqrt(L2)
    w = np.array([-u[1], u[0], 0.0])
    mse = ekf.position_mse_cg(P, lhat, lhat)
    pred_along, pred_cross = np.einsum("i,rij,j->", u, mse, u), np.einsum("i,rij,j->", w, mse, w)
    true_along, true_cross = np.mean((err @ u) ** 2), np.mean((err @ w) ** 2)
    pred_along, pred_cross = pred_along / psi.size, pred_cross / psi.size
    assert true_along == pytest.approx(L2 * (1 - 1.5 * np.exp(-v) + 0.5 * np.exp(-3 * v)), rel=0.01)
    assert pred_along / true_along == pytest.approx(1 - 2 * v / 3, abs=0.01)
    assert pred_cross / true_cross == pytest.approx(1.0, abs=0.01)


def test_a_consistent_cg_covariance_is_one_in_the_estimates_axes_and_not_in_fixed_ones():
    # The statistics tests/acceptance/test_consistency_as_broadcast.py holds the runs to, from the
    # model of tests/support/consistency.py (one true heading, each run's l̂ turned by its heading
    # error, the CG at lever_arm_mean with position_mse_cg). With an antenna covariance isotropic
    # in the horizontal everything turns with the estimate, so averaging over one true heading is
    # averaging over all, and the posterior's promises hold exactly: E[e_x²/P_xx] = 1 in the
    # estimate's axes and E[NEES] = 3. In fixed axes the per-run covariance is turned away from a
    # large error: at σ_ψ = 21.5° RMS err/σ across the track is 1.15, along 0.90, and the NEES's
    # variance is 2.2x χ²(3)'s 6. 4·10⁵ draws: the means have an sd < 0.5 % (the fixed-axis z²
    # across, heavy-tailed, 1 %); the tolerances are 1-2 %.
    rng = np.random.default_rng(21)
    cov_ant = np.diag([0.1, 0.1, 0.25])
    at_2 = cg_model_statistics(np.radians(2.0), cov_ant, 5.6, np.radians(263.0), 400_000, rng)
    at_21 = cg_model_statistics(np.radians(21.5), cov_ant, 5.6, np.radians(263.0), 400_000, rng)
    for st in (at_2, at_21):
        assert st.z2_est_along == pytest.approx(1.0, abs=0.01)
        assert st.z2_est_across == pytest.approx(1.0, abs=0.01)
        assert st.nees_mean == pytest.approx(3.0, abs=0.02)
    assert at_2.nees_var == pytest.approx(6.0, rel=0.03)  # small σ_ψ: a linear Gaussian filter
    assert at_2.z2_fixed_across == pytest.approx(1.0, abs=0.01)
    assert np.sqrt(at_21.z2_fixed_across) == pytest.approx(1.15, abs=0.02)
    assert np.sqrt(at_21.z2_fixed_along) == pytest.approx(0.90, abs=0.02)
    assert at_21.nees_var > 2.0 * 6.0


def test_position_update_kernel_reports_the_first_failed_factorization_whatever_the_lanes():
    # the Joseph form and its Cholesky test run 8 runs to a vector (cosim.lanes): a
    # run updated in a batch of 21 (lanes 0-7, 8-15, 16-20) is bit for bit the run updated alone,
    # and the divergence guard reports the first run whose updated P is not positive definite,
    # at the pivot the scalar factorization of that run stops at
    rng = np.random.default_rng(11)
    R, n = 21, 18
    P = _random_spd(rng, R, n) * 0.05
    P[[9, 17], 4, 4] = -1e-3  # a velocity variance below zero, which the fix does not reach
    nu, l_n = rng.normal(0, 1.0, (R, 3)), rng.normal(0, 4.0, (R, 3))
    Rm, valid = _random_spd(rng, R, 3) * 0.3, np.ones(R, dtype=bool)
    gate = ekf.chi2_gate(0.9999, 3)

    def update(P, *inputs):
        P, m = P.copy(), P.shape[0]
        out = np.empty((m, n)), np.empty(m), np.empty(m, dtype=bool)
        bad = update_kernels.correct_position_kernel(P, *inputs, gate, *out)
        return bad, P, out

    bad, Pk, (x, nis, acc) = update(P, nu, l_n, Rm, valid)
    assert acc.all()
    pivot = update_kernels.first_not_positive_definite(Pk[9:10])
    assert pivot[0] == 0 and bad == (9, pivot[1]) and pivot[1] >= 0
    for r in range(R):
        bad_r, P_r, (x_r, nis_r, _) = update(
            P[r : r + 1], nu[r : r + 1], l_n[r : r + 1], Rm[r : r + 1], valid[r : r + 1]
        )
        assert np.array_equal(P_r[0], Pk[r]) and np.array_equal(x_r[0], x[r]) and nis_r[0] == nis[r]
        assert (bad_r[0] == 0) == (r in (9, 17))
