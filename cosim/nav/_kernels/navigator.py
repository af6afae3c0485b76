"""The measurement-update kernels of ``cosim.nav.navigator``: innovation, the lever arm of the
fix's Jacobian, closed-loop feedback, and the CG position's mean square error its σ is reported
from.

``innovation`` forms the GBAS position innovation of the antenna, ``jacobian_lever_arm`` the
smoothed lever arm the fix's measurement row is evaluated at (``cosim.nav.ekf``, "The lever arm
of the Jacobian"), ``feedback`` applies the accepted corrections to the strapdown and the bias
and fix-error estimates (Groves 2nd ed. ch. 14.1.1, closed-loop integration) so that the antenna
estimate moves by the correction the update computed. Each run is computed alone (batch
invariance).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cosim.nav._kernels.scalar import (
    quat_multiply,
    quat_normalize,
    quat_rotate,
    radii,
    rotvec_to_quat,
)

NUMBA_DEPENDS = {"cosim.nav._kernels.scalar": "dc8bea94ca4fe140"}


@numba.njit(cache=True)
def innovation(lat, lon, h, q, e, fix_lat, fix_lon, fix_h, valid, lever_b, nu, l_n):  # noqa: ANN001, ANN201
    """Lever arm ``l_n = C_nb l_b`` and innovation ``ν = fix − (p + l_n + ê)`` in NED metres
    (curvilinear small offsets, Groves eq. 2.119; ê the fix-error estimate); ν = 0 without a fix.

    ``lat, lon, h (R,)``, ``q (R, 4)``, ``e (R, 3)`` the estimate; ``fix_* (R,)``, ``valid (R,)``;
    ``lever_b (3,)`` body m; outputs ``nu, l_n (R, 3)``.
    """
    b0, b1, b2 = lever_b[0], lever_b[1], lever_b[2]
    for r in range(lat.shape[0]):
        l_n[r, 0], l_n[r, 1], l_n[r, 2] = quat_rotate(
            q[r, 0], q[r, 1], q[r, 2], q[r, 3], b0, b1, b2
        )
        if not valid[r]:
            nu[r, 0], nu[r, 1], nu[r, 2] = 0.0, 0.0, 0.0
            continue
        RN, RE = radii(math.sin(lat[r]))
        nu[r, 0] = (fix_lat[r] - lat[r]) * (RN + h[r]) - l_n[r, 0] - e[r, 0]
        nu[r, 1] = (fix_lon[r] - lon[r]) * (RE + h[r]) * math.cos(lat[r]) - l_n[r, 1] - e[r, 1]
        nu[r, 2] = -(fix_h[r] - h[r]) - l_n[r, 2] - e[r, 2]


@numba.njit(cache=True)
def jacobian_lever_arm(l_n, v, dt_s, tau_lever_s, tau_track_s, min_speed_mps, track, l_j):  # noqa: ANN001, ANN201
    """Advance the lever arm of the fix's Jacobian ``l_j (R, 3)`` by ``dt_s`` to the estimate
    ``l_n = Ĉ l_b (R, 3)`` NED m, in place (``cosim.nav.ekf``, "The lever arm of the Jacobian").

    ``track (R, 4)``: the low-passed NED velocity (τ ``tau_track_s``) and its ground-track angle,
    held below ``min_speed_mps``. ``l_j`` is turned with that track angle and low-passed towards
    ``l_n`` with τ ``tau_lever_s`` in the track-aligned frame; ``dt_s = inf`` starts both at the
    estimate. ``v (R, 3)`` the velocity estimate, NED m/s.
    """
    a_t = -math.expm1(-dt_s / tau_track_s)
    a_l = -math.expm1(-dt_s / tau_lever_s)
    for r in range(l_n.shape[0]):
        for i in range(3):
            track[r, i] = v[r, i] if a_t >= 1.0 else track[r, i] + a_t * (v[r, i] - track[r, i])
        chi0 = track[r, 3]
        if math.hypot(track[r, 0], track[r, 1]) >= min_speed_mps or not math.isfinite(chi0):
            track[r, 3] = math.atan2(track[r, 1], track[r, 0])
        if a_l >= 1.0 or not math.isfinite(chi0):
            l_j[r, 0], l_j[r, 1], l_j[r, 2] = l_n[r, 0], l_n[r, 1], l_n[r, 2]
            continue
        d = track[r, 3] - chi0  # the turn since the last fix: l_j turns with the track
        c, s = math.cos(d), math.sin(d)
        j0, j1 = c * l_j[r, 0] - s * l_j[r, 1], s * l_j[r, 0] + c * l_j[r, 1]
        l_j[r, 0] = j0 + a_l * (l_n[r, 0] - j0)
        l_j[r, 1] = j1 + a_l * (l_n[r, 1] - j1)
        l_j[r, 2] += a_l * (l_n[r, 2] - l_j[r, 2])


@numba.njit(cache=True)
def feedback(x, accepted, lat, lon, h, v, q, b_a, b_g, e, lever_b, l_j):  # noqa: ANN001, ANN201
    """Closed-loop correction of the accepted runs with ``x = estimate − truth``, then δx = 0.

    ``v −= δv``, ``Ĉ ← exp(−[ψ×]) Ĉ`` (``q ← q(−ψ) ⊗ q``), ``b̂ −= δb`` (the Gauss–Markov bias
    states), ``ê −= δe``; the position so that the antenna estimate ``p̂ + Ĉ l_b`` moves by
    ``−(δp + ψ × l_j)``, the correction of the antenna error the update computed with its
    measurement row at ``l_j (R, 3)`` (``p̂ −= δp + ψ × l_j + Ĉ⁺ l_b − Ĉ⁻ l_b``, curvilinear).
    ``x (R, n)`` in the state order of ``cosim.nav.ekf`` (n ≥ 18; the turn-on states are fed
    back by ``error_state.BiasEstimates``); ``lever_b (3,)`` body m.
    """
    b0, b1, b2 = lever_b[0], lever_b[1], lever_b[2]
    for r in range(lat.shape[0]):
        if not accepted[r]:
            continue
        for i in range(3):
            v[r, i] -= x[r, 3 + i]
            b_a[r, i] -= x[r, 9 + i]
            b_g[r, i] -= x[r, 12 + i]
            e[r, i] -= x[r, 15 + i]
        l0, l1, l2 = quat_rotate(q[r, 0], q[r, 1], q[r, 2], q[r, 3], b0, b1, b2)
        p0, p1, p2, p3 = rotvec_to_quat(-x[r, 6], -x[r, 7], -x[r, 8])
        q0, q1, q2, q3 = quat_multiply(p0, p1, p2, p3, q[r, 0], q[r, 1], q[r, 2], q[r, 3])
        q[r, 0], q[r, 1], q[r, 2], q[r, 3] = quat_normalize(q0, q1, q2, q3)
        m0, m1, m2 = quat_rotate(q[r, 0], q[r, 1], q[r, 2], q[r, 3], b0, b1, b2)
        j0, j1, j2 = l_j[r, 0], l_j[r, 1], l_j[r, 2]
        dn = x[r, 0] + x[r, 7] * j2 - x[r, 8] * j1 + m0 - l0  # δp + ψ × l_j + δl, NED
        de = x[r, 1] + x[r, 8] * j0 - x[r, 6] * j2 + m1 - l1
        dd = x[r, 2] + x[r, 6] * j1 - x[r, 7] * j0 + m2 - l2
        RN, RE = radii(math.sin(lat[r]))
        lat[r] -= dn / (RN + h[r])
        lon[r] -= de / ((RE + h[r]) * math.cos(lat[r]))
        h[r] += dd


@numba.njit(cache=True)
def antenna_covariance_kernel(P, lever, out):  # noqa: ANN001, ANN201
    """``H P Hᵀ`` into ``out (M, 3, 3)`` with the fix's row ``H = [I₃, 0, S]``, ``S = −[l×]``, from
    ``P (M, n, n)`` (n ≥ 9) and ``lever (M, 3)`` (NED): ``P_pp + P_pψ Sᵀ + S P_ψp + S P_ψψ Sᵀ``,
    the zero blocks of ``H`` skipped; matrix by matrix (batch invariance)."""
    S = np.empty((3, 3))
    SB = np.empty((3, 3))
    for r in range(P.shape[0]):
        l0, l1, l2 = lever[r, 0], lever[r, 1], lever[r, 2]
        S[0, 0], S[0, 1], S[0, 2] = 0.0, l2, -l1
        S[1, 0], S[1, 1], S[1, 2] = -l2, 0.0, l0
        S[2, 0], S[2, 1], S[2, 2] = l1, -l0, 0.0
        for i in range(3):
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += S[i, k] * P[r, 6 + k, 6 + j]
                SB[i, j] = s  # S P_ψψ
        for i in range(3):
            for j in range(i, 3):
                s = P[r, i, j]
                for k in range(3):
                    s += P[r, i, 6 + k] * S[j, k] + S[i, k] * P[r, 6 + k, j] + SB[i, k] * S[j, k]
                out[r, i, j] = s
                out[r, j, i] = s


@numba.njit(cache=True)
def position_mse_cg_kernel(P, lever, lever_jac, out):  # noqa: ANN001, ANN201
    """``ekf.position_mse_cg`` into ``out (R, 3, 3)``: the covariance of the CG position error
    about its conditional mean, from ``P (R, n, n)`` (n ≥ 9), the estimated lever arm ``lever``
    and the Jacobian's ``lever_jac (R, 3)`` (NED): ``cov(δp + ψ_D (m_j − c̄ m)) + r_l l_h l_hᵀ +
    r_m m mᵀ``, run by run (batch invariance)."""
    for r in range(P.shape[0]):
        var = max(P[r, 8, 8], 0.0)
        c = math.exp(-0.5 * var)  # ekf.heading_lever_moments
        e = math.expm1(-var)
        r_l = 0.5 * e * e
        r_m = max(-0.5 * math.expm1(-2.0 * var) - var * math.exp(-var), 0.0)
        lh = (lever[r, 0], lever[r, 1], 0.0)  # l_h and m = e_D × l_h
        m = (-lever[r, 1], lever[r, 0], 0.0)
        a = (-lever_jac[r, 1] - c * m[0], lever_jac[r, 0] - c * m[1], 0.0)  # m_j − c̄ m
        for i in range(3):
            for j in range(3):
                out[r, i, j] = (
                    P[r, i, j]
                    + P[r, i, 8] * a[j]
                    + P[r, j, 8] * a[i]
                    + var * a[i] * a[j]
                    + r_m * m[i] * m[j]
                    + r_l * lh[i] * lh[j]
                )
