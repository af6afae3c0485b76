"""The integrity monitor (eq. 4–5, DO-253 vertical, the lever-arm bound) and its analytic chains
(eq. 7–15), each against hand-derived closed forms or brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from cosim.nav import integrity as ig
from cosim.nav._kernels import integrity as k
from cosim.scenario import default_scenario
from cosim.sensors.imu_model import G0_MPS2

K_FFMD, K_MD = 5.81, 2.898  # CAT I, M = 3
COURSE = np.radians(264.7)  # EDVE runway 26
GPA = np.radians(3.0)
G = G0_MPS2
ACCEL = ig.AccelDiffusion(1.2e-3 * G / np.sqrt(3), 100.0, 1, 1e-3 * G / np.sqrt(3))
GYRO = (np.radians(0.1) / np.sqrt(3), 300.0, np.radians(0.05) / np.sqrt(3))
DT = 0.1
NAN = np.nan
ZERO_LEVER = np.zeros(3)


def _P(r: int, pos_var: float = 0.25, ba_var: float = 1e-6, psi_d_var: float = 1e-6) -> np.ndarray:
    """A (r, 15, 15) diagonal covariance."""
    d = np.array([pos_var] * 3 + [1e-3] * 3 + [1e-6, 1e-6, psi_d_var] + [ba_var] * 3 + [1e-9] * 3)
    return np.tile(np.diag(d), (r, 1, 1))


def _monitor(method: str = "ekf", point: str = "cg", reading: str = "stationary", prior=None):
    return ig.IntegrityMonitor(
        method, K_FFMD, K_MD, COURSE, GPA, ACCEL, GYRO, 3, DT, point, reading, prior
    )


def _w_vert() -> np.ndarray:
    return np.array([np.tan(GPA) * np.cos(COURSE), np.tan(GPA) * np.sin(COURSE), -1.0])


def _step(m, t, fix, P, lever=ZERO_LEVER, g=(4.0, 6.0, 0.6, 0.9), al=(10.0, 40.0)):
    return m.step(t, fix, *g, P, lever, *al)


# --- with a fix ----------------------------------------------------------------------------------


def test_with_a_fix_the_pl_is_the_gbas_pl_or_the_filtered_do253_bound() -> None:
    m = _monitor()
    P = _P(2)
    P[1, 2, 2] = 1.0  # run 1: σ_D = 1 m; the DO-253 vertical adds tan²(GPA) · σ_along²
    e = _step(m, 0.0, True, P, g=([4.0, 4.0], [6.0, 6.0], [0.6, 0.6], [0.9, 0.9]))
    w = _w_vert()
    sv1 = math.sqrt(w @ P[1, :3, :3] @ w)
    np.testing.assert_allclose(e.vpl_m, [4.0, K_FFMD * sv1], rtol=1e-12)
    assert sv1 > 1.0  # DO-253's vertical is not P_DD alone
    np.testing.assert_allclose(e.lpl_m, [6.0, 6.0])
    assert not e.coasting.any() and np.all(e.coast_s == 0.0)
    assert not (e.vpl_alert.any() or e.lpl_alert.any())
    np.testing.assert_allclose(e.levels[:, 0], e.levels[:, 1])  # every method: the fix's PL


def test_before_any_accepted_fix_the_pl_is_infinite_and_alerts() -> None:
    e = _step(_monitor(), 0.0, False, _P(1), g=(NAN,) * 4)
    assert np.isinf(e.levels).all() and np.isinf(e.coast_s).all() and e.vpl_alert.all()


def test_the_antenna_variance_is_h_p_ht() -> None:
    rng = np.random.default_rng(1)
    A = rng.standard_normal((15, 15))
    P = A @ A.T
    lever, w = np.array([5.0, 1.0, -2.5]), rng.standard_normal(3)
    skew = np.array([[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]], [-lever[1], lever[0], 0]])
    H = np.zeros((3, 15))
    H[:, :3], H[:, 6:9] = np.eye(3), -skew  # δp_ant = δp + ψ × l
    want = w @ H @ P @ H.T @ w
    assert k.antenna_var(P, *w, *lever) == pytest.approx(want, rel=1e-12)
    Hv = np.zeros((3, 15))
    Hv[:, 3:6] = np.eye(3)
    assert k.antenna_cov_pv(P, *w, *lever) == pytest.approx(w @ H @ P @ Hv.T @ w, rel=1e-12)


# --- the lever-arm term ----------------------------------------------------------------------------


def _brute(w: np.ndarray, l_h: np.ndarray, psi_max: float) -> float:
    psi = np.linspace(-min(psi_max, np.pi), min(psi_max, np.pi), 200001)
    rot = np.stack([np.cos(-psi) * l_h[0] - np.sin(-psi) * l_h[1],
                    np.sin(-psi) * l_h[0] + np.cos(-psi) * l_h[1]], -1)  # fmt: skip
    return float(np.max(np.abs((l_h - rot) @ w[:2])))


@pytest.mark.parametrize("psi_max", [0.0, 0.05, 0.3, 1.0, 1.7, 3.0, 4.0])
def test_heading_lever_bound_is_the_exact_maximum_over_the_heading_interval(psi_max) -> None:
    rng = np.random.default_rng(int(psi_max * 10))
    for _ in range(20):
        w, l_h = rng.standard_normal(2), rng.standard_normal(2) * 4.0
        got = k.heading_lever_bound(w[0], w[1], l_h[0], l_h[1], psi_max)
        assert got == pytest.approx(_brute(w, l_h, psi_max), abs=1e-6 * (1 + np.abs(l_h).sum()))


def test_heading_lever_bound_small_and_large_angles() -> None:
    # lever along the course, lateral direction: small ψ gives |l| ψ (the linear term);
    # 90° gives |l|; beyond it the bound stays |l| sin(90°) = |l| (no growth past the maximum)
    u_x = np.array([np.cos(COURSE), np.sin(COURSE)])
    u_y = np.array([-np.sin(COURSE), np.cos(COURSE)])
    lever = 5.0 * u_x
    assert k.heading_lever_bound(*u_y, *lever, 0.01) == pytest.approx(5.0 * np.sin(0.01))
    assert k.heading_lever_bound(*u_y, *lever, np.pi / 2) == pytest.approx(5.0)
    assert k.heading_lever_bound(*u_y, *lever, 2.5) == pytest.approx(5.0)
    # along the lever: 1 − cos ψ (zero to first order, what the linear model misses)
    assert k.heading_lever_bound(*u_x, *lever, 1.0) == pytest.approx(5.0 * (1 - np.cos(1.0)))


def test_the_cg_pl_adds_the_lever_arm_bound_the_antenna_pl_does_not() -> None:
    """Heading σ 17° (unobservable heading): CG LPL = antenna LPL + the bound at 5.81 σ_ψ."""
    lever = np.array([5.0 * np.cos(COURSE), 5.0 * np.sin(COURSE), -2.5])
    P = _P(1, psi_d_var=np.radians(17.0) ** 2)
    cg = _step(_monitor(point="cg"), 0.0, True, P, lever)
    ant = _step(_monitor(point="antenna"), 0.0, True, P, lever)
    u_y = np.array([-np.sin(COURSE), np.cos(COURSE)])
    b = k.heading_lever_bound(*u_y, *lever[:2], K_FFMD * np.radians(17.0))
    tilt = K_FFMD * np.sqrt(1e-6 * (lever[2] ** 2 * (u_y**2).sum()))  # ψ_t · (l × w)
    assert b == pytest.approx(5.0, rel=1e-9)  # 5.81·17° = 99° > 90°: the whole lever arm
    assert cg.lpl_m[0] - ant.lpl_m[0] == pytest.approx(b + tilt, rel=1e-6)


# --- coasting --------------------------------------------------------------------------------------


def test_ekf_coast_follows_eq5_with_the_gbas_seed_and_the_bias_term() -> None:
    prior = 2e-3
    m = _monitor("ekf", prior=prior)
    ba_var = 1e-6  # ρ = 1e-6 / 4e-6 = 0.25
    _step(m, 10.0, True, _P(1, 0.25, ba_var), g=(5.0, 8.0, 0.6, 1.0))
    P1 = _P(1, 0.25, ba_var)
    P1[0, 2, 2] += 0.75  # the down variance grew by 0.75 m² in 4 s
    e = _step(m, 14.0, False, P1, g=(NAN,) * 4)
    w = _w_vert()
    s_fix = math.sqrt(w @ _P(1)[0, :3, :3] @ w)
    sigma = math.sqrt(w @ P1[0, :3, :3] @ w + 0.6**2 - s_fix**2)
    bias = 0.5 * 4.0**2 * 0.25 * 1e-3 * np.linalg.norm(w)
    assert e.vpl_m[0] == pytest.approx(
        bias + max(K_FFMD * sigma, 5.0 + K_MD * (sigma - 0.6)), rel=1e-12
    )
    sig_l = math.sqrt(1.0**2)  # the lateral variance did not grow
    bias_l = 0.5 * 4.0**2 * 0.25 * 1e-3
    assert e.lpl_m[0] == pytest.approx(bias_l + max(K_FFMD * sig_l, 8.0 + K_MD * (sig_l - 1.0)))
    assert e.coasting[0] and e.coast_s[0] == 4.0


def test_a_rejected_fix_does_not_reseed_the_coast() -> None:
    """The monitor re-seeds on the fixes the EKF applied, not on GBAS availability."""
    m = _monitor()
    _step(m, 0.0, True, _P(1))
    for t in np.arange(1, 51) * DT:
        e = _step(m, t, False, _P(1, 1.0 + t), g=(3.0, 5.0, 0.5, 0.8))  # GBAS there, rejected
    assert e.coast_s[0] == pytest.approx(5.0) and e.vpl_m[0] > 5.81 * 2.0


def _closed_form_var_h(dt: float, b0_var: float, v0_var: float, q_b: float, q_v: float) -> float:
    """Var h(Δt) of db = −b/τ dt + √q_b dB, dv = b dt + √q_v dW, dh = v dt (τ = 100 s)."""
    a = 1.0 / ACCEL.gm_tau_s
    g = dt / a - (1 - np.exp(-a * dt)) / a**2  # h response to a unit b(0)
    int_g2 = (
        dt**3 / (3 * a**2)
        + dt / a**4
        + (1 - np.exp(-2 * a * dt)) / (2 * a**5)
        - dt**2 / a**3
        + 2 * (1 - np.exp(-a * dt) * (1 + a * dt)) / a**5
        - 2 * (1 - np.exp(-a * dt)) / a**5
    )
    return b0_var * g**2 + v0_var * dt**2 + q_b * int_g2 + q_v * dt**3 / 3


@pytest.mark.parametrize("reading", ["stationary", "diffusion"])
def test_paper_seeded_analytic_coast_is_the_gbas_density_convolved_with_the_diffusion(reading):
    """σ² = σ_fix² + Var h(Δt) with b1(0) ~ N(0, (1e-3)²/K), v(0) = 0 (paper Fig. 1–2), in
    closed form; the two readings of σ_b1 differ by the factor 2/τ in the driving PSD."""
    m = _monitor("analytic_paper", reading=reading)
    P = _P(1, pos_var=0.04)  # the navigator's σ below GBAS's: σ_fix is GBAS's 0.5 m
    _step(m, 0.0, True, P, g=(3.0, 5.0, 0.5, 0.8))
    n = 120
    for i in range(1, n + 1):
        e = _step(m, i * DT, False, P, g=(NAN,) * 4)
    s = ACCEL.gm_sigma_mps2
    q_b = 2 * s**2 / ACCEL.gm_tau_s if reading == "stationary" else s**2
    var_h = _closed_form_var_h(n * DT, 1e-6 / 3, 0.0, q_b, ACCEL.q_v_m2ps3)
    sigma = np.sqrt(0.5**2 + var_h)
    assert e.vpl_m[0] == pytest.approx(max(K_FFMD * sigma, 3.0 + K_MD * (sigma - 0.5)), rel=1e-9)


def test_navigator_seeded_vertical_chain_takes_p_at_the_fix() -> None:
    """analytic_ekf vertical: σ² = σ_fix² + Var h (b0 = λmax P_ba, v0 = P_vD) + tan²(GPA)·Var
    of the along-track chain + 2Δt|cov(p, v)| (here 0), the chains against Van Loan."""
    m = _monitor("analytic_ekf")
    P0 = _P(1, pos_var=0.04, ba_var=4e-6)
    _step(m, 0.0, True, P0, g=(3.0, 5.0, 0.5, 0.8))
    n = 150
    for i in range(1, n + 1):
        e = _step(m, i * DT, False, P0, g=(NAN,) * 4)
    t = n * DT
    var_v = _closed_form_var_h(t, 4e-6, 1e-3, 2 * ACCEL.gm_sigma_mps2**2 / 100.0, ACCEL.q_v_m2ps3)
    phi3, qd3, phi5, qd5 = ig.chain_matrices(ACCEL, *GYRO, "stationary", DT)
    C = np.diag([1e-9, 1e-6, 4e-6, 1e-3, 0.0])  # b_g, tilt, b_a, v, p seeds of P0
    for _ in range(n):
        C = phi5 @ C @ phi5.T + qd5
    sigma = np.sqrt(0.5**2 + var_v + np.tan(GPA) ** 2 * C[4, 4])
    assert e.levels[0, 2, 0] == pytest.approx(
        max(K_FFMD * sigma, 3.0 + K_MD * (sigma - 0.5)), rel=1e-9
    )


def test_chain_matrices_against_the_matrix_exponential() -> None:
    phi3, qd3, phi5, qd5 = ig.chain_matrices(ACCEL, *GYRO, "stationary", 0.5)
    a = np.array([[-0.01, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    np.testing.assert_allclose(phi3, scipy.linalg.expm(a * 0.5), rtol=1e-12)
    _, c = ig.gm_chain_moments(
        [0.5],
        100.0,
        2 * ACCEL.gm_sigma_mps2**2 / 100.0,
        ACCEL.q_v_m2ps3,
        [0, 0, 0],
        np.zeros((3, 3)),
    )
    np.testing.assert_allclose(qd3, c[0], rtol=1e-10, atol=1e-18)
    # the 5-state chain: θ̇ = b_g, v̇ = g θ + b_a (the tilt turns gravity into acceleration)
    assert phi5[3, 1] == pytest.approx(G * 0.5, rel=1e-6) and phi5[4, 3] == pytest.approx(0.5)


def test_gm_chain_moments_small_time_limits() -> None:
    """t ≪ τ: Var h → q_b t⁵/20 (bias diffusion), q_v t³/3 (white noise), σ0² t⁴/4 (initial b1)."""
    t = np.array([0.5])
    _, c = ig.gm_chain_moments(t, 1e9, 1.0, 0.0, [0, 0, 0], np.zeros((3, 3)))
    assert c[0, 2, 2] == pytest.approx(t[0] ** 5 / 20, rel=1e-6)
    _, c = ig.gm_chain_moments(t, 1e9, 0.0, 1.0, [0, 0, 0], np.zeros((3, 3)))
    assert c[0, 2, 2] == pytest.approx(t[0] ** 3 / 3, rel=1e-6)
    _, c = ig.gm_chain_moments(t, 1e9, 0.0, 0.0, [0, 0, 0], np.diag([1.0, 0, 0]))
    assert c[0, 2, 2] == pytest.approx(t[0] ** 4 / 4, rel=1e-6)


@pytest.mark.parametrize("method", ig.PL_METHODS)
def test_coasting_pl_never_decreases_through_an_outage(method: str) -> None:
    m = _monitor(method)
    lever = np.array([5.0, 0.0, -2.5])
    rng = np.random.default_rng(2)
    P = _P(3, psi_d_var=0.04)
    _step(m, 0.0, True, P, np.tile(lever, (3, 1)))
    prev = None
    for i in range(1, 200):
        Pi = _P(3, 0.25 + 0.01 * i, psi_d_var=0.04 + 1e-4 * i)
        li = lever + rng.normal(0, 0.05, (3, 3))  # turbulence rotates the lever arm
        e = _step(m, i * DT, False, Pi, li, g=(NAN,) * 4)
        if prev is not None:
            assert np.all(e.levels >= prev)
        prev = e.levels
    assert np.all(e.levels[:, :, 0] > 4.0)


@pytest.mark.parametrize("alone", [4, 11])
def test_run_i_is_bit_identical_whatever_the_batch(alone: int) -> None:
    # 13 runs: the chains of runs 0-7 advance in 8 vector lanes, of runs 8-12 in 5, a run alone
    # one at a time; each run's fixes its own (a lane that does not step is left as it was)
    rng = np.random.default_rng(5)
    R = 13
    A = rng.standard_normal((R, 15, 15)) * 0.1
    P = A @ np.swapaxes(A, 1, 2) + _P(R)
    lever = rng.standard_normal((R, 3))
    first_fix = np.arange(R) % 4  # no fix before it: PL +inf
    out_all, out_one = [], []
    for runs, out in ((np.arange(R), out_all), (np.array([alone]), out_one)):
        m = _monitor("analytic_ekf")
        for i in range(30):
            fix = ((i + runs) % 5 == 0) & (i < 12 + runs) & (i >= first_fix[runs])
            g = (np.full(runs.size, 3.0), np.full(runs.size, 5.0), 0.5, 0.8)
            out.append(_step(m, i * DT, fix, P[runs] * (1 + 0.01 * i), lever[runs], g).levels)
    assert any(np.isinf(a[alone]).all() for a in out_all)  # before the run's first fix
    for a, b in zip(out_all, out_one, strict=True):
        assert np.array_equal(a[alone], b[0], equal_nan=True)


def test_from_scenario_and_bad_arguments() -> None:
    from cosim.nav.fusion import fused_error_model
    from cosim.sensors.imu import ImuArray

    sc = default_scenario()
    imu = ImuArray.from_scenario(sc, np.arange(1))
    fused = fused_error_model(imu.model, imu.C_sb, np.ones(imu.count, dtype=bool))
    m = ig.IntegrityMonitor.from_scenario(sc, fused)
    assert m.method == "ekf" and m.protected_point == "cg" and m.dt_epoch_s == 0.1
    from cosim.conventions import paper_overrides

    paper = sc.with_updates(paper_overrides())
    assert ig.IntegrityMonitor.from_scenario(paper, fused).method == "analytic_paper"
    with pytest.raises(ValueError, match="allowed ekf, analytic_paper, analytic_ekf"):
        _monitor("kalman")
    with pytest.raises(ValueError, match="protected point"):
        _monitor(point="wheel")


def test_steps_over_epochs_are_the_steps_one_by_one() -> None:
    # IntegrityMonitor.steps (one kernel call over N epochs) against N calls of step, through a
    # fix, a coast and a fix again, per-run inputs
    rng = np.random.default_rng(3)
    n, r = 7, 2
    P = np.stack([_P(r, pos_var=0.25 + 0.01 * e) for e in range(n)])
    lever = rng.normal(0.0, 3.0, (n, r, 3))
    lever_jac = lever + rng.normal(0.0, 0.3, (n, r, 3))
    fix = np.zeros((n, r), bool)
    fix[0], fix[5, 1] = True, True
    g_pl = np.tile([4.0, 6.0], (n, r, 1))
    g_sig = np.tile([0.6, 0.9], (n, r, 1))
    al = np.tile([10.0, 40.0], (n, r, 1))
    t = DT * np.arange(n)
    one, many = _monitor("analytic_ekf"), _monitor("analytic_ekf")
    pl, alert, coast = many.steps(t, fix, g_pl, g_sig, P, lever, lever_jac, al)
    for e in range(n):
        want = one.step(
            t[e], fix[e], *g_pl[e].T, *g_sig[e].T, P[e], lever[e], *al[e].T, lever_jac[e]
        )
        got = many.epoch(pl[e], alert[e], coast[e])
        for f in ("vpl_m", "lpl_m", "vpl_alert", "lpl_alert", "coasting", "coast_s", "levels"):
            assert np.array_equal(getattr(got, f), getattr(want, f)), (e, f)
