"""The integrity monitor (eq. 4–5) and its analytic model (eq. 7–15)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.nav import integrity as ig
from cosim.nav.fusion import fused_error_model
from cosim.scenario import default_scenario
from cosim.sensors.imu_model import G0_MPS2, ImuErrorModel, mounting_dcms

K_FFMD, K_MD = ig.k_multipliers(3)
COURSE = np.radians(264.7)  # EDVE runway 26
G = G0_MPS2
ACCEL = ig.AccelDiffusion(1.2e-3 * G, 100.0, 3, 1e-3 * G, b0_sigma_mps2=1e-3, v0_sigma_mps=0.05)


def _P(r: int, pos_var: float = 0.25, ba_var: float = 1e-6, growth: float = 0.0) -> np.ndarray:
    """A (r, 15, 15) covariance: position variance + growth, accel-bias variance."""
    d = np.array(
        [pos_var, pos_var, pos_var + growth, *[1e-3] * 3, *[1e-6] * 3, *[ba_var] * 3, *[1e-9] * 3]
    )
    return np.tile(np.diag(d), (r, 1, 1))


def _monitor(method: str = "ekf", prior: float | None = None) -> ig.IntegrityMonitor:
    return ig.IntegrityMonitor(method, K_FFMD, K_MD, COURSE, ACCEL, prior)


# --- protection levels -------------------------------------------------------------------------


def test_with_a_fix_the_pl_is_the_gbas_pl_or_the_filtered_bound() -> None:
    m = _monitor()
    P = _P(2)
    P[1, 2, 2] = 1.0  # run 1: the filter's own σ_D = 1 m exceeds the fix's VPL / K_ffmd
    e = m.step(0.0, True, [4.0, 4.0], [6.0, 6.0], [0.6, 0.6], [0.9, 0.9], P, 10.0, 40.0)
    np.testing.assert_allclose(e.vpl_m, [4.0, K_FFMD * 1.0])
    np.testing.assert_allclose(e.lpl_m, [6.0, 6.0])
    assert not e.coasting.any() and np.all(e.coast_s == 0.0)
    assert not (e.vpl_alert.any() or e.lpl_alert.any())


def test_before_any_fix_the_pl_is_infinite_and_alerts() -> None:
    e = _monitor().step(0.0, False, np.nan, np.nan, np.nan, np.nan, _P(1), 10.0, 40.0)
    assert np.isinf(e.vpl_m).all() and np.isinf(e.coast_s).all() and e.vpl_alert.all()


def test_ekf_coast_follows_eq5_with_the_gbas_seed() -> None:
    """σ_V² = P_DD(t) + σ_vert,fix² − P_DD(fix); bias ½Δt²·ρ·√λmax(P_ba); eq. (5) H0/H1 max."""
    prior = 2e-3
    m = _monitor("ekf", prior)
    ba_var = 1e-6  # ρ = 1e-6 / 4e-6 = 0.25
    m.step(10.0, True, 5.0, 8.0, 0.6, 1.0, _P(1, 0.25, ba_var), 10.0, 40.0)
    e = m.step(14.0, False, np.nan, np.nan, np.nan, np.nan, _P(1, 0.25, ba_var, 0.75), 10.0, 40.0)
    sigma = np.sqrt(0.25 + 0.75 + 0.6**2 - 0.25)
    bias = 0.5 * 4.0**2 * 0.25 * 1e-3
    expect = bias + max(K_FFMD * sigma, 5.0 + K_MD * (sigma - 0.6))
    assert e.vpl_m[0] == pytest.approx(expect, rel=1e-12)
    sig_l = np.sqrt(0.25 + 1.0**2 - 0.25)  # the lateral variance did not grow
    assert e.lpl_m[0] == pytest.approx(bias + max(K_FFMD * sig_l, 8.0 + K_MD * (sig_l - 1.0)))
    assert e.coasting[0] and e.coast_s[0] == 4.0


def test_ekf_bias_term_vanishes_when_the_bias_is_observed() -> None:
    m = _monitor("ekf", 2e-3)
    m.step(0.0, True, 3.0, 5.0, 0.5, 0.8, _P(1, ba_var=0.0), 10.0, 40.0)
    e = m.step(5.0, False, np.nan, np.nan, np.nan, np.nan, _P(1, ba_var=0.0), 10.0, 40.0)
    assert e.vpl_m[0] == pytest.approx(max(K_FFMD * 0.5, 3.0), rel=1e-12)


def test_analytic_coast_is_the_gbas_density_convolved_with_the_diffusion() -> None:
    """σ_V² = σ_vert² + Var h(Δt), Var h from the averaged model, checked in closed form."""
    m = _monitor("analytic")
    m.step(0.0, True, 3.0, 5.0, 0.5, 0.8, _P(1), 10.0, 40.0)
    dt = 12.0
    e = m.step(dt, False, np.nan, np.nan, np.nan, np.nan, _P(1), 10.0, 40.0)
    a, k = 1.0 / ACCEL.gm_tau_s, ACCEL.count
    q_b = 2 * ACCEL.gm_sigma_mps2**2 * a / k  # eq. (15): ÷ K
    g = dt / a - (1 - np.exp(-a * dt)) / a**2  # h response to a unit b1(0)
    int_g2 = (
        dt**3 / (3 * a**2)
        + dt / a**4
        + (1 - np.exp(-2 * a * dt)) / (2 * a**5)
        - dt**2 / a**3
        + 2 * (1 - np.exp(-a * dt) * (1 + a * dt)) / a**5
        - 2 * (1 - np.exp(-a * dt)) / a**5
    )
    var_h = (
        ACCEL.b0_sigma_mps2**2 / k * g**2
        + ACCEL.v0_sigma_mps**2 * dt**2
        + q_b * int_g2
        + ACCEL.noise_density_mps2_rthz**2 / k * dt**3 / 3
    )
    sigma = np.sqrt(0.5**2 + var_h)
    # tabulated every 50 ms and interpolated linearly in σ²: exact at a table point
    assert e.vpl_m[0] == pytest.approx(max(K_FFMD * sigma, 3.0 + K_MD * (sigma - 0.5)), rel=1e-9)


def test_coast_table_recursion_equals_the_direct_matrix_exponential() -> None:
    model = ig.AccelDiffusion(
        1.2e-3 * G, 100.0, 3, 1e-3 * G, 1e-3, b0_mean_mps2=1e-3, v0_sigma_mps=0.1
    )
    bias, var = ig.coast_error_table(model, 0.05, 6001)
    cov0 = np.diag([1e-6 / 3, 0.01, 0.0])
    m, c = ig.gm_chain_moments(
        [10.0, 300.0], 100.0, model.q_b_m2ps5, model.q_v_m2ps3, [1e-3, 0, 0], cov0
    )
    np.testing.assert_allclose(bias[[200, 6000]], np.abs(m[:, 2]), rtol=1e-10)
    np.testing.assert_allclose(var[[200, 6000]], c[:, 2, 2], rtol=1e-10)


def test_gm_chain_moments_small_time_limits() -> None:
    """t ≪ τ: Var h → q_b t⁵/20 (bias diffusion), q_v t³/3 (white noise), σ0² t⁴/4 (initial b1)."""
    t = np.array([0.5])
    _, c = ig.gm_chain_moments(t, 1e9, 1.0, 0.0, [0, 0, 0], np.zeros((3, 3)))
    assert c[0, 2, 2] == pytest.approx(t[0] ** 5 / 20, rel=1e-6)
    _, c = ig.gm_chain_moments(t, 1e9, 0.0, 1.0, [0, 0, 0], np.zeros((3, 3)))
    assert c[0, 2, 2] == pytest.approx(t[0] ** 3 / 3, rel=1e-6)
    m, c = ig.gm_chain_moments(t, 1e9, 0.0, 0.0, [2.0, 0, 0], np.diag([1.0, 0, 0]))
    assert c[0, 2, 2] == pytest.approx(t[0] ** 4 / 4, rel=1e-6)
    assert m[0, 2] == pytest.approx(2.0 * t[0] ** 2 / 2, rel=1e-6)


@pytest.mark.parametrize("method", ["ekf", "analytic"])
def test_coasting_pl_never_decreases_through_an_outage(method: str) -> None:
    """Even when the navigator's covariance shrinks mid-coast (eq. 5 takes the max)."""
    m = _monitor(method, 2e-3)
    rng = np.random.default_rng(3)
    vpl, lpl = [], []
    with np.errstate(all="raise"):
        for i in range(200):
            t = 0.1 * i
            fix = t < 2.0 or t >= 17.0
            growth = abs(np.sin(t)) * 3.0  # up and down
            P = _P(4, 0.2 + 0.05 * rng.random(), 1e-6, growth)
            e = m.step(t, fix, 4.0, 7.0, 0.6, 0.9, P, 10.0, 40.0)
            if 2.0 <= t < 17.0:
                vpl.append(e.vpl_m)
                lpl.append(e.lpl_m)
            elif t < 2.0:
                last_fix_vpl = e.vpl_m
    v, lat = np.array(vpl), np.array(lpl)
    assert np.all(np.diff(v, axis=0) >= 0) and np.all(np.diff(lat, axis=0) >= 0)
    assert np.all(v[0] >= last_fix_vpl)  # no drop at the transition
    assert np.all(vpl[-1] > vpl[0])


