"""Approach quality on the default scenario, calm and in moderate
turbulence, and on each aircraft's scenario (the 737, the c310, the DHC-6).

The limits, in metres, come from the FAS: one vertical dot is 0.35° about the GPIP (at the
threshold ``286 m · tan 0.35° = 1.75 m``, at 200 ft 7.1 m, at 1,000 ft 35.5 m); one lateral
dot is a quarter of the 105 m course width at the threshold (26.25 m), splayed from the GARP
(2,605 m beyond the LTP: the runway plus 305 m): ≈ 82 m at 1,000 ft, 5.5 km out.

The vertical one-dot limit is checked from 1,000 ft down to the CAT I decision height (200 ft).
Below it, where the dot shrinks to 1.75 m at the threshold, moderate turbulence moves the 737
by up to 1.7 dots (3 m; measured on twelve seeds, half of them within one dot down to the
threshold) while calm air stays within 0.1 dot: there the threshold crossing height (TCH ± 5 m;
measured within ± 1.9 m) is the criterion. Above the DH the worst of twelve seeds is 0.5 dot.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim import approach
from cosim.scenario import load_scenario

FT_M = 0.3048
BELOW_1000_FT_M = 1000.0 * FT_M
CAT1_DH_M = 200.0 * FT_M

CASES = [  # scenario, turbulence, seed
    ("edve-rwy26", "none", 0),
    ("edve-rwy26", "moderate", 0),
    pytest.param("edve-rwy26", "moderate", 1, marks=pytest.mark.slow),
    pytest.param("edve-rwy26", "moderate", 2, marks=pytest.mark.slow),
    ("edve-rwy26-c310", "none", 0),
    pytest.param("edve-rwy26-c310", "moderate", 0, marks=pytest.mark.slow),
    ("edve-rwy26-dhc6", "none", 0),
    # light, not moderate: in moderate turbulence JSBSim's DHC-6 runs into the negative-alpha
    # part of its lift table (aircraft/DHC6/installation.toml)
    pytest.param("edve-rwy26-dhc6", "light", 1, marks=pytest.mark.slow),
]
AIRCRAFT_SCENARIOS = ["edve-rwy26", "edve-rwy26-c310", "edve-rwy26-dhc6"]  # 737, c310, DHC-6


def _final(truth, fas):
    """Mask of the samples below 1,000 ft above the threshold and before it; deviations."""
    m = (truth.h_above_ltp_m < BELOW_1000_FT_M) & (truth.dist_to_ltp_m > 0.0)
    return m, approach.deviations(fas, truth.lat_rad, truth.lon_rad, truth.h_m)


def _threshold_height_m(truth):
    """Height above the LTP where the track crosses the threshold (linear interpolation)."""
    i = int(np.argmax(truth.dist_to_ltp_m <= 0.0))
    d0, d1 = truth.dist_to_ltp_m[i - 1], truth.dist_to_ltp_m[i]
    h0, h1 = truth.h_above_ltp_m[i - 1], truth.h_above_ltp_m[i]
    return h0 + (h1 - h0) * d0 / (d0 - d1)


def test_the_dots_in_metres(fas):
    # The metres behind the limits: the vertical dot at the threshold, at 200 ft and at
    # 1,000 ft, the lateral dot at the threshold and 5.5 km out.
    dist = np.array([0.0, CAT1_DH_M, BELOW_1000_FT_M]) / np.tan(fas.gpa_rad)
    la, lo, hh = approach.path_point(fas, np.maximum(dist - fas.gpip_beyond_ltp_m, 0.0))
    dev = approach.deviations(fas, la, lo, hh)
    np.testing.assert_allclose(dev.vert_dot_m, [1.748, 7.106, 35.528], atol=0.002)
    la, lo, hh = approach.path_point(fas, np.array([0.0, 5500.0]))
    dev = approach.deviations(fas, la, lo, hh)
    np.testing.assert_allclose(dev.xtrack_dot_m[0], 105.0 / 4.0, rtol=1e-9)
    np.testing.assert_allclose(dev.xtrack_dot_m[1], 26.25 * (5500.0 + 2605.0) / 2605.0, rtol=2e-3)


@pytest.mark.parametrize("name", AIRCRAFT_SCENARIOS)
def test_starts_established_on_the_path_and_reaches_the_threshold(name, flown):
    sc = load_scenario(name)
    tr = flown(name)
    assert len(tr) == int(sc.scenario.duration_s * sc.imu.rate_hz) + 1
    np.testing.assert_allclose(np.diff(tr.t_s), 1.0 / sc.imu.rate_hz, rtol=1e-9)
    assert abs(tr.dist_to_ltp_m[0] - sc.aircraft.start_distance_m) < 1.0
    assert abs(tr.vert_dev_m[0]) < 0.5 and abs(tr.xtrack_dev_m[0]) < 0.5
    assert tr.dist_to_ltp_m[-1] < 0.0, "the approach must reach the threshold within 300 s"
    on = np.flatnonzero(tr.on_ground)
    assert on.size == 0 or tr.dist_to_ltp_m[on[0]] < 0.0, "no ground contact before the LTP"


@pytest.mark.parametrize("name, turbulence, seed", CASES)
def test_within_one_dot_speed_and_bank_below_1000_ft(name, turbulence, seed, flown):
    sc = load_scenario(name)
    fas = approach.Fas.from_config(sc.approach)
    tr = flown(name, turbulence, seed)
    m, dev = _final(tr, fas)
    assert m.sum() > 5000, "about 75 s below 1,000 ft"
    above_dh = m & (tr.h_above_ltp_m > CAT1_DH_M)
    vert_dots = np.abs(dev.vert_dev_m) / dev.vert_dot_m
    xtrack_dots = np.abs(dev.xtrack_dev_m) / dev.xtrack_dot_m
    assert vert_dots[above_dh].max() < 1.0, f"vertical {vert_dots[above_dh].max():.2f} dot"
    assert vert_dots[m].max() < 2.5, f"vertical {vert_dots[m].max():.2f} dot below the DH"
    assert xtrack_dots[m].max() < 1.0, f"lateral {xtrack_dots[m].max():.2f} dot"
    assert np.abs(tr.airspeed_kcas[m] - sc.aircraft.resolved.approach.speed_kcas).max() < 10.0
    assert np.degrees(np.abs(tr.euler_rad[m, 0])).max() < 15.0


@pytest.mark.parametrize("name", AIRCRAFT_SCENARIOS)
def test_calm_air_tracks_the_path_tightly(name, flown):
    # Calm air: the autopilot holds the path to a tenth of a dot down to the threshold and the
    # speed to 0.1 kt (measured 737: 0.08 dot, 0.03 kt, bank 0.05°; c310: 0.001 dot;
    # DHC-6: 0.0004 dot, 0.006 kt).
    sc = load_scenario(name)
    fas = approach.Fas.from_config(sc.approach)
    tr = flown(name)
    m, dev = _final(tr, fas)
    assert (np.abs(dev.vert_dev_m[m]) / dev.vert_dot_m[m]).max() < 0.1
    assert (np.abs(dev.xtrack_dev_m[m]) / dev.xtrack_dot_m[m]).max() < 0.05
    assert np.abs(tr.airspeed_kcas[m] - sc.aircraft.resolved.approach.speed_kcas).max() < 0.1
    assert np.degrees(np.abs(tr.euler_rad[m, 0])).max() < 1.0


@pytest.mark.parametrize("turbulence, tol_mps", [("none", 0.15), ("moderate", 0.5)])
def test_sink_rate_is_that_of_a_3_degree_path(turbulence, tol_mps, fas, flown):
    # On a 3° path the sink rate is the ground speed times tan 3° (≈ 3.8 m/s at 73 m/s). Mean
    # over the segment below 1,000 ft; the tolerance covers the slow path corrections (calm) and
    # the 1.5 m/s vertical gusts of moderate turbulence averaged over ~75 s.
    tr = flown(turbulence=turbulence)
    m, _ = _final(tr, fas)
    sink = tr.v_n_mps[m, 2]  # down positive
    expected = tr.gs_mps[m] * np.tan(fas.gpa_rad)
    assert abs(np.mean(sink - expected)) < tol_mps


@pytest.mark.parametrize("name, turbulence, seed", CASES)
def test_crosses_the_threshold_at_the_tch(name, turbulence, seed, flown):
    fas = approach.Fas.from_config(load_scenario(name).approach)
    h = _threshold_height_m(flown(name, turbulence, seed))
    assert abs(h - fas.tch_m) < 5.0, f"threshold crossed at {h:.1f} m"
