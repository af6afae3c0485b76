"""Truth self-consistency: the navigation equation holds along the flown truth, and a
strapdown fed with the recorded increments reproduces the trajectory (the navigator needs < 1 m
horizontal / 0.5 m vertical over 300 s free inertial)."""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import pytest

from cosim import geo
from cosim.flight import TRUTH_COLUMNS, truth_from_table, truth_to_table


def _airborne(truth, pad_s=1.0):
    """The samples before the first gear contact less ``pad_s`` (touch-down is an impulse)."""
    on = np.flatnonzero(truth.on_ground)
    n = len(truth) if on.size == 0 else on[0] - int(round(pad_s / (truth.t_s[1] - truth.t_s[0])))
    return slice(0, n)


def _earth_terms(truth, k):
    lat, h, v = truth.lat_rad[k], truth.h_m[k], truth.v_n_mps[k]
    w = 2.0 * geo.earth_rate_n(lat) + geo.transport_rate_n(lat, h, v)
    return -np.cross(w, v) + geo.gravity_n(lat, h)


def _velocity_residual(truth):
    """Central-difference dv_n/dt minus C_nb f_b − (2ω_ie + ω_en) × v_n + g_n (eq. 3), (T-2, 3)."""
    dt = truth.t_s[1] - truth.t_s[0]
    v = truth.v_n_mps
    k = slice(1, -1)
    C_nb = geo.quat_to_dcm(truth.q_nb[k])
    rhs = np.einsum("tij,tj->ti", C_nb, truth.f_b_mps2[k]) + _earth_terms(truth, k)
    return (v[2:] - v[:-2]) / (2.0 * dt) - rhs


def _velocity_residual_increments(truth):
    """The same with the specific force integrated over (t_{k-1}, t_{k+1}] from Δv (what the
    IMU sees): each Δv rotated by the attitude at the start of its interval, with the rotation
    (½ Δθ × Δv) and sculling corrections of a strapdown (Groves eq. 5.97)."""
    dt = truth.t_s[1] - truth.t_s[0]
    v, C = truth.v_n_mps, geo.quat_to_dcm(truth.q_nb)
    dth, dv = truth.dtheta_b_rad, truth.dv_b_mps
    dv_b = dv[1:] + 0.5 * np.cross(dth[1:], dv[1:])  # rotation of Δv within the interval
    dv_b[1:] += (np.cross(dth[1:-1], dv[2:]) + np.cross(dv[1:-1], dth[2:])) / 12.0  # sculling
    dv_n = np.einsum("tij,tj->ti", C[:-1], dv_b)  # row k-1: (t_{k-1}, t_k]
    k = slice(1, -1)
    return (v[2:] - v[:-2] - dv_n[:-1] - dv_n[1:]) / (2.0 * dt) - _earth_terms(truth, k)


def _rms(r):
    return math.sqrt(np.mean(np.sum(r**2, axis=1)))


def test_specific_force_satisfies_the_navigation_equation(calm_truth):
    # Central differences of the sampled NED velocity against eq. (3) with normal gravity.
    # Measured 1.1e-4 m/s² RMS (the issue asks < 0.02): 2e-6 on the approach, 6e-4 in the
    # flare's brisk pitch-up. A pilot-station accelerometer (0.09 m/s² RMS off) or a missing
    # Coriolis term (0.01 m/s²) would fail the RMS; JSBSim's own J2 gravity without the
    # normal-gravity reference (5e-5 m/s² mean, mostly north) the mean.
    tr = calm_truth
    r = _velocity_residual(tr)[_airborne(tr)]
    assert _rms(r) < 1e-3, f"{_rms(r):.2e} m/s² RMS"
    assert np.all(np.abs(r.mean(axis=0)) < 1e-5), f"mean {r.mean(axis=0)} m/s²"


def test_navigation_equation_in_turbulence(turbulent_truth):
    # Moderate turbulence puts force content up to JSBSim's 200 Hz Nyquist into f_b (the
    # gusts change alpha every step): a point sample of f_b is not the mean over the central
    # difference's 20 ms, measured 0.046 m/s² RMS (1.2e-4 m/s² mean, down). Integrated over
    # the same interval (the increments, what the IMU gives) the equation holds to 0.005 m/s²
    # RMS, and on average to 2e-6 m/s².
    tr = turbulent_truth
    r_inc = _velocity_residual_increments(tr)[_airborne(tr)]
    assert _rms(r_inc) < 0.02, f"{_rms(r_inc):.2e} m/s² RMS"
    assert np.all(np.abs(r_inc.mean(axis=0)) < 1e-5), f"mean {r_inc.mean(axis=0)} m/s²"
    assert _rms(_velocity_residual(tr)[_airborne(tr)]) < 0.1


