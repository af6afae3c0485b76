"""The navigator's covariance against its errors with GBAS errors exactly as broadcast.

``gbas.error_fraction = 1`` (the default 0.7 makes the fix errors smaller than their σ on
purpose), the default approach without its outage, 100 runs of 300 s, K = 1 and K = 3. The fixes
measure the GBAS antenna, and that is where the filter's linear error model is checked: the
antenna error against ``H P Hᵀ`` (``Navigator.antenna_covariance_ned_m2``).

At the CG (the navigation output, ``err_ned_m`` against ``Navigator.position_mse_ned_m2``) the
error adds the lever arm turned by the heading error, tens of degrees with one IMU; the CG
estimate is the conditional mean and its covariance the closed form of ``ekf.position_mse_cg``.
Along the track and vertically it is consistent; across the track it is not, because the heading
σ itself is optimistic (docs/integrity.md, "Consistency").
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import cosim
from cosim.sim import prepare_truth, simulate

RUNS = 100
THIRDS_S = ((0.0, 100.0), (100.0, 200.0), (200.0, 300.1))


@pytest.fixture(scope="module", params=[1, 3], ids=["K1", "K3"])
def series(request):
    sc = cosim.load_scenario(
        "edve-rwy26",
        **{"imu.count": request.param, "gbas.outages": [], "gbas.error_fraction": 1.0},
    )
    s, _ = simulate(sc, prepare_truth(sc), np.arange(RUNS))
    return s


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
    windows = [(0.0, 300.1), *THIRDS_S]
    for lo, hi in windows:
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
    windows = [(0.0, 300.1), *THIRDS_S]
    return np.array(
        [np.sqrt(np.mean(z[:, (t_s >= lo) & (t_s < hi)] ** 2, axis=(0, 1))) for lo, hi in windows]
    )


@pytest.mark.slow
def test_cg_rms_error_over_sigma_along_the_track_and_vertical(series):
    # The CG (the navigation output), E (along the course of 263°) and D. Measured at seed 2010,
    # whole / thirds: K = 3 E 1.005 / 1.101 0.989 0.917, K = 1 E 0.970 / 1.091 0.901 0.907, D
    # 0.945-1.026 (seeds 7 and 11: E 0.79-0.98 and D 0.87-1.01, where the antenna's own E and D
    # are 0.87-1.01). The bootstrap sd over the 100 runs is 0.03-0.04 for the whole approach and
    # 0.03-0.07 for a third, so the whole approach is held to ±0.10 (≥ 2.5 sd) and a third to
    # ±0.15 (≥ 2 sd). The EKF's point p̂_a − l̂ with its MSE gave E 0.61-0.71 over the last third
    # (its σ 1.8x too large along the track at σ_ψ = 12°, tests/nav/test_ekf.py).
    s = series
    rms = _rms_z(s.err_ned_m, s.cov_ned_m2, s.t_s)[:, 1:]
    assert np.all(np.abs(rms[0] - 1.0) <= 0.10), rms
    assert np.all(np.abs(rms[1:] - 1.0) <= 0.15), rms


@pytest.mark.slow
def test_cg_position_nees_inside_its_band_at_nine_epochs_in_ten_with_three_imus(series, request):
    # The 3-D NEES is rotation invariant, so the per-axis question of a turned lever arm does not
    # enter it; what does is the heading σ. Measured with K = 3: 97.4 % of the epochs inside at
    # seed 2010 (94.2 % at 11; 81.8 % at 7, all below the band, where the antenna's is 40 %).
    if request.node.callspec.params["series"] == 1:  # known, measured; fails loudly once fixed
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                raises=AssertionError,
                reason="K = 1: the heading σ is optimistic over the last third (RMS ψ/σ_ψ "
                "1.11-1.30), the CG NEES is inside at 85 % (seed 2010), 55-58 % (7, 11): "
                "docs/integrity.md, Consistency",
            )
        )
    inside = _nees_inside_band(series.err_ned_m, series.cov_ned_m2)
    assert inside >= 0.90, inside


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="across the track the CG σ is optimistic: the filter takes heading information "
    "through the lever arm that it does not have (RMS ψ/σ_ψ 1.11-1.30 with K = 1, 1.03-1.07 "
    "with K = 3 over the last third): docs/integrity.md, Consistency",
)
def test_cg_rms_error_over_sigma_across_the_track(series):
    # N is across the course of 263°. The same bands as along the track (±0.10 whole, ±0.15 a
    # third, ≥ 2 bootstrap sd). Measured at seed 2010, last third: K = 3 1.17, K = 1 1.24 (2.4-3.4
    # sd above 1): this is the one per-axis item not met, kept as a strict xfail so that a fix
    # of the heading's consistency shows here.
    rms = _rms_z(series.err_ned_m, series.cov_ned_m2, series.t_s)[:, 0]
    assert abs(rms[0] - 1.0) <= 0.10 and np.all(np.abs(rms[1:] - 1.0) <= 0.15), rms