def test_runs_are_independent_and_scalar_inputs_broadcast() -> None:
    m = _monitor("ekf", 2e-3)
    m.step(0.0, [True, True], 4.0, 6.0, 0.6, 0.9, _P(2), 10.0, 40.0)
    e = m.step(
        1.0,
        [False, True],
        [np.nan, 3.0],
        [np.nan, 5.0],
        [np.nan, 0.5],
        [np.nan, 0.8],
        _P(2, growth=1.0),
        np.array([10.0, 10.0]),
        40.0,
    )
    assert e.coasting.tolist() == [True, False] and e.coast_s.tolist() == [1.0, 0.0]
    assert e.vpl_m[1] == pytest.approx(max(3.0, K_FFMD * np.sqrt(1.25)))
    assert e.vpl_m[0] > 4.0


@pytest.mark.parametrize("method", ["ekf", "analytic"])
def test_run_i_is_bit_identical_whatever_the_batch(method: str) -> None:
    rng = np.random.default_rng(5)
    A = rng.normal(size=(50, 15, 15))
    P = np.einsum("rij,rkj->rik", A, A) * 0.1  # (50, 15, 15) positive definite, all different
    fix = rng.random((300, 50)) < 0.5
    fix[100:200] = False  # an outage

    def series(r: slice) -> np.ndarray:
        m = _monitor(method, 2e-3)
        out = [
            m.step(0.1 * e, fix[e, r], 4.0, 6.0, 0.6, 0.9, P[r] * (1.0 + 0.01 * e), 20.0, 40.0)
            for e in range(300)
        ]
        return np.array([[o.vpl_m, o.lpl_m, o.coast_s] for o in out])

    batch = series(slice(0, 50))
    for i in range(5):
        assert np.array_equal(series(slice(i, i + 1))[..., 0], batch[..., i])


def test_constructor_and_scenario() -> None:
    with pytest.raises(ValueError, match="method"):
        ig.IntegrityMonitor("kalman", K_FFMD, K_MD, COURSE)
    with pytest.raises(ValueError, match="analytic"):
        ig.IntegrityMonitor("analytic", K_FFMD, K_MD, COURSE)
    with pytest.raises(ValueError, match="reference_receivers"):
        ig.k_multipliers(5)
    assert ig.k_multipliers(3) == (5.81, 2.898) and ig.k_multipliers(2, 6.0)[0] == 6.0
    sc = default_scenario()
    fused = fused_error_model(ImuErrorModel.from_config(sc.imu), mounting_dcms("aligned", 3))
    m = ig.IntegrityMonitor.from_scenario(sc, fused)
    assert m.method is ig.Method(sc.integrity.method) and m.k_ffmd == K_FFMD
    np.testing.assert_allclose(m.u_xtrack_n, [-np.sin(COURSE), np.cos(COURSE), 0.0], atol=1e-3)
