"""Sensor-level fusion of K IMUs and the fused error model (the paper, section II).

Measurement model of one sensor type (gyro or accel) at one instant, stacking the K triads::

    m = H x + ε,   H = [C_s1b; …; C_sKb]  (3K × 3),   x the body-frame rate or specific force

Fusion (the paper's section II, beyond it for skewed sets) is weighted least squares::

    x̂ = (Hᵀ W H)⁻¹ Hᵀ W m                                                  # WLS, W = diag(w)

For triads (every C_skb orthonormal) with equal weights this *is* the average of the rotated
measurements, and for aligned IMUs the paper's plain average; white noise and independent GM
biases then fall by √K (the paper: √3). Fault detection over the same H is ``cosim.nav.fdi``.

Lever arms: an IMU at r_k from the reference point (the CG) senses f_k = f + ω̇ × r_k +
ω × (ω × r_k) (Groves eq. (2.174) differentiated once more). :class:`LeverArmReferral` refers
each IMU's increments to the reference point before the FDI tests and the fusion combines them::

    Δv_ref,k = Δv_k − C_s_kb (Δω̂ × r_k + ω̂ × (ω̂ × r_k) Δt),   ω̂ = Δθ̂ / Δt,   Δω̂ = ω̂_t − ω̂_t−1

with ω̂ the fused gyros' mean rate over each interval; the backward difference Δω̂ is the
angular-acceleration estimate ω̇ Δt. Its gyro noise does not accumulate: over any span the
tangential terms sum to (ω̂_end − ω̂_start) × r_k, so the referral adds one sample's rate noise
times r_k to a velocity, never a random walk (the FDI's covariance carries it, ``cosim.nav.fdi``).
Co-located IMUs (the default, the paper) need no referral.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from cosim.errors import CosimError
from cosim.nav._kernels import fusion as fusion_kernels
from cosim.sensors.imu_model import ImuErrorModel, SensorErrorModel

Array = NDArray[np.float64]
Method = Literal["auto", "average", "least_squares"]


# --- fusion ------------------------------------------------------------------------------------


def _include(include: NDArray[np.bool_] | None, n_runs: int, K: int) -> NDArray[np.bool_]:
    inc = np.ones((n_runs, K), dtype=bool) if include is None else np.asarray(include, dtype=bool)
    if inc.shape != (n_runs, K):
        raise ValueError(f"fusion: include has shape {inc.shape}; need (R, K) = ({n_runs}, {K})")
    return inc


def fusion_gains(C_sb: Array, include: NDArray[np.bool_], weights: Array | None = None) -> Array:
    """WLS gains ``G (..., K, 3, 3)`` with ``x̂_b = Σ_k G_k m_k``.

    Parameters
    ----------
    C_sb : (K, 3, 3) mounting DCMs, body -> sensor k.
    include : (..., K) bool, IMUs used.
    weights : (K, 3) inverse variances of each sensor axis (equal if None).
    """
    K = C_sb.shape[0]
    w = np.ones((K, 3)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (K, 3) or not (w > 0).all():
        raise ValueError(f"fusion: weights need shape ({K}, 3) and be > 0, got {w.shape}")
    W = include[..., None] * w  # (..., K, 3)
    if (include.sum(axis=-1) == 0).any():
        raise CosimError("fusion: a run has every IMU excluded; nothing left to fuse")
    HtW = np.swapaxes(C_sb, -1, -2) * W[..., None, :]  # (..., K, 3, 3): C_kᵀ diag(W_k)
    A = HtW[..., 0, :, :] @ C_sb[0]  # Hᵀ W H = Σ_k C_kᵀ W_k C_k, in IMU order (no einsum,
    for k in range(1, K):  # whose summation order depends on the batch)
        A = A + HtW[..., k, :, :] @ C_sb[k]
    return np.linalg.solve(A[..., None, :, :], HtW)  # (Hᵀ W H)⁻¹ Hᵀ W, per IMU block


def fuse(
    dtheta_s_rad: Array,
    dv_s_mps: Array,
    C_sb: Array,
    include: NDArray[np.bool_] | None = None,
    weights: tuple[Array, Array] | None = None,
    lever_arm_b_m: Array | None = None,
    dt_s: float | None = None,
    method: Method = "auto",
) -> tuple[Array, Array]:
    """Fuse K IMUs into one body-frame measurement per run.

    Parameters
    ----------
    dtheta_s_rad, dv_s_mps : (R, K, T, 3) increments in each sensor frame [rad, m/s].
    C_sb : (K, 3, 3) mounting DCMs, body -> sensor k.
    include : (R, K) bool, IMUs used per run (all if None).
    weights : (gyro (K, 3), accel (K, 3)) inverse variances per sensor axis; None: equal.
    lever_arm_b_m : (K, 3) IMU positions from the reference point, body [m]: the velocity
        increments are referred to it first (the block alone; a flight flown in blocks keeps
        one :class:`LeverArmReferral`, as the loop does). Needs ``dt_s``, the IMU interval [s].
    method : ``average`` (equal weights), ``least_squares`` (WLS with ``weights``) or
        ``auto`` (average unless weights are given). Both agree for equal weights.

    Returns
    -------
    dtheta_b_rad, dv_b_mps : (R, T, 3) fused increments in the body frame.
    """
    w_gyro, w_accel = (None, None) if weights is None else weights
    if lever_arm_b_m is None and _method(method, weights) == "average":  # one kernel call
        inc = _include(include, dtheta_s_rad.shape[0], dtheta_s_rad.shape[1])
        C, shape = np.asarray(C_sb, dtype=float), (dv_s_mps.shape[0], dv_s_mps.shape[2], 3)
        dtheta_b, dv_b = np.empty(shape), np.empty(shape)
        if not fusion_kernels.average_pair(dtheta_s_rad, dv_s_mps, inc, C, dtheta_b, dv_b):
            raise CosimError("fusion: a run has every IMU excluded; nothing left to fuse")
        return dtheta_b, dv_b
    dtheta_b = fuse_sensor(dtheta_s_rad, C_sb, include, w_gyro, method)
    if lever_arm_b_m is not None:
        if dt_s is None:
            raise ValueError("fusion: the lever-arm referral needs dt_s")
        referral = LeverArmReferral(C_sb, dtheta_s_rad.shape[0], dt_s)
        dv_s_mps = referral.refer(dtheta_b, dv_s_mps, lever_arm_b_m)
    return dtheta_b, fuse_sensor(dv_s_mps, C_sb, include, w_accel, method)


def fuse_sensor(
    m_s: Array,
    C_sb: Array,
    include: NDArray[np.bool_] | None = None,
    weights: Array | None = None,
    method: Method = "auto",
) -> Array:
    """Fuse one sensor type, ``m_s (R, K, T, 3)`` in each sensor frame, into ``(R, T, 3)`` body;
    ``weights (K, 3)`` of that sensor type, the rest as :func:`fuse`."""
    n_runs, K = m_s.shape[:2]
    C = np.asarray(C_sb, dtype=float)
    inc = _include(include, n_runs, K)
    method = _method(method, weights)
    if method == "average":  # the paper: the mean of the K outputs rotated to body
        out, ok = fusion_kernels.average(m_s, inc, C)
        if not ok:
            raise CosimError("fusion: a run has every IMU excluded; nothing left to fuse")
        return out
    if method == "least_squares":
        return fusion_kernels.gain_sum(m_s, fusion_gains(C, inc, weights))  # WLS: Σ_k G_k m_k
    raise ValueError(f"fusion.method = {method!r}: allowed auto, average, least_squares")


def _method(method: Method, weights: object) -> Method:
    """``auto``: ``average`` without weights, else ``least_squares``."""
    if method == "auto":
        return "average" if weights is None else "least_squares"
    return method


class LeverArmReferral:
    """Refers each IMU's velocity increments to the reference point, block after block.

    It keeps each run's last fused rate, so the backward difference Δω̂ spans block edges and
    any block split gives the same increments (the first sample of a flight has Δω̂ = 0).

    Parameters
    ----------
    C_sb : (K, 3, 3) mounting DCMs, body -> sensor k.
    runs : R.
    dt_s : IMU interval [s].
    tangential : refer the ω̇ × r term too (False: the centripetal term only, a counterfactual).
    """

    def __init__(self, C_sb: Array, runs: int, dt_s: float, tangential: bool = True) -> None:
        self.C_sb, self.dt_s, self.tangential = np.asarray(C_sb, dtype=float), dt_s, tangential
        self._w_last = np.full((runs, 3), np.nan)  # (R, 3) the last fused rate [rad/s]

    def refer(self, dtheta_b_rad: Array, dv_s_mps: Array, lever_arm_b_m: Array) -> Array:
        """``dv_s_mps (R, K, T, 3)`` referred to the reference point, from the fused gyros'
        ``dtheta_b_rad (R, T, 3)`` and the IMUs' places ``lever_arm_b_m (K, 3)`` [m, body]."""
        w = dtheta_b_rad / self.dt_s  # (R, T, 3)
        r = np.asarray(lever_arm_b_m, dtype=float)[None, :, None, :]  # (1, K, 1, 3)
        wk = w[:, None]
        a_b = np.cross(wk, np.cross(wk, r)) * self.dt_s  # centripetal ω × (ω × r) Δt
        if self.tangential:
            prev = np.where(np.isnan(self._w_last), w[:, 0], self._w_last)[:, None]
            dw = np.diff(w, axis=1, prepend=prev)  # (R, T, 3) Δω̂ = ω̇ Δt, backward difference
            a_b = a_b + np.cross(dw[:, None], r)
        self._w_last = w[:, -1].copy()
        C = self.C_sb[None, :, None]  # (1, K, 1, 3, 3); the sum in a fixed order (batch invariance)
        a_s = C[..., 0] * a_b[..., :1] + C[..., 1] * a_b[..., 1:2] + C[..., 2] * a_b[..., 2:]
        return dv_s_mps - a_s


