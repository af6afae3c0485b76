"""Sensor-level fusion and the fused error model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.imu import G, only, static_truth

from cosim.errors import CosimError
from cosim.nav.fusion import Method, fuse, fused_error_model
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


def test_fusion_removes_the_centripetal_lever_arm_term() -> None:
    arm = np.array([[2.0, 0.0, 0.0], [-1.0, 0.5, 0.0], [0.0, -3.0, 1.0]])
    w = np.array([0.05, -0.1, 0.3])  # steady rate: ω̇ = 0, only ω × (ω × r)
    perfect = only()
    arr = ImuArray(perfect, mounting_dcms("tetrahedral", 3), 1 / DT, 0, [0])
    dv_b = np.tile([1.0 * DT, 0.2 * DT, -G * DT], (20, 1))
    dv_k = dv_b + np.cross(w, np.cross(w, arm))[:, None, :] * DT  # each IMU's truth
    s = arr.sample(np.tile(w * DT, (20, 1)), dv_k, DT * np.arange(1, 21))
    _, dv_plain = fuse(s.dtheta_s_rad, s.dv_s_mps, arr.C_sb)
    _, dv = fuse(s.dtheta_s_rad, s.dv_s_mps, arr.C_sb, lever_arm_b_m=arm, dt_s=DT)
    assert np.abs(dv_plain[0] - dv_b).max() > 1e-4  # the lever arms matter uncompensated
    np.testing.assert_allclose(dv[0], dv_b, atol=1e-15)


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
