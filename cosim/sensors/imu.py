"""The MEMS IMU error model and the redundant IMU array (paper eq. (1)–(2)).

Each sensor axis outputs, as a rate (the paper, eq. (1)–(2); Groves 2nd ed. ch. 4.4)::

    ŝ = (I + M) (1 + s_f) s + b0 + b1(t) + w                                  # eq. (1)
    db1/dt = -b1/τ + n_b1,   E[b1²] = σ_b1² (stationary),  PSD(n_b1) = 2 σ_b1²/τ   # eq. (2)

with ``s_f`` the scale-factor error, ``M`` the misalignment / non-orthogonality (zero diagonal),
``b0`` the turn-on bias, ``b1`` the first-order Gauss–Markov (GM) bias whose sigma is the
**stationary** standard deviation, and ``w`` white noise of density ``N`` [u/√Hz]. The IMU outputs
increments over each interval ``dt``: ``Δ = (I + M)(1 + s_f) Δ_true + (b0 + b1_k) dt + N √dt ξ``
(``b1_k`` the GM value at the start of the interval), then saturation and quantisation with the
remainder carried, as real IMUs quantise their integrated output.

The GM bias is discretised exactly for any step (Groves 2nd ed. ch. 14.2)::

    b1_{k+1} = φ b1_k + σ_b1 √(1 - φ²) η_k,   φ = exp(-dt/τ)

Random streams (docs/conventions.md, randomness): IMU ``k`` of run ``r`` draws from
``cosim.rng.generator(seed, r, Source.IMU, k)`` — 30 turn-on normals (b1(0), b0, s_f, M), then 12
normals per sample (white gyro xyz, white accel xyz, GM drive gyro xyz, GM drive accel xyz). The
numba kernel reproduces that PCG64 stream and numpy's ziggurat bit for bit (``cosim.sensors.pcg``),
so run ``r`` is identical for any batch size and any block split. Noise-burst faults draw from
the separate stream ``index = FAULT_STREAM_BASE + fault index``.

Units: ``u`` is rad/s for a gyro and m/s² for an accelerometer; increments are rad and m/s.
Reference: Groves, 2nd ed. (2013), ch. 4.4; Grosch, Belabbas & Meurer (2010) eq. (1)–(2).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.geo import euler_to_dcm
from cosim.installation import imu_mounts
from cosim.rng import Source, generator
from cosim.sensors.imu_kernels import error_kernel, output_kernel
from cosim.sensors.imu_model import (
    G0_MPS2,
    FaultKind,
    ImuErrorModel,
    ImuFault,
    Sensor,
    check_mounting,
    mounting_dcms,
)
from cosim.sensors.pcg import pcg64_state

if TYPE_CHECKING:
    from cosim.scenario import Scenario

Array = NDArray[np.float64]

FAULT_STREAM_BASE = 1000  # rng index of noise-burst fault i: FAULT_STREAM_BASE + i
TURN_ON_NORMALS = 30  # b1(0) 6, b0 6, s_f 6, M 12


@dataclass(frozen=True)
class ImuSamples:
    """One block of IMU output.

    Attributes
    ----------
    t_s : (T,) time of each sample, the end of its interval [s].
    dt_s : the IMU interval [s].
    dtheta_s_rad : (R, K, T, 3) angle increments in each sensor frame s_k [rad].
    dv_s_mps : (R, K, T, 3) velocity increments in each sensor frame s_k [m/s].
    """

    t_s: Array
    dt_s: float
    dtheta_s_rad: Array
    dv_s_mps: Array

    @property
    def w_s_radps(self) -> Array:
        """(R, K, T, 3) mean angular rate over each interval [rad/s]."""
        return self.dtheta_s_rad / self.dt_s

    @property
    def f_s_mps2(self) -> Array:
        """(R, K, T, 3) mean specific force over each interval [m/s²]."""
        return self.dv_s_mps / self.dt_s


# --- the array ---------------------------------------------------------------------------------


def _axes3(x: Array) -> Array:
    """A per-axis parameter of one triad as ``(3,)``."""
    return np.broadcast_to(np.asarray(x, dtype=np.float64), (3,)).copy()


def _channels(gyro: Array, accel: Array) -> Array:
    """A parameter of both triads over the 6 channels (gyro xyz, accel xyz), ``(6,)``."""
    return np.concatenate([_axes3(gyro), _axes3(accel)])


def _misalignment(z: Array) -> Array:
    """(…, 3, 3) zero-diagonal matrices from (…, 6) off-diagonal values."""
    m = np.zeros(z.shape[:-1] + (3, 3))
    rows, cols = np.array([0, 0, 1, 1, 2, 2]), np.array([1, 2, 0, 2, 0, 1])
    m[..., rows, cols] = z
    return m


class ImuArray:
    """K IMUs on one airframe, batched over R Monte-Carlo runs; holds each IMU's error state.

    Parameters
    ----------
    model : the error model of every IMU (identical IMUs).
    C_sb : (K, 3, 3) mounting DCMs, body -> sensor frame k.
    rate_hz : IMU sample rate [Hz].
    seed : scenario seed.
    runs : (R,) run indices (each run and IMU its own stream).
    faults : injected faults.
    """

    def __init__(
        self,
        model: ImuErrorModel,
        C_sb: Array,
        rate_hz: float,
        seed: int,
        runs: ArrayLike,
        faults: Sequence[ImuFault] = (),
    ) -> None:
        self.model = model
        self.C_sb = check_mounting(C_sb)
        K = self.C_sb.shape[0]
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"imu.rate_hz = {rate_hz!r}: must be > 0")
        self.runs = np.atleast_1d(np.asarray(runs, dtype=np.int64))
        if self.runs.ndim != 1 or self.runs.size < 1 or (self.runs < 0).any():
            raise ValueError(
                f"IMU runs: need a non-empty 1-D array of run indices >= 0, got {self.runs!r}"
            )
        for i, f in enumerate(faults):
            if not 0 <= f.imu < K:
                raise ValueError(
                    f"imu.faults[{i}].imu = {f.imu} does not exist: IMUs are 0..{K - 1}"
                )
            if f.axis not in (0, 1, 2):
                raise ValueError(f"imu.faults[{i}].axis = {f.axis}: must be 0, 1 or 2 (x, y, z)")
        self.dt_s = 1.0 / rate_hz
        self.seed = int(seed)
        self.faults = tuple(faults)
        self._turn_on()
        self._body_axes = bool(np.array_equal(self.C_sb, np.broadcast_to(np.eye(3), (K, 3, 3))))
        self._C_bs = np.swapaxes(self.C_sb, 1, 2)
        g, a = model.gyro, model.accel
        tau = _channels(g.gm_tau_s, a.gm_tau_s)
        self._phi = np.exp(-self.dt_s / tau)  # eq. (2), exact for any step
        self._gm_drive = _channels(g.gm_sigma_u, a.gm_sigma_u) * np.sqrt(
            -np.expm1(-2.0 * self.dt_s / tau)
        )
        self._white_sd = _channels(g.white_density_u_rthz, a.white_density_u_rthz) * math.sqrt(
            self.dt_s
        )  # N √dt
        n_runs = self.runs.size
        self._rem = np.zeros((2, n_runs, K, 3))
        self._last = np.zeros((2, n_runs, K, 3))  # the last output, for stuck faults
        self._has_stuck = any(f.kind is FaultKind.STUCK for f in self.faults)
        sms = (model.gyro, model.accel)
        self._sat_u_s = [_axes3(sm.saturation_u * self.dt_s) for sm in sms]
        self._quantum = [_axes3(sm.quantum_u_s) for sm in sms]
        self._shaped = [
            bool(np.any(sm.quantum_u_s > 0.0) or np.any(np.isfinite(sm.saturation_u))) for sm in sms
        ]
        self._fault_gens = {
            i: [generator(self.seed, int(r), Source.IMU, FAULT_STREAM_BASE + i) for r in self.runs]
            for i, f in enumerate(self.faults)
            if f.kind is FaultKind.NOISE
        }

    @classmethod
    def from_scenario(cls, scenario: Scenario, runs: ArrayLike) -> ImuArray:
        """The array of ``scenario.imu`` for the given run indices.

        Each IMU's sensor axes are the mounting preset's turned with the IMU as the aircraft's
        installation mounts it (``[aircraft] imu_set``): ``C_sb = C_preset C_case,b``.
        """
        imu = scenario.imu
        C_sb = mounting_dcms(imu.mounting, imu.count, imu.mounting_euler_deg)
        mounts = imu_mounts(scenario.aircraft.resolved, scenario.aircraft.imu_set, imu.count)
        if mounts is not None:
            e = np.radians(np.array([m.orientation_deg for m in mounts], dtype=float))
            C_b_case = euler_to_dcm(e[:, 0], e[:, 1], e[:, 2])
            C_sb = check_mounting(C_sb @ np.swapaxes(C_b_case, 1, 2))
        return cls(
            ImuErrorModel.from_config(imu),
            C_sb,
            imu.rate_hz,
            scenario.scenario.seed,
            runs,
            [ImuFault.from_config(f) for f in imu.faults],
        )

    @property
    def count(self) -> int:
        """K."""
        return int(self.C_sb.shape[0])

    @property
    def bias_s(self) -> Array:
        """(R, K, 6) each IMU's bias now, turn-on + Gauss–Markov (``b0 + b1``), gyro xyz [rad/s]
        then accelerometer xyz [m/s²], sensor axes: the truth of a navigator's bias estimates."""
        out: Array = self._b0 + self._gm
        return out

    def _turn_on(self) -> None:
        """Draw b1(0) (stationary), b0, s_f, M for every run and IMU; keep the streams."""
        n_runs, K, m = self.runs.size, self.count, self.model
        z = np.empty((n_runs, K, TURN_ON_NORMALS))
        self._pcg = np.empty((n_runs, K, 4), dtype=np.uint64)
        for i, r in enumerate(self.runs):
            for k in range(K):
                g = generator(self.seed, int(r), Source.IMU, k)
                z[i, k] = g.standard_normal(TURN_ON_NORMALS)
                self._pcg[i, k] = pcg64_state(g)
        gy, ac = m.gyro, m.accel
        self._gm = _channels(gy.gm_sigma_u, ac.gm_sigma_u) * z[..., 0:6]
        self._b0 = _channels(gy.bias_sigma_u, ac.bias_sigma_u) * z[..., 6:12]
        sf = _channels(gy.scale_factor_sigma, ac.scale_factor_sigma) * z[..., 12:18]
        # the off-diagonals of M row by row (_misalignment), each with the sigma of its row
        mis = np.stack(
            [
                np.repeat(_axes3(gy.misalignment_sigma_rad), 2) * z[..., 18:24],
                np.repeat(_axes3(ac.misalignment_sigma_rad), 2) * z[..., 24:30],
            ],
            axis=2,
        )
        scale = (1.0 + sf).reshape(n_runs, K, 2, 1, 3)  # (1 + s_f) on the columns
        self._A = np.ascontiguousarray((np.eye(3) + _misalignment(mis)) * scale)

    def _true_sensor(self, dtheta_b: Array, dv_b: Array) -> Array:
        """(K, T, 6) true increments at each IMU in its sensor frame; ``dv_b`` (T, 3) shared by
        every IMU, or (K, T, 3) each IMU's own."""
        dv_k = dv_b
        true_s = np.empty((self.count, dtheta_b.shape[0], 6))
        if self._body_axes:  # every sensor frame is the body frame
            true_s[..., :3], true_s[..., 3:] = dtheta_b, dv_k
            return true_s
        true_s[..., :3] = dtheta_b @ self._C_bs  # rows: (C_sb Δθ)ᵀ
        true_s[..., 3:] = dv_k @ self._C_bs
        return true_s

    def _apply_faults(self, out: Array, t_s: Array) -> NDArray[np.bool_]:
        """Add step/ramp/noise faults to ``out (2, R, K, T, 3)`` in place; return the stuck masks
        (2, K, T, 3)."""
        stuck = np.zeros((2, self.count, t_s.size, 3), dtype=np.bool_)
        dt = self.dt_s
        for i, f in enumerate(self.faults):
            idx = np.flatnonzero((t_s >= f.start_s) & (t_s < f.end_s))
            if idx.size == 0:
                continue
            s = 0 if f.sensor is Sensor.GYRO else 1
            target = out[s]
            if f.kind is FaultKind.STEP:
                target[:, f.imu, idx, f.axis] += f.magnitude_u * dt
            elif f.kind is FaultKind.RAMP:
                target[:, f.imu, idx, f.axis] += f.magnitude_u * (t_s[idx] - f.start_s) * dt
            elif f.kind is FaultKind.NOISE:
                for j, g in enumerate(self._fault_gens[i]):
                    target[j, f.imu, idx, f.axis] += (
                        f.magnitude_u * dt * g.standard_normal(idx.size)
                    )
            else:
                stuck[s, f.imu, idx, f.axis] = True
        return stuck

    def sample(self, dtheta_b_rad: ArrayLike, dv_b_mps: ArrayLike, t_s: ArrayLike) -> ImuSamples:
        """The next block of IMU output for T truth increments shared by all runs.

        Parameters
        ----------
        dtheta_b_rad : (T, 3) true angle increments ∫ω_ib dt over each IMU interval, body [rad].
        dv_b_mps : (T, 3) true specific-force increments ∫f dt, body [m/s], the same for every
            IMU (IMUs at the CG), or (K, T, 3) at each IMU's own place
            (``cosim.flight.increments_at``: the lever-arm relation over JSBSim's sub-steps).
        t_s : (T,) time of each sample (end of its interval) [s], for the faults.

        Returns
        -------
        ImuSamples with ``(R, K, T, 3)`` increments in each sensor frame. Consecutive calls
        continue every random and error state, so any block split gives the same series.
        """
        dth, dv = np.asarray(dtheta_b_rad, float), np.asarray(dv_b_mps, float)
        t = np.atleast_1d(np.asarray(t_s, float))
        T = t.size
        if dth.shape != (T, 3) or dv.shape not in ((T, 3), (self.count, T, 3)):
            raise ValueError(
                f"IMU truth: dtheta {dth.shape}, dv {dv.shape} for {T} times; need (T, 3), and "
                f"(T, 3) or (K = {self.count}, T, 3)"
            )
        n_runs, K, dt = self.runs.size, self.count, self.dt_s
        true_s = self._true_sensor(dth, dv)
        out = np.empty((2, n_runs, K, T, 3))  # gyro, accel
        error_kernel(
            self._pcg,
            self._gm,
            self._A,
            self._b0,
            self._phi,
            self._gm_drive,
            self._white_sd,
            true_s,
            dt,
            out,
        )
        stuck = self._apply_faults(out, t) if self.faults else None
        for s in range(2):
            if self._shaped[s] or (stuck is not None and stuck[s].any()):
                if stuck is None:
                    stuck = np.zeros((2, K, T, 3), dtype=np.bool_)
                output_kernel(
                    out[s],
                    self._sat_u_s[s],
                    self._quantum[s],
                    self._rem[s],
                    stuck[s],
                    self._last[s],
                )
            elif self._has_stuck:
                self._last[s] = out[s][:, :, -1]
        return ImuSamples(t, dt, out[0], out[1])


