"""The navigator's outputs as functions of its raw estimate, element-wise over any leading axes.

``Navigator`` reads its CG position, lever arm and antenna covariance through these functions for
its ``R`` runs; the simulation loop's epoch records (``cosim.epochs``) call the same functions on
many epochs at once (``(N, R, ...)`` arrays), the same numpy operations element by element, so a
record is bit-identical to the navigator's property read at its epoch.

The estimate is the IMU point's ``p̂`` (the strapdown's position), its attitude ``q̂_nb`` and the
GNSS antenna's lever arm ``l_b`` (body axes); the CG estimate is the antenna estimate minus the
lever arm's conditional mean under the heading error (:func:`cosim.nav.ekf.lever_arm_mean`), the
antenna covariance ``H P Hᵀ`` with the fix's measurement row (Groves 2nd ed. ch. 14) at its lever
arm ``l_j`` (``cosim.nav.ekf``, "The lever arm of the Jacobian").
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cosim import geo
from cosim.nav import ekf
from cosim.nav._kernels.navigator import antenna_covariance_kernel, position_mse_cg_kernel

Array = NDArray[np.float64]


def lever_arm_n_m(q_nb: Array, lever_arm_b_m: Array) -> Array:
    """``(..., 3)`` the estimated lever arm ``Ĉ_nb l_b`` from the IMU to the antenna, NED m, from
    ``q_nb (..., 4)`` and ``l_b`` (3,) or broadcastable ``(..., 3)`` [m, body axes]."""
    out: Array = (geo.quat_to_dcm(q_nb) @ lever_arm_b_m[..., None])[..., 0]
    return out


def cg_position(
    lat_rad: Array, lon_rad: Array, h_m: Array, lever_n_m: Array, var_psi_rad2: Array
) -> tuple[Array, Array, Array, Array]:
    """The CG estimate ``(lat_rad, lon_rad, h_m, l̄)``: ``p̂`` (``(...)`` each) offset by
    ``Ĉ l_b − l̄``, ``l̄ (..., 3)`` the antenna lever arm's conditional mean (NED m) under the
    heading variance ``var_psi_rad2 (...)`` (:func:`cosim.nav.ekf.lever_arm_mean`)."""
    shape = lever_n_m.shape
    l_bar = ekf.lever_arm_mean(lever_n_m.reshape(-1, 3), var_psi_rad2.reshape(-1)).reshape(shape)
    lat, lon, h = geo.ned_offset_to_lla(lever_n_m - l_bar, lat_rad, lon_rad, h_m)
    return lat, lon, h, l_bar


def antenna_covariance_ned_m2(P: Array, lever_n_m: Array) -> Array:
    """``(..., 3, 3)`` covariance of the antenna position error ``H P Hᵀ``, NED m², with the fix's
    row ``H = [I₃, 0, −[l×]]`` at ``lever_n_m = l_j``, ``P (..., n, n)`` (n ≥ 9), in a kernel
    (``_kernels.navigator.antenna_covariance_kernel``: the products of ``H``'s zero blocks
    skipped; 44 ns per run·step of a campaign through numpy's stacked matmuls)."""
    n = P.shape[-1]
    out = np.empty((*lever_n_m.shape[:-1], 3, 3))
    antenna_covariance_kernel(
        np.ascontiguousarray(P).reshape(-1, n, n),
        np.ascontiguousarray(lever_n_m).reshape(-1, 3),
        out.reshape(-1, 3, 3),
    )
    return out


def position_mse_ned_m2(P: Array, lever_n_m: Array, lever_jac_n_m: Array) -> Array:
    """``(..., 3, 3)`` mean square error of the CG position estimate, NED m², the heading error at
    its true (not small-angle) effect on the lever arm (:func:`cosim.nav.ekf.position_mse_cg`,
    its kernel), from ``P (..., n, n)`` (n ≥ 9), ``Ĉ l_b`` and the fix row's ``l_j`` ``(..., 3)``."""
    n = P.shape[-1]
    out = np.empty((*lever_n_m.shape[:-1], 3, 3))
    position_mse_cg_kernel(
        np.ascontiguousarray(P).reshape(-1, n, n),
        np.ascontiguousarray(lever_n_m).reshape(-1, 3),
        np.ascontiguousarray(lever_jac_n_m).reshape(-1, 3),
        out.reshape(-1, 3, 3),
    )
    return out
