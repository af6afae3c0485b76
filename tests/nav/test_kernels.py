"""The private kernels (cosim.nav._kernels): the scalar helper set against cosim.geo, and the
numba cache dependencies every kernel module declares."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from support.numba_deps import compiled_in, kernel_digest, kernel_modules

from cosim import geo
from cosim.nav._kernels import scalar

LAT = np.radians(np.linspace(-89.0, 89.0, 37))


def test_scalar_earth_model_is_cosim_geo():
    for h in (-100.0, 0.0, 600.0, 12000.0):
        g = np.array([scalar.normal_gravity(np.sin(x), h) for x in LAT])
        np.testing.assert_allclose(g, geo.normal_gravity(LAT, h), rtol=1e-15, atol=0)
    radii = np.array([scalar.radii(np.sin(x)) for x in LAT])
    R_N, R_E = geo.radii_of_curvature(LAT)
    np.testing.assert_allclose(radii[:, 0], R_N, rtol=1e-15)
    np.testing.assert_allclose(radii[:, 1], R_E, rtol=1e-15)
    v = np.array([70.0, -20.0, 3.0])
    for lat in LAT[::6]:
        sl, cl = np.sin(lat), np.cos(lat)
        r_n, r_e = scalar.radii(sl)
        wie = scalar.earth_rate_n(sl, cl)
        np.testing.assert_allclose(wie, geo.earth_rate_n(lat)[[0, 2]], rtol=1e-15, atol=1e-20)
        wen = scalar.transport_rate_n(v[0], v[1], sl, cl, r_n, r_e, 500.0)
        np.testing.assert_allclose(wen, geo.transport_rate_n(lat, 500.0, v), rtol=1e-14)


def test_scalar_rotations_are_cosim_geo():
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = geo.quat_normalize(rng.standard_normal(4))
        p = geo.quat_normalize(rng.standard_normal(4))
        b = rng.standard_normal(3)
        C = np.empty((3, 3))
        scalar.quat_to_dcm(*q, C)
        np.testing.assert_allclose(C, geo.quat_to_dcm(q), atol=1e-15)
        np.testing.assert_allclose(scalar.quat_rotate(*q, *b), geo.quat_to_dcm(q) @ b, atol=1e-14)
        np.testing.assert_allclose(
            scalar.quat_multiply(*p, *q), geo.quat_multiply(p, q), atol=1e-15
        )
        np.testing.assert_allclose(scalar.cross(*p[1:], *b), np.cross(p[1:], b), atol=1e-15)
        for scale in (1e-5, 1e-2, 1.0):  # the series branch and the exact one
            phi = scale * rng.standard_normal(3)
            np.testing.assert_allclose(
                scalar.rotvec_to_quat(*phi), geo.rotvec_to_quat(phi), atol=1e-16
            )
        A = rng.standard_normal((3, 3))
        S, Si = A @ A.T + np.eye(3), np.empty((3, 3))
        assert scalar.inverse3(S, Si)
        np.testing.assert_allclose(Si, np.linalg.inv(S), rtol=1e-12)
    assert not scalar.inverse3(-np.eye(3), np.empty((3, 3)))  # det < 0 is refused


@pytest.mark.parametrize("module", kernel_modules())
def test_numba_dependencies_are_declared_with_current_digests(module):
    # numba caches a kernel keyed on its own file: what it compiles in from other modules must be
    # declared with that module's digest, so that editing a helper also edits (and so retires
    # the cache of) every kernel module that uses it
    declared = getattr(importlib.import_module(module), "NUMBA_DEPENDS", {})
    assert set(declared) == compiled_in(module), module
    current = {dep: kernel_digest(dep) for dep in declared}
    assert declared == current, f"{module}: set NUMBA_DEPENDS = {current}"


def test_position_mse_kernel_is_ekf_position_mse_cg():
    from cosim.nav import ekf
    from cosim.nav._kernels.navigator import position_mse_cg_kernel

    rng = np.random.default_rng(11)
    n_runs = 50
    A = rng.normal(size=(n_runs, 18, 18))
    P = A @ np.swapaxes(A, 1, 2) * 0.1  # positive definite covariances
    P[:, 8, 8] *= np.logspace(-16, 0, n_runs)  # heading σ from 1e-8 to ~1 rad (both regimes)
    P[0, 8, :] = P[0, :, 8] = 0.0  # and one with no heading variance at all
    lever = rng.normal(0.0, 20.0, (n_runs, 3))
    lever_jac = lever + rng.normal(0.0, 2.0, (n_runs, 3))
    out = np.empty((n_runs, 3, 3))
    position_mse_cg_kernel(P, lever, lever_jac, out)
    want = ekf.position_mse_cg(P, lever, lever_jac)
    # the same operations in the same order; numpy's exp may differ from libm's by an ulp
    np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    one = np.empty((1, 3, 3))
    position_mse_cg_kernel(P[7:8], lever[7:8], lever_jac[7:8], one)
    assert np.array_equal(one[0], out[7])  # run by run: the same alone as in the batch


def test_antenna_covariance_is_h_p_ht():
    from cosim import geo
    from cosim.nav import estimate

    rng = np.random.default_rng(5)
    A = rng.normal(size=(4, 6, 18, 18))
    P = A @ np.swapaxes(A, -1, -2) * 0.1  # (epochs, runs, n, n) as a chunk holds them
    lever = rng.normal(0.0, 10.0, (4, 6, 3))
    H = np.zeros((4, 6, 3, 18))  # the fix's row [I, 0, -[l×], 0], written out
    H[..., 0:3] = np.eye(3)
    H[..., 6:9] = -geo.skew(lever)
    want = H @ P @ np.swapaxes(H, -1, -2)
    got = estimate.antenna_covariance_ned_m2(P, lever)
    # the same products; the kernel sums them in its own order (and skips H's zeros)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    assert np.array_equal(got, np.swapaxes(got, -1, -2))  # symmetric by construction
    one = estimate.antenna_covariance_ned_m2(P[2, 3], lever[2, 3])
    assert np.array_equal(one, got[2, 3])  # matrix by matrix: the same alone as in a chunk


def test_propagate_kernels_are_the_numpy_glue_they_replace():
    # _kernels.propagate: the bias removal + strapdown and the mid-interval state + covariance
    # epoch (the bias estimates decayed), bit for bit the numpy code the navigator ran before
    # (3 runs, 18 states), in two calls and in segment_and_epoch's one
    from cosim.nav._kernels import ekf as ekf_k
    from cosim.nav._kernels import propagate as prop
    from cosim.nav._kernels.strapdown import mechanize_in_place

    rng = np.random.default_rng(11)
    R, T, n, dt = 3, 12, 10, 0.01
    lat, lon = np.radians(49.0) + 1e-4 * rng.standard_normal(R), 0.15 + 1e-4 * rng.random(R)
    h, v = 400.0 + rng.random(R), np.array([60.0, -5.0, 3.0]) + rng.standard_normal((R, 3))
    q = geo.quat_normalize(rng.standard_normal((R, 4)))
    dth, dv = 1e-3 * rng.standard_normal((R, T, 3)), 0.1 * rng.standard_normal((R, T, 3))
    dv[..., 2] -= 9.81 * dt
    b_g, b_a = 1e-5 * rng.standard_normal((R, 3)), 1e-3 * rng.standard_normal((R, 3))
    prev = [1e-3 * rng.standard_normal((R, 3)), 0.1 * rng.standard_normal((R, 3)), np.zeros((R, 3))]
    A = rng.standard_normal((R, 18, 18))
    P = A @ np.swapaxes(A, 1, 2) * 1e-3 + np.eye(18)
    covariance = (rng.random((R, 3)), np.full((R, 3), 300.0), rng.random((R, 12)) * 1e-6)
    C_fix = np.tile(np.eye(3), (R, 1, 1))
    e = rng.standard_normal((R, 3))
    gm = [1e-3 * rng.standard_normal((R, 3)), 1e-5 * rng.standard_normal((R, 3))]  # b̂_a, b̂_g
    phi_gm = (np.exp(-n * dt / rng.uniform(100, 300, (R, 3))), np.exp(-n * dt / covariance[1]))
    want = [a.copy() for a in (lat, lon, h, v, q, *prev, P, e, *gm)]
    start = (lat.copy(), h.copy(), v.copy(), q.copy())
    f_lp = [np.zeros((R, 3)), np.zeros((R, 3))]
    # the numpy path
    w_lat, w_lon, w_h, w_v, w_q, w_dp, w_vp, w_f, w_P, w_e, w_ba, w_bg = want
    th = np.ascontiguousarray(dth[:, 1 : 1 + n] - b_g[:, None, :] * dt)
    u = np.ascontiguousarray(dv[:, 1 : 1 + n] - b_a[:, None, :] * dt)
    mechanize_in_place(w_lat, w_lon, w_h, w_v, w_q, th, u, w_dp, w_vp, dt, w_f)
    lat0, h0, v0, q0 = start
    q_mid = w_q + q0
    q_mid /= np.linalg.norm(q_mid, axis=1, keepdims=True)
    mid = (0.5 * (lat0 + w_lat), w_lon, 0.5 * (h0 + w_h), 0.5 * (v0 + w_v), q_mid)
    args = (0.3, n * dt, *covariance, 0.999, C_fix, -1, -1)
    assert ekf_k.propagate_covariance_kernel(w_P, *mid, w_f, f_lp[0], *args) == (-1, -1)
    w_e *= 0.999
    w_ba *= phi_gm[0]
    w_bg *= phi_gm[1]
    w_f[:] = 0.0
    # the kernels: the segment and the epoch in two calls, and in one
    for one_call in (False, True):
        got = [a.copy() for a in (lat, lon, h, v, q, *prev, P, e, *gm)]
        g_lat, g_lon, g_h, g_v, g_q, g_dp, g_vp, g_f, g_P, g_e, g_ba, g_bg = got
        nav, segment = (g_lat, g_lon, g_h, g_v, g_q), (dth, dv, 1, n, b_g, b_a, dt, g_dp, g_vp)
        kept, f_lp_k = [a.copy() for a in start], np.zeros((R, 3))
        epoch = (g_P, *nav, *kept, g_f, f_lp_k, *args, g_e, g_ba, g_bg, *phi_gm)
        if one_call:
            assert prop.segment_and_epoch(*segment, *epoch) == (-1, -1)
        else:
            prop.strapdown_segment(*nav, *segment, g_f)
            assert prop.covariance_epoch(*epoch) == (-1, -1)
        for w, g in zip(want, got, strict=True):
            assert np.array_equal(w, g)
        assert np.array_equal(f_lp[0], f_lp_k)
        for k, now in zip(kept, (g_lat, g_h, g_v, g_q), strict=True):  # the next interval's start
            assert np.array_equal(k, now)


def test_fdi_accumulate_push_is_accumulate_then_push_chunk():
    from cosim.nav._kernels import fdi as k

    rng = np.random.default_rng(5)
    R, K, T, n_c, n_short, n_ring = 2, 3, 25, 10, 2, 4
    dth, dv = rng.standard_normal((R, K, T, 3)), rng.standard_normal((R, K, T, 3))
    sums = [np.zeros((n_ring, R, 2, 3 * K)), np.zeros((R, 2, 3 * K)), np.zeros((R, 2, 3 * K))]
    want, got = [a.copy() for a in sums], [a.copy() for a in sums]
    part_w, part_g = np.zeros((R, 2, 3 * K)), np.zeros((R, 2, 3 * K))
    i_w = i_g = n_w = n_g = j = 0
    for _ in range(8):  # several chunks through the window, the ring wrapping around
        i_w, n_w = k.accumulate(dth, dv, part_w, i_w % T, n_w, n_c)
        pushed = n_w == n_c
        if pushed:
            k.push_chunk(*want, part_w, j, n_short)
            n_w = 0
        i_g, n_g, p = k.accumulate_push(dth, dv, part_g, i_g % T, n_g, n_c, *got, j, n_short)
        assert (i_g, n_g, p) == (i_w, n_w, pushed)
        j += int(pushed)
        for w, g in zip([*want, part_w], [*got, part_g], strict=True):
            assert np.array_equal(w, g)
    assert j >= n_ring


def _turn(v: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def test_jacobian_lever_arm_smooths_corrections_and_turns_with_the_track():
    # The fix row's lever arm l_j (cosim.nav.ekf, "The lever arm of the Jacobian"), fixes at 2 Hz.
    # (a) It starts at the estimate. (b) Straight flight, the estimate turned by a 2° heading
    # correction: l_j takes it as a first-order lag, e^{−t/τ} of the step left after t = τ.
    # (c) A rate-one turn (ω = 3°/s) of the aircraft and its track together: l_j lags the
    # estimate only by what the track's own lag (ω τ_t = 15° when steady) leaves in the track's
    # frame, ω τ_t (τ e^{−t/τ} − τ_t e^{−t/τ_t})/(τ − τ_t): below 15° throughout and 1.0° after
    # 60 s (0.88° measured, the 0.5 s steps), where a plain low-pass would lag by ω τ = 60°.
    # (d) Below the minimum speed the track is held.
    from cosim.nav import ekf
    from cosim.nav._kernels.navigator import jacobian_lever_arm

    taus = (ekf.LEVER_JACOBIAN_TAU_S, ekf.TRACK_TAU_S, ekf.MIN_TRACK_SPEED_MPS)
    l0 = np.array([[-0.68, -5.56, -1.1]])  # 5.6 m ahead, heading 263°
    v0 = 70.0 * np.array([[np.cos(np.radians(263.0)), np.sin(np.radians(263.0)), 3.7 / 70.0]])
    track, l_j = np.full((1, 4), np.nan), np.zeros((1, 3))
    jacobian_lever_arm(l0, v0, np.inf, *taus, track, l_j)
    np.testing.assert_array_equal(l_j, l0)  # (a)
    step = _turn(l0, np.radians(2.0))
    n = int(round(ekf.LEVER_JACOBIAN_TAU_S / 0.5))
    for _ in range(n):
        jacobian_lever_arm(step, v0, 0.5, *taus, track, l_j)
    left = np.linalg.norm(l_j - step) / np.linalg.norm(l0 - step)
    assert left == pytest.approx(np.exp(-1.0), rel=1e-9)  # (b)
    track, l_j = np.full((1, 4), np.nan), np.zeros((1, 3))
    jacobian_lever_arm(l0, v0, np.inf, *taus, track, l_j)
    rate = np.radians(3.0)
    lags = []
    for k in range(1, 121):
        a = rate * 0.5 * k
        jacobian_lever_arm(_turn(l0, a), _turn(v0, a), 0.5, *taus, track, l_j)
        lags.append(np.degrees(np.arctan2(*_turn(l_j, -a)[0, 1::-1]) - np.arctan2(*l0[0, 1::-1])))
    lags = np.abs(np.array(lags))
    assert lags.max() < 15.0 and lags[-1] < 1.0  # (c)
    chi = np.nan
    for slow in ([[1.0, 0.5, 0.0]], [[-0.5, 1.0, 0.0]]):  # (d): 1.1 m/s, its direction is noise
        for _ in range(60):  # 30 s each: the low-passed speed is below the minimum by the second
            jacobian_lever_arm(l_j.copy(), np.array(slow), 0.5, *taus, track, l_j)
        if np.isnan(chi):
            chi = track[0, 3]
    assert track[0, 3] == chi


@pytest.mark.parametrize("turn_on", [(-1, -1), (18, 21)])
def test_discretisation_over_the_structural_nonzeros_is_the_full_product_bit_for_bit(turn_on):
    # _discrete_lanes forms Φ = I + FΔt + (FΔt)²/2 and F Δt Qg of 8 runs at once over the entries
    # of F that can be nonzero (_structure); each lane must be the full products over every
    # entry, as the kernel formed them one run at a time before, bit for bit (18 states, and 24
    # with turn-on columns), with zeros in F's blocks in some lanes and not in others
    from cosim.lanes import LANES
    from cosim.nav._kernels import ekf as k

    ia, ig = turn_on
    n = 24 if ia >= 0 else 18
    rng = np.random.default_rng(8)
    cols, n_cols = k._structure(n, ia, ig)
    for trial in range(3):
        F, Qg = np.zeros(n * n * LANES), np.zeros(n * n * LANES)
        F_r, Qg_r = F.reshape(n, n, LANES), Qg.reshape(n, n, LANES)
        for lane in range(LANES):
            C = np.zeros((3, 3))
            q = geo.quat_normalize(rng.standard_normal(4))
            f_n = rng.standard_normal(3) * np.array([1.0, 1.0, 10.0])
            if lane % 4 == trial:
                f_n[:2] = 0.0  # the shrunk specific force: zeros inside F_vψ
            v = rng.standard_normal(3) * 60.0
            tau = np.full(3, np.inf) if lane % 5 == trial else rng.uniform(100.0, 600.0, 3)  # −0
            lat = 0.9 + 0.1 * rng.random()
            k._fill_error_dynamics(F_r[:, :, lane], C, lat, 400.0, v, q, f_n, tau, tau, ia, ig)
            k._fill_noise(C, rng.random(12) * 1e-5, Qg_r[:, :, lane])
        dt, phi_f = 0.1, 0.99
        Phi, FQ = np.empty(n * n * LANES), np.empty(n * n * LANES)
        k._discrete_lanes(F, Qg, dt, phi_f, cols, n_cols, Phi, FQ)
        for lane in range(LANES):
            F1, Qg1 = F_r[:, :, lane], Qg_r[:, :, lane]
            want_phi, want_fq = np.eye(n), np.zeros((n, n))
            for i in range(n):
                for j in range(n):
                    fij = F1[i, j] * dt
                    if fij != 0.0:
                        want_phi[i, j] += fij
                        want_phi[i] += 0.5 * fij * F1[j] * dt  # every k, as before
                        if 3 <= j < 15:
                            b = j - j % 3
                            want_fq[i, b : b + 3] += fij * Qg1[j, b : b + 3]
            want_phi[range(15, 18), range(15, 18)] = phi_f
            assert np.array_equal(Phi.reshape(n, n, LANES)[:, :, lane], want_phi)
            assert np.array_equal(FQ.reshape(n, n, LANES)[:, :, lane], want_fq)


def test_lane_operations_are_ieee_operations_lane_by_lane():
    # cosim.lanes: load, store, add, mul and splat of 8 doubles are numpy's
    # element-wise float64 operations bit for bit (no fused multiply-add), at any offset
    import numba

    from cosim import lanes

    @numba.njit
    def ops(a, b, x, out):
        for o in (0, 3):  # an unaligned offset too
            s = lanes.add(lanes.mul(lanes.load(a, o), lanes.load(b, o)), lanes.splat(x))
            lanes.store(out, 16 * (o > 0), s)

    rng = np.random.default_rng(2)
    a, b = rng.standard_normal(11) * 1e3, rng.standard_normal(11) * 1e-3
    out = np.zeros(24)
    ops(a, b, 0.1, out)
    assert np.array_equal(out[:8], a[:8] * b[:8] + 0.1)
    assert np.array_equal(out[16:], a[3:] * b[3:] + 0.1) and not out[8:16].any()


def test_pack_and_unpack_move_runs_into_the_lane_layout_and_back_exactly():
    # lanes.pack / unpack (an 8 × 8 transpose in registers for a full block of runs, element by
    # element for a partial block or the elements past the last multiple of 8): element k of run
    # first + l is at k · LANES + l of the lane layout, and unpacking restores every run bit for bit
    from cosim import lanes
    from cosim.lanes import LANES

    rng = np.random.default_rng(3)
    for m in (324, 576, 5):  # 18 and 24 states, and fewer elements than one vector
        runs = rng.standard_normal((13, m))
        for first, block in ((0, LANES), (8, 5)):
            layout = np.full(m * LANES, np.nan)
            lanes.pack(runs.reshape(-1), first, block, m, layout)
            packed = layout.reshape(m, LANES)
            assert np.array_equal(packed[:, :block], runs[first : first + block].T)
            assert np.isnan(
                packed[:, block:]
            ).all()  # the lanes past the block are left as they are
            back = np.zeros_like(runs)
            lanes.unpack(layout, back.reshape(-1), first, block, m)
            assert np.array_equal(back[first : first + block], runs[first : first + block])
            assert not np.delete(back, np.s_[first : first + block], axis=0).any()


def test_a_scalar_helper_on_lane_vectors_is_the_scalar_helper_lane_by_lane():
    # the lane type's operators (+ − · /, unary −, with floats and integers either side) and
    # math.sqrt / sin / cos run scalar.py's helpers on eight runs' values: each lane bit for bit
    # the scalar call on that lane's value (the strapdown's step runs this way)
    import math

    import numba

    from cosim import lanes
    from cosim.nav._kernels.scalar import normal_gravity, radii, transport_rate_n

    @numba.njit
    def helpers(x, out):
        RN, RE = radii(x)
        w0, w1, w2 = transport_rate_n(-x * 100.0, 2 * x, math.sin(x), math.cos(x), RN, RE, 300.0)
        return w0 + w1 / 3 - w2, normal_gravity(math.sqrt(x), 1.0 - x) - 1 / (x + 0.5)

    @numba.njit
    def in_lanes(a, out):
        p, g = helpers(lanes.load(a, 0), out)
        lanes.store(out, 0, p)
        lanes.store(out, 8, g)

    @numba.njit
    def one_by_one(a, out):
        for i in range(8):
            out[i], out[8 + i] = helpers(a[i], out)

    a = np.random.default_rng(4).random(8)
    got, want = np.zeros(16), np.zeros(16)
    in_lanes(a, got)
    one_by_one(a, want)
    assert np.array_equal(got, want)
