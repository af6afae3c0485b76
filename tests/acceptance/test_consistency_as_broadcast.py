"""The navigator's covariance against its errors with GBAS errors exactly as broadcast.

``gbas.error_fraction = 1`` (the default 0.7 makes the fix errors smaller than their σ on
purpose), the default approach without its outage, 100 runs of 300 s, K = 1 and K = 3. The fixes
measure the GBAS antenna, and that is where the filter's linear error model is checked: the
antenna error against ``H P Hᵀ`` (``Navigator.antenna_covariance_ned_m2``).

The CG is not checked per axis here: its error adds the lever arm turned by the heading error,
which is not Gaussian once σ_ψ reaches tens of degrees (docs/integrity.md, "Consistency").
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
    s = series
    e = s.err_ant_ned_m
    nees = np.einsum("rei,reij,rej->re", e, np.linalg.inv(s.cov_ant_ned_m2), e).mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * RUNS) / RUNS
    inside = (nees >= lo) & (nees <= hi)
    assert inside.mean() >= 0.90, inside.mean()
