"""The FAS, the approach frame, GLS deviations and the CAT I alert-limit scaling."""

import numpy as np
import pytest

from cosim import approach, geo
from cosim.scenario import Scenario

FAS = approach.Fas.from_config(Scenario().approach)


def test_edve_course_is_runway_26_true_heading():
    # OurAirports: 264.7° true from the end coordinates (docs/references.md, the airport)
    assert abs(np.degrees(FAS.course_rad) - 264.7) < 0.1
    assert abs(FAS.ltp_to_fpap_m - 2299.5) < 2.0


def test_path_point_lies_on_the_path_with_zero_deviation():
    d = np.array([100.0, 5000.0, 22000.0])
    lat, lon, h = approach.path_point(FAS, d)
    dev = approach.deviations(FAS, lat, lon, h)
    assert np.allclose(dev.dist_to_ltp_m, d, atol=1e-6)
    assert np.abs(dev.vert_dev_m).max() < 1e-6 and np.abs(dev.xtrack_dev_m).max() < 1e-6
    assert np.abs(dev.vert_dev_deg).max() < 1e-9
    # at the threshold the path is TCH above the LTP
    _, _, h0 = approach.path_point(FAS, 0.0)
    assert abs(approach.deviations(FAS, *approach.path_point(FAS, 0.0)).h_above_ltp_m - 15.0) < 1e-6
    # the straight path rises above the curved earth: ≈ d²/2R ≈ 38 m at 22 km
    assert (
        35.0 < h[2] - FAS.ltp_h_m - (22000.0 + FAS.gpip_beyond_ltp_m) * np.tan(FAS.gpa_rad) < 41.0
    )


def test_deviation_signs_and_dots():
    lat, lon, h = approach.path_point(FAS, 5000.0, h_offset_m=20.0)
    C_na = approach.approach_to_ned_matrix(FAS)
    right_n = C_na @ np.array([0.0, -1.0, 0.0])
    r_n = (
        geo.lla_to_ned(lat, lon, h, FAS.ltp_lat_rad, FAS.ltp_lon_rad, FAS.ltp_h_m) + 30.0 * right_n
    )
    dev = approach.deviations(
        FAS, *geo.ned_to_lla(r_n, FAS.ltp_lat_rad, FAS.ltp_lon_rad, FAS.ltp_h_m)
    )
    assert dev.vert_dev_m == pytest.approx(20.0, abs=1e-3)
    assert dev.xtrack_dev_m == pytest.approx(30.0, abs=1e-3)
    assert dev.vert_dev_deg > 0 and dev.xtrack_dev_deg > 0
    # one vertical dot at 5 km from the GPIP: 0.35° ≈ 31 m; one lateral dot at the LTP: 26.25 m
    assert dev.vert_dot_m == pytest.approx(
        (5000 + FAS.gpip_beyond_ltp_m) * np.tan(np.radians(0.35))
    )
    dev0 = approach.deviations(FAS, *approach.path_point(FAS, 0.0))
    assert dev0.xtrack_dot_m == pytest.approx(105.0 / 4)


def test_cat1_alert_limits_follow_annex10_tables():
    # Tables B-68/B-69 with FASVAL 10 m, FASLAL 40 m (App. B 3.6.5.6), values by hand
    d = np.array([100.0, 873.0, 2000.0, 7500.0, 20000.0])
    h_ft = np.array([100.0, 200.0, 1000.0, 1340.0, 3000.0])
    val, lal = approach.cat1_alert_limits(FAS, d, h_ft * 0.3048)
    assert np.allclose(lal, [40.0, 40.0, 0.0044 * 2000 + 36.15, 0.0044 * 7500 + 36.15, 69.15])
    assert np.allclose(val, [10.0, 10.0, 0.02925 * 1000 + 4.15, 0.02925 * 1340 + 4.15, 43.35])
    # continuous at the joints to the tables' own rounding (0.02925 * 1340 + 4.15 = 43.345 vs 43.35)
    v, l_ = approach.cat1_alert_limits(
        FAS, np.array([7500.0, 7500.0001]), np.array([408.432, 408.4321])
    )
    assert abs(np.diff(v)[0]) <= 0.0051 and abs(np.diff(l_)[0]) < 1e-3
