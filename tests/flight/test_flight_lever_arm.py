"""The truth at each IMU's own place: the rigid-body lever-arm relation integrated over
JSBSim's sub-steps, with the lever arm following the CG as fuel burns.

Two checks of different strength. (1) The rigid-body relation itself, ``f_k − f_CG = ω̇ × r_k +
ω × (ω × r_k)`` over each interval, evaluated from the *sampled* rate (its change Δω over the
interval; the centripetal term by the trapezoid rule) against each IMU's increments, which are
built from JSBSim's ω̇ and ω ωᵀ at the sub-steps: the issue asks ≤ 1e-4 m/s² RMS. (2) Independent
kinematics: the velocity of the IMU's own point, ``v_k = v_CG + C_nb (ω_eb × r_k)``, satisfies the
navigation equation with the IMU's specific force, as the CG's does (tests/flight/test_flight_truth).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import geo
from cosim.flight import increments_at, specific_force_at, truth_from_table, truth_to_table
from cosim.installation import structural_to_body_m
from cosim.scenario import load_scenario

SETS = {"edve-rwy26": "e-e-bay", "edve-rwy26-dhc6": "cabin-rack"}


def _locations(name):
    inst = load_scenario(name).aircraft.resolved
    return np.stack([m.structural_m for m in inst.imu_sets[SETS[name]].imus])


def _airborne(truth, pad_s=1.0):
    on = np.flatnonzero(truth.on_ground)
    n = len(truth) if on.size == 0 else on[0] - int(round(pad_s / (truth.t_s[1] - truth.t_s[0])))
    return slice(1, n)  # row 0 has no interval


def _rms(r):
    return math.sqrt(np.mean(np.sum(r**2, axis=-1)))


def _relation_residual(tr, loc, follow_cg=True):
    """(K, T-1, 3) (Δv_k − Δv_CG)/Δt minus the relation from the sampled rate, per interval."""
    dt = tr.t_s[1] - tr.t_s[0]
    w = tr.w_ib_b_radps
    cg = tr.cg_structural_m if follow_cg else tr.cg_structural_m[:1]
    r = structural_to_body_m(loc[:, None, :], cg[None])  # (K, T or 1, 3)
    r = np.broadcast_to(r, (loc.shape[0], len(tr), 3))
    centripetal = np.cross(w[None], np.cross(w[None], r))
    relation = np.cross(np.diff(w, axis=0)[None] / dt, r[:, 1:]) + 0.5 * (
        centripetal[:, 1:] + centripetal[:, :-1]
    )
    dv_k = increments_at(tr, loc)
    return (dv_k[:, 1:] - tr.dv_b_mps[None, 1:]) / dt - relation


@pytest.mark.parametrize(
    "name, turbulence",
    [("edve-rwy26", "none"), ("edve-rwy26", "moderate"), ("edve-rwy26-dhc6", "none")],
)
def test_each_imu_obeys_the_rigid_body_relation(name, turbulence, flown):
    # Measured on the 737's E/E-bay IMUs (9.7 m ahead of the CG): 3.6e-8 m/s² RMS calm air,
    # 7.1e-6 m/s² in moderate turbulence, where the relation's terms themselves are 0.52 m/s²
    # RMS. A lever arm left at the CG of the start (the CG moves 0.66 in aft in 300 s) gives
    # 3.3e-5 calm and 4.1e-4 in turbulence: the 1e-4 of the issue needs r_k to follow the CG.
    tr = flown(name, turbulence)
    loc = _locations(name)
    air = _airborne(tr)
    res = _relation_residual(tr, loc)[:, air.start - 1 : air.stop - 1]
    for k in range(loc.shape[0]):
        assert _rms(res[k]) <= 1e-4, f"IMU {k}: {_rms(res[k]):.2e} m/s² RMS"
    if turbulence == "moderate":
        fixed = _relation_residual(tr, loc, follow_cg=False)[:, air.start - 1 : air.stop - 1]
        assert min(_rms(fixed[k]) for k in range(loc.shape[0])) > 2e-4
        lever = (increments_at(tr, loc)[:, 1:] - tr.dv_b_mps[None, 1:]) / 0.01
        assert _rms(lever[0, air.start - 1 : air.stop - 1]) > 0.3  # the terms are not small


def test_the_rate_change_is_the_integral_of_jsbsims_angular_acceleration(turbulent_truth):
    # JSBSim's rate step is rectangular (simulation/integrator/rate/rotational = 1), so the
    # left sums of ω̇ at the sub-steps are the change of the sampled rate to rounding (4.8e-17).
    tr = turbulent_truth
    air = _airborne(tr)
    d = tr.dw_ib_b_radps[1:] - np.diff(tr.w_ib_b_radps, axis=0)
    assert np.abs(d[air.start - 1 : air.stop - 1]).max() < 1e-12
    assert np.all(tr.dw_ib_b_radps[0] == 0.0) and np.all(tr.ww_ib_b_rad2ps[0] == 0.0)


def _earth_terms(truth, k, v):
    lat, h = truth.lat_rad[k], truth.h_m[k]
    w = 2.0 * geo.earth_rate_n(lat) + geo.transport_rate_n(lat, h, v)
    return -np.cross(w, v) + geo.gravity_n(lat, h)


def _point_residual(tr, r_b, dv):
    """Central-difference dv_k/dt of the point's velocity minus the navigation equation with the
    point's increments (rotation and sculling corrected, as tests/flight/test_flight_truth)."""
    dt = tr.t_s[1] - tr.t_s[0]
    C = geo.quat_to_dcm(tr.q_nb)
    w_eb = tr.w_ib_b_radps - np.einsum("tji,tj->ti", C, geo.earth_rate_n(tr.lat_rad))
    v = tr.v_n_mps + np.einsum("tij,tj->ti", C, np.cross(w_eb, r_b))
    dth = tr.dtheta_b_rad
    dv_b = dv[1:] + 0.5 * np.cross(dth[1:], dv[1:])
    dv_b[1:] += (np.cross(dth[1:-1], dv[2:]) + np.cross(dv[1:-1], dth[2:])) / 12.0
    dv_n = np.einsum("tij,tj->ti", C[:-1], dv_b)
    k = slice(1, -1)
    return (v[2:] - v[:-2] - dv_n[:-1] - dv_n[1:]) / (2.0 * dt) - _earth_terms(tr, k, v[k])


