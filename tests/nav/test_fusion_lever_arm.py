"""IMUs away from the CG, end to end: three IMUs 1.0-1.6 m apart on the 737's E/E-bay rack (8-10
m ahead of the CG) in MIL-F-8785C moderate turbulence, their increments referred to the CG with
the fused gyros' rate and backward-difference angular acceleration (``cosim.nav.fusion``).

Two checks, each of which fails without the ω̇ × r term: the navigation error of 100 runs
against the same runs with the IMUs co-located at the CG, and the FDI's false-alarm rate on the
referred signals against its stated probability.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import binom

import cosim
from cosim.flight import cached_truth
from cosim.installed import Installed
from cosim.nav.fdi import ParityFdi
from cosim.nav.fusion import LeverArmReferral, fuse_sensor
from cosim.sensors.imu import ImuArray
from cosim.sim import cache_dir

RUNS = 100


def _scenario(imu_set: str, lever_arm: str = "full", **more: object) -> cosim.Scenario:
    return cosim.load_scenario(
        "edve-rwy26",
        **{
            "environment.turbulence": "moderate",
            "aircraft.imu_set": imu_set,
            "fusion.lever_arm": lever_arm,
            **more,
        },
    )


def _rms_errors(sc: cosim.Scenario) -> tuple[float, float, int]:
    """RMS horizontal and vertical error over every run and epoch, and the runs with an IMU
    excluded by the FDI."""
    runs = cosim.run(sc, runs=RUNS, progress=False).runs
    h = math.sqrt(float(np.mean(runs.err_h_rms_m**2)))
    v = math.sqrt(float(np.mean(runs.err_v_rms_m**2)))
    return h, v, int((runs.excluded_imu >= 0).sum())


def test_imus_apart_navigate_as_well_as_co_located_ones_once_referred() -> None:
    # The same 100 runs (the same IMU error streams) with the IMUs at the CG and on the rack.
    # Measured: horizontal 0.3567 m at the CG, 0.3561 m on the rack; vertical 0.3707 / 0.3707 m
    # (within 0.2 %); no exclusion. Without ω̇ × r the tangential term (0.5 m/s² RMS at 9 m)
    # goes uncompensated: the FDI excludes an IMU in all 100 runs within 4 s and the
    # navigator's innovation gate rejects the fixes from then on (6.0 km horizontal RMS).
    # The FDI at its default 1e-6 per test and ~3000 tests per run alarms in a run with
    # probability p <= 3e-3 (union bound): P(more than 3 of 100 runs) < 3e-4.
    co_located = _rms_errors(_scenario("co-located"))
    h0, v0, _ = co_located
    h, v, excluded = _rms_errors(_scenario("e-e-bay"))
    assert abs(h / h0 - 1.0) < 0.05 and abs(v / v0 - 1.0) < 0.05, (co_located, h, v)
    assert excluded <= 3
    h_c, v_c, excluded_c = _rms_errors(_scenario("e-e-bay", "centripetal"))
    assert h_c / h0 > 1.05 and excluded_c > 3, (h_c, v_c, excluded_c)


def _fdi_ratios(sc: cosim.Scenario, spacing_s: float = 12.0, end_s: float = 280.0) -> np.ndarray:
    """The FDI's test ratio (> 1 alarms) of tests ``spacing_s`` apart, ``(RUNS, n)``: each test
    uses the 1 s window and 10 s baseline before it, so tests 12 s apart share no sample and are
    independent. The IMUs sample the truth at their places, the referral refers their Δv to the
    CG, the FDI (detection only) tests the referred signals, as the loop does."""
    truth = cached_truth(sc, cache_dir())
    runs = np.arange(RUNS)
    imu = ImuArray.from_scenario(sc, runs)
    installed = Installed.from_scenario(sc)
    referral = LeverArmReferral(imu.C_sb, RUNS, imu.dt_s, sc.fusion.lever_arm == "full")
    fdi = ParityFdi.from_scenario(
        sc,
        imu,
        RUNS,
        exclude=False,
        lever_arm_b_m=installed.imu_lever_arms_b_m(truth.cg_structural_m[0]),
    )
    n_block = int(round(spacing_s / imu.dt_s))
    n_test = int(round(sc.fusion.fdi_test_interval_s / imu.dt_s))
    ratios = []
    for a in range(1, int(round(end_s / imu.dt_s)) - n_block + 2, n_block):
        blk = truth.slice(a, a + n_block)
        s = imu.sample(blk.dtheta_b_rad, installed.imu_increments(blk), blk.t_s)
        dth = fuse_sensor(s.dtheta_s_rad, imu.C_sb)
        r_b = installed.imu_lever_arms_b_m(blk.cg_structural_m[-1])
        s = replace(s, dv_s_mps=referral.refer(dth, s.dv_s_mps, r_b))
        head = lambda x: x[:, :, :-n_test]  # noqa: E731
        tail = lambda x: x[:, :, -n_test:]  # noqa: E731
        fdi.step(
            replace(
                s, t_s=s.t_s[:-n_test], dtheta_s_rad=head(s.dtheta_s_rad), dv_s_mps=head(s.dv_s_mps)
            )
        )
        last = fdi.step(
            replace(
                s, t_s=s.t_s[-n_test:], dtheta_s_rad=tail(s.dtheta_s_rad), dv_s_mps=tail(s.dv_s_mps)
            )
        )
        ratios.append(last.statistic)  # the one test that ends with the block
    return np.stack(ratios[1:], axis=1)  # the first block's baseline is still short


_SIGNAL_TERMS = {  # 1000 ppm scale factor, 1 mrad misalignment: Σ per run (fdi._projectors)
    f"imu.{s}.{k}": v
    for s in ("gyro", "accel")
    for k, v in (("scale_factor_sigma_ppm", 1000.0), ("misalignment_sigma_mrad", 1.0))
}


@pytest.mark.parametrize(
    "lever_arm, errors",
    [("full", {}), ("full", _SIGNAL_TERMS), ("centripetal", {})],
    ids=["full", "full-signal-terms", "centripetal"],
)
def test_the_fdi_false_alarm_rate_on_the_referred_signals(
    lever_arm: str, errors: dict[str, float]
) -> None:
    # P_FA = 1e-2 per test (gyro or accel) so the alarms are countable: 100 runs x 22
    # independent tests, expected 22 alarms; the band [9, 38] is the binomial's central 99.8 %.
    # Measured: 24 alarms (22 with scale-factor and misalignment errors, whose Σ is formed per
    # run). The referral's ω̇ × r term carries the fused gyros' rate noise (7e-3 rad/s² on the
    # 1 s window) times the IMUs' separations into the accelerometer test; its covariance is in
    # the test's Σ (left out: 90 alarms). Without ω̇ × r (centripetal only) the turbulence's
    # angular acceleration is left in the parity: 1527 alarms.
    sc = _scenario("e-e-bay", lever_arm, **{"fusion.fdi_p_false_alarm": 1e-2, **errors})
    ratios = _fdi_ratios(sc)
    n, alarms = ratios.size, int((ratios > 1.0).sum())
    lo, hi = binom.ppf(0.001, n, 1e-2), binom.isf(0.001, n, 1e-2)
    if lever_arm == "full":
        assert lo <= alarms <= hi, (alarms, n, lo, hi)
    else:
        assert alarms > hi, (alarms, n, hi)
