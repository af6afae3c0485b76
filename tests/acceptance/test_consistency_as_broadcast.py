"""The navigator's covariance against its errors with GBAS errors exactly as broadcast.

``gbas.error_fraction = 1`` (the default 0.7 makes the fix errors smaller than their σ on
purpose), the default approach without its outage, 100 runs of 300 s, K = 1 and K = 3. The fixes
measure the GBAS antenna, and that is where the filter's linear error model is checked: the
antenna error against ``H P Hᵀ`` (``Navigator.antenna_covariance_ned_m2``, the row at the
smoothed lever arm ``l_j``, ``cosim.nav.ekf``).

At the CG (the navigation output, ``err_ned_m`` against ``Navigator.position_mse_ned_m2``) the
error adds the lever arm turned by the heading error, tens of degrees with one IMU; the CG
estimate is the conditional mean and its covariance the closed form of ``ekf.position_mse_cg``.
That covariance turns with each run's estimated heading, and the lever arm's error is not
Gaussian, so two statistics of a consistent filter are not those of a linear one
(``tests/support/consistency.py``): err/σ in fixed axes (1.15 across the track at σ_ψ = 21°)
and the NEES's spread. They are checked against the values of the navigator's own error model
in this experiment, and err/σ in the estimate's own track axes against 1. A run's heading error
persists over a third of the approach, so the per-axis checks pool 300 runs
(docs/integrity.md, "Consistency").
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.stats import chi2
from support.consistency import cg_model_statistics, nees_band

import cosim
from cosim import geo
from cosim.installed import Installed
from cosim.sim import prepare_truth, simulate

RUNS = 100
THIRDS_S = ((0.0, 100.0), (100.0, 200.0), (200.0, 300.1))
WINDOWS = [(0.0, 300.1), *THIRDS_S]  # the whole approach and its thirds


@functools.cache
def _simulated(imu_count: int, seed: int | None = None):
    """100 runs of the default approach without its outage, GBAS errors as broadcast (the
    scenario's own seed, 2010, unless ``seed``): the series and the true lever arm from the CG
    to the antenna at its epochs, NED (E, 3) m."""
    kw = {"imu.count": imu_count, "gbas.outages": [], "gbas.error_fraction": 1.0}
    sc = cosim.load_scenario(
        "edve-rwy26", **kw, **({} if seed is None else {"scenario.seed": seed})
    )
    series, flown = simulate(sc, prepare_truth(sc), np.arange(RUNS))
    idx = np.searchsorted(flown.t_s, series.t_s - 1e-9)
    np.testing.assert_allclose(flown.t_s[idx], series.t_s, atol=1e-9)
    lever_b_m = Installed.from_scenario(sc).antenna_b_m(flown.cg_structural_m[idx])
    lever_n_m = np.einsum("eij,ej->ei", geo.quat_to_dcm(flown.q_nb[idx]), lever_b_m)
    return series, lever_n_m


def _series(imu_count: int, seed: int | None = None):
    return _simulated(imu_count, seed)[0]


@pytest.fixture(scope="module", params=[1, 3], ids=["K1", "K3"])
def series(request):
    return _series(request.param)


@pytest.mark.slow
def test_antenna_rms_error_over_sigma_per_axis_within_ten_percent(series):
    # The band is ±10 %. The GBAS errors are correlated over ~100 s, so a third of the approach
    # gives each run about 1.5 independent samples per axis: N_eff ≈ 150 and the RMS has a
    # relative sd ≈ 1/√(2 N_eff) ≈ 0.06 (±10 % is ±1.7 sd; at seeds 7 and 11 the thirds ranged
    # 0.87-1.09). Measured at seed 2010, whole / thirds, N E D: K = 1 and K = 3 alike,
    # 0.99-1.02, 0.95-1.10, 0.95-1.03. A 10 % error of the model fails it.
    s = series
    sigma = np.sqrt(np.diagonal(s.cov_ant_ned_m2, axis1=-2, axis2=-1))
    z = s.err_ant_ned_m / sigma
    for lo, hi in WINDOWS:
        w = (s.t_s >= lo) & (s.t_s < hi)
        rms = np.sqrt(np.mean(z[:, w] ** 2, axis=(0, 1)))
        assert np.all((rms >= 0.9) & (rms <= 1.1)), (lo, hi, rms)


@pytest.mark.slow
def test_antenna_position_nees_inside_its_band_at_nine_epochs_in_ten(series):
    # NEES of the 3-D antenna error, averaged over the runs at each epoch: R·NEES ~ χ²(3R) for a
    # consistent Gaussian filter, so its two-sided 95 % band holds 95 % of the epochs.
    # Measured: 93.7 % (K = 3), 93.3 % (K = 1) inside.
    inside = _nees_inside_band(series.err_ant_ned_m, series.cov_ant_ned_m2)
    assert inside >= 0.90, inside


def _nees_inside_band(err_m: np.ndarray, cov_m2: np.ndarray) -> float:
    """The fraction of epochs whose 3-D NEES, averaged over the runs, is inside its two-sided
    95 % band (R·NEES ~ χ²(3R) for a consistent Gaussian filter)."""
    nees = np.einsum("rei,reij,rej->re", err_m, np.linalg.inv(cov_m2), err_m).mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * RUNS) / RUNS
    return float(((nees >= lo) & (nees <= hi)).mean())


def _rms_z(err_m: np.ndarray, cov_m2: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """RMS of err/σ per N, E, D axis over the whole approach and each third, (4, 3)."""
    z = err_m / np.sqrt(np.diagonal(cov_m2, axis1=-2, axis2=-1))
    return np.array(
        [np.sqrt(np.mean(z[:, (t_s >= lo) & (t_s < hi)] ** 2, axis=(0, 1))) for lo, hi in WINDOWS]
    )


@pytest.mark.slow
def test_cg_rms_error_over_sigma_vertical(series):
    # The CG (the navigation output), D: the heading does not turn it. Measured at seed 2010,
    # whole / thirds, K = 1 and K = 3: 0.945-1.026. The bootstrap sd over the 100 runs is
    # 0.03-0.04 for the whole approach and 0.03-0.07 for a third, so the whole approach is held
    # to ±0.10 (≥ 2.5 sd) and a third to ±0.15 (≥ 2 sd).
    rms = _rms_z(series.err_ned_m, series.cov_ned_m2, series.t_s)[:, 2]
    assert np.abs(rms[0] - 1.0) <= 0.10, rms
    assert np.all(np.abs(rms[1:] - 1.0) <= 0.15), rms


MODEL_EVERY = 10  # the model at every 10th epoch (1 s): its inputs change over tens of seconds
MODEL_DRAWS = 20_000  # per epoch: its mean z² has an sd ≤ 0.03, a third's 33 epochs ≤ 0.006


@functools.cache
def _model(imu_count: int, seed: int | None = None):
    """The navigator's own CG error model (tests/support/consistency.py) at every MODEL_EVERY-th
    epoch, from the runs' RMS heading σ, their mean antenna covariance and the true lever arm."""
    s, lever_n_m = _simulated(imu_count, seed)
    rng = np.random.default_rng(14)
    sigma_psi = np.sqrt(np.mean(s.sigma_heading_rad**2, axis=0))
    cov_ant = s.cov_ant_ned_m2.mean(axis=0)
    at = np.arange(0, s.t_s.size, MODEL_EVERY)
    stats = [
        cg_model_statistics(
            float(sigma_psi[e]),
            cov_ant[e],
            float(np.hypot(*lever_n_m[e, :2])),
            float(np.arctan2(lever_n_m[e, 1], lever_n_m[e, 0])),
            MODEL_DRAWS,
            rng,
        )
        for e in at
    ]
    return s.t_s[at], stats


POOLED_SEEDS = (None, 7, 11)  # 2010 (the fixture's) and two more: 300 runs
FIELDS = {
    "true": ("z2_fixed_along", "z2_fixed_across"),
    "estimate": ("z2_est_along", "z2_est_across"),
}


def _track_axes(heading_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The along- and across-track unit vectors (…, 3) of a heading, NED."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return np.stack([c, s, 0 * c], -1), np.stack([-s, c, 0 * c], -1)


def _pooled_rms(imu_count: int, frame: str) -> np.ndarray:
    """(2, 4) RMS of err/σ along / across the track, whole approach and thirds, over the 300 runs
    of POOLED_SEEDS, in the axes of the true heading (the lever arm's, ``frame = "true"``) or of
    each run's estimated one (``"estimate"``)."""
    sums, counts = np.zeros((2, len(WINDOWS))), np.zeros(len(WINDOWS))
    for seed in POOLED_SEEDS:
        s, lever_n_m = _simulated(imu_count, seed)
        heading = (
            np.arctan2(lever_n_m[:, 1], lever_n_m[:, 0])[None]
            if frame == "true"
            else s.euler_rad[..., 2]
        )
        for j, a in enumerate(_track_axes(heading)):
            a = np.broadcast_to(a, s.err_ned_m.shape)
            z2 = (s.err_ned_m * a).sum(-1) ** 2 / np.einsum("rei,reij,rej->re", a, s.cov_ned_m2, a)
            for i, (lo, hi) in enumerate(WINDOWS):
                w = (s.t_s >= lo) & (s.t_s < hi)
                sums[j, i] += z2[:, w].sum()
                counts[i] += z2[:, w].size / 2
    return np.sqrt(sums / counts)


def _model_rms(imu_count: int, frame: str) -> np.ndarray:
    """(2, 4) what a consistent filter gives for :func:`_pooled_rms`: the model's mean z² over
    each window's epochs, averaged over the seeds."""
    out = np.zeros((2, len(WINDOWS)))
    for seed in POOLED_SEEDS:
        t_s, stats = _model(imu_count, seed)
        z2 = np.array([[getattr(st, name) for st in stats] for name in FIELDS[frame]])
        for i, (lo, hi) in enumerate(WINDOWS):
            out[:, i] += z2[:, (t_s >= lo) & (t_s < hi)].mean(axis=1)
    return np.sqrt(out / len(POOLED_SEEDS))


@pytest.mark.slow
@pytest.mark.parametrize("imu_count", [1, 3], ids=["K1", "K3"])
def test_cg_rms_error_over_sigma_in_the_estimates_track_axes_over_300_runs(imu_count):
    # Along and across each run's estimated heading, the axes the posterior turns with: there a
    # consistent filter gives 1 (the model: 1.00 across, 0.96-0.99 along, where the antenna's
    # covariance does not turn with the estimate). A run's heading error persists over a third,
    # so a third of 100 runs is ~100 samples of a heavy-tailed ratio: the RMS of one seed's third
    # has an sd of 0.07-0.09 across seeds, pooled over 300 runs ≤ 0.05, and the band is ±0.10
    # (≥ 2 sd). Measured, along / across, whole and thirds: K = 1 1.03 1.03 1.02 1.03 / 1.01
    # 1.05 1.00 0.99; K = 3 0.96 1.02 0.95 0.91 / 1.05 1.04 1.06 1.05.
    rms = _pooled_rms(imu_count, "estimate")
    assert np.all(np.abs(rms - 1.0) <= 0.10), rms


@pytest.mark.slow
@pytest.mark.parametrize("imu_count", [1, 3], ids=["K1", "K3"])
def test_cg_rms_error_over_sigma_in_fixed_axes_is_the_consistent_filters_over_300_runs(
    imu_count,
):
    # Along and across the true heading, fixed over the runs of one flight. There a consistent
    # filter's err/σ is not 1: each run's covariance is turned by its heading error, away from
    # its error when that is large (the model at σ_ψ = 21°: 1.15 across, 0.90 along). The runs
    # are held to the model's values, ±0.10 as above. Measured, along / across, whole and
    # thirds: K = 1 0.94 1.02 0.89 0.89 / 1.12 1.05 1.08 1.21; K = 3 0.95 1.02 0.92 0.91 / 1.06
    # 1.04 1.07 1.08. The filter's row at its own estimate (before l_j) gave K = 1 across, last
    # third, 1.10-1.55 per seed (mean 1.33) against the model's 1.15.
    rms = _pooled_rms(imu_count, "true")
    model = _model_rms(imu_count, "true")
    assert np.all(np.abs(rms - model) <= 0.10), (rms, model)
    if imu_count == 1:  # a plain [0.9, 1.1] would fail a consistent filter here
        assert model[1, 3] > 1.1, model


@pytest.mark.slow
def test_cg_position_nees_inside_the_consistent_filters_band_at_nine_epochs_in_ten(series, request):
    # The 3-D NEES of the CG averaged over the 100 runs at each epoch, against the two-sided 95 %
    # band of the navigator's own error model (tests/support/consistency.py): a mean of about 3
    # and a variance up to 2.4x χ²(3)'s at σ_ψ = 21° (the lever arm's error is not Gaussian), so
    # R·NEES̄ as a gamma of that mean and variance. The χ²(3R)/R band takes K = 1's spread for
    # inconsistency: measured at seed 2010 inside it 83.7 % (K = 1) and 97.3 % (K = 3); inside
    # the model's 97.3 % and 96.7 % (seed 11: 91.7 % and 93.7 %; seed 7, K = 3: 72 %, where the
    # antenna's own NEES is inside at 40 %: its GBAS draws are small).
    t_model, stats = _model(request.node.callspec.params["series"])
    s = series
    mean = np.interp(s.t_s, t_model, [st.nees_mean for st in stats])
    var = np.interp(s.t_s, t_model, [st.nees_var for st in stats])
    lo, hi = nees_band(mean, var, RUNS)
    nees = np.einsum(
        "rei,reij,rej->re", s.err_ned_m, np.linalg.inv(s.cov_ned_m2), s.err_ned_m
    ).mean(axis=0)
    inside = float(((nees >= lo) & (nees <= hi)).mean())
    assert inside >= 0.90, inside
