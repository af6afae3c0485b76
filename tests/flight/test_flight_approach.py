"""Approach quality on the default scenario (issue 3, "Done when"), calm and moderate turbulence.

The limits, in metres, come from the FAS: one vertical dot is 0.35° about the GPIP (at the
threshold ``286 m · tan 0.35° = 1.75 m``, at 1,000 ft above the threshold ≈ 35 m); one lateral
dot is a quarter of the 105 m course width at the threshold (26.25 m), splayed from the GARP
(2,605 m beyond the LTP: the runway plus 305 m): ≈ 82 m at 1,000 ft, 5.5 km out.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim import approach

BELOW_1000_FT_M = 304.8
TARGET_KCAS = 140.0


def _final(truth, fas):
    """Samples below 1,000 ft above the threshold and before it, with their deviations."""
    m = (truth.h_above_ltp_m < BELOW_1000_FT_M) & (truth.dist_to_ltp_m > 0.0)
    dev = approach.deviations(fas, truth.lat_rad[m], truth.lon_rad[m], truth.h_m[m])
    return m, dev


def _threshold_height_m(truth):
    """Height above the LTP where the track crosses the threshold (linear interpolation)."""
    i = int(np.argmax(truth.dist_to_ltp_m <= 0.0))
    d0, d1 = truth.dist_to_ltp_m[i - 1], truth.dist_to_ltp_m[i]
    h0, h1 = truth.h_above_ltp_m[i - 1], truth.h_above_ltp_m[i]
    return h0 + (h1 - h0) * d0 / (d0 - d1)


def test_the_dots_in_metres(fas):
    # The test states the metres it derives: the vertical dot at the threshold and at 5.5 km,
    # the lateral dot at the threshold is a quarter of the course width.
    la, lo, h = approach.path_point(fas, np.array([0.0, 5500.0]))
    dev = approach.deviations(fas, la, lo, h)
    np.testing.assert_allclose(dev.vert_dot_m, [1.75, 35.4], atol=0.1)
    np.testing.assert_allclose(dev.lat_dot_m[0], 105.0 / 4.0, rtol=1e-9)
    np.testing.assert_allclose(dev.lat_dot_m[1], 26.25 * (5500.0 + 2605.0) / 2605.0, rtol=2e-3)


def test_starts_established_on_the_path_and_reaches_the_threshold(calm_truth, scenario):
    tr = calm_truth
    assert len(tr) == int(scenario.scenario.duration_s * scenario.imu.rate_hz) + 1
    np.testing.assert_allclose(tr.t_s[1] - tr.t_s[0], 0.01, rtol=1e-12)
    assert abs(tr.dist_to_ltp_m[0] - scenario.aircraft.start_distance_m) < 1.0
    assert abs(tr.vert_dev_m[0]) < 0.5 and abs(tr.lat_dev_m[0]) < 0.5
    assert tr.dist_to_ltp_m[-1] < 0.0, "300 s from 12 NM at 140 KCAS must reach the threshold"
    on = np.flatnonzero(tr.on_ground)
    assert on.size == 0 or tr.dist_to_ltp_m[on[0]] < 0.0, "no ground contact before the LTP"


@pytest.mark.parametrize("which", ["calm_truth", "turbulent_truth"])
def test_within_one_dot_speed_and_bank_below_1000_ft(which, request, fas):
    tr = request.getfixturevalue(which)
    m, dev = _final(tr, fas)
    assert m.sum() > 5000, "about 75 s below 1,000 ft"
    vert_dots = np.abs(dev.vert_dev_m) / dev.vert_dot_m
    lat_dots = np.abs(dev.lat_dev_m) / dev.lat_dot_m
    assert vert_dots.max() < 1.0, f"vertical {vert_dots.max():.2f} dot"
    assert lat_dots.max() < 1.0, f"lateral {lat_dots.max():.2f} dot"
    assert np.abs(tr.airspeed_kcas[m] - TARGET_KCAS).max() < 10.0
    assert np.degrees(np.abs(tr.euler_rad[m, 0])).max() < 15.0


def test_calm_air_tracks_the_path_tightly(calm_truth, fas):
    # Calm air: the autopilot holds the path to a tenth of a dot and the speed to 0.1 kt
    # (measured 0.08 dot, 0.03 kt, bank 0.05°).
    m, dev = _final(calm_truth, fas)
    assert (np.abs(dev.vert_dev_m) / dev.vert_dot_m).max() < 0.2
    assert np.abs(calm_truth.airspeed_kcas[m] - TARGET_KCAS).max() < 0.5
    assert np.degrees(np.abs(calm_truth.euler_rad[m, 0])).max() < 1.0


@pytest.mark.parametrize("which, tol_mps", [("calm_truth", 0.15), ("turbulent_truth", 0.5)])
def test_sink_rate_is_that_of_a_3_degree_path(which, tol_mps, request, fas):
    # On a 3° path the sink rate is the ground speed times tan 3° (≈ 3.8 m/s at 73 m/s). Mean
    # over the segment below 1,000 ft; the tolerance covers the slow path corrections (calm) and
    # the 1.5 m/s vertical gusts of moderate turbulence averaged over ~75 s.
    tr = request.getfixturevalue(which)
    m, _ = _final(tr, fas)
    sink = tr.v_n_mps[m, 2]  # down positive
    expected = tr.gs_mps[m] * np.tan(fas.gpa_rad)
    assert abs(np.mean(sink - expected)) < tol_mps


@pytest.mark.parametrize("which", ["calm_truth", "turbulent_truth"])
def test_crosses_the_threshold_at_the_tch(which, request, fas):
    h = _threshold_height_m(request.getfixturevalue(which))
    assert abs(h - fas.tch_m) < 5.0, f"threshold crossed at {h:.1f} m"
