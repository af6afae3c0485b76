"""GBAS threats: a ranging fault through the projection, the ionospheric front against a
hand-computed geometry, the smoothing filter's divergence, the H1 response to a reference-receiver
fault, and the bad inputs."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from support.gbas import epoch_times

from cosim.approach import path_point
from cosim.errors import InputError
from cosim.scenario import default_scenario, load_scenario
from cosim.scenario_threats import IonoFrontThreat, RangingThreat, ReferenceReceiverThreat
from cosim.sensors import do253, gbas
from cosim.sensors import threats as thr
from cosim.sensors.constellation import elevation_azimuth, satellite_positions_ecef
from cosim.timebase import gps_seconds

SPEED_MPS = 70.0
R_E_M, H_I_M = 6378.1363e3, 350e3  # Annex 10 App. B 3.6.5.5.1.1


def _emulator(*threats) -> gbas.GbasEmulator:
    em = gbas.GbasEmulator.from_scenario(default_scenario())
    return dataclasses.replace(em, outages=(), threats=threats)


def _approach(em: gbas.GbasEmulator, duration_s: float = 300.0):
    """A straight-in descent on the glide path at 70 m/s from 22 km: epochs, antenna, velocity."""
    t = epoch_times(em, duration_s)
    lat, lon, h = path_point(em.fas, 22000.0 - SPEED_MPS * t)
    c, g = em.fas.course_rad, em.fas.gpa_rad
    v_n = np.tile(SPEED_MPS * np.array([math.cos(c), math.sin(c), math.tan(g)]), (t.size, 1))
    return t, lat, lon, h, v_n


def _fly(*threats, runs=(0, 1, 2)):
    em = _emulator(*threats)
    path = _approach(em)
    g = em.geometry(*path)
    return em, g, em.fix_errors(g, np.asarray(runs)), path


@pytest.fixture(scope="module")
def fault_free():
    return _fly()


# --- a ranging fault moves the fix by exactly S times it -----------------------------------------


def test_step_on_the_highest_weighted_satellite_moves_the_fix_by_s_times_10_m(fault_free):
    _, g0, err0, _ = fault_free
    step = RangingThreat(kind="ranging", satellite="highest-elevation", step_m=10.0, start_s=100.0)
    _, g, err, _ = _fly(step)
    k0 = int(np.searchsorted(g.t_s, 100.0))
    w = np.where(g.visible[k0], 1.0 / g.sigma_pr_m[k0] ** 2, -np.inf)
    i = int(np.argmax(w))  # the highest weight 1/σ_i² is the highest satellite's
    assert g.threats.prn[0] == g.prn[i] and i == np.nanargmax(
        np.where(g.visible[k0], g.el_rad[k0], np.nan)
    )
    # the geometry, σ's and protection levels of a ranging fault are the fault-free ones
    for name in ("s_a", "sigma_vert_m", "vpl_m", "lpl_m", "available"):
        np.testing.assert_array_equal(getattr(g, name), getattr(g0, name))
    d_a = (err - err0) @ g.C_na  # the shift of every run's fix, approach frame (x, y, up)
    on = g.t_s >= 100.0
    ok = g.available
    want = np.where(on[:, None], 10.0 * g.s_a[:, :, i], 0.0)  # S column i times 10 m
    np.testing.assert_allclose(d_a[:, ok], np.broadcast_to(want[ok], d_a[:, ok].shape), atol=1e-12)
    assert np.abs(want[on & ok]).max() > 1.0  # a shift of metres: the check has teeth
    e_vert, e_xtrack = gbas.approach_errors(g, err - err0)
    np.testing.assert_allclose(
        e_vert[:, on & ok],
        np.broadcast_to(10.0 * g.s_vert[on & ok, i], e_vert[:, on & ok].shape),
        atol=1e-12,
    )
    np.testing.assert_allclose(  # s_lat projects on the approach y axis (left): xtrack = −y
        e_xtrack[:, on & ok],
        np.broadcast_to(-10.0 * g.s_lat[on & ok, i], e_xtrack[:, on & ok].shape),
        atol=1e-12,
    )


def test_ramp_with_an_end_grows_then_stops(fault_free):
    _, _, err0, _ = fault_free
    ramp = RangingThreat(kind="ranging", satellite=10, ramp_mps=0.5, start_s=50.0, end_s=80.0)
    _, g, err, _ = _fly(ramp)
    i = int(np.flatnonzero(g.prn == 10)[0])
    age = np.where((g.t_s >= 50.0) & (g.t_s < 80.0), g.t_s - 50.0, 0.0)
    np.testing.assert_allclose(g.fault_pr_m[:, i], 0.5 * age, atol=1e-12)
    np.testing.assert_allclose(np.delete(g.fault_pr_m, i, axis=1), 0.0)
    d_a = (err - err0)[0] @ g.C_na
    np.testing.assert_allclose(d_a, 0.5 * age[:, None] * g.s_a[:, :, i], atol=1e-12)
    np.testing.assert_array_equal(g.threats.active_at(g.t_s), (g.t_s >= 50.0) & (g.t_s < 80.0))


# --- the ionospheric front against a hand-computed geometry --------------------------------------


def _pierce_point_by_ray(lat: float, lon: float, h: float, el: float, az: float):
    """The line of sight intersected with the shell, in 3-D vectors (not the formula the code
    uses): receiver at radius R_e + h on a sphere, direction from (el, az) in its local level."""
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    north = np.cross(up, east)
    d = math.cos(el) * (math.cos(az) * north + math.sin(az) * east) + math.sin(el) * up
    r = (R_E_M + h) * up
    b, c = float(r @ d), float(r @ r) - (R_E_M + H_I_M) ** 2
    p = r + (-b + math.sqrt(b * b - c)) * d  # the far root: the ray going up
    return math.asin(p[2] / np.linalg.norm(p)), math.atan2(p[1], p[0])


def test_iono_front_differential_against_a_hand_computed_geometry():
    """One satellite at one epoch, both pierce points inside the front's ramp: the differential
    is F_air·g·(edge − u_air) − F_gnd·g·(edge − u_gnd), every term computed here by hand."""
    front = IonoFrontThreat(
        kind="iono-front",
        gradient_mm_per_km=150.0,
        width_km=200.0,
        front_speed_mps=400.0,
        front_direction_deg=270.0,
        satellite="lowest-elevation",
        edge_offset_m=30e3,  # the edge already past both pierce points: both in the ramp
        start_s=100.0,
        smoothed=False,
    )
    em, g, _, (t, lat, lon, h, _) = _fly(front)
    k0, k = int(np.searchsorted(t, 100.0)), int(np.searchsorted(t, 160.0))
    j = int(np.flatnonzero(g.prn == g.threats.prn[0])[0])
    assert math.degrees(g.el_rad[k, j]) < 15.0  # a low satellite: obliquity ≈ 2.6
    ref = (em.ref_lat_rad, em.ref_lon_rad, em.ref_h_m)
    r_sat = satellite_positions_ecef(em.almanac, gps_seconds(em.epoch_utc, t[[k0, k]]))
    r_sat = r_sat[:, em.almanac.prn == g.prn[j]]
    el_g, az_g = elevation_azimuth(
        r_sat, np.full(2, ref[0]), np.full(2, ref[1]), np.full(2, ref[2])
    )
    beta = math.radians(270.0)

    def u_m(lat_pp: float, lon_pp: float) -> float:
        north = R_E_M * (lat_pp - ref[0])
        east = R_E_M * math.cos(ref[0]) * (lon_pp - ref[1])
        return north * math.cos(beta) + east * math.sin(beta)

    def obliquity(el: float) -> float:
        return 1.0 / math.sqrt(1.0 - (R_E_M * math.cos(el) / (R_E_M + H_I_M)) ** 2)

    u_air0 = u_m(*_pierce_point_by_ray(lat[k0], lon[k0], h[k0], g.el_rad[k0, j], g.az_rad[k0, j]))
    u_air = u_m(*_pierce_point_by_ray(lat[k], lon[k], h[k], g.el_rad[k, j], g.az_rad[k, j]))
    u_gnd = u_m(*_pierce_point_by_ray(*ref, el_g[1, 0], az_g[1, 0]))
    edge = u_air0 + 30e3 + 400.0 * (t[k] - 100.0)
    assert 0.0 < edge - u_air < 200e3 and 0.0 < edge - u_gnd < 200e3
    g_mpm = 150e-6
    want = obliquity(g.el_rad[k, j]) * g_mpm * (edge - u_air) - obliquity(el_g[1, 0]) * g_mpm * (
        edge - u_gnd
    )
    assert abs(want) > 0.1  # decimetres at least: a real differential, not a rounding residue
    assert g.fault_pr_m[k, j] == pytest.approx(want, rel=1e-6)


def test_front_profile_ramp_plateau_and_cap():
    u = np.array([10.0, 0.0, -50e3, -100e3, -300e3])  # ahead, at the edge, in, at the end, beyond
    d = thr.front_slant_delay_m(u, 0.0, 400e-6, 100e3, 2.0, 50.0)
    np.testing.assert_allclose(d, [0.0, 0.0, 40.0, 50.0, 50.0])  # 2·0.4·50 = 40; 80 capped at 50
    assert thr.front_slant_delay_m(-100e3, 0.0, 400e-6, 100e3, 1.0, 50.0) == pytest.approx(40.0)


def test_smoothing_divergence_lags_a_growing_delay_by_2_tau():
    """For I = a·t through the 100 s filter with code +I and carrier −I the steady-state smoothed
    delay is I − 2a(τ − Δt) (the discrete form of the 2τ·İ of Annex 10's σ_iono term)."""
    dt, tau, a = 0.5, 100.0, 0.05
    t = np.arange(0.0, 3000.0, dt)
    I = (a * t)[:, None]
    y = thr.smoothed_divergence_m(I, t, tau, np.zeros_like(I, dtype=bool))
    np.testing.assert_allclose(y[-1], I[-1] - 2 * a * (tau - dt), rtol=1e-9)
    # a constant delay is passed unchanged (no divergence)
    y0 = thr.smoothed_divergence_m(np.full((10, 1), 3.0), t[:10], tau, np.zeros((10, 1), bool))
    np.testing.assert_allclose(y0, 3.0)


# --- a reference-receiver fault: the B-values and VPL_H1 respond as DO-253 intends ---------------


def test_reference_receiver_fault_moves_the_fix_b_values_and_vpl_h1(fault_free):
    em0, g0, err0, (t, *_) = fault_free
    b, j_fault = 30.0, 1  # 30 m on receiver 2's correction of the highest satellite
    fault = ReferenceReceiverThreat(
        kind="reference-receiver",
        receiver=2,
        satellite="highest-elevation",
        bias_m=b,
        start_s=100.0,
    )
    em, g, err, _ = _fly(fault)
    M = em.m_receivers
    i = int(np.flatnonzero(g.prn == g.threats.prn[0])[0])
    on = (t >= 100.0) & np.isfinite(g0.vpl_h1_m)
    # the broadcast correction is the mean of the M: the fix moves by S·b/M
    d_vert, _ = gbas.approach_errors(g, err - err0)
    shift = g.s_vert[:, i] * b / M
    ok = g.available & on
    np.testing.assert_allclose(
        d_vert[:, ok], np.broadcast_to(shift[ok], d_vert[:, ok].shape), atol=1e-12
    )
    # B_i,j of the faulty receiver moves by b/M, the others' by −b/(M(M−1)) (3.6.5.5.1.2)
    vis = g.visible
    rx_sigma = do253.sigma_pr_gnd_rx_m(np.where(vis, g.el_rad, np.pi / 2), em.gad)[0]
    B0 = em0._b_values(t, vis, rx_sigma, np.zeros((*vis.shape, M)))
    delta = np.full(M, -b / (M * (M - 1)))
    delta[j_fault] = b / M
    B = B0.copy()
    B[:, i, :] += np.where(on[:, None], delta, 0.0)
    np.testing.assert_allclose(
        em._b_values(t, vis, rx_sigma, g.threats.rx_m)[on], B[on], atol=1e-12
    )
    # VPL_H1 = max_j |B_j,vert| + K_md·σ_vert,H1, and now it is the faulty receiver's that wins
    b_vert = np.abs(np.einsum("tn,tnj->tj", g.s_vert, B))
    k_sigma = g0.vpl_h1_m - np.abs(np.einsum("tn,tnj->tj", g0.s_vert, B0)).max(-1)
    np.testing.assert_allclose(g.vpl_h1_m[on], (b_vert.max(-1) + k_sigma)[on], rtol=1e-12)
    assert np.all(b_vert[on].argmax(-1) == j_fault)
    # H1 bounds the receiver fault's error where H0 does not: the point of the H1 hypothesis
    e_vert, _ = gbas.approach_errors(g, err)
    assert np.all(np.abs(e_vert[:, ok]) < g.vpl_h1_m[ok])
    assert np.any(np.abs(shift[ok]) > g.vpl_h0_m[ok])
    assert np.all(g.vpl_h1_m[on] > g0.vpl_h1_m[on])
    # a ranging fault of the same size on the same satellite leaves the B-values alone
    _, g_r, _, _ = _fly(
        RangingThreat(kind="ranging", satellite=int(g.prn[i]), step_m=b / M, start_s=100.0)
    )
    np.testing.assert_array_equal(g_r.vpl_h1_m, g0.vpl_h1_m)
    np.testing.assert_allclose(g_r.fault_ned_m, g.fault_ned_m, atol=1e-12)


# --- bad input ------------------------------------------------------------------------------------


def test_prn_not_in_view_names_the_field():
    _, g0, _, _ = _fly()
    absent = next(p for p in range(1, 33) if p not in g0.prn)
    em = _emulator(RangingThreat(kind="ranging", satellite=absent, step_m=1.0, start_s=10.0))
    with pytest.raises(
        InputError, match=rf"gbas.threats\[0\].satellite = {absent}: PRN {absent} is not in view"
    ) as info:
        em.geometry(*_approach(em, 20.0))
    assert info.value.exit_status == 2 and "\n" not in str(info.value)


def test_threat_at_a_height_never_reached_or_ending_before_it_starts():
    em = _emulator(RangingThreat(kind="ranging", satellite=10, step_m=1.0, at_height_m=5.0))
    with pytest.raises(InputError, match=r"gbas.threats\[0\].at_height_m = 5: never reached"):
        em.geometry(*_approach(em))
    em = _emulator(
        RangingThreat(kind="ranging", satellite=10, step_m=1.0, at_height_m=600.0, end_s=30.0)
    )
    with pytest.raises(
        InputError, match=r"gbas.threats\[0\].end_s = 30: ends before the threat starts"
    ):
        em.geometry(*_approach(em))


_IONO = 'kind = "iono-front"\nstart_s = 10.0\nfront_direction_deg = 270.0\n'


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        (
            _IONO + "gradient_mm_per_km = 300.0\nfront_speed_mps = 0.0",
            r"gbas.threats\[0\].front_speed_mps = 0.0: Input should be greater than 0",
        ),
        (
            _IONO + "gradient_mm_per_km = 300.0\nfront_speed_mps = -50.0",
            r"gbas.threats\[0\].front_speed_mps = -50.0: Input should be greater than 0",
        ),
        (
            _IONO + "gradient = 300.0\nfront_speed_mps = 100.0",
            r"unknown key 'gbas.threats\[0\].gradient'; did you mean 'gradient_mm_per_km'\?",
        ),
        (
            _IONO + "gradient_m_per_m = 3e-4\nfront_speed_mps = 100.0",
            r"unknown key 'gbas.threats\[0\].gradient_m_per_m'; did you mean 'gradient_mm_per_km'\?",
        ),
        (
            'kind = "ranging"\nsatellite = 10\nstep_m = 5.0\nstart_s = 100.0\nend_s = 50.0',
            r"gbas.threats\[0\]: end_s = 50 s ends before the threat starts \(start_s = 100 s\)",
        ),
        (
            'kind = "ranging"\nsatellite = 10\nstep_m = 5.0\nstart_s = 100.0\nend_s = 400.0',
            r"gbas.threats\[0\].end_s: the threat ends at 400 s, after scenario.duration_s = 300 s",
        ),
        (
            'kind = "ranging"\nsatellite = 10\nstep_m = 5.0\nstart_s = 250.0\nduration_s = 60.0',
            r"gbas.threats\[0\].duration_s: the threat ends at 310 s, after scenario.duration_s = 300 s",
        ),
        (
            'kind = "ranging"\nsatellite = 10\nstep_m = 5.0\nstart_s = 300.0',
            r"gbas.threats\[0\].start_s = 300: starts after scenario.duration_s = 300 s",
        ),
        (
            'kind = "ranging"\nsatellite = "lowest"\nstep_m = 5.0\nstart_s = 10.0',
            r"gbas.threats\[0\].satellite = 'lowest': must be a PRN 1..63 or one of lowest-elevation",
        ),
        (
            'kind = "ranging"\nsatellite = 10\nstart_s = 10.0',
            r"gbas.threats\[0\]: a ranging fault needs step_m and/or ramp_mps",
        ),
        (
            'kind = "reference-receiver"\nreceiver = 4\nsatellite = 10\nbias_m = 1.0\nstart_s = 10.0',
            r"gbas.threats\[0\].receiver = 4: gbas.reference_receivers = 3, so receivers are 1..3",
        ),
        (
            'kind = "solar-flare"\nstart_s = 10.0',
            r"gbas.threats\[0\].kind = 'solar-flare': allowed 'ranging', 'iono-front', 'reference-receiver'",
        ),
    ],
)
def test_bad_threat_is_one_line_naming_the_field(tmp_path, body, expected):
    p = tmp_path / "bad.toml"
    p.write_text(f"[[gbas.threats]]\n{body}\n", encoding="utf-8")
    with pytest.raises(InputError, match=rf"^{p}: {expected}") as info:
        load_scenario(p)
    assert info.value.exit_status == 2
    assert "\n" not in str(info.value)  # one line (a misspelt key is not also "missing")


def test_cosim_run_with_a_prn_not_in_view_exits_2_and_keeps_the_earlier_run(tmp_path):
    """The PRN is checked against the flown geometry (the flight is needed first): one line
    naming the field, exit status 2, and an earlier run's files in --out untouched."""
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[scenario]\nduration_s = 10.0\n[gbas]\noutages = []\n[[gbas.threats]]\nkind = "ranging"\n'
        "satellite = 1\n"
        "step_m = 5.0\nstart_s = 5.0\n",
        encoding="utf-8",
    )
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"earlier": true}', encoding="utf-8")
    res = subprocess.run(
        [sys.executable, "-m", "cosim", "run", str(bad), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert "gbas.threats[0].satellite = 1: PRN 1 is not in view" in lines[0]
    assert (out / "summary.json").read_text(encoding="utf-8") == '{"earlier": true}'
