"""Parity-space fault detection, isolation and exclusion over K IMUs (Daly, Gai & Harrison 1979).

Measurement model of one sensor type (gyro or accel), stacking the K triads: ``m = H x + ε``,
``H = [C_s1b; …; C_sKb]`` (3K × 3), as in ``cosim.nav.fusion``.

FDI (Daly, Gai & Harrison 1979, GLT): the parity matrix V ((3K-3) × 3K, V H = 0, V Vᵀ = I)
removes x; ``D = pᵀ (V Σ Vᵀ)⁻¹ p ~ χ²(3K - 3)`` with p = V m under no fault, and
``j* = argmax_j (v_jᵀ S⁻¹ p)² / (v_jᵀ S⁻¹ v_j)`` isolates the faulty measurement. The code uses
the equivalent projector form ``Vᵀ (V Σ Vᵀ)⁻¹ V = Q = W - W H (Hᵀ W H)⁻¹ Hᵀ W`` with W = Σ⁻¹ (zero
for excluded IMUs), which handles any exclusion pattern per run without a new V.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.special import chdtri

from cosim.nav._kernels import fdi as fdi_kernels
from cosim.nav.fusion import fusion_gains

if TYPE_CHECKING:
    from cosim.scenario import Scenario
    from cosim.sensors.imu import ImuArray, ImuSamples
    from cosim.sensors.imu_model import ImuErrorModel

Array = NDArray[np.float64]
ISOLATION_MARGIN = 1.5  # GLT: best statistic / best of any other IMU before excluding (aligned: 4)


# --- parity space ----------------------------------------------------------------------------------


def parity_matrix(H: Array) -> Array:
    """Parity matrix ``V ((n-3) × n)`` of a measurement matrix ``H (n × 3)``: V H = 0, V Vᵀ = I.

    Its rows are the left singular vectors of H beyond its rank.
    """
    U, s, _ = np.linalg.svd(np.asarray(H, dtype=float), full_matrices=True)
    if s.size < 3 or s[-1] < 1e-9 * s[0]:
        raise ValueError("parity: H must have rank 3 (the sensor axes must span 3-D)")
    return U[:, 3:].T


def parity_projector(H: Array, W: Array) -> Array:
    """``Q = W - W H (HᵀWH)⁻¹ HᵀW = Vᵀ(VΣVᵀ)⁻¹V`` for ``W = diag(w) (..., n)`` (0 = excluded).

    Each ``(n, n)`` projector is formed on its own (a numba loop), so it does not depend on the
    other leading entries (run i is bit-identical whatever the batch).
    """
    Hc = np.ascontiguousarray(H, dtype=np.float64)
    Wc = np.ascontiguousarray(W, dtype=np.float64)
    n = Hc.shape[0]
    return fdi_kernels.projectors(Hc, Wc.reshape(-1, n)).reshape(Wc.shape + (n,))


def parity_projector_full(H: Array, Sigma: Array, include: NDArray[np.bool_]) -> Array:
    """``Q = Vᵀ(VΣVᵀ)⁻¹V = Σ⁻¹ − Σ⁻¹H(HᵀΣ⁻¹H)⁻¹HᵀΣ⁻¹`` over the included measurements, for a full
    covariance ``Sigma (..., n, n)`` and ``include (..., n)``; excluded rows and columns are 0.
    Each ``(n, n)`` is formed on its own (stacked LAPACK calls), whatever the leading entries."""
    inc = np.asarray(include, dtype=bool)
    both = inc[..., :, None] & inc[..., None, :]
    S = np.where(both, Sigma, 0.0) + np.eye(H.shape[0]) * ~inc[..., None, :]
    W = np.where(both, np.linalg.inv(S), 0.0)
    WH = W @ H
    Q: Array = W - WH @ np.linalg.solve(H.T @ WH, np.swapaxes(WH, -1, -2))
    return Q


@functools.lru_cache(maxsize=4096)
def gm_window_variance(phi: float, n_short: int, n_base: int) -> float:
    """Var(mean of the next ``n_short`` samples - mean of the ``n_base`` before) / σ² for an
    AR(1) of coefficient φ and unit stationary variance (exact, discrete). Kept per argument
    set for the process: the growing baseline asks for each of its lengths in every run."""

    def v(n: int) -> float:  # Σ_ij φ^|i-j| / n²
        m = np.arange(1, n)
        return float(n + 2.0 * np.sum((n - m) * phi**m)) / n**2

    s_short = float(np.sum(phi ** np.arange(n_short)))  # Σ_{i=0}^{n_s-1} φ^i
    s_base = float(np.sum(phi ** np.arange(1, n_base + 1)))  # Σ_{j=1}^{n_b} φ^j
    return v(n_short) + v(n_base) - 2.0 * s_short * s_base / (n_short * n_base)


def fdi_thresholds(p_false_alarm: float, K: int) -> Array:
    """χ² thresholds ``T[n]`` for n included IMUs (dof 3n - 3) of each of the two tests (gyro,
    accel), each at ``1 - sqrt(1 - P_FA)`` so that either alarming has probability P_FA."""
    p_each = -math.expm1(0.5 * math.log1p(-p_false_alarm))
    T = np.full(K + 1, np.inf)
    for n in range(2, K + 1):
        T[n] = chdtri(3 * n - 3, p_each)  # χ² inverse survival function
    return T


# --- fault detection and isolation ---------------------------------------------------------------


@dataclass(frozen=True)
class FdiState:
    """FDI result after one block.

    Attributes
    ----------
    alarm : (R,) a test of this block exceeded its threshold.
    isolated_imu : (R,) the last IMU isolated and excluded (-1: none).
    include : (R, K) IMUs still trusted (use for :func:`fuse`).
    statistic : (R,) the largest test ratio D / T_D of this block (> 1 alarms; NaN: no test).
    detect_time_s : (R,) time of the first alarm [s] (NaN: none yet).
    """

    alarm: NDArray[np.bool_]
    isolated_imu: NDArray[np.int64]
    include: NDArray[np.bool_]
    statistic: Array
    detect_time_s: Array


class ParityFdi:
    """Parity-space fault detection, isolation and exclusion over K IMUs, batched over R runs.

    Every ``test_interval_s`` it tests ``d = mean(m over the last window_s) - mean(m over the
    baseline_s before it)`` per sensor type. The difference removes the turn-on biases and most
    of the slowly varying GM bias differences that the parity vector would otherwise carry; its
    exact covariance (white noise, discrete GM, quantisation, scale factor and misalignment on
    the signal change) is Σ, so ``D = dᵀ Q d ~ χ²(3n - 3)`` fault-free with n trusted IMUs.
    Tests start once the baseline is as long as the window (2 s with the defaults). A fault is
    isolated by GLT and the IMU excluded when its parity column is distinguishable from every
    other IMU's (|correlation| < 1; for aligned IMUs n >= 3) and its statistic exceeds every
    other IMU's by ``ISOLATION_MARGIN`` (else the alarm stands and isolation waits for the next
    alarming test). With two aligned IMUs left a second fault is detected, not isolated.

    Parameters
    ----------
    model : error model of each IMU.
    C_sb : (K, 3, 3) mounting DCMs.
    runs : R.
    rate_hz : IMU rate [Hz].
    p_false_alarm : probability that a fault-free test alarms (gyro or accel).
    window_s, test_interval_s, baseline_s : test window, test period, baseline length [s]
        (whole multiples of the test interval and of the IMU interval).
    lever_arm_b_m : (K, 3) the IMUs' places from the reference point [m, body] (None: there).
        The samples tested are referred to it (``fusion.LeverArmReferral``); the gyro noise the
        referral's ω̇ × r term carries enters the accelerometer test's covariance.
    tangential : the referral includes the ω̇ × r term (False: the centripetal term only).
    exclude : isolate and exclude (True) or only detect (False).
    """

    def __init__(
        self,
        model: ImuErrorModel,
        C_sb: Array,
        runs: int,
        rate_hz: float,
        p_false_alarm: float = 1e-6,
        window_s: float = 1.0,
        test_interval_s: float = 0.1,
        baseline_s: float = 10.0,
        lever_arm_b_m: Array | None = None,
        exclude: bool = True,
        tangential: bool = True,
    ) -> None:
        self.H = np.asarray(C_sb, dtype=float).reshape(-1, 3)  # (3K, 3) stacked sensor axes
        self.C_sb, self.K, self.n_runs = np.asarray(C_sb, float), C_sb.shape[0], int(runs)
        if not 0.0 < p_false_alarm < 0.5:
            raise ValueError(f"fusion.fdi_p_false_alarm = {p_false_alarm!r}: must be in (0, 0.5)")
        self.dt_s = 1.0 / rate_hz
        self.n_c = self._whole(test_interval_s, self.dt_s, "fdi_test_interval_s")
        self.n_short = self._whole(window_s, test_interval_s, "fdi_window_s")
        self.n_base = self._whole(baseline_s, test_interval_s, "fdi_baseline_s")
        self.thresholds = fdi_thresholds(p_false_alarm, self.K)
        self.model, self.exclude = model, exclude
        n_runs, n = self.n_runs, 3 * self.K
        self._part, self._n_part = np.zeros((n_runs, 2, n)), 0
        self._ring = np.zeros((self.n_short + self.n_base, n_runs, 2, n))
        self._short, self._base = np.zeros((n_runs, 2, n)), np.zeros((n_runs, 2, n))
        self._hit = (np.empty((n_runs, 2, n)), np.empty((n_runs, 2)))  # an alarming y, ratio
        self._chunks, self._nb = 0, 0
        self._var_cache: dict[int, Array] = {}
        self._q_cache: dict[tuple[int, int], Array] = {}
        self._lever_arm = (
            np.zeros((self.K, 3))
            if lever_arm_b_m is None
            else np.asarray(lever_arm_b_m, dtype=float)
        )
        self._referral_noise = tangential and bool(np.any(self._lever_arm))
        self._referral_cache: dict[tuple[int, int], Array] = {}
        self._signal_terms = any(
            sm.scale_factor_sigma > 0.0 or sm.misalignment_sigma_rad > 0.0
            for sm in (model.gyro, model.accel)
        )
        self.include = np.ones((n_runs, self.K), dtype=bool)
        self.isolated_imu = np.full(n_runs, -1, dtype=np.int64)
        self.detect_time_s = np.full(n_runs, np.nan)
        self._sf2 = np.array([model.gyro.scale_factor_sigma**2, model.accel.scale_factor_sigma**2])
        self._mis2 = np.array(
            [model.gyro.misalignment_sigma_rad**2, model.accel.misalignment_sigma_rad**2]
        )
        self._patterns: tuple[NDArray[np.int64], NDArray[np.intp]] | None = None
        self._q_now: tuple[int, Array] | None = None  # (baseline chunks, Q of the patterns)
        self._include_changed()

    @staticmethod
    def _whole(a: float, b: float, name: str) -> int:
        n = a / b
        if round(n) < 1 or abs(n - round(n)) > 1e-6:
            raise ValueError(f"fusion.{name} = {a!r}: must be a whole multiple of {b!r} s")
        return int(round(n))

    @classmethod
    def from_scenario(
        cls,
        scenario: Scenario,
        imu: ImuArray,
        runs: int,
        exclude: bool = True,
        lever_arm_b_m: Array | None = None,
    ) -> ParityFdi:
        """The FDI of ``scenario.fusion`` over the IMU array ``imu`` and R runs; the IMUs sit at
        ``lever_arm_b_m (K, 3)`` from the CG [m, body axes] (None: at the CG)."""
        fu = scenario.fusion
        return cls(
            imu.model,
            imu.C_sb,
            runs,
            1.0 / imu.dt_s,
            fu.fdi_p_false_alarm,
            fu.fdi_window_s,
            fu.fdi_test_interval_s,
            fu.fdi_baseline_s,
            lever_arm_b_m,
            exclude,
            fu.lever_arm == "full",
        )

    def _variance(self, n_base_chunks: int) -> Array:
        """(2, 3K) fault-free variance of d per sensor type and measurement, signal terms aside."""
        if n_base_chunks not in self._var_cache:
            dt, ns, nb = self.dt_s, self.n_short * self.n_c, n_base_chunks * self.n_c
            var = []
            for sm in (self.model.gyro, self.model.accel):
                white = sm.white_density_u_rthz**2 / dt * (1.0 / ns + 1.0 / nb)
                gm = sm.gm_sigma_u**2 * gm_window_variance(math.exp(-dt / sm.gm_tau_s), ns, nb)
                q = sm.quantum_u_s**2 / 12.0 / dt**2  # carried remainders at the window edges
                quant = q * (1.0 / ns**2 + (1.0 / ns + 1.0 / nb) ** 2 + 1.0 / nb**2)
                var.append(white + gm + quant)
            self._var_cache[n_base_chunks] = np.repeat(np.array(var)[:, None], 3 * self.K, axis=1)
        return self._var_cache[n_base_chunks]

    def _referral_covariance(self, code: int) -> Array:
        """(3K, 3K) covariance of the accelerometers' d from the gyro noise the referral's ω̇ × r_k
        term carries, for the include pattern ``code`` (bit k: IMU k fused). The term's sums
        telescope: d carries ``[(ω̂_e − ω̂_s)/T_s − (ω̂_s − ω̂_b)/T_b] × r_k`` with ω̂ the fused
        rate at the window's end, its start and the baseline's start — samples a window or more
        apart, so independent, each with the fused per-sample rate noise (white, and the carried
        quantisation remainders: q²/6 per Δt²)."""
        key = (self._nb, code)
        if key not in self._referral_cache:
            inc = ((code >> np.arange(self.K)) & 1).astype(bool)
            G = fusion_gains(self.C_sb, inc)  # (K, 3, 3), ω̂ = Σ_k G_k ω_k
            gy, dt = self.model.gyro, self.dt_s
            var_s = gy.white_density_u_rthz**2 / dt + gy.quantum_u_s**2 / (6.0 * dt**2)
            P_w = sum(G[k] @ np.diag(np.broadcast_to(var_s, (3,))) @ G[k].T for k in range(self.K))
            T_s, T_b = self.n_short * self.n_c * dt, self._nb * self.n_c * dt
            coef = 1.0 / T_s**2 + (1.0 / T_s + 1.0 / T_b) ** 2 + 1.0 / T_b**2
            r = self._lever_arm
            skew = np.zeros((self.K, 3, 3))  # [r_k ×]: δω × r_k = −[r_k ×] δω
            skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
            skew -= np.swapaxes(skew, 1, 2)
            B = (self.C_sb @ skew).reshape(-1, 3)  # (3K, 3)
            self._referral_cache[key] = coef * B @ P_w @ B.T
        return self._referral_cache[key]

    def _pushed(self) -> None:
        """The completed chunk sum joined the short window / baseline running sums (kernel
        ``accumulate_push``): count it, and the baseline's chunks."""
        j = self._chunks
        self._nb += int(j >= self.n_short) - int(j >= self._ring.shape[0])
        self._chunks += 1

    def _projectors(self, d: Array) -> tuple[Array, NDArray[np.intp]]:
        """Q per distinct (Σ, include) pattern ``(P, 2, 3K, 3K)`` and each run's pattern (R,)."""
        var = self._variance(self._nb)
        if self._signal_terms:  # Σ differs per run: one pattern per run
            inc3 = np.repeat(self.include, 3, axis=1)[:, None, :]  # (R, 1, 3K)
            sig = fdi_kernels.signal_variance(self.include, self.C_sb, d, self._sf2, self._mis2)
            W = inc3 / (var + sig)  # Σ⁻¹, 0 for excluded IMUs
            q_runs = parity_projector(self.H, W)
            if self._referral_noise:
                codes = self.include @ (1 << np.arange(self.K))
                q_runs[:, 1] = self._accel_projector((var + sig)[:, 1], codes, inc3[:, 0] > 0)
            return q_runs, np.arange(self.n_runs)
        if self._patterns is None:  # recomputed after an exclusion only
            codes = self.include @ (1 << np.arange(self.K))  # include pattern as an integer
            if (codes == codes[0]).all():
                self._patterns = (codes[:1], np.zeros(self.n_runs, dtype=np.intp))
            else:
                codes_u, which = np.unique(codes, return_inverse=True)
                self._patterns = (codes_u, which.ravel())
        patterns, which = self._patterns
        if self._q_now is None or self._q_now[0] != self._nb:  # the baseline grew, or exclusion
            Q = []
            for code in patterns:
                key = (self._nb, int(code))
                if key not in self._q_cache:
                    row = np.repeat((int(code) >> np.arange(self.K)) & 1, 3).astype(float)
                    q = parity_projector(self.H, row[None] / var)
                    if self._referral_noise:
                        q[1] = self._accel_projector(var[1], np.array(code), row > 0)
                    self._q_cache[key] = q
                Q.append(self._q_cache[key])
            self._q_now = (self._nb, np.stack(Q))
        return self._q_now[1], which

    def _accel_projector(
        self, var: Array, codes: NDArray[np.int64], include3: NDArray[np.bool_]
    ) -> Array:
        """The accelerometer test's Q for the diagonal variance ``var (..., 3K)`` plus the
        referral's covariance of each include pattern ``codes (...)``: ``(..., 3K, 3K)``."""
        ref = np.stack([self._referral_covariance(int(c)) for c in np.ravel(codes)])
        Sigma = ref.reshape(np.shape(codes) + ref.shape[1:]) + var[..., None] * np.eye(
            var.shape[-1]
        )
        return parity_projector_full(self.H, Sigma, include3)

    def _test(self, t_s: float) -> Array:
        """Test the current window; isolate and exclude. Returns the test ratio (R,)."""
        dur = self.n_c * self.dt_s
        d = self._short / (self.n_short * dur) - self._base / (self._nb * dur)  # mean rates
        Q, which = self._projectors(d)
        y, ratio, top, alarm = fdi_kernels.parity_test(
            Q, which, d, self._thresholds_r, t_s, self.detect_time_s
        )
        self._exclude(Q, which, y, ratio, alarm)
        return top

    def _exclude(
        self, Q: Array, which: NDArray[np.intp], y: Array, ratio: Array, alarm: NDArray[np.bool_]
    ) -> None:
        """Isolate and exclude in the runs where a test alarmed (if ``exclude``)."""
        if self.exclude and alarm.any():
            for r in np.flatnonzero(alarm & (self._n_inc >= 2)):
                self._isolate(int(r), Q[which[r]], y[r], ratio[r])
            self._include_changed()

    def _steady(self) -> bool:
        """The baseline is full and Σ is the same for every test: ``Q`` changes only with an
        exclusion, so the chunks and their tests can run in one kernel call."""
        full = self._chunks >= self._ring.shape[0] and self._nb >= self.n_short
        return full and not self._signal_terms

    def _include_changed(self) -> None:
        """Refresh what depends on the include mask (patterns, dof, thresholds)."""
        self._patterns, self._q_now = None, None
        self._n_inc = self.include.sum(axis=1)
        self._thresholds_r = self.thresholds[self._n_inc][:, None]

    def _isolate(self, r: int, Q: Array, y: Array, ratio: Array) -> None:
        """GLT isolation in run r: exclude the IMU of the most likely faulty axis once its
        statistic stands out from every other IMU's by ``ISOLATION_MARGIN`` (else wait)."""
        c = int(np.argmax(ratio))
        q = np.diag(Q[c]).copy()
        ok = q > 0.0
        stat = np.where(ok, y[c] ** 2 / np.where(ok, q, 1.0), -np.inf)  # (v_jᵀS⁻¹p)²/(v_jᵀS⁻¹v_j)
        j = int(np.argmax(stat))
        k = j // 3
        others = ok & (np.arange(q.size) // 3 != k)
        if not others.any():
            return
        corr = float(np.max(np.abs(Q[c, j, others]) / np.sqrt(q[j] * q[others])))
        if corr > 1.0 - 1e-6:
            return  # indistinguishable from another IMU's axis (e.g. two aligned IMUs)
        # a fault on j alone gives the others at most corr² of its statistic
        margin = min(ISOLATION_MARGIN, 0.5 * (1.0 + 1.0 / corr**2))
        if stat[j] >= margin * np.max(stat[others]):
            self.include[r, k] = False
            self.isolated_imu[r] = k

    def step(self, samples: ImuSamples, t_s: Array | None = None) -> FdiState:
        """Run the tests that complete within this block of samples.

        Parameters
        ----------
        samples : the block's IMU output, ``(R, K, T, 3)`` increments.
        t_s : (T,) sample times [s] (default ``samples.t_s``).
        """
        t = samples.t_s if t_s is None else np.asarray(t_s, float)
        dth, dv = samples.dtheta_s_rad, samples.dv_s_mps
        if dth.shape[:2] != (self.n_runs, self.K) or abs(samples.dt_s - self.dt_s) > 1e-12:
            raise ValueError(
                f"FDI: samples {dth.shape} at dt {samples.dt_s} s; built for R = "
                f"{self.n_runs}, K = {self.K}, dt = {self.dt_s} s"
            )
        alarm = np.zeros(self.n_runs, dtype=bool)
        stat = np.full(self.n_runs, np.nan)
        i, T = 0, dth.shape[2]
        while i < T:  # complete the chunks, each sum sample by sample (any block split agrees)
            if self._steady():  # the same chunks and tests in one call, up to an alarm
                Q, which = self._projectors(self._short)
                i, self._n_part, n, hit = fdi_kernels.steady_tests(
                    dth, dv, self._part, i, self._n_part, self.n_c, self._ring, self._short,
                    self._base, self._chunks, self.n_short, self._nb, self.n_c * self.dt_s, Q,
                    which, self._thresholds_r, t, self.detect_time_s, alarm, stat, *self._hit,
                )  # fmt: skip
                self._chunks += n
                if hit:
                    y, ratio = self._hit
                    self._exclude(Q, which, y, ratio, np.any(ratio > 1.0, axis=1))
                continue
            sums = (self._ring, self._short, self._base, self._chunks, self.n_short)
            i, self._n_part, pushed = fdi_kernels.accumulate_push(
                dth, dv, self._part, i, self._n_part, self.n_c, *sums
            )
            if not pushed:
                break
            self._pushed()
            if self._chunks >= self.n_short and self._nb >= self.n_short:
                ratio = self._test(float(t[i - 1]))
                alarm |= ratio > 1.0
                stat = np.fmax(stat, ratio)
        return FdiState(
            alarm, self.isolated_imu.copy(), self.include.copy(), stat, self.detect_time_s.copy()
        )