@pytest.mark.parametrize("turbulence, limit", [("none", 1e-4), ("moderate", 0.02)])
def test_each_imu_point_obeys_the_navigation_equation(turbulence, limit, flown):
    # Independent of the relation: the IMU's point moves with v_CG + C_nb (ω_eb × r_k). Measured
    # 2.7e-6 m/s² RMS calm, 4.9e-3 in moderate turbulence (the CG's own 0.005: the central
    # difference). The CG's increments at the IMU would be 0.019 and 0.52 m/s² RMS off.
    tr = flown("edve-rwy26", turbulence)
    loc = _locations("edve-rwy26")
    n = _airborne(tr).stop
    dv_k = increments_at(tr, loc)
    for k in range(loc.shape[0]):
        r_b = structural_to_body_m(loc[k], tr.cg_structural_m)
        res = _point_residual(tr, r_b, dv_k[k])[:n]
        assert _rms(res) < limit, f"IMU {k}: {_rms(res):.2e} m/s² RMS"
        assert np.all(np.abs(res.mean(axis=0)) < 1e-5)
        assert _rms(_point_residual(tr, r_b, tr.dv_b_mps)[:n]) > 10.0 * limit


def test_the_cg_moves_as_fuel_burns(calm_truth):
    # The 737 burns ~0.7 kg/s of its wing and centre tanks (x = 480-520 in, ahead of the CG):
    # the CG moves aft, measured 0.66 in (1.7 cm) over the approach.
    cg_in = calm_truth.cg_structural_m / 0.0254
    assert 0.3 < cg_in[-1, 0] - cg_in[0, 0] < 1.5
    assert abs(cg_in[0, 0] - 610.8) < 1.0 and abs(cg_in[0, 2] + 35.1) < 1.0


def test_the_imu_truth_is_derivable_from_the_truth_table(turbulent_truth):
    # truth.parquet keeps the CG, and with it what every IMU's truth is derived from.
    tr = turbulent_truth.slice(0, 3001)
    back = truth_from_table(truth_to_table(tr))
    loc = _locations("edve-rwy26")
    np.testing.assert_array_equal(increments_at(back, loc), increments_at(tr, loc))
    np.testing.assert_array_equal(back.cg_structural_m, tr.cg_structural_m)
    # an IMU at the CG senses the CG's truth
    at_cg = increments_at(tr, tr.cg_structural_m[-1:])[0]
    np.testing.assert_allclose(at_cg[-1], tr.dv_b_mps[-1], rtol=0, atol=1e-15)


def test_sampled_specific_force_at_a_point():
    # A steady yaw turn at 0.3 rad/s: an IMU 2 m ahead of the CG senses −ω² r = −0.18 m/s²
    # along x; one 1 m right senses −0.09 along y; a constant ω̇ = 0.5 rad/s² about z adds
    # ω̇ × r = (0, 1.0, 0) to the first.
    from cosim.flight.truth import TruthBlock

    T = 3
    zeros = np.zeros((T, 3))
    fields = {f: zeros for f in ("v_n_mps", "euler_rad", "f_b_mps2", "dtheta_b_rad", "dv_b_mps")}
    tr = TruthBlock(
        t_s=np.arange(T) * 0.01,
        lat_rad=np.zeros(T),
        lon_rad=np.zeros(T),
        h_m=np.zeros(T),
        q_nb=np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)),
        w_ib_b_radps=np.tile([0.0, 0.0, 0.3], (T, 1)),
        w_dot_ib_b_radps2=np.tile([0.0, 0.0, 0.5], (T, 1)),
        dw_ib_b_radps=zeros,
        ww_ib_b_rad2ps=np.tile([0.0, 0.0, 0.09, 0.0, 0.0, 0.0], (T, 1)) * 0.01,
        cg_structural_m=np.tile([10.0, 0.0, 0.0], (T, 1)),
        airspeed_kcas=np.zeros(T),
        gs_mps=np.zeros(T),
        alpha_rad=np.zeros(T),
        throttle=np.zeros(T),
        dist_to_ltp_m=np.zeros(T),
        h_above_ltp_m=np.zeros(T),
        vert_dev_m=np.zeros(T),
        xtrack_dev_m=np.zeros(T),
        on_ground=np.zeros(T, dtype=bool),
        **fields,
    )
    loc = np.array([[8.0, 0.0, 0.0], [10.0, 1.0, 0.0]])  # 2 m ahead (x aft), 1 m right
    f = specific_force_at(tr, loc)
    np.testing.assert_allclose(f[0], np.tile([-0.18, 1.0, 0.0], (T, 1)), atol=1e-15)
    np.testing.assert_allclose(f[1], np.tile([-0.5, -0.09, 0.0], (T, 1)), atol=1e-15)
    dv = increments_at(tr, loc)  # the same centripetal terms over a 0.01 s interval
    np.testing.assert_allclose(dv[:, 0] / 0.01, [[-0.18, 0.0, 0.0], [0.0, -0.09, 0.0]], atol=1e-15)