# --- benchmark ---------------------------------------------------------------------------------


def bench_imu(
    runs: int = 1000,
    imu_count: int = 3,
    duration_s: float = 300.0,
    rate_hz: float = 100.0,
    block_s: float = 1.0,
) -> dict[str, float]:
    """IMU generation throughput for R runs of K IMUs (default model, a gently turning truth).

    Returns
    -------
    dict with ``imu_runs, imu_count, imu_steps, imu_wall_s, imu_ns_per_run_step`` (wall time per
    run per IMU sample for all K IMUs) and ``imu_run_sim_s_per_s``.
    """
    from cosim.scenario import ImuConfig

    model = ImuErrorModel.from_config(ImuConfig.model_validate({}))
    array = ImuArray(model, mounting_dcms("aligned", imu_count), rate_hz, 0, np.arange(runs))
    T = max(1, round(block_s * rate_hz))
    dt = 1.0 / rate_hz
    dth = np.tile(np.array([0.01, -0.02, 0.03]) * dt, (T, 1))
    dv = np.tile(np.array([0.5, 0.0, -G0_MPS2]) * dt, (T, 1))
    array.sample(dth, dv, dt * np.arange(1, T + 1))  # compile / warm
    blocks = max(1, round(duration_s * rate_hz / T))
    t0 = time.perf_counter()
    for b in range(blocks):
        array.sample(dth, dv, dt * np.arange(b * T + 1, (b + 1) * T + 1))
    wall = time.perf_counter() - t0
    steps = blocks * T
    return {
        "imu_runs": runs,
        "imu_count": imu_count,
        "imu_steps": steps,
        "imu_wall_s": wall,
        "imu_ns_per_run_step": wall / (runs * steps) * 1e9,
        "imu_run_sim_s_per_s": runs * steps * dt / wall,
    }
