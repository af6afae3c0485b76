"""The Kolmogorov forward equation study against exact solutions (paper eq. 7–15, Fig. 1–2)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.special import ndtr, ndtri
from support.density import fit_diffusion_coefficient, simulate_averaged_bias

from cosim.errors import InputError
from cosim.nav.integrity import gm_chain_moments
from cosim.rng import Source, generator
from cosim.study import density as d

TAU = d.PAPER_TAU_S
S0 = d.PAPER_B1_0_SIGMA_MPS2


def _exact_b(t_s: float, sigma_d: float, mean0: float, var0: float) -> tuple[float, float]:
    """Mean and variance of b1(t) from the matrix exponential / Lyapunov solution."""
    m, c = gm_chain_moments([t_s], TAU, sigma_d**2, 0.0, [mean0, 0, 0], np.diag([var0, 0, 0]))
    return float(m[0, 0]), float(c[0, 0, 0])


@pytest.mark.parametrize("convention", d.CONVENTIONS)
@pytest.mark.parametrize("mean0", [0.0, 3e-3])
def test_kfe_matches_exact_gaussian_and_conserves_mass(convention: str, mean0: float) -> None:
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, convention)
    edges, p = d.kfe_b1_density([0.0, d.PAPER_KFE_T_S], TAU, sd, S0, mean0)
    width = np.diff(edges)
    mean, var = _exact_b(d.PAPER_KFE_T_S, sd, mean0, S0**2)
    exact = d.gaussian_cell_density(edges, mean, np.sqrt(var))
    l1 = np.sum(np.abs(p[1] - exact) * width)
    assert l1 < 1e-3  # the bound; measured 1.2e-6 (diffusion), 5.1e-5 (stationary)
    mass0, mass1 = np.sum(p[0] * width), np.sum(p[1] * width)
    assert abs(mass1 - mass0) < 1e-9  # zero-flux walls, flux form: rounding only (measured < 1e-11)
    assert np.sum(p[1] * width * 0.5 * (edges[1:] + edges[:-1])) == pytest.approx(mean, abs=1e-6)


def test_kfe_matches_exact_reduction_for_a_bimodal_start() -> None:
    """A non-Gaussian f: the KFE density equals ∫ f(b0) N(b; e^(−t/τ) b0, Q_bb(t)) db0."""
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, "stationary")
    m = 5e-3
    edges = np.linspace(-0.05, 0.05, 4001)
    p0 = 0.5 * (d.gaussian_cell_density(edges, -m, S0) + d.gaussian_cell_density(edges, m, S0))
    p = d.solve_kfe(edges, p0, TAU, sd, [5.0])[0]
    decay = np.exp(-5.0 / TAU)
    _, var = _exact_b(5.0, sd, 0.0, S0**2)
    exact = 0.5 * sum(d.gaussian_cell_density(edges, s * m * decay, np.sqrt(var)) for s in (-1, 1))
    assert np.sum(np.abs(p - exact) * np.diff(edges)) < 1e-3


def test_altitude_reduction_matches_monte_carlo_of_the_sde() -> None:
    """The exact reduction against paths of (b1, v, h) integrated directly from eq. (7), for a
    bimodal start (a non-Gaussian altitude density)."""
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, "diffusion")
    m, n_paths, dt, t_end = 2e-2, 20_000, 0.05, 10.0  # modes at ±0.97 m, σ_h 0.81 m
    rng = generator(11, 0, Source.IMU)
    b = simulate_averaged_bias(rng, 1, TAU, sd, dt, int(t_end / dt), n_paths, b0_sigma_mps2=S0)
    b += np.where(rng.random(n_paths) < 0.5, -m, m)[:, None] * np.exp(
        -np.arange(b.shape[1]) * dt / TAU
    )
    v = np.concatenate((np.zeros((n_paths, 1)), np.cumsum(0.5 * (b[:, 1:] + b[:, :-1]) * dt, 1)), 1)
    h = np.sum(0.5 * (v[:, 1:] + v[:, :-1]) * dt, axis=1)  # trapezoid: var error ~ (dt/t)² ≈ 3e-5
    b1 = d.averaged_b1(1, sd, S0)
    nodes = np.concatenate((b1.nodes_mps2 - m, b1.nodes_mps2 + m))
    weights = np.concatenate((b1.weights, b1.weights)) / 2
    x = np.quantile(h, [0.001, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99, 0.999])
    cdf, _ = d.altitude_tails(x, nodes, weights, d.altitude_kernel(t_end, TAU, sd))
    emp = np.array([0.001, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99, 0.999])
    # 5 binomial σ of the empirical CDF at 2e4 paths (≤ 0.018 at the median)
    np.testing.assert_array_less(np.abs(cdf - emp), 5 * np.sqrt(emp * (1 - emp) / n_paths) + 1e-4)
    kern = d.altitude_kernel(t_end, TAU, sd)
    var = kern.var_m2 + kern.gain_m_per_mps2**2 * (m**2 + S0**2)
    assert np.var(h) == pytest.approx(var, rel=0.04)  # sample-variance std ≈ √(2/N) = 1 %


def test_altitude_overbound_of_a_gaussian_is_its_std() -> None:
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, "diffusion")
    b1 = d.averaged_b1(1, sd, S0)
    for t in (1.0, 10.0, 30.0):
        _, cov = gm_chain_moments([t], TAU, sd**2, 0.0, [0, 0, 0], np.diag([S0**2, 0, 0]))
        bias, sigma = d.altitude_overbound(t, b1, TAU)
        assert bias == 0.0
        # margin 1e-4 (OVERBOUND_GRID_MARGIN) plus the b0 quadrature (≪ 1e-5)
        assert sigma == pytest.approx(np.sqrt(cov[0, 2, 2]), rel=2e-4)
        assert sigma >= np.sqrt(cov[0, 2, 2])


@pytest.mark.parametrize("gbas_m", [0.0, 0.6])
def test_overbound_bounds_the_tails_of_a_non_gaussian_altitude_density(gbas_m: float) -> None:
    """Bimodal initial b1 (±5 mg): the altitude density is a two-Gaussian mixture whose exact
    CDF is compared at the overbound's 1e-3 … 1e-7 quantiles."""
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, "stationary")
    m = 5e-3 * d.G0_MPS2
    b1 = d.AveragedB1(np.array([-m, m]), np.array([0.5, 0.5]), 0.0, sd)
    t = 20.0
    bias, sigma = d.altitude_overbound(t, b1, TAU, gbas_m)
    kern = d.altitude_kernel(t, TAU, sd, gbas_m)
    mu, s = kern.gain_m_per_mps2 * m, np.sqrt(kern.var_m2)
    assert sigma > np.hypot(mu, s) * 0.5  # not trivially small
    for p in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7):
        x = bias + sigma * -ndtri(p)  # where the overbound's tail is p
        left = 0.5 * (ndtr((-x - mu) / s) + ndtr((-x + mu) / s))
        right = 0.5 * (ndtr((-x + mu) / s) + ndtr((-x - mu) / s))
        assert left <= p and right <= p


