"""The IMU array: draw order, GM statistics, step-size independence, Allan deviation,
batch invariance, faults, saturation and quantisation, bad input."""

from __future__ import annotations

import math

import allantools
import numpy as np
import pytest
from support.imu import G, only, static_truth

from cosim.errors import InputError
from cosim.rng import Source, generator
from cosim.scenario import ImuConfig, default_scenario, validate_scenario
from cosim.sensors.imu import TURN_ON_NORMALS, ImuArray
from cosim.sensors.imu_model import (
    FaultKind,
    ImuErrorModel,
    ImuFault,
    Sensor,
    mounting_dcms,
)

MODEL = ImuErrorModel.from_config(ImuConfig())


def test_output_is_the_documented_draw_order() -> None:
    # white noise only: Δθ = N √dt ξ[0:3], Δv = Δv_true + N √dt ξ[3:6] after the 30 turn-on draws
    m = only({"white_density_u_rthz": 1e-3}, {"white_density_u_rthz": 2e-3})
    dt = 0.01
    arr = ImuArray(m, mounting_dcms("aligned", 2), 1 / dt, 42, [3, 5])
    dth, dv, t = static_truth(20, dt)
    s = arr.sample(dth, dv, t)
    for i, run in enumerate((3, 5)):
        for k in range(2):
            g = generator(42, run, Source.IMU, k)
            g.standard_normal(TURN_ON_NORMALS)
            z = g.standard_normal((20, 12))
            np.testing.assert_allclose(
                s.dtheta_s_rad[i, k], 1e-3 * math.sqrt(dt) * z[:, :3], rtol=1e-13, atol=0
            )
            np.testing.assert_allclose(
                s.dv_s_mps[i, k] - dv, 2e-3 * math.sqrt(dt) * z[:, 3:6], rtol=0, atol=1e-15
            )
    np.testing.assert_allclose(s.f_s_mps2, s.dv_s_mps / dt)


def gm_series(rate_hz: float, duration_s: float, runs: int, sigma: float, tau: float) -> np.ndarray:
    """(R, T, 3) GM-only gyro rate output of one IMU (b1 exactly, since Δθ = b1 dt)."""
    arr = ImuArray(
        only({"gm_sigma_u": sigma, "gm_tau_s": tau}),
        mounting_dcms("single", 1),
        rate_hz,
        11,
        np.arange(runs),
    )
    T = round(duration_s * rate_hz)
    return arr.sample(*static_truth(T, 1 / rate_hz)).w_s_radps[:, 0]


