"""The navigator's covariance against its errors with GBAS errors exactly as broadcast.

``gbas.error_fraction = 1`` (the default 0.7 makes the fix errors smaller than their σ on
purpose), the default approach without its outage, 100 runs of 300 s, K = 1 and K = 3. The fixes
measure the GBAS antenna, and that is where the filter's linear error model is checked: the
antenna error against ``H P Hᵀ`` (``Navigator.antenna_covariance_ned_m2``, the row at the
smoothed lever arm ``l_j``, ``cosim.nav.ekf``).

At the CG (the navigation output, ``err_ned_m`` against ``Navigator.position_mse_ned_m2``) the
error adds the lever arm turned by the heading error, tens of degrees with one IMU; the CG
estimate is the conditional mean and its covariance the closed form of ``ekf.position_mse_cg``.
Along the track and vertically it is consistent. Across the track it follows the heading's own
consistency, which a run's persistent heading error makes a statistic of few samples: it is
checked over 300 runs (docs/integrity.md, "Consistency").
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.stats import chi2

import cosim
from cosim.sim import prepare_truth, simulate

RUNS = 100
THIRDS_S = ((0.0, 100.0), (100.0, 200.0), (200.0, 300.1))


@functools.cache
def _series(imu_count: int, seed: int | None = None):
    """100 runs of the default approach without its outage, GBAS errors as broadcast (the
    scenario's own seed, 2010, unless ``seed``)."""
    kw = {"imu.count": imu_count, "gbas.outages": [], "gbas.error_fraction": 1.0}
    sc = cosim.load_scenario(
        "edve-rwy26", **kw, **({} if seed is None else {"scenario.seed": seed})
    )
    return simulate(sc, prepare_truth(sc), np.arange(RUNS))[0]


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
    # whole / thirds: K = 3 E 1.007 / 1.101 0.989 0.923, K = 1 E 0.952 / 1.091 0.889 0.860, D
    # 0.945-1.026 (over nine seeds the last third's E is 0.77-0.95: along the track the CG is a
    # little pessimistic, its r_l σ⁴ term at the now honest σ_ψ). The bootstrap sd over the 100
    # runs is 0.03-0.04 for the whole approach and 0.03-0.07 for a third, so the whole approach
    # is held to ±0.10 (≥ 2.5 sd) and a third to ±0.15 (≥ 2 sd). The EKF's point p̂_a − l̂ with
    # its MSE gave E 0.61-0.71 over the last third (its σ 1.8x too large along the track at
    # σ_ψ = 12°, tests/nav/test_ekf.py).
    s = series
    rms = _rms_z(s.err_ned_m, s.cov_ned_m2, s.t_s)[:, 1:]
    assert np.all(np.abs(rms[0] - 1.0) <= 0.10), rms
    assert np.all(np.abs(rms[1:] - 1.0) <= 0.15), rms


@pytest.mark.slow
def test_cg_position_nees_inside_its_band_at_nine_epochs_in_ten_with_three_imus(series, request):
    # The 3-D NEES is rotation invariant, so the per-axis question of a turned lever arm does not
    # enter it; what does is the heading σ. Measured with K = 3: 97.3 % of the epochs inside at
    # seed 2010 (91.9 % at 11; 55.8 % at 7, where the antenna's is 40 %: its GBAS draws are small).
    if request.node.callspec.params["series"] == 1:  # known, measured; fails loudly once fixed
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                raises=AssertionError,
                reason="K = 1: the CG NEES is inside at 84 % (seed 2010; 32-100 % over nine "
                "seeds): the heading errors of one IMU (σ_ψ 21°) are heavy-tailed, a few runs "
                "at 3σ for the whole last third: docs/integrity.md, Consistency",
            )
        )
    inside = _nees_inside_band(series.err_ned_m, series.cov_ned_m2)
    assert inside >= 0.90, inside


POOLED_SEEDS = (None, 7, 11)  # 2010 (the fixture's) and two more: 300 runs


@pytest.mark.slow
@pytest.mark.parametrize(
    "imu_count",
    [
        pytest.param(
            1,
            marks=pytest.mark.xfail(
                strict=True,
                raises=AssertionError,
                reason="K = 1, across the track over the last third: 1.21 over 300 runs (1.04-1.30 "
                "per seed; the heading itself 0.91-1.04): a few runs at 3σ of σ_ψ = 21° for the "
                "whole third, where the small-angle row is off: docs/integrity.md, Consistency",
            ),
        ),
        3,
    ],
    ids=["K1", "K3"],
)
def test_cg_rms_error_over_sigma_across_the_track_over_300_runs(imu_count):
    # N is across the course of 263°. A run's heading error persists over a third, so a third
    # of 100 runs is ~100 samples of a heavy-tailed ratio: the RMS of one seed's third has an sd
    # of 0.07-0.09 across seeds (nine seeds, docs/integrity.md), and its [0.9, 1.1] is ±1.2 sd.
    # Pooled over 300 runs the sd is ≤ 0.05, and the band is ±0.10 for the whole approach and
    # each third (≥ 2 sd). Measured, whole / thirds: K = 3 1.065 / 1.04 1.08 1.08 (seed 2010
    # alone 1.136 / 1.02 1.19 1.19, its high draw); K = 1 1.12 / 1.06 1.09 1.21. The filter's
    # row at its own estimate gave K = 1 last third 1.10-1.55 (the heading 1.04-1.30; nine seeds).
    windows = [(0.0, 300.1), *THIRDS_S]
    sums, counts = np.zeros(len(windows)), np.zeros(len(windows))
    for seed in POOLED_SEEDS:
        s = _series(imu_count, seed)
        z2 = s.err_ned_m[:, :, 0] ** 2 / s.cov_ned_m2[:, :, 0, 0]
        for i, (lo, hi) in enumerate(windows):
            w = (s.t_s >= lo) & (s.t_s < hi)
            sums[i] += z2[:, w].sum()
            counts[i] += z2[:, w].size
    rms = np.sqrt(sums / counts)
    assert np.all(np.abs(rms - 1.0) <= 0.10), rms
