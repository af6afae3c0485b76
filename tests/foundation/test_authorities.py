"""Published numbers (cosim.authorities): written once, used everywhere, checked in physical units."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import authorities as au
from cosim.nav import integrity
from cosim.scenario import AccelErrors, GyroErrors, IntegrityConfig, default_scenario
from cosim.sensors import do253
from cosim.sensors.gbas import GbasEmulator
from cosim.sensors.imu_model import G0_MPS2, ImuErrorModel
from cosim.study import density


def test_table_i_read_in_physical_units() -> None:
    # the corrected reading of the paper's Table I (module docstring of cosim.authorities)
    t = au.PAPER_TABLE_I
    arw_deg_rth = 60.0 * t.gyro_noise_density_dps_rthz  # ARW [°/√h] = 60 N [°/s/√Hz]
    assert arw_deg_rth == pytest.approx(3.0)
    assert t.gyro_gm_sigma_dph / 3600.0 == pytest.approx(0.1)  # 360 °/h = 0.1 °/s
    vrw_mps_rth = 60.0 * t.accel_noise_density_mg_rthz * 1e-3 * G0_MPS2  # VRW [m/s/√h]
    assert vrw_mps_rth == pytest.approx(0.588, abs=5e-4)
    assert (t.gyro_gm_tau_s, t.accel_gm_tau_s) == (300.0, 100.0)
    assert (t.accel_gm_sigma_mg, au.PAPER_TEXT_ACCEL_GM_SIGMA_MG) == (2.4, 1.2)
    # ... and in SI through the IMU model: 8.73e-4 rad/s/√Hz, 1.745e-3 rad/s, 1.18e-2 m/s²
    m = ImuErrorModel.from_config(default_scenario().imu)
    assert float(m.gyro.white_density_u_rthz) == pytest.approx(8.727e-4, rel=1e-4)
    assert float(m.gyro.gm_sigma_u) == pytest.approx(1.7453e-3, rel=1e-4)
    assert float(m.accel.gm_sigma_u) == pytest.approx(1.1768e-2, rel=1e-4)


def test_the_scenario_defaults_are_the_paper_and_the_table_i_scenario_its_table() -> None:
    t, g, a = au.PAPER_TABLE_I, GyroErrors(), AccelErrors()
    assert (g.noise_density_dps_rthz, g.gm_sigma_dph, g.gm_tau_s) == (
        t.gyro_noise_density_dps_rthz,
        t.gyro_gm_sigma_dph,
        t.gyro_gm_tau_s,
    )
    assert (a.noise_density_mg_rthz, a.gm_sigma_mg, a.gm_tau_s) == (
        t.accel_noise_density_mg_rthz,
        au.PAPER_TEXT_ACCEL_GM_SIGMA_MG,
        t.accel_gm_tau_s,
    )
    from cosim.nav import integrity as ig_mod

    # the analytic PL's literal seed (analytic_seed = "paper-literal") takes the paper's b1(0)
    assert ig_mod.PAPER_FIG1_B1_0_SIGMA_MPS2 is au.PAPER_FIG1_B1_0_SIGMA_MPS2
    assert IntegrityConfig().analytic_seed in ("paper-literal", "ekf")
    from cosim.scenario import load_scenario

    table = load_scenario("edve-rwy26-outages-table-i").imu.accel
    assert table.gm_sigma_mg == t.accel_gm_sigma_mg
    # the density study of Fig. 1-2 takes the same numbers
    assert density.PAPER_SIGMA_B1_MPS2 == au.PAPER_TEXT_ACCEL_GM_SIGMA_MG * 1e-3 * G0_MPS2
    assert (density.PAPER_TAU_S, density.PAPER_KFE_T_S) == (t.accel_gm_tau_s, au.PAPER_FIG1_T_S)


def test_one_k_multiplier_table_serves_the_emulator_the_monitor_and_the_density_study() -> None:
    assert do253.K_FFMD is au.K_FFMD and do253.K_MD is au.K_MD
    for m in (2, 3, 4):
        assert integrity.k_multipliers(m) == (au.K_FFMD[m], au.K_MD[m])
        sc = default_scenario().with_updates({"gbas": {"reference_receivers": m}})
        em = GbasEmulator.from_scenario(sc)
        assert (em.k_ffmd, em.k_md) == (au.K_FFMD[m], au.K_MD[m])
    assert density.K_FFMD_M3 == au.K_FFMD[3]
    # a two-sided Gaussian tail: K_ffmd ≈ 5.8 is a fault-free missed detection of order 1e-8,
    # K_md ≈ 2.9 of order 4e-3 (a mistyped digit moves these by a factor of ten or more)
    for m in (2, 3, 4):
        assert 3e-9 < math.erfc(au.K_FFMD[m] / math.sqrt(2.0)) < 1e-8
        assert 3e-3 < math.erfc(au.K_MD[m] / math.sqrt(2.0)) < 5e-3


@pytest.mark.slow
def test_the_density_study_gbas_sigma_is_the_default_scenarios_median() -> None:
    # density.GBAS_SIGMA_VERT_M (0.52 m, two decimals) against the emulator on the default flight
    from cosim.sim import Clock, gbas_fixes, prepare_truth

    sc = default_scenario()
    fixes = gbas_fixes(sc, prepare_truth(sc), Clock.from_scenario(sc), np.array([0]))
    g = fixes.geometry
    median = float(np.median(g.sigma_vert_m[g.available]))
    assert abs(median - density.GBAS_SIGMA_VERT_M) <= 0.005, median