@pytest.mark.parametrize("rate_hz", [100.0, 400.0])
def test_gm_stationary_variance_and_autocorrelation(rate_hz: float) -> None:
    sigma, tau, R = 2e-3, 5.0, 4000
    b = gm_series(rate_hz, 2.0 * tau, R, sigma, tau)  # (R, T, 3)
    n_tau = round(tau * rate_hz)
    x = b.reshape(R, -1, 3)
    for lag, i0 in [(0, 0), (n_tau // 2, 0), (n_tau, 0), (2 * n_tau - 1, 0), (n_tau, n_tau // 3)]:
        a, c = x[:, i0], x[:, i0 + lag]
        # stationary from t = 0: the variance at any time is σ² — over 3·4000 samples the
        # estimate's relative std is sqrt(2/12000) = 1.3 %; 5 % is a 3.8-σ bound
        assert np.var(a) / sigma**2 == pytest.approx(1.0, abs=0.05)
        # corr estimate std ≈ (1 - ρ²)/sqrt(12000) <= 0.0092; 0.04 is > 4 σ
        rho = np.mean(a * c) / np.sqrt(np.mean(a * a) * np.mean(c * c))
        assert rho == pytest.approx(math.exp(-lag / rate_hz / tau), abs=0.04)


def test_step_size_independence_100_vs_400_hz() -> None:
    # exact discretisation: the same σ, e^(-Δt/τ) and white-noise variance per 10 ms at both rates
    sigma, tau, R = 2e-3, 5.0, 2000
    b100, b400 = gm_series(100.0, 10.0, R, sigma, tau), gm_series(400.0, 10.0, R, sigma, tau)
    for lag_s in (0.0, 2.5, 5.0):
        i100, i400 = round(lag_s * 100), round(lag_s * 400)
        c100 = np.mean(b100[:, 0] * b100[:, i100]) / sigma**2
        c400 = np.mean(b400[:, 0] * b400[:, i400]) / sigma**2
        # two independent estimates of e^(-lag/τ) from 6000 samples each: std of the difference
        # ≈ sqrt(2·(1+ρ²)/6000) <= 0.026; 0.1 is ~4 σ
        assert c100 - c400 == pytest.approx(0.0, abs=0.1)
        assert c100 == pytest.approx(math.exp(-lag_s / tau), abs=0.07)
    n = 1e-3
    w = [
        ImuArray(
            only({"white_density_u_rthz": n}),
            mounting_dcms("single", 1),
            r,
            3,
            np.arange(200),
        )
        .sample(*static_truth(round(r), 1 / r))
        .dtheta_s_rad[:, 0]
        for r in (100.0, 400.0)
    ]
    per_10ms = [w[0], w[1].reshape(200, 100, 4, 3).sum(axis=2)]  # Δθ over 10 ms: var N² · 0.01 s
    for x in per_10ms:  # 60,000 samples: rel. std of the variance 0.6 %; 3 % is 5 σ
        assert np.var(x) / (n**2 * 0.01) == pytest.approx(1.0, abs=0.03)


def analytic_adev(taus: np.ndarray, n: float, sigma: float, tc: float) -> np.ndarray:
    """Allan deviation of white rate noise (density n) + first-order GM (stationary σ, τc).

    White: N²/T. GM: (2σ²τc/T)[1 - τc/(2T)(3 - 4e^(-T/τc) + e^(-2T/τc))] (IEEE Std 952 App. C,
    with q = 2σ²/τc).
    """
    x = taus / tc
    gm = 2 * sigma**2 * tc / taus * (1 - (3 - 4 * np.exp(-x) + np.exp(-2 * x)) / (2 * x))
    return np.sqrt(n**2 / taus + gm)


@pytest.mark.slow
def test_allan_deviation_one_hour_static_matches_analytic() -> None:
    # 1 h static at 100 Hz with the paper's parameters; the overlapping ADEV by allantools (an
    # independent implementation). The Allan variances of the 3 axes × 3 IMUs × 4 runs (36
    # independent 1 h series per sensor) are averaged so that at T = 300 s (only 12 clusters in
    # 1 h, ~45 % scatter of one series' AVAR) the mean's scatter is ~4 % in ADEV: 10 % ≈ 2.5 σ.
    rate, R = 100.0, 4
    arr = ImuArray(MODEL, mounting_dcms("orthogonal-3", 3), rate, 2010, np.arange(R))
    dth, dv = [], []
    for b in range(12):  # 1 h in 5-minute blocks
        s = arr.sample(*static_truth(30000, 1 / rate, b * 30000))
        dth.append(s.w_s_radps)
        dv.append(s.f_s_mps2 - np.array([0, 0, -G]))
    taus = np.array([0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 300])
    for series, sm in (
        (np.concatenate(dth, axis=2), MODEL.gyro),
        (np.concatenate(dv, axis=2), MODEL.accel),
    ):
        avar = []
        for x in series.transpose(0, 1, 3, 2).reshape(-1, series.shape[2]):
            tau_out, adev, _, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=taus)
            avar.append(adev**2)
        np.testing.assert_allclose(tau_out, taus)
        measured = np.sqrt(np.mean(avar, axis=0))
        expected = analytic_adev(taus, sm.white_density_u_rthz, sm.gm_sigma_u, sm.gm_tau_s)
        np.testing.assert_allclose(measured / expected, 1.0, atol=0.10)


@pytest.mark.parametrize(("n_runs", "run"), [(50, 37), (50, 49), (53, 50)])
def test_batch_invariance_and_block_split(n_runs: int, run: int) -> None:
    # eight runs' streams draw in vector lanes: run 37 in a block of 8, 50 in a block of 5 (its
    # lanes past the last run repeat it), 49 one of 2 (one run at a time); alone, in three parts
    sc = default_scenario()
    faulty = sc.with_updates(
        {
            "imu": {
                "faults": [
                    {
                        "imu": 1,
                        "sensor": "gyro",
                        "axis": "y",
                        "kind": "noise",
                        "start_s": 0.2,
                        "magnitude_dph": 500.0,
                    },
                    {
                        "imu": 2,
                        "sensor": "accel",
                        "axis": "x",
                        "kind": "ramp",
                        "start_s": 0.1,
                        "duration_s": 0.5,
                        "magnitude_mg": 30.0,
                    },
                ]
            }
        }
    )
    dt = 0.01
    big = ImuArray.from_scenario(faulty, np.arange(n_runs)).sample(*static_truth(100, dt))
    one = ImuArray.from_scenario(faulty, np.array([run]))
    parts = [one.sample(*static_truth(n, dt, t0)) for n, t0 in ((13, 0), (1, 13), (86, 14))]
    for name in ("dtheta_s_rad", "dv_s_mps"):
        joined = np.concatenate([getattr(p, name) for p in parts], axis=2)
        assert np.array_equal(joined[0], getattr(big, name)[run])  # bit-identical


def test_scale_factor_misalignment_bias_and_lever_arm() -> None:
    # deterministic parts of eq. (1): turn-on values are fixed per run; the output is their
    # affine map of the truth
    m = only(
        {"bias_sigma_u": 1e-3, "scale_factor_sigma": 1e-3, "misalignment_sigma_rad": 2e-3},
        {"bias_sigma_u": 1e-2, "scale_factor_sigma": 1e-3, "misalignment_sigma_rad": 2e-3},
    )
    dt = 0.01
    arr = ImuArray(m, mounting_dcms("aligned", 1), 1 / dt, 5, [0])
    rng = np.random.default_rng(0)
    dth, dv = rng.normal(0, 0.01, (40, 3)), rng.normal(0, 0.1, (40, 3))
    s = arr.sample(dth, dv, dt * np.arange(1, 41))
    g = generator(5, 0, Source.IMU, 0)
    z = g.standard_normal(TURN_ON_NORMALS)
    for sens, true, out, sm in ((0, dth, s.dtheta_s_rad, m.gyro), (1, dv, s.dv_s_mps, m.accel)):
        b0 = sm.bias_sigma_u * z[6 + 3 * sens : 9 + 3 * sens]
        sf = sm.scale_factor_sigma * z[12 + 3 * sens : 15 + 3 * sens]
        M = np.zeros((3, 3))
        M[[0, 0, 1, 1, 2, 2], [1, 2, 0, 2, 0, 1]] = (
            sm.misalignment_sigma_rad * z[18 + 6 * sens : 24 + 6 * sens]
        )
        want = true @ ((np.eye(3) + M) * (1 + sf)).T + b0 * dt
        np.testing.assert_allclose(out[0, 0], want, rtol=1e-12, atol=1e-17)
    # each IMU's own truth: (K, T, 3) velocity increments go to IMU k, rotated into its frame
    C = mounting_dcms("custom", 2, [(0.0, 0.0, 90.0), (0.0, 0.0, 0.0)])
    arr = ImuArray(only(), C, 1 / dt, 0, [0])
    dv_k = np.stack([np.tile([1.0, 0.0, 0.0], (10, 1)), np.tile([0.0, 2.0, 0.0], (10, 1))]) * dt
    s = arr.sample(np.zeros((10, 3)), dv_k, dt * np.arange(1, 11))
    np.testing.assert_allclose(s.f_s_mps2[0, 0], np.tile([0.0, -1.0, 0.0], (10, 1)), atol=1e-12)
    np.testing.assert_allclose(s.f_s_mps2[0, 1], np.tile([0.0, 2.0, 0.0], (10, 1)), atol=1e-12)


def test_faults_step_ramp_stuck_noise() -> None:
    dt, mag = 0.01, 0.05
    faults = [
        ImuFault(0, Sensor.GYRO, 1, FaultKind.STEP, 0.3, 0.6, mag),
        ImuFault(1, Sensor.ACCEL, 2, FaultKind.RAMP, 0.2, math.inf, mag),
        ImuFault(1, Sensor.GYRO, 0, FaultKind.STUCK, 0.5),
        ImuFault(0, Sensor.ACCEL, 0, FaultKind.NOISE, 0.4, 0.9, mag),
    ]
    clean = ImuArray(MODEL, mounting_dcms("aligned", 2), 1 / dt, 9, [4])
    dirty = ImuArray(MODEL, mounting_dcms("aligned", 2), 1 / dt, 9, [4], faults)
    truth = static_truth(100, dt)
    a, b = clean.sample(*truth), dirty.sample(*truth)
    t = truth[2]
    d_g, d_a = (b.dtheta_s_rad - a.dtheta_s_rad)[0], (b.dv_s_mps - a.dv_s_mps)[0]
    step = (t >= 0.3) & (t < 0.6)
    np.testing.assert_allclose(d_g[0, :, 1], np.where(step, mag * dt, 0.0), atol=1e-15)
    np.testing.assert_allclose(
        d_a[1, :, 2], np.where(t >= 0.2, mag * (t - 0.2) * dt, 0), atol=1e-15
    )
    i0 = np.flatnonzero(t >= 0.5)[0]
    assert np.all(b.dtheta_s_rad[0, 1, i0:, 0] == a.dtheta_s_rad[0, 1, i0 - 1, 0])  # frozen
    burst = (t >= 0.4) & (t < 0.9)
    assert np.all(d_a[0, ~burst, 0] == 0.0) and np.all(d_a[0, burst, 0] != 0.0)
    g = generator(9, 4, Source.IMU, 1000 + 3)
    np.testing.assert_allclose(
        d_a[0, burst, 0], mag * dt * g.standard_normal(burst.sum()), rtol=1e-9
    )
    untouched = np.ones((2, 100, 3), bool)
    untouched[0, :, 1] = untouched[1, :, 0] = False
    assert np.array_equal(d_g[untouched], np.zeros(untouched.sum()))


def test_saturation_and_quantisation_carry_the_remainder() -> None:
    dt, q = 0.01, 1e-4
    m = only({"quantum_u_s": q, "saturation_u": 1.0})
    arr = ImuArray(m, mounting_dcms("single", 1), 1 / dt, 0, [0])
    dth = np.tile([0.3333e-4, 0.02, -0.05], (1000, 1))  # 3.3 mrad/s, 2 rad/s, -5 rad/s
    s = arr.sample(dth, np.zeros((1000, 3)), dt * np.arange(1, 1001))
    out = s.dtheta_s_rad[0, 0]
    np.testing.assert_allclose(out / q, np.round(out / q), atol=1e-9)  # whole quanta
    assert abs(out[:, 0].sum() - dth[:, 0].sum()) <= q  # the remainder is carried
    np.testing.assert_allclose(out[:, 1:], np.tile([0.01, -0.01], (1000, 1)), atol=q)  # ±1 rad/s


@pytest.mark.parametrize(
    "bad",
    [
        lambda: ImuArray(
            MODEL,
            mounting_dcms("aligned", 3),
            100.0,
            0,
            [0],
            [ImuFault(3, Sensor.GYRO, 0, FaultKind.STEP, 1.0)],
        ),
        lambda: ImuArray(MODEL, np.diag([1.0, 2.0, 1.0])[None], 100.0, 0, [0]),
        lambda: ImuArray(MODEL, mounting_dcms("aligned", 2), 0.0, 0, [0]),
        lambda: ImuArray(MODEL, mounting_dcms("aligned", 2), 100.0, 0, []),
    ],
)
def test_bad_array_input_raises_value_error(bad) -> None:  # noqa: ANN001
    with pytest.raises(ValueError):
        bad()


@pytest.mark.parametrize(
    "imu",
    [
        {"count": 0},
        {"gyro": {"gm_sigma_dph": -1.0}},
        {"accel": {"gm_tau_s": -3.0}},
        {"mounting": "skewed-7"},
        {"mounting": "orthogonal-3", "count": 2},
        {
            "faults": [
                {
                    "imu": 3,
                    "sensor": "gyro",
                    "axis": "x",
                    "kind": "step",
                    "start_s": 1.0,
                    "magnitude_dph": 10.0,
                }
            ]
        },
    ],
)
def test_bad_scenario_imu_section_is_an_input_error(imu: dict) -> None:
    with pytest.raises(InputError, match="imu"):
        validate_scenario({"imu": imu}, "bad.toml")


def test_from_scenario_converts_units() -> None:
    sc = default_scenario()
    m = ImuArray.from_scenario(sc, [0]).model
    assert m.gyro.white_density_u_rthz == pytest.approx(0.05 * math.pi / 180)  # 8.73e-4 rad/s/√Hz
    assert m.gyro.gm_sigma_u == pytest.approx(360 / 3600 * math.pi / 180)  # 0.1 deg/s
    assert m.accel.white_density_u_rthz == pytest.approx(1e-3 * G)
    assert m.accel.gm_sigma_u == pytest.approx(1.2e-3 * G)
    assert (m.gyro.gm_tau_s, m.accel.gm_tau_s) == (300.0, 100.0)


def test_smoke_every_shipped_imu_section() -> None:
    from cosim.scenario import load_scenario, shipped_scenarios

    with np.errstate(all="raise"):
        for path in shipped_scenarios():
            sc = load_scenario(path)
            arr = ImuArray.from_scenario(sc, [0, 1])
            dt = 1 / sc.imu.rate_hz
            s = arr.sample(*static_truth(round(2 / dt), dt))
            assert s.dtheta_s_rad.shape == (2, sc.imu.count, round(2 / dt), 3)
            assert np.isfinite(s.dv_s_mps).all()


@pytest.mark.slow
@pytest.mark.parametrize(
    "section",
    [
        "[imu]\ncount = 0\n",
        "[imu.accel]\ngm_tau_s = -100.0\n",
        '[[imu.faults]]\nimu = 5\nsensor = "gyro"\naxis = "x"\nkind = "step"\nstart_s = 1.0\n'
        "magnitude_dph = 100.0\n",
    ],
)
def test_bad_imu_scenario_exits_2_through_the_cli(tmp_path, section: str) -> None:  # noqa: ANN001
    import subprocess
    import sys

    path = tmp_path / "bad.toml"
    path.write_text(section)
    proc = subprocess.run(
        [sys.executable, "-m", "cosim", "run", str(path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "imu" in proc.stderr and "Traceback" not in proc.stderr
