"""The flight stage as the sim loop uses it: blocks, the pluggable position source, the
environment, determinism, the truth cache and the figure."""

from __future__ import annotations

import math
import os
import warnings

import numpy as np
import pytest

from cosim import approach
from cosim.flight import Flight, cached_truth, concat_blocks, flight_key, fly, plot_profile
from cosim.flight.cache import cache_path, flight_sources
from cosim.scenario import load_scenario, shipped_scenarios


def _short(scenario, duration_s, **sections):
    upd = {"scenario": {"duration_s": duration_s}, "gbas": {"outages": []}}
    upd.update(sections)
    return scenario.with_updates(upd)


def _fields_equal(a, b):
    for name in (
        "t_s",
        "lat_rad",
        "lon_rad",
        "h_m",
        "v_n_mps",
        "q_nb",
        "f_b_mps2",
        "w_ib_b_radps",
        "dtheta_b_rad",
        "dv_b_mps",
        "airspeed_kcas",
        "on_ground",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_blocks_of_any_size_give_the_same_flight(scenario):
    # The sim loop advances in its own block sizes; the truth must not depend on them
    # (bit-identical), and the increments across block boundaries must be continuous.
    sc = _short(scenario, 12.0, environment={"turbulence": "light"})
    whole = fly(sc)
    f = Flight(sc)
    blocks, sizes = [], [1, 37, 100, 7, 500, 1000, 555]
    while not f.done:
        blocks.append(f.advance(sizes[len(blocks) % len(sizes)]))
    assert f.done and len(f.advance(10)) == 0
    _fields_equal(concat_blocks(blocks), whole)
    assert len(whole) == 1201 and whole.t_s[-1] == pytest.approx(12.0)


def test_turbulence_seed_gives_reproducible_and_distinct_flights(scenario):
    runs = [
        fly(_short(scenario, 10.0, environment={"turbulence": "moderate", "turbulence_seed": s}))
        for s in (0, 0, 1)
    ]
    _fields_equal(runs[0], runs[1])
    assert np.abs(runs[0].f_b_mps2 - runs[2].f_b_mps2).max() > 0.1


def test_the_guidance_flies_on_the_position_source(scenario):
    # A source that reports the aircraft 20 m left of where it is: the autopilot centres the
    # reported position, so the truth settles 20 m right of the course (time constant ≈ 7 s).
    fas = approach.Fas.from_config(scenario.approach)
    c, s = math.cos(fas.course_rad + math.pi / 2), math.sin(fas.course_rad + math.pi / 2)

    def left_by_20_m(t_s, lat, lon, h):
        return lat - 20.0 * c / 6.37e6, lon - 20.0 * s / (6.37e6 * math.cos(lat)), h

    f = Flight(_short(scenario, 60.0), left_by_20_m)
    tr = concat_blocks([f.advance(1000) for _ in range(7)])
    assert abs(tr.xtrack_dev_m[-1000:].mean() - 20.0) < 1.5
    assert np.abs(tr.vert_dev_m).max() < 3.0


def test_steady_crosswind_is_flown_with_a_crab_angle(scenario):
    # 20 kt from the south on a 264.7° course: a crosswind component of 20 kt · sin(84.7°);
    # the track loop holds the course, the heading turns into the wind by asin(w_x / TAS).
    sc = _short(scenario, 60.0, environment={"wind_from_deg": 180.0, "wind_speed_kt": 20.0})
    tr = fly(sc)
    fas = approach.Fas.from_config(sc.approach)
    late = slice(-1500, None)
    assert np.abs(tr.xtrack_dev_m[late]).max() < 3.0
    wind_n = 20.0 * 1852.0 / 3600.0  # blowing towards the north
    v_air = tr.v_n_mps[late] - np.array([wind_n, 0.0, 0.0])
    tas = np.hypot(v_air[:, 0], v_air[:, 1])
    cross = wind_n * math.sin(fas.course_rad)  # component across the track, to the left
    crab = (tr.euler_rad[late, 2] - fas.course_rad + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(crab.mean(), math.asin(cross / tas.mean()), atol=math.radians(0.5))


def test_gust_changes_the_airspeed_while_it_blows(scenario):
    # A 15 kt 1−cos gust from ahead (the course is 264.7°, the gust from 264.7°) at 5 s for 4 s:
    # the airspeed peaks ~15 kt above its value before the gust.
    env = {
        "wind_from_deg": 264.7,
        "gust_speed_kt": 15.0,
        "gust_start_s": 5.0,
        "gust_duration_s": 4.0,
    }
    tr = fly(_short(scenario, 12.0, environment=env))
    before = tr.airspeed_kcas[:490]
    during = tr.airspeed_kcas[500:900]
    assert np.ptp(before) < 0.5
    assert 10.0 < during.max() - before.mean() < 17.0


def test_cache_miss_then_hit(scenario, tmp_path):
    sc = _short(scenario, 8.0)
    first = cached_truth(sc, tmp_path)
    path = cache_path(sc, tmp_path)
    assert path.is_file() and not [p for p in os.listdir(tmp_path) if ".tmp" in p]
    mtime = path.stat().st_mtime_ns
    second = cached_truth(sc, tmp_path)
    assert path.stat().st_mtime_ns == mtime  # a hit reads, it does not fly and write again
    _fields_equal(first, second)
    # the key follows the flight, not the sensors
    assert flight_key(sc) == flight_key(sc.with_updates({"imu": {"count": 1}}))
    assert flight_key(sc) != flight_key(sc.with_updates({"environment": {"wind_speed_kt": 5.0}}))
    assert flight_key(sc) != flight_key(sc.with_updates({"imu": {"rate_hz": 200.0}}))


def test_the_cache_key_covers_every_module_the_flight_imports():
    # derived from the import statements: the approach geometry and the earth model count too
    names = set(flight_sources())
    assert {
        "cosim.flight.flight",
        "cosim.flight.autopilot",
        "cosim.flight.fdm",
        "cosim.flight.trim",
        "cosim.flight.truth",
        "cosim.approach",
        "cosim.geo",
    } <= names
    # ... and nothing of the sensors, the navigator or the cache itself
    assert not {n for n in names if n.startswith(("cosim.sensors", "cosim.nav"))}
    assert "cosim.flight.cache" not in names


def test_a_truncated_cache_entry_is_flown_again(scenario, tmp_path):
    sc = _short(scenario, 6.0)
    good = cached_truth(sc, tmp_path)
    path = cache_path(sc, tmp_path)
    path.write_bytes(path.read_bytes()[:1000])  # a killed copy, say
    again = cached_truth(sc, tmp_path)
    _fields_equal(good, again)
    assert path.stat().st_size > 10_000


def test_profile_figure(calm_truth, fas, tmp_path):
    out = plot_profile(calm_truth, fas, tmp_path / "report" / "flight-profile.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert not [p for p in os.listdir(out.parent) if ".tmp" in p]


@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_every_shipped_scenario_flies(path):
    # A few simulated seconds of every shipped scenario under floating-point traps
    # and with warnings as errors.
    sc = load_scenario(path)
    with np.errstate(all="raise"), warnings.catch_warnings():
        warnings.simplefilter("error")
        f = Flight(sc)
        block = f.advance(int(3 * sc.imu.rate_hz))
    assert np.all(np.isfinite(block.f_b_mps2)) and not block.on_ground.any()
    assert abs(block.vert_dev_m).max() < 5.0 and abs(block.xtrack_dev_m).max() < 5.0


def test_a_failed_flight_leaves_no_cache_entry(scenario, tmp_path):
    from cosim.flight import FlightEnvelopeError

    sc = scenario.with_updates(
        {
            "aircraft": {"installation": {"approach": {"stall_alpha_deg": 5.5}}},
            "environment": {"turbulence": "moderate"},
        }
    )
    with pytest.raises(FlightEnvelopeError):
        cached_truth(sc, tmp_path)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("rate_hz", [50.0, 200.0])
def test_other_imu_rates(scenario, rate_hz):
    # The truth follows [imu] rate_hz (JSBSim at 4× it) and stays self-consistent: the mean
    # specific force over each interval (Δv / Δt) matches the sampled one.
    tr = fly(_short(scenario, 5.0, imu={"rate_hz": rate_hz}))
    assert len(tr) == int(5.0 * rate_hz) + 1
    np.testing.assert_allclose(np.diff(tr.t_s), 1.0 / rate_hz, rtol=1e-9)
    mid_f = 0.5 * (tr.f_b_mps2[1:] + tr.f_b_mps2[:-1])
    np.testing.assert_allclose(tr.dv_b_mps[1:] * rate_hz, mid_f, atol=0.02)


def test_guidance_geometry_is_cosim_approach(fas):
    # The guidance's float fast path against the vectorised ground floor: deviations to 1e-6 m,
    # and the glide path's local course and angle against C_ne of the path direction.
    from cosim import geo
    from cosim.flight.flight import _PathGeometry

    g = _PathGeometry(fas)
    rng = np.random.default_rng(3)
    d = rng.uniform(-500.0, 25000.0, 50)
    la, lo, h = approach.path_point(fas, d, rng.uniform(-50.0, 50.0, 50))
    la, lo = la + rng.normal(0, 2e-5, 50), lo + rng.normal(0, 2e-5, 50)
    ref = approach.deviations(fas, la, lo, h)
    fast = np.array([g.deviations(*p) for p in zip(la, lo, h, strict=True)])
    want = np.stack([ref.vert_dev_m, ref.xtrack_dev_m, ref.h_above_ltp_m, ref.dist_to_ltp_m], -1)
    np.testing.assert_allclose(fast, want, atol=1e-6)
    C_an = approach.approach_to_ned_matrix(fas)
    C_ea = geo.ecef_to_ned_matrix(fas.ltp_lat_rad, fas.ltp_lon_rad).T @ C_an
    down_path_e = C_ea @ [np.cos(fas.gpa_rad), 0.0, -np.sin(fas.gpa_rad)]
    for p in zip(la[:5], lo[:5], strict=True):
        v = geo.ecef_to_ned_matrix(*p) @ down_path_e
        course, gamma = g.local_path(*p)
        assert course == pytest.approx(np.arctan2(v[1], v[0]), abs=1e-12)
        assert gamma == pytest.approx(-np.arcsin(v[2]), abs=1e-12)


@pytest.mark.slow
def test_lands_past_the_threshold_and_stops_on_the_runway(scenario, fas):
    # 400 s: flare, touchdown beyond the threshold, brakes; the 737 stops on the 2,300 m runway
    # near the centreline (measured: touchdown 293 m past the LTP, stop at 950 m, 0.02 m off).
    tr = fly(scenario.with_updates({"scenario": {"duration_s": 400.0}}))
    first = int(np.argmax(tr.on_ground))
    assert tr.on_ground[first] and 0.0 < -tr.dist_to_ltp_m[first] < 900.0
    assert tr.v_n_mps[first, 2] < 2.0, "touchdown sink rate below 2 m/s (flare)"
    assert tr.gs_mps[-1] < 0.5 and 0.0 < -tr.dist_to_ltp_m[-1] < fas.ltp_to_fpap_m
    assert abs(tr.xtrack_dev_m[-1]) < 10.0


def test_a_gust_at_the_start(scenario):
    env = {
        "wind_from_deg": 264.7,
        "gust_speed_kt": 10.0,
        "gust_start_s": 0.0,
        "gust_duration_s": 2.0,
    }
    tr = fly(_short(scenario, 4.0, environment=env))
    assert tr.airspeed_kcas[:300].max() - tr.airspeed_kcas[0] > 6.0
