"""GBAS DO-253 maths: σ curves against the tables, a hand geometry against the closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.sensors import do253, gbas

ELEVATIONS_DEG = (5.0, 30.0, 90.0)


# --- σ curves against the tabulated formulas ---------------------------------------------------


def _gad_table(theta_deg: float, gad: str, m: int) -> float:
    """Annex 10 App. B Table B-74 typed in by hand: sqrt((a0 + a1 e^(−θ/θ0))²/M + a2²)."""
    if gad == "A":
        a0, a1, th0, a2 = 0.50, 1.65, 14.3, 0.08
    elif gad == "B":
        a0, a1, th0, a2 = 0.16, 1.07, 15.5, 0.08
    elif theta_deg > 35.0:  # GAD C, high elevations
        a0, a1, th0, a2 = 0.15, 0.84, 15.5, 0.04
    else:  # GAD C, 5–35°
        a0, a1, th0, a2 = 0.24, 0.0, 15.5, 0.04
    return math.sqrt((a0 + a1 * math.exp(-theta_deg / th0)) ** 2 / m + a2**2)


@pytest.mark.parametrize("gad", ["A", "B", "C"])
@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_sigma_pr_gnd_equals_table(gad, m):
    got = do253.sigma_pr_gnd_m(np.deg2rad(ELEVATIONS_DEG), gad, m)
    want = [_gad_table(th, gad, m) for th in ELEVATIONS_DEG]
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)


def test_sigma_pr_gnd_known_values():
    # hand arithmetic: GAD B, M = 3, 90°: (0.16 + 1.07·e^(−90/15.5))²/3 + 0.08² → 0.123611 m;
    # GAD C, M = 3, 30° (flat branch): sqrt(0.24²/3 + 0.04²) = √0.0208 = 0.144222 m
    assert do253.sigma_pr_gnd_m(np.deg2rad(90.0), "B", 3) == pytest.approx(0.123611, abs=2e-6)
    assert do253.sigma_pr_gnd_m(np.deg2rad(30.0), "C", 3) == pytest.approx(0.144222, abs=2e-6)


@pytest.mark.parametrize(
    ("aad", "a0", "a1", "th0"), [("A", 0.15, 0.43, 6.9), ("B", 0.11, 0.13, 4.0)]
)
def test_sigma_pr_air_equals_formula(aad, a0, a1, th0):
    got = do253.sigma_pr_air_m(np.deg2rad(ELEVATIONS_DEG), aad)
    want = [
        math.sqrt((a0 + a1 * math.exp(-th / th0)) ** 2 + (0.13 + 0.53 * math.exp(-th / 10.0)) ** 2)
        for th in ELEVATIONS_DEG
    ]
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)


def test_sigma_tropo_and_iono_formulas():
    el = math.radians(30.0)
    # σ_N = 10, h0 = 8300 m, Δh = 500 m (App. B 3.6.5.3)
    want_tropo = 10 * 8300e-6 / math.sqrt(0.002 + 0.25) * (1 - math.exp(-500.0 / 8300.0))
    assert do253.sigma_tropo_m(el, 500.0, 10.0, 8300.0) == pytest.approx(want_tropo, rel=1e-14)
    assert do253.sigma_tropo_m(el, 0.0, 10.0, 8300.0) == 0.0  # on the reference point
    # F_pp with R_e = 6378.1363 km, h_I = 350 km; σ_vig 4 mm/km, 5 km, 70 m/s, τ = 100 s
    f_pp = 1 / math.sqrt(1 - (6378.1363 * math.cos(el) / 6728.1363) ** 2)
    want_iono = f_pp * 4e-6 * (5000.0 + 2 * 100.0 * 70.0)
    assert do253.sigma_iono_m(el, 5000.0, 70.0, 4e-6, 100.0) == pytest.approx(want_iono, rel=1e-14)
    assert do253.iono_obliquity(math.pi / 2) == pytest.approx(1.0, abs=1e-15)


# --- a hand geometry against the closed form ---------------------------------------------------

# six satellites (elevation, azimuth from north clockwise) in degrees, and their error budget
HAND_SATS_DEG = [
    (85.0, 30.0),
    (50.0, 100.0),
    (40.0, 200.0),
    (30.0, 300.0),
    (15.0, 45.0),
    (10.0, 250.0),
]
HAND_SIGMA_GND_M = np.array([0.12, 0.13, 0.14, 0.15, 0.22, 0.30])
HAND_SIGMA_OTHER_M = np.array([0.20, 0.24, 0.27, 0.31, 0.45, 0.60])  # √(tropo² + air² + iono²)
HAND_B_M = np.array(
    [  # B_i,j, satellite i (rows), reference receiver j (columns)
        [0.05, -0.10, 0.05],
        [0.20, -0.05, -0.15],
        [-0.10, 0.30, -0.20],
        [0.00, 0.10, -0.10],
        [0.40, -0.25, -0.15],
        [-0.30, 0.05, 0.25],
    ]
)
COURSE_RAD = math.radians(264.7)  # EDVE runway 26
GPA_RAD = math.radians(3.0)


def _hand_closed_form():
    """σ_vert, σ_lat, VPL_H0, LPL_H0, VPL_H1 written out (NED line of sight, SVD pseudo-inverse)."""
    sigma = np.sqrt(HAND_SIGMA_GND_M**2 + HAND_SIGMA_OTHER_M**2)
    c, s = math.cos(COURSE_RAD), math.sin(COURSE_RAD)
    x_a, y_a, z_a = np.array([c, s, 0.0]), np.array([s, -c, 0.0]), np.array([0.0, 0.0, -1.0])
    rows = []
    for el_deg, az_deg in HAND_SATS_DEG:
        el, az = math.radians(el_deg), math.radians(az_deg)
        u_n = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
        rows.append([-u_n @ x_a, -u_n @ y_a, -u_n @ z_a, 1.0])  # ∂ρ/∂(x, y, up, clock)
    wh = np.diag(1.0 / sigma)
    S = np.linalg.pinv(wh @ np.array(rows)) @ wh  # (GᵀWG)⁻¹GᵀW by SVD
    s_vert = [S[2, i] + S[0, i] * math.tan(GPA_RAD) for i in range(6)]
    s_lat = [S[1, i] for i in range(6)]
    var_v = sum(s_vert[i] ** 2 * sigma[i] ** 2 for i in range(6))
    var_l = sum(s_lat[i] ** 2 * sigma[i] ** 2 for i in range(6))
    var_h1 = sum(
        s_vert[i] ** 2 * (3 / 2 * HAND_SIGMA_GND_M[i] ** 2 + HAND_SIGMA_OTHER_M[i] ** 2)
        for i in range(6)
    )
    b_vert = [abs(sum(s_vert[i] * HAND_B_M[i, j] for i in range(6))) for j in range(3)]
    vpl_h1 = max(b + 2.898 * math.sqrt(var_h1) for b in b_vert)
    return (
        math.sqrt(var_v),
        math.sqrt(var_l),
        5.81 * math.sqrt(var_v),
        5.81 * math.sqrt(var_l),
        vpl_h1,
    )


def _hand_module():
    el = np.deg2rad([[e for e, _ in HAND_SATS_DEG]])
    az = np.deg2rad([[a for _, a in HAND_SATS_DEG]])
    sigma = np.sqrt(HAND_SIGMA_GND_M**2 + HAND_SIGMA_OTHER_M**2)[None]
    G = do253.approach_design_matrix(el, az, COURSE_RAD)
    S, P, ok = do253.weighted_projection(G, sigma, np.ones_like(el, dtype=bool))
    s_vert, s_lat = do253.vertical_lateral_rows(S, GPA_RAD)
    sig_v, sig_l = do253.projected_sigma_m(s_vert, sigma), do253.projected_sigma_m(s_lat, sigma)
    vpl0, lpl0 = do253.protection_levels_h0(sig_v, sig_l, do253.K_FFMD[3])
    s2_h1 = do253.sigma2_h1_m2(HAND_SIGMA_GND_M[None], HAND_SIGMA_OTHER_M[None] ** 2, 3)
    vpl1, _ = do253.protection_levels_h1(s_vert, s_lat, HAND_B_M[None], s2_h1, do253.K_MD[3])
    return (sig_v[0], sig_l[0], vpl0[0], lpl0[0], vpl1[0]), P[0], ok[0]


def test_hand_geometry_equals_closed_form():
    got, _, ok = _hand_module()
    want = _hand_closed_form()
    assert ok
    for name, g, w in zip(
        ["sigma_vert", "sigma_lat", "VPL_H0", "LPL_H0", "VPL_H1"], got, want, strict=True
    ):
        assert abs(g - w) < 1e-9, name
    assert 1.0 < want[2] < 10.0 and want[4] > 0.5  # a sane geometry, not a degenerate one


def test_sigma_vert_is_the_covariance_projection():
    """S·diag(σ²)·Sᵀ = (GᵀWG)⁻¹, so σ_vert² = vᵀPv with v = (tan GPA, 0, 1) on (x, y, up)."""
    (sig_v, sig_l, *_), P, _ = _hand_module()
    v = np.array([math.tan(GPA_RAD), 0.0, 1.0, 0.0])
    assert sig_v**2 == pytest.approx(v @ P @ v, rel=1e-12)
    assert sig_l**2 == pytest.approx(P[1, 1], rel=1e-12)


def test_too_few_satellites_has_no_solution():
    el, az = np.deg2rad([[80.0, 40.0, 30.0, 20.0]]), np.deg2rad([[0.0, 90.0, 180.0, 270.0]])
    used = np.array([[True, True, True, False]])
    S, P, ok = do253.weighted_projection(
        do253.approach_design_matrix(el, az, 0.0), np.ones((1, 4)), used
    )
    assert not ok[0] and np.all(S == 0) and np.all(np.isnan(P))


def test_b_values_from_receiver_corrections():
    # PRC per receiver 1, 2, 6 m: PRC = 3 m; B_j = 3 − mean of the other two = −1, −0.5, 1.5 m
    np.testing.assert_allclose(do253.b_values_m([[1.0, 2.0, 6.0]]), [[-1.0, -0.5, 1.5]], atol=1e-15)
    # B-values of equal corrections vanish; with M = 2 they are ±half the difference
    np.testing.assert_allclose(do253.b_values_m([[0.7, 0.7, 0.7, 0.7]]), 0.0, atol=1e-15)
    np.testing.assert_allclose(do253.b_values_m([[1.0, 3.0]]), [[-1.0, 1.0]], atol=1e-15)


def test_unit_gauss_markov_is_stationary_with_the_right_correlation():
    rng = np.random.default_rng(7)
    T, tau, dt = 400, 20.0, 0.5
    w = rng.standard_normal((2000, T, 1))
    phi = np.full(T - 1, math.exp(-dt / tau))
    restart = np.zeros((T, 1), dtype=bool)
    z = gbas.unit_gauss_markov(w, phi, restart)
    # 2000 runs × 400 correlated epochs: the variance at each epoch has sd ≈ √(2/2000) ≈ 0.03;
    # averaged over epochs it is much tighter, 0.03 is a loose 1σ of one epoch
    assert abs(z.var(axis=0).mean() - 1.0) < 0.03
    lag = int(tau / dt)
    rho = np.mean(z[:, :-lag] * z[:, lag:]) / np.mean(z**2)
    assert rho == pytest.approx(math.exp(-1.0), abs=0.03)  # e^(−Δt/τ) at Δt = τ
    restart[200] = True  # a rising satellite restarts: independent of the past
    z2 = gbas.unit_gauss_markov(w, phi, restart)
    np.testing.assert_array_equal(z2[:, 200], w[:, 200])


def test_unit_gauss_markov_is_its_recursion_bit_for_bit():
    # the in-place loop against the recursion as the docstring writes it, restarts included
    rng = np.random.default_rng(3)
    w = rng.standard_normal((3, 50, 4))
    phi = np.exp(-rng.uniform(0.1, 2.0, 49) / 20.0)
    restart = rng.random((50, 4)) < 0.05
    ref = np.empty_like(w)
    ref[:, 0] = w[:, 0]
    for k in range(1, 50):
        step = phi[k - 1] * ref[:, k - 1] + np.sqrt(1.0 - phi[k - 1] ** 2) * w[:, k]
        ref[:, k] = np.where(restart[k], w[:, k], step)
    assert restart[1:].any()
    np.testing.assert_array_equal(gbas.unit_gauss_markov(w, phi, restart), ref)
    with pytest.raises(ValueError, match="phi"):  # one φ per step between epochs, no fewer
        gbas.unit_gauss_markov(w, phi[1:], restart)
    with pytest.raises(ValueError, match="restart"):
        gbas.unit_gauss_markov(w, phi, restart[:, :2])


# --- bad choices raise ValueError (the scenario refuses them before; this is API misuse) ------


def test_bad_designators_and_receiver_count():
    el = np.deg2rad([10.0])
    with pytest.raises(ValueError, match=r"gbas.gad = 'D'"):
        do253.sigma_pr_gnd_m(el, "D", 3)
    with pytest.raises(ValueError, match=r"gbas.reference_receivers = 5"):
        do253.sigma_pr_gnd_m(el, "B", 5)
    with pytest.raises(ValueError, match=r"gbas.aad = 'C'"):
        do253.sigma_pr_air_m(el, "C")
    assert InputError.exit_status == 2