def test_two_averaged_accelerometers_halve_the_fitted_diffusion() -> None:
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, "diffusion")
    dt, n_steps, n_paths = 0.01, 5000, 200
    fit = {}
    for k in (1, 2):
        rng = generator(7, 0, Source.IMU, k)
        paths = simulate_averaged_bias(rng, k, TAU, sd, dt, n_steps, n_paths, b0_sigma_mps2=S0)
        fit[k] = fit_diffusion_coefficient(paths, dt, TAU)
    # 1e6 residuals each: relative std of each fit √(2/1e6) = 0.14 %, of the ratio 0.2 %
    assert fit[1] == pytest.approx(0.5 * sd**2, rel=0.007)
    assert fit[2] / fit[1] == pytest.approx(0.5, rel=0.01)  # eq. (15)


def test_opposite_equal_drifts_cancel_the_bias_term_and_equal_ones_keep_it() -> None:
    m = 4e-3
    sd = d.diffusion_sigma(d.PAPER_SIGMA_B1_MPS2, TAU, "diffusion")
    rng = generator(1, 0, Source.IMU)
    opposite = simulate_averaged_bias(rng, 2, TAU, 0.0, 0.1, 100, 1, [m, -m])
    same = simulate_averaged_bias(rng, 2, TAU, 0.0, 0.1, 100, 1, [m, m])
    assert np.all(opposite == 0.0)
    np.testing.assert_allclose(same[0], m * np.exp(-np.arange(101) * 0.1 / TAU), rtol=1e-12)
    t = 10.0
    bias_opp, _ = d.altitude_overbound(t, d.averaged_b1(2, sd, S0, [m, -m]), TAU)
    bias_same, _ = d.altitude_overbound(t, d.averaged_b1(2, sd, S0, [m, m]), TAU)
    gain = TAU * t - TAU**2 * (1 - np.exp(-t / TAU))  # ∫∫ e^(−s/τ): h from a constant b1(0)
    assert bias_opp == 0.0
    assert bias_same == pytest.approx(gain * m, rel=1e-9)


