"""The measurement-update kernels of ``cosim.nav.navigator``: innovation and closed-loop feedback,
and the CG position's mean square error its σ is reported from.

``innovation`` forms the GBAS position innovation of the antenna, ``feedback`` applies the
accepted corrections to the strapdown and the bias and fix-error estimates (Groves 2nd ed.
ch. 14.1.1, closed-loop integration) and re-references the covariance to the rotated lever arm
(``cosim.nav.ekf.antenna_reset``). Each run is computed alone (batch invariance).
"""

from __future__ import annotations

import math

import numba

from cosim.nav._kernels.ekf import antenna_reset_run
from cosim.nav._kernels.scalar import (
    quat_multiply,
    quat_normalize,
    quat_rotate,
    radii,
    rotvec_to_quat,
)

NUMBA_DEPENDS = {
    "cosim.nav._kernels.scalar": "dc8bea94ca4fe140",
    "cosim.nav._kernels.ekf": "95b536b792ac8177",
}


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
def feedback(x, accepted, lat, lon, h, v, q, b_a, b_g, e, P, lever_b):  # noqa: ANN001, ANN201
    """Closed-loop correction of the accepted runs with ``x = estimate − truth``, then δx = 0.

    ``p −= δp`` (curvilinear), ``v −= δv``, ``Ĉ ← exp(−[ψ×]) Ĉ`` (``q ← q(−ψ) ⊗ q``),
    ``b̂ −= δb`` (the Gauss–Markov bias states), ``ê −= δe``; the covariance ``P (R, n, n)`` is
    re-referenced to the rotated lever arm. ``x (R, n)`` in the state order of
    ``cosim.nav.ekf`` (n ≥ 18; the turn-on states are fed back by ``error_state.BiasEstimates``).
    """
    b0, b1, b2 = lever_b[0], lever_b[1], lever_b[2]
    for r in range(lat.shape[0]):
        if not accepted[r]:
            continue
        RN, RE = radii(math.sin(lat[r]))
        lat[r] -= x[r, 0] / (RN + h[r])
        lon[r] -= x[r, 1] / ((RE + h[r]) * math.cos(lat[r]))
        h[r] += x[r, 2]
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
        antenna_reset_run(P[r], m0 - l0, m1 - l1, m2 - l2)


@numba.njit(cache=True)
def position_mse_cg_kernel(P, lever, out):  # noqa: ANN001, ANN201
    """``ekf.position_mse_cg`` into ``out (R, 3, 3)``: the covariance of the CG position error
    about its conditional mean, from ``P (R, n, n)`` (n ≥ 9) and the estimated lever arm
    ``lever (R, 3)`` (NED): ``cov(δp + (1 − c̄) ψ_D m) + r_l l_h l_hᵀ + r_m m mᵀ``, run by run
    (batch invariance)."""
    for r in range(P.shape[0]):
        var = max(P[r, 8, 8], 0.0)
        c = math.exp(-0.5 * var)  # ekf.heading_lever_moments
        e = math.expm1(-var)
        r_l = 0.5 * e * e
        r_m = max(-0.5 * math.expm1(-2.0 * var) - var * math.exp(-var), 0.0)
        k = 1.0 - c
        w = k * k * var + r_m
        lh = (lever[r, 0], lever[r, 1], 0.0)  # l_h and m = e_D × l_h
        m = (-lever[r, 1], lever[r, 0], 0.0)
        for i in range(3):
            for j in range(3):
                out[r, i, j] = (
                    P[r, i, j]
                    + P[r, i, 8] * (k * m[j])
                    + P[r, j, 8] * (k * m[i])
                    + w * m[i] * m[j]
                    + r_l * lh[i] * lh[j]
                )