def _vee(M):
    return (
        np.stack(
            [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
            axis=-1,
        )
        / 2.0
    )


@pytest.mark.parametrize("which", ["calm_truth", "turbulent_truth"])
def test_attitude_rate_is_the_inertial_rate_less_earth_and_transport_rate(which, request):
    # Ċ_nb = C_nb [ω_ib×] − [ω_in×] C_nb: the body rate relative to NED from central
    # differences of the attitude, vee(C_nb(k−1)ᵀ C_nb(k+1)) / 2Δt, equals
    # ω_ib − C_bn (ω_ie + ω_en). Measured 2e-6 rad/s RMS calm, 1e-4 rad/s in turbulence (the
    # central difference again); earth rate alone is 7e-5 rad/s, so its omission would show.
    tr = request.getfixturevalue(which)
    dt = tr.t_s[1] - tr.t_s[0]
    C = geo.quat_to_dcm(tr.q_nb)
    w_nb_fd = _vee(np.swapaxes(C[:-2], -1, -2) @ C[2:]) / (2.0 * dt)
    k = slice(1, -1)
    w_in = geo.earth_rate_n(tr.lat_rad[k]) + geo.transport_rate_n(
        tr.lat_rad[k], tr.h_m[k], tr.v_n_mps[k]
    )
    w_nb = tr.w_ib_b_radps[k] - np.einsum("tji,tj->ti", C[k], w_in)
    r = (w_nb_fd - w_nb)[_airborne(tr)]
    assert _rms(r) < (1e-5 if which == "calm_truth" else 1e-3), f"{_rms(r):.2e} rad/s RMS"


@numba.njit(cache=False)  # test-only kernel; a cache keyed on an importlib-mode module breaks
def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@numba.njit(cache=False)  # test-only kernel; a cache keyed on an importlib-mode module breaks
def _rotvec_dcm(p):
    a = math.sqrt(p[0] ** 2 + p[1] ** 2 + p[2] ** 2)
    S = _skew(p)
    if a < 1e-12:
        return np.eye(3) + S + 0.5 * S @ S
    return np.eye(3) + math.sin(a) / a * S + (1.0 - math.cos(a)) / a**2 * S @ S


@numba.njit(cache=False)  # test-only kernel; a cache keyed on an importlib-mode module breaks
def _earth(lat, h, v, a, e2, f, m, ge, k, w_ie):
    """Radii, normal gravity (as cosim.geo), earth and transport rate at one point."""
    s2 = math.sin(lat) ** 2
    d = 1.0 - e2 * s2
    RN, RE = a * (1.0 - e2) / d**1.5, a / math.sqrt(d)
    g0 = ge * (1.0 + k * s2) / math.sqrt(d)
    g = g0 * (1.0 - 2.0 / a * (1.0 + f * (1.0 - 2.0 * s2) + m) * h + 3.0 * h * h / (a * a))
    wie = np.array([w_ie * math.cos(lat), 0.0, -w_ie * math.sin(lat)])
    wen = np.array([v[1] / (RE + h), -v[0] / (RN + h), -v[1] * math.tan(lat) / (RE + h)])
    return RN, RE, g, wie, wen


@numba.njit(cache=False)  # test-only kernel; a cache keyed on an importlib-mode module breaks
def _strapdown(lat, lon, h, v, C, dth, dv, dt, consts):
    """Reference NED strapdown (Groves ch. 5, second order): coning and sculling corrections,
    mid-interval earth/transport rate, gravity and Coriolis (one predictor pass). Returns the
    positions ``(T, 3)`` as lat, lon, h."""
    a, e2, f, m, ge, k, w_ie = consts
    T = dth.shape[0]
    out = np.empty((T, 3))
    out[0] = lat, lon, h
    for i in range(1, T):
        p_th, p_dv = dth[i - 1] if i > 1 else np.zeros(3), dv[i - 1] if i > 1 else np.zeros(3)
        phi = dth[i] + np.cross(p_th, dth[i]) / 12.0  # coning
        dvb = (
            dv[i]
            + 0.5 * np.cross(dth[i], dv[i])
            + (np.cross(p_th, dv[i]) + np.cross(p_dv, dth[i])) / 12.0
        )  # rotation + sculling
        RN, RE, g, wie, wen = _earth(lat, h, v, a, e2, f, m, ge, k, w_ie)
        v1 = v + C @ dvb + (np.array([0.0, 0.0, g]) - np.cross(2 * wie + wen, v)) * dt
        for _ in range(2):  # mid-interval quantities
            vm = 0.5 * (v + v1)
            hm = h - 0.5 * vm[2] * dt
            latm = lat + 0.5 * vm[0] / (RN + h) * dt
            RN, RE, g, wie, wen = _earth(latm, hm, vm, a, e2, f, m, ge, k, w_ie)
            zeta = (wie + wen) * dt
            Cm = C - 0.5 * _skew(zeta) @ C
            v1 = v + Cm @ dvb + (np.array([0.0, 0.0, g]) - np.cross(2 * wie + wen, vm)) * dt
        C = _rotvec_dcm(-zeta) @ C @ _rotvec_dcm(phi)
        h1 = h - 0.5 * (v[2] + v1[2]) * dt
        lat1 = lat + 0.5 * (v[0] + v1[0]) / (RN + hm) * dt
        lon = lon + 0.5 * (v[1] + v1[1]) / ((RE + hm) * math.cos(latm)) * dt
        lat, h, v = lat1, h1, v1
        out[i] = lat, lon, h
    return out


@pytest.mark.slow
@pytest.mark.parametrize("which", ["calm_truth", "turbulent_truth"])
def test_strapdown_fed_with_the_increments_reproduces_the_trajectory(which, request):
    # Free inertial from the first sample to 1 s before the first ground contact: ≈ 299 s.
    # The navigator needs < 1 m horizontal and < 0.5 m vertical. Measured with the rate increments
    # of eq. T1 (left sums, as JSBSim's attitude step): 7e-6 m / 4e-5 m in calm air, 0.03 m /
    # 0.03 m in moderate turbulence (coning beyond the two-sample correction). Trapezoidal rate
    # increments would give 5e-3 m / 0.3 m; JSBSim's J2 gravity without eq. T3, metres.
    tr = request.getfixturevalue(which)
    n = _airborne(tr).stop
    consts = np.array(
        [
            geo.A_M,
            geo.E2,
            geo.F,
            geo.M_GRAVITY,
            geo.GAMMA_EQUATOR_MPS2,
            geo.SOMIGLIANA_K,
            geo.OMEGA_IE_RADPS,
        ]
    )
    with np.errstate(all="raise"):
        pos = _strapdown(
            tr.lat_rad[0],
            tr.lon_rad[0],
            tr.h_m[0],
            tr.v_n_mps[0].copy(),
            geo.quat_to_dcm(tr.q_nb[0]),
            tr.dtheta_b_rad[:n],
            tr.dv_b_mps[:n],
            tr.t_s[1] - tr.t_s[0],
            consts,
        )
    err = geo.lla_to_ned(
        pos[:, 0], pos[:, 1], pos[:, 2], tr.lat_rad[:n], tr.lon_rad[:n], tr.h_m[:n]
    )
    assert n > 29000
    horiz, vert = np.hypot(err[:, 0], err[:, 1]).max(), np.abs(err[:, 2]).max()
    limit_m = 1e-3 if which == "calm_truth" else 0.1  # ≥ 3× the drifts measured
    assert horiz < limit_m and vert < limit_m, f"drift {horiz:.2e} m horiz., {vert:.2e} m vert."


def test_increments_integrate_rate_and_specific_force(calm_truth):
    # Δθ and Δv are integrals over the interval: their mean rate equals the sampled rate and
    # specific force to the change over one interval; row 0 of the flight is zero.
    tr = calm_truth
    dt = tr.t_s[1] - tr.t_s[0]
    assert np.all(tr.dtheta_b_rad[0] == 0.0) and np.all(tr.dv_b_mps[0] == 0.0)
    mid_w = 0.5 * (tr.w_ib_b_radps[1:] + tr.w_ib_b_radps[:-1])
    mid_f = 0.5 * (tr.f_b_mps2[1:] + tr.f_b_mps2[:-1])
    air = _airborne(tr)
    np.testing.assert_allclose(tr.dtheta_b_rad[1:][air] / dt, mid_w[air], atol=2e-4)
    np.testing.assert_allclose(tr.dv_b_mps[1:][air] / dt, mid_f[air], atol=2e-2)


def test_quaternion_and_euler_angles_agree(calm_truth):
    e = np.stack(geo.quat_to_euler(calm_truth.q_nb), axis=-1)
    d = (e - calm_truth.euler_rad + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-12
    np.testing.assert_allclose(np.linalg.norm(calm_truth.q_nb, axis=1), 1.0, atol=1e-14)


def test_table_has_the_design_columns_and_round_trips(calm_truth):
    df = truth_to_table(calm_truth)
    assert list(df.columns[: len(TRUTH_COLUMNS)]) == list(TRUTH_COLUMNS)
    np.testing.assert_allclose(df["lat_deg"], np.degrees(calm_truth.lat_rad), rtol=1e-15)
    np.testing.assert_allclose(df["yaw_deg"], np.degrees(calm_truth.euler_rad[:, 2]))
    back = truth_from_table(df)
    for name in ("lat_rad", "lon_rad", "h_m", "v_n_mps", "f_b_mps2", "dv_b_mps", "q_nb"):
        np.testing.assert_array_equal(getattr(back, name), getattr(calm_truth, name))
    np.testing.assert_allclose(back.euler_rad, calm_truth.euler_rad, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(back.on_ground, calm_truth.on_ground)


def test_slice_keeps_the_type_and_the_rows(calm_truth):
    s = calm_truth.slice(100, 200)
    assert type(s) is type(calm_truth) and len(s) == 100
    np.testing.assert_array_equal(s.t_s, calm_truth.t_s[100:200])
    np.testing.assert_array_equal(s.dv_b_mps, calm_truth.dv_b_mps[100:200])
    for f in dataclasses.fields(s):  # every field, views of the rows, and still frozen
        assert np.shares_memory(getattr(s, f.name), getattr(calm_truth, f.name)), f.name
        np.testing.assert_array_equal(getattr(s, f.name), getattr(calm_truth, f.name)[100:200])
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t_s = calm_truth.t_s  # type: ignore[misc]
