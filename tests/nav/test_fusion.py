"""Sensor-level fusion and the fused error model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.imu import G, only, static_truth

from cosim.errors import CosimError
from cosim.nav.fusion import LeverArmReferral, Method, fuse, fused_error_model
from cosim.scenario import ImuConfig
from cosim.sensors.imu import ImuArray
from cosim.sensors.imu_model import ImuErrorModel, Sensor, mounting_dcms

MODEL = ImuErrorModel.from_config(ImuConfig())
DT = 0.01


# --- fusion -----------------------------------------------------------------------------------


def test_wls_equals_average_for_aligned_and_equal_weights() -> None:
    rng = np.random.default_rng(1)
    dth, dv = rng.normal(size=(2, 4, 3, 7, 3))
    inc = rng.random((4, 3)) > 0.3
    inc[:, 0] = True
    for C in (mounting_dcms("aligned", 3), mounting_dcms("tetrahedral", 3)):
        avg = fuse(dth, dv, C, inc, method="average")
        wls = fuse(dth, dv, C, inc, method="least_squares")
        for a, b in zip(avg, wls, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    a_th, a_v = fuse(dth, dv, mounting_dcms("aligned", 3), inc)  # the paper: a plain mean
    want = (dth * inc[:, :, None, None]).sum(axis=1) / inc.sum(axis=1)[:, None, None]
    np.testing.assert_allclose(a_th, want, rtol=1e-13)


def test_fusion_recovers_the_body_truth_for_any_geometry() -> None:
    rng = np.random.default_rng(2)
    truth_th, truth_v = rng.normal(size=(2, 5, 3))
    for C in (
        mounting_dcms("tetrahedral", 4),
        mounting_dcms("custom", 2, [(10, 20, 30), (0, 90, 0)]),
    ):
        m_th = np.einsum("kij,tj->kti", C, truth_th)[None]
        m_v = np.einsum("kij,tj->kti", C, truth_v)[None]
        w = (np.array([[1.0, 2, 3]] * C.shape[0]), np.array([[3.0, 1, 1]] * C.shape[0]))
        for weights in (None, w):
            th, v = fuse(m_th, m_v, C, None, weights)
            np.testing.assert_allclose(th[0], truth_th, atol=1e-14)
            np.testing.assert_allclose(v[0], truth_v, atol=1e-14)


def _spinning_up(alpha: np.ndarray, arm: np.ndarray, T: int):
    """A rigid body with ω(t) = ω0 + α t: the fused gyros' and each IMU's exact increments
    over T intervals (f_k = f + α × r_k + ω × (ω × r_k), the centripetal term integrated
    exactly for the linear ω: ω̄ × (ω̄ × r) Δt + Δt³/12 α × (α × r))."""
    w0 = np.array([0.05, -0.1, 0.3])
    t0 = DT * np.arange(T)
    w_mid = w0 + alpha * (t0 + DT / 2)[:, None]  # (T, 3) mean rate of each interval
    dv_b = np.tile([1.0 * DT, 0.2 * DT, -G * DT], (T, 1))
    cross = np.cross
    centripetal = cross(w_mid[:, None], cross(w_mid[:, None], arm[None])) * DT + DT**3 / 12 * cross(
        alpha, cross(alpha, arm)
    )
    dv_k = dv_b[:, None] + cross(alpha, arm)[None] * DT + centripetal  # (T, K, 3)
    return w_mid * DT, dv_b, np.swapaxes(dv_k, 0, 1)


def test_the_referral_removes_both_lever_arm_terms() -> None:
    # Constant angular acceleration 0.5 rad/s² and lever arms of 1-3 m: the tangential term
    # α × r Δt is ~1e-2 m/s per interval, the centripetal ~1e-3. With both referred, each IMU
    # gives the reference point's increments to second order (the first interval has no backward
    # difference: its tangential term stays); centripetal only leaves α × r Δt in every one.
    arm = np.array([[2.0, 0.0, 0.0], [-1.0, 0.5, 0.0], [0.0, -3.0, 1.0]])
    alpha = np.array([0.2, -0.5, 0.3])
    dth_b, dv_b, dv_k = _spinning_up(alpha, arm, 20)
    C = mounting_dcms("tetrahedral", 3)
    dv_s = np.einsum("kij,ktj->kti", C, dv_k)[None]
    dth_s = np.einsum("kij,tj->kti", C, dth_b)[None]
    fused_th = fuse(dth_s, dv_s, C)[0]
    ref = LeverArmReferral(C, 1, DT).refer(fused_th, dv_s, arm)
    _, dv = fuse(dth_s, ref, C)
    # what the mean rate of an interval cannot know: Δt³/12 α × (α × r), 4e-9 m/s here
    second_order = DT**3 / 12 * np.cross(alpha, np.cross(alpha, arm)).mean(0)
    tangential = np.cross(alpha, arm).mean(0) * DT
    np.testing.assert_allclose(dv[0, 1:] - dv_b[1:], np.tile(second_order, (19, 1)), atol=1e-15)
    np.testing.assert_allclose(dv[0, 0] - dv_b[0], tangential + second_order, atol=1e-15)
    centripetal = LeverArmReferral(C, 1, DT, tangential=False).refer(fused_th, dv_s, arm)
    _, dv_c = fuse(dth_s, centripetal, C)
    np.testing.assert_allclose(
        dv_c[0] - dv_b, np.tile(tangential + second_order, (20, 1)), atol=1e-15
    )
    assert np.abs(fuse(dth_s, dv_s, C)[1][0] - dv_b).max() > 1e-3  # unreferred: the arms matter


def test_the_referral_is_the_same_however_the_flight_is_split_into_blocks() -> None:
    arm = np.array([[2.0, 0.0, 0.0], [-1.0, 0.5, 0.0], [0.0, -3.0, 1.0]])
    rng = np.random.default_rng(7)
    dth = rng.normal(0.0, 1e-3, (2, 20, 3))  # (R, T, 3) a noisy fused rate
    dv_s = rng.normal(0.0, 1e-1, (2, 3, 20, 3))
    C = mounting_dcms("aligned", 3)
    whole = LeverArmReferral(C, 2, DT).refer(dth, dv_s, arm)
    split = LeverArmReferral(C, 2, DT)
    parts = [split.refer(dth[:, a:b], dv_s[:, :, a:b], arm) for a, b in ((0, 7), (7, 8), (8, 20))]
    np.testing.assert_array_equal(np.concatenate(parts, axis=2), whole)
    # the tangential terms telescope: summed over the flight they are (ω̂_end − ω̂_start) × r
    w = dth / DT
    centripetal_only = LeverArmReferral(C, 2, DT, tangential=False).refer(dth, dv_s, arm)
    want = np.cross((w[:, -1] - w[:, 0])[:, None], arm[None])  # (R, K, 3); C = I
    np.testing.assert_allclose((centripetal_only - whole).sum(axis=2), want, atol=1e-14)


@pytest.mark.slow
def test_averaging_three_imus_reduces_white_and_gm_by_sqrt3() -> None:
    # 1000 seeded runs; K = 1 is IMU 0 of the same runs (same streams). Errors: fused output
    # minus truth. Std estimates pool 3 axes × 1000 runs (GM, one instant) — relative std
    # 1/sqrt(2·3000) = 1.3 %, so 5 % is a ~4-σ bound — or 3 axes × 1000 runs × 100 samples (white).
    runs = np.arange(1000)
    for kind, model in (
        ("white", only({"white_density_u_rthz": 8.7e-4}, {"white_density_u_rthz": 9.8e-3})),
        (
            "gm",
            only(
                {"gm_sigma_u": 1.745e-3, "gm_tau_s": 300.0},
                {"gm_sigma_u": 1.18e-2, "gm_tau_s": 100.0},
            ),
        ),
    ):
        out = {}
        for k in (1, 3):
            arr = ImuArray(model, mounting_dcms("aligned", k), 1 / DT, 2010, runs)
            dth, dv, t = static_truth(100)
            s = arr.sample(dth, dv, t)
            fth, fv = fuse(s.dtheta_s_rad, s.dv_s_mps, arr.C_sb)
            errs = [fth / DT, (fv - dv) / DT]
            out[k] = [np.std(e if kind == "white" else e[:, 50]) for e in errs]
        for s1, s3 in zip(out[1], out[3], strict=True):
            assert s1 / s3 == pytest.approx(math.sqrt(3.0), rel=0.05), kind
        fm = fused_error_model(model, mounting_dcms("aligned", 3))
        want = (
            (
                fm.gyro.white_density_u_rthz / math.sqrt(DT),
                fm.accel.white_density_u_rthz / math.sqrt(DT),
            )
            if kind == "white"
            else (fm.gyro.gm_sigma_u, fm.accel.gm_sigma_u)
        )
        for s3, w in zip(out[3], want, strict=True):
            assert s3 == pytest.approx(w[0], rel=0.05), kind


def test_fused_error_model() -> None:
    g, a = MODEL.gyro, MODEL.accel
    fm = fused_error_model(MODEL, mounting_dcms("orthogonal-3", 3))
    np.testing.assert_allclose(fm.gyro.white_density_u_rthz, g.white_density_u_rthz / math.sqrt(3))
    np.testing.assert_allclose(fm.accel.gm_sigma_u, a.gm_sigma_u / math.sqrt(3))
    np.testing.assert_allclose(fm.accel.gm_tau_s, np.full(3, a.gm_tau_s))
    tet = fused_error_model(MODEL, mounting_dcms("tetrahedral", 4))  # (HᵀH)⁻¹ = I/4
    np.testing.assert_allclose(tet.gyro.gm_sigma_u, g.gm_sigma_u / 2)
    per_run = fused_error_model(
        MODEL, mounting_dcms("aligned", 3), np.array([[True, True, True], [True, False, True]])
    )
    assert per_run.accel.white_density_u_rthz.shape == (2, 3)
    np.testing.assert_allclose(
        per_run.accel.white_density_u_rthz[1], a.white_density_u_rthz / math.sqrt(2)
    )
    single = fused_error_model(MODEL, mounting_dcms("single", 1))
    np.testing.assert_allclose(single.gyro.gm_sigma_u, g.gm_sigma_u)
    # every parameter of the one model is fused, per body axis; the range is each IMU's
    assert fm.gyro.sensor is Sensor.GYRO and fm.accel.sensor is Sensor.ACCEL
    for name in ("bias_sigma_u", "scale_factor_sigma", "misalignment_sigma_rad", "quantum_u_s"):
        np.testing.assert_allclose(getattr(fm.accel, name), getattr(a, name) / math.sqrt(3))
    np.testing.assert_array_equal(fm.accel.saturation_u, np.full(3, a.saturation_u))


def test_fusion_bad_input() -> None:
    x = np.zeros((2, 3, 4, 3))
    C = mounting_dcms("aligned", 3)
    with pytest.raises(CosimError):
        fuse(x, x, C, np.zeros((2, 3), bool))
    with pytest.raises(ValueError):
        fuse(x, x, C, np.ones((3, 2), bool))
    with pytest.raises(ValueError):
        fuse(x, x, C, None, (np.ones((3, 2)), np.ones((3, 3))))
    with pytest.raises(ValueError):
        fuse(x, x, C, method="median")  # type: ignore[arg-type]


@pytest.mark.parametrize("mounting, K", [("aligned", 3), ("tetrahedral", 4)])
@pytest.mark.parametrize("method", ["average", "least_squares"])
def test_run_i_is_bit_identical_whatever_the_batch(mounting: str, K: int, method: Method) -> None:
    rng = np.random.default_rng(8)
    C = mounting_dcms(mounting, K)
    dth, dv = rng.normal(size=(2, 50, K, 20, 3))
    inc = rng.random((50, K)) < 0.8
    inc[:, 0] = True  # every run keeps an IMU
    w = (rng.uniform(0.5, 2.0, (K, 3)), rng.uniform(0.5, 2.0, (K, 3)))
    arm = rng.normal(scale=0.3, size=(K, 3))
    batch = fuse(dth, dv, C, inc, w, arm, 0.01, method)
    for i in range(5):
        alone = fuse(dth[i : i + 1], dv[i : i + 1], C, inc[i : i + 1], w, arm, 0.01, method)
        for a, b in zip(alone, batch, strict=True):
            assert np.array_equal(a[0], b[i])