def test_the_two_readings_differ_by_sqrt_2_over_tau() -> None:
    lit = d.diffusion_sigma(1.0, TAU, "diffusion")
    stat = d.diffusion_sigma(1.0, TAU, "stationary")
    assert stat / lit == pytest.approx(np.sqrt(2.0 / TAU), rel=1e-15)
    with pytest.raises(InputError, match="convention"):
        d.diffusion_sigma(1.0, TAU, "both")


def test_density_study_table_matches_the_closed_form(tmp_path) -> None:
    t_s = [1, 5, 10, 15, 20, 25, 30]
    with np.errstate(all="raise"):
        res = d.run_density_study(t_s, [1, 3], "diffusion", out_dir=tmp_path)
    assert set(res) >= {"T_s", "sigma_h_m", "vpl_ins_m", "convention"}
    assert res["T_s"] == [float(t) for t in t_s] and res["convention"] == "diffusion"
    sd = res["diffusion_sigma_mps2_rts"]
    for k in (1, 3):
        _, cov = gm_chain_moments(t_s, TAU, sd**2 / k, 0.0, [0, 0, 0], np.diag([S0**2 / k, 0, 0]))
        sig = np.sqrt(cov[:, 2, 2])
        np.testing.assert_allclose(res["sigma_h_m"][str(k)], sig, rtol=2e-4)
        vpl = d.K_FFMD_M3 * np.hypot(sig, d.GBAS_SIGMA_VERT_M)  # eq. (5), centred: no bias
        np.testing.assert_allclose(res["vpl_ins_m"][str(k)], vpl, rtol=2e-4)
    assert np.all(np.diff(res["vpl_ins_m"]["1"]) > 0)
    assert np.all(np.array(res["vpl_ins_m"]["3"]) <= np.array(res["vpl_ins_m"]["1"]))
    for name in ("fig1_b1_density.png", "fig2_altitude_density.png", "vpl_ins.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "density.json").read_text()) == res
    text = d.format_density_summary(res)
    assert "30.0" in text and "K=3" in text and "diffusion amplitude" in text


def test_density_study_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="T_s"):
        d.run_density_study([0.0, 5.0])
    with pytest.raises(InputError, match="imu_counts"):
        d.run_density_study([5.0], [0])


def test_cosim_density_json_prints_the_vpl_table() -> None:
    """The command line (`cosim density --json`) end to end, in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-m", "cosim", "density", "--json", "--convention", "diffusion"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    res = json.loads(out.stdout)
    assert res["T_s"] == [1.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    assert set(res["vpl_ins_m"]) == {"1", "3"} and all(
        len(v) == 7 for v in res["vpl_ins_m"].values()
    )
    assert res["convention"] == "diffusion"
