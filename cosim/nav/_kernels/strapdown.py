"""The strapdown kernel of ``cosim.nav.strapdown`` (paper eq. (3); Groves ch. 5; Savage 1998).

``mechanize_in_place`` integrates the IMU increments of ``R`` runs in place, one run after the
other in the same order whatever ``R`` (batch invariance), with the algorithm of the
``cosim.nav.strapdown`` module docstring; the earth model is ``scalar``'s.
"""

from __future__ import annotations

import math

import numba

from cosim.nav._kernels.scalar import (
    cross,
    earth_rate_n,
    normal_gravity,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    radii,
    rotvec_to_quat,
    transport_rate_n,
)

NUMBA_DEPENDS = {"cosim.nav._kernels.scalar": "dc8bea94ca4fe140"}


@numba.njit(cache=True)
def mechanize_in_place(lat, lon, h, v, q, dth, dv, dth_prev, dv_prev, dt, f_n_sum):  # noqa: ANN001, ANN201
    """Integrate ``T`` steps for ``R`` runs in place.

    One function on purpose: a step reads top to bottom as the algorithm of the module
    docstring of ``cosim.nav.strapdown``, with ~20 scalars of state that a split would have to
    pass around.

    ``lat, lon, h (R,)``, ``v (R, 3)``, ``q (R, 4)``, ``dth_prev, dv_prev (R, 3)`` are updated;
    ``dth, dv (R, T, 3)`` are the body increments [rad, m/s] over intervals of ``dt`` [s];
    ``f_n_sum (R, 3)`` accumulates the NED specific-force increments ``dv_n`` (for the EKF).
    """
    n_runs, T = dth.shape[0], dth.shape[1]
    for r in range(n_runs):
        L, lam, hh = lat[r], lon[r], h[r]
        vN, vE, vD = v[r, 0], v[r, 1], v[r, 2]
        q0, q1, q2, q3 = q[r, 0], q[r, 1], q[r, 2], q[r, 3]
        ap0, ap1, ap2 = dth_prev[r, 0], dth_prev[r, 1], dth_prev[r, 2]
        up0, up1, up2 = dv_prev[r, 0], dv_prev[r, 1], dv_prev[r, 2]
        fs0, fs1, fs2 = f_n_sum[r, 0], f_n_sum[r, 1], f_n_sum[r, 2]
        sL, cL = math.sin(L), math.cos(L)
        for k in range(T):
            a0, a1, a2 = dth[r, k, 0], dth[r, k, 1], dth[r, k, 2]
            u0, u1, u2 = dv[r, k, 0], dv[r, k, 1], dv[r, k, 2]
            # coning: alpha = dθ_k + dθ_{k-1} × dθ_k / 12                      (Savage 7.1.1.1-11)
            c0, c1, c2 = cross(ap0, ap1, ap2, a0, a1, a2)
            al0, al1, al2 = a0 + c0 / 12.0, a1 + c1 / 12.0, a2 + c2 / 12.0
            # rotation + sculling: dv_b = dv + dθ×dv/2 + (dθ_{k-1}×dv + dv_{k-1}×dθ)/12
            r0, r1, r2 = cross(a0, a1, a2, u0, u1, u2)
            s0, s1, s2 = cross(ap0, ap1, ap2, u0, u1, u2)
            t0, t1, t2 = cross(up0, up1, up2, a0, a1, a2)
            b0 = u0 + 0.5 * r0 + (s0 + t0) / 12.0
            b1 = u1 + 0.5 * r1 + (s1 + t1) / 12.0
            b2 = u2 + 0.5 * r2 + (s2 + t2) / 12.0
            # earth and transport rate at the start of the interval       (Groves eq. 5.41, 5.44)
            RN, RE = radii(sL)
            wie0, wie2 = earth_rate_n(sL, cL)
            wen0, wen1, wen2 = transport_rate_n(vN, vE, sL, cL, RN, RE, hh)
            z0, z1, z2 = (wie0 + wen0) * dt, wen1 * dt, (wie2 + wen2) * dt  # zeta = w_in dt
            # C_nb dv_b, then the NED-frame rotation over the interval  (Groves eq. 5.84, Savage)
            x0, x1, x2 = quat_rotate(q0, q1, q2, q3, b0, b1, b2)
            e0, e1, e2 = cross(z0, z1, z2, x0, x1, x2)
            n0, n1, n2 = x0 - 0.5 * e0, x1 - 0.5 * e1, x2 - 0.5 * e2
            fs0, fs1, fs2 = fs0 + n0, fs1 + n1, fs2 + n2
            # velocity: v_k = v + dv_n + (g − (2 w_ie + w_en) × v_mid) dt          (Groves eq. 5.54)
            g = normal_gravity(sL, hh)
            w0, w1, w2 = 2.0 * wie0 + wen0, wen1, 2.0 * wie2 + wen2
            k0, k1, k2 = cross(w0, w1, w2, vN, vE, vD)
            m0 = vN + 0.5 * (n0 - k0 * dt)
            m1 = vE + 0.5 * (n1 - k1 * dt)
            m2 = vD + 0.5 * (n2 + (g - k2) * dt)
            k0, k1, k2 = cross(w0, w1, w2, m0, m1, m2)
            vN1, vE1, vD1 = vN + n0 - k0 * dt, vE + n1 - k1 * dt, vD + n2 + (g - k2) * dt
            # position, trapezoidal                                               (Groves eq. 5.56)
            h1 = hh - 0.5 * dt * (vD + vD1)
            L1 = L + 0.5 * dt * (vN / (RN + hh) + vN1 / (RN + h1))
            sL1, cL1 = math.sin(L1), math.cos(L1)
            _, RE1 = radii(sL1)
            lam = lam + 0.5 * dt * (vE / ((RE + hh) * cL) + vE1 / ((RE1 + h1) * cL1))
            L, hh, sL, cL = L1, h1, sL1, cL1
            vN, vE, vD = vN1, vE1, vD1
            # attitude: q_k = q(−zeta) ⊗ q_{k-1} ⊗ q(alpha)                         (Groves eq. 5.76)
            p0, p1, p2, p3 = rotvec_to_quat(al0, al1, al2)
            q0, q1, q2, q3 = quat_multiply(q0, q1, q2, q3, p0, p1, p2, p3)
            p0, p1, p2, p3 = rotvec_to_quat(-z0, -z1, -z2)
            q0, q1, q2, q3 = quat_multiply(p0, p1, p2, p3, q0, q1, q2, q3)
            q0, q1, q2, q3 = quat_normalize(q0, q1, q2, q3)
            ap0, ap1, ap2, up0, up1, up2 = a0, a1, a2, u0, u1, u2
        lat[r], lon[r], h[r] = L, lam, hh
        v[r, 0], v[r, 1], v[r, 2] = vN, vE, vD
        q[r, 0], q[r, 1], q[r, 2], q[r, 3] = q0, q1, q2, q3
        dth_prev[r, 0], dth_prev[r, 1], dth_prev[r, 2] = ap0, ap1, ap2
        dv_prev[r, 0], dv_prev[r, 1], dv_prev[r, 2] = up0, up1, up2
        f_n_sum[r, 0], f_n_sum[r, 1], f_n_sum[r, 2] = fs0, fs1, fs2
