"""The parity space and parity-space FDI over K IMUs (Daly, Gai & Harrison 1979)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats
from support.imu import G, only, static_truth

from cosim.errors import InputError
from cosim.nav.fdi import (
    ParityFdi,
    fdi_thresholds,
    gm_window_variance,
    parity_matrix,
    parity_projector,
)
from cosim.scenario import ImuConfig, default_scenario
from cosim.sensors.imu import ImuArray
from cosim.sensors.imu_model import (
    FaultKind,
    ImuErrorModel,
    ImuFault,
    Sensor,
    mounting_dcms,
)

MODEL = ImuErrorModel.from_config(ImuConfig())
DT = 0.01


# --- fusion -----------------------------------------------------------------------------------


# --- parity space -----------------------------------------------------------------------------


def test_parity_matrix_and_projector_form_agree() -> None:
    rng = np.random.default_rng(3)
    for C in (mounting_dcms("aligned", 3), mounting_dcms("tetrahedral", 4)):
        H = C.reshape(-1, 3)
        V = parity_matrix(H)
        np.testing.assert_allclose(V @ H, 0.0, atol=1e-13)
        np.testing.assert_allclose(V @ V.T, np.eye(H.shape[0] - 3), atol=1e-13)
        np.testing.assert_allclose(V.T @ V, np.eye(H.shape[0]) - H @ np.linalg.pinv(H), atol=1e-13)
        var = rng.uniform(0.5, 2.0, H.shape[0])
        m = rng.normal(size=H.shape[0])
        p = V @ m
        S = V @ np.diag(var) @ V.T
        Q = parity_projector(H, 1.0 / var)
        assert m @ Q @ m == pytest.approx(p @ np.linalg.solve(S, p), rel=1e-10)  # D
        j = 4
        glt_v = (V[:, j] @ np.linalg.solve(S, p)) ** 2 / (V[:, j] @ np.linalg.solve(S, V[:, j]))
        assert (Q[j] @ m) ** 2 / Q[j, j] == pytest.approx(glt_v, rel=1e-10)  # GLT isolation
        # excluding IMU 0 (zero weight) is the parity test of the others
        w = 1.0 / var
        w[:3] = 0.0
        Vr = parity_matrix(H[3:])
        pr = Vr @ m[3:]
        Sr = Vr @ np.diag(var[3:]) @ Vr.T
        assert m @ parity_projector(H, w) @ m == pytest.approx(
            pr @ np.linalg.solve(Sr, pr), rel=1e-10
        )


def test_gm_window_variance_against_brute_force() -> None:
    phi, ns, nb = 0.97, 7, 12
    n = ns + nb
    cov = phi ** np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    a = np.r_[-np.ones(nb) / nb, np.ones(ns) / ns]  # mean(next ns) - mean(nb before)
    assert gm_window_variance(phi, ns, nb) == pytest.approx(a @ cov @ a, rel=1e-12)


# --- FDI ---------------------------------------------------------------------------------------


def run_fdi(
    model: ImuErrorModel,
    C: np.ndarray,
    runs: np.ndarray,
    faults: list[ImuFault],
    duration_s: float,
    block: int = 50,
    **kw: object,
) -> tuple[ParityFdi, list]:
    arr = ImuArray(model, C, 1 / DT, 7, runs, faults)
    fdi = ParityFdi(model, C, runs.size, 1 / DT, **kw)  # type: ignore[arg-type]
    states = []
    for b in range(round(duration_s / DT / block)):
        states.append(fdi.step(arr.sample(*static_truth(block, t0=b * block))))
    return fdi, states


@pytest.mark.slow
@pytest.mark.parametrize("sensor", [Sensor.GYRO, Sensor.ACCEL])
def test_fdi_step_fault_of_10_sigma_detected_within_1s_and_isolated(sensor: Sensor) -> None:
    # 1008 seeded trials: 56 runs for each IMU × axis × sign; the step is 10 × the GM σ of the
    # faulty sensor, starting at 18 phases across the 0.1 s test period; default FDI settings
    # of the scenario (P_FA 1e-6 per test, window 1 s, baseline 10 s). Measured: gyro 1008/1008
    # (delay ≤ 0.69 s), accel 1005/1008 (3 found after 1.0–1.03 s), none mis-isolated.
    fu = default_scenario().fusion
    sm = MODEL.gyro if sensor is Sensor.GYRO else MODEL.accel
    C = mounting_dcms("orthogonal-3", 3)
    ok, n, early = 0, 0, 0
    for case, (k, axis, sign) in enumerate(
        [(k, a, s) for k in range(3) for a in range(3) for s in (1, -1)]
    ):
        t0 = 10.0025 + 0.0055 * case
        fault = ImuFault(k, sensor, axis, FaultKind.STEP, t0, math.inf, sign * 10 * sm.gm_sigma_u)
        _, states = run_fdi(
            MODEL,
            C,
            np.arange(56) + 100 * case,
            [fault],
            11.5,
            p_false_alarm=fu.fdi_p_false_alarm,
            window_s=fu.fdi_window_s,
            test_interval_s=fu.fdi_test_interval_s,
            baseline_s=fu.fdi_baseline_s,
        )
        delay = states[-1].detect_time_s - t0
        early += int(np.sum(delay < 0))
        ok += int(np.sum((delay >= 0) & (delay <= 1.0) & (states[-1].isolated_imu == k)))
        n += delay.size
        assert not np.any(states[-1].isolated_imu[states[-1].isolated_imu >= 0] != k)
    assert n == 1008
    assert ok / n >= 0.99
    assert early <= 2  # false alarms before the fault: 1008 runs × 90 tests × 1e-6 ≈ 0.1


@pytest.mark.slow
def test_fdi_false_alarm_rate_matches_the_chosen_probability() -> None:
    # fault-free, 2000 runs, P_FA = 0.01 per test, detection only. One test per 0.1 s block, so
    # `statistic` is max(D_gyro/T, D_accel/T) of that test: its law is chi2.cdf(x T; 6)².
    p, R = 0.01, 2000
    fdi, states = run_fdi(
        MODEL,
        mounting_dcms("aligned", 3),
        np.arange(R),
        [],
        6.0,
        block=10,
        p_false_alarm=p,
        exclude=False,
    )
    T = fdi_thresholds(p, 3)[3]
    tested = [s for s in states if np.isfinite(s.statistic).all()]
    assert len(tested) == 60 - 19  # the first test needs a window and an equal baseline (2 s)
    rates = np.array([s.alarm.mean() for s in tested])
    band = 3 * math.sqrt(p * (1 - p) / R)  # binomial band of one epoch (epochs are correlated)
    assert abs(rates[0] - p) < band and abs(rates.mean() - p) < band
    for s in (tested[0], tested[-1]):  # the whole distribution, early and with a full baseline
        ks = stats.kstest(s.statistic, lambda x: stats.chi2.cdf(x * T, 6) ** 2)
        assert ks.pvalue > 1e-3


def test_fdi_two_aligned_imus_detect_but_cannot_isolate() -> None:
    fault = ImuFault(1, Sensor.GYRO, 2, FaultKind.STEP, 2.5, math.inf, 20 * MODEL.gyro.gm_sigma_u)
    fdi, states = run_fdi(
        MODEL, mounting_dcms("aligned", 2), np.arange(20), [fault], 4.0, baseline_s=2.0
    )
    last = states[-1]
    assert np.all(last.detect_time_s > 2.5) and np.all(last.detect_time_s < 3.5)
    assert np.all(last.isolated_imu == -1) and last.include.all()


def test_fdi_isolates_on_a_skewed_set_and_is_batch_invariant() -> None:
    C = mounting_dcms("tetrahedral", 4)
    fault = ImuFault(
        2, Sensor.ACCEL, 0, FaultKind.STEP, 2.55, math.inf, 20 * MODEL.accel.gm_sigma_u
    )
    _, states = run_fdi(MODEL, C, np.arange(30), [fault], 4.0, baseline_s=2.0)
    last = states[-1]
    assert np.all(last.isolated_imu == 2)
    assert np.array_equal(last.include, np.tile([True, True, False, True], (30, 1)))
    _, alone = run_fdi(MODEL, C, np.array([17]), [fault], 4.0, baseline_s=2.0)
    for name in ("include", "isolated_imu", "detect_time_s", "statistic"):
        assert np.array_equal(getattr(alone[-1], name)[0], getattr(last, name)[17])


def test_fdi_from_scenario_and_bad_settings() -> None:
    sc = default_scenario()
    arr = ImuArray.from_scenario(sc, [0, 1])
    fdi = ParityFdi.from_scenario(sc, arr, 2)
    assert (fdi.n_c, fdi.n_short, fdi.n_base) == (10, 10, 100)
    with pytest.raises(ValueError):
        ParityFdi(MODEL, arr.C_sb, 2, 100.0, p_false_alarm=0.0)
    with pytest.raises(ValueError):
        ParityFdi(MODEL, arr.C_sb, 2, 100.0, test_interval_s=0.015)
    with pytest.raises(ValueError):
        ParityFdi(MODEL, arr.C_sb, 2, 100.0, window_s=0.25)
    with pytest.raises(ValueError):
        fdi.step(ImuArray.from_scenario(sc, [0, 1, 2]).sample(*static_truth(10)))
    with pytest.raises(InputError, match="fdi_window_s"):  # the scenario refuses it first
        sc.with_updates({"fusion": {"fdi_window_s": 0.55}})
    with pytest.raises(InputError, match="fdi_test_interval_s"):
        sc.with_updates({"fusion": {"fdi_test_interval_s": 0.015, "fdi_window_s": 0.99}})


@pytest.mark.slow
def test_fdi_threshold_covers_scale_factor_and_misalignment_in_motion() -> None:
    # a body whose rates and specific force ramp up: window and baseline means differ, so a
    # 5000 ppm scale factor and 5 mrad misalignment show in the parity vector. Their variance
    # (σ_sf² Δs² + σ_m² Σ_other Δs²) is part of Σ, so D keeps its χ² law (KS on 2000 runs).
    g, a = MODEL.gyro, MODEL.accel
    from dataclasses import replace

    model = ImuErrorModel(
        replace(g, scale_factor_sigma=5e-3, misalignment_sigma_rad=5e-3),
        replace(a, scale_factor_sigma=5e-3, misalignment_sigma_rad=5e-3),
    )
    R, T = 2000, 10
    arr = ImuArray(model, mounting_dcms("tetrahedral", 3), 1 / DT, 3, np.arange(R))
    fdi = ParityFdi(model, arr.C_sb, R, 1 / DT, p_false_alarm=0.01, exclude=False)
    plain = ParityFdi(
        only(
            dict(
                white_density_u_rthz=g.white_density_u_rthz,
                gm_sigma_u=g.gm_sigma_u,
                gm_tau_s=g.gm_tau_s,
            ),
            dict(
                white_density_u_rthz=a.white_density_u_rthz,
                gm_sigma_u=a.gm_sigma_u,
                gm_tau_s=a.gm_tau_s,
            ),
        ),
        arr.C_sb,
        R,
        1 / DT,
        p_false_alarm=0.01,
        exclude=False,
    )
    for b in range(60):
        t = DT * np.arange(b * T + 1, (b + 1) * T + 1)
        w = np.outer(t, [0.02, -0.03, 0.025])  # rad/s, ramping
        f = np.column_stack([0.3 * t, 0.1 * t, -G - 0.2 * t])
        s = arr.sample(w * DT, f * DT, t)
        state, naive = fdi.step(s), plain.step(s)
    T_d = fdi_thresholds(0.01, 3)[3]
    ks = stats.kstest(state.statistic, lambda x: stats.chi2.cdf(x * T_d, 6) ** 2)
    assert ks.pvalue > 1e-3
    assert naive.alarm.mean() > 3 * 0.01  # without the signal terms: far too many alarms
    assert abs(state.alarm.mean() - 0.01) < 3 * math.sqrt(0.01 * 0.99 / R)


def test_fdi_blocks_of_any_length_give_the_same_decisions() -> None:
    fault = ImuFault(0, Sensor.GYRO, 1, FaultKind.RAMP, 2.3, math.inf, 0.05)  # 0.05 rad/s²
    results = []
    for block in (7, 50):
        _, states = run_fdi(
            MODEL,
            mounting_dcms("aligned", 3),
            np.arange(10),
            [fault],
            3.5,
            block=block,
            baseline_s=2.0,
        )
        results.append(states[-1])
    a, b = results
    assert np.all(np.isfinite(a.detect_time_s)) and np.all(a.isolated_imu == 0)
    np.testing.assert_array_equal(a.detect_time_s, b.detect_time_s)
    np.testing.assert_array_equal(a.include, b.include)


def test_fdi_statistic_is_bit_identical_for_any_batch_and_block_split() -> None:
    # Σ per run (scale factor and misalignment in motion) on a skewed set: every run alone, in
    # a batch of 50, and in blocks of 5 instead of 10 samples gives the same test ratios
    model = replace(
        MODEL,
        gyro=replace(MODEL.gyro, scale_factor_sigma=3e-4, misalignment_sigma_rad=1e-3),
        accel=replace(MODEL.accel, scale_factor_sigma=3e-4, misalignment_sigma_rad=1e-3),
    )
    C = mounting_dcms("tetrahedral", 4)
    t = DT * np.arange(1, 301)
    dth = np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.5 * t), 0.1 * t], axis=1) * DT
    dv = np.tile([0.5 * DT, 0.0, -G * DT], (300, 1))

    def ratios(runs: np.ndarray, block: int) -> np.ndarray:
        arr = ImuArray(model, C, 1 / DT, 7, runs)
        fdi = ParityFdi(model, C, runs.size, 1 / DT, baseline_s=1.0)
        out = []
        for b in range(0, 300, block):
            out.append(
                fdi.step(arr.sample(dth[b : b + block], dv[b : b + block], t[b : b + block]))
            )
        every = 10 // block  # one test per 10 samples
        return np.array([o.statistic for o in out[every - 1 :: every]])

    batch = ratios(np.arange(50), 10)
    assert np.isfinite(batch[-1]).all()
    for i in range(5):
        assert np.array_equal(ratios(np.array([i]), 10)[:, 0], batch[:, i], equal_nan=True)
    assert np.array_equal(ratios(np.arange(5), 5), batch[:, :5], equal_nan=True)


def test_steady_kernel_path_equals_the_test_by_test_path(monkeypatch) -> None:
    # once the baseline is full, ParityFdi.step runs the chunks and tests of a block in one kernel
    # call (fdi_kernels.steady_tests); the path of one test at a time must give the same states
    # bit for bit, through alarms, an isolation and the exclusion (a 20σ gyro step in IMU 1 at
    # 14.2 s, after the 11 s the baseline and window fill), in blocks of 37 samples (not a
    # multiple of the 10-sample chunks)
    C, runs = mounting_dcms("aligned", 3), np.arange(4)
    fault = ImuFault(1, Sensor.GYRO, 2, FaultKind.STEP, 14.2, math.inf, 20 * MODEL.gyro.gm_sigma_u)
    steady, a = run_fdi(MODEL, C, runs, [fault], 18.5, block=37)
    monkeypatch.setattr(ParityFdi, "_steady", lambda self: False)
    stepwise, b = run_fdi(MODEL, C, runs, [fault], 18.5, block=37)
    assert (steady.isolated_imu == 1).all() and not steady.include[:, 1].any()
    for x, y in zip(a, b, strict=True):
        for f in ("alarm", "isolated_imu", "include", "statistic", "detect_time_s"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