# --- the fused error model (the navigator's process noise) ---------------------------------------


def fused_error_model(
    model: ImuErrorModel,
    C_sb: Array,
    include: NDArray[np.bool_] | None = None,
    weights: tuple[Array, Array] | None = None,
) -> ImuErrorModel:
    """The error model of the fused IMU: per body axis, after fusing identical, independent IMUs.

    The fused covariance of a per-axis quantity with variance σ² in every sensor axis is
    ``P = Σ_k G_k σ² G_kᵀ`` (= σ² (HᵀH)⁻¹ = σ²/K · I for equal weights), so every std scales by
    ``sqrt(diag Σ_k G_k G_kᵀ)`` (÷√K for K aligned IMUs); GM correlation times and the output
    range are unchanged.

    Parameters
    ----------
    model : the error model of each IMU (``ImuArray.model``; parameters alike on every axis).
    C_sb : (K, 3, 3) mounting DCMs.
    include : (..., K) bool (all if None: parameters ``(3,)``, else ``(..., 3)``).
    weights : as for :func:`fuse`.

    Returns
    -------
    ImuErrorModel
        Its parameters per body axis, ``(3,)`` or ``(..., 3)`` (one row per run of ``include``).
    """
    C = np.asarray(C_sb, dtype=float)
    inc = np.ones(C.shape[0], dtype=bool) if include is None else np.asarray(include, bool)
    triads = []
    for s, sm in enumerate((model.gyro, model.accel)):
        G = fusion_gains(C, inc, None if weights is None else weights[s])
        f = np.sqrt(np.einsum("...kij,...kij->...i", G, G))  # sqrt(diag Σ_k G_k G_kᵀ)
        triads.append(
            SensorErrorModel(
                sm.sensor,
                white_density_u_rthz=sm.white_density_u_rthz * f,
                gm_sigma_u=sm.gm_sigma_u * f,
                gm_tau_s=np.full(f.shape, sm.gm_tau_s),
                bias_sigma_u=sm.bias_sigma_u * f,
                scale_factor_sigma=sm.scale_factor_sigma * f,
                misalignment_sigma_rad=sm.misalignment_sigma_rad * f,
                quantum_u_s=sm.quantum_u_s * f,
                saturation_u=np.full(f.shape, sm.saturation_u),
            )
        )
    return ImuErrorModel(*triads)
