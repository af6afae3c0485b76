"""The strapdown kernel of ``cosim.nav.strapdown`` (paper eq. (3); Groves ch. 5; Savage 1998).

``mechanize_in_place`` integrates the IMU increments of ``R`` runs in place with the algorithm of
the ``cosim.nav.strapdown`` module docstring (one step: :func:`_step`); the earth model is
``scalar``'s. Eight runs go at once in vector lanes (``cosim.lanes``, whose
arithmetic operators and ``math`` functions run the same step on eight runs' values), a block
of fewer than ``lanes.MIN_RUNS`` runs one run at a time: every run is computed alone and in the
same order whatever ``R`` (batch invariance).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import overload

from cosim import lanes
from cosim.lanes import LANES, MIN_RUNS, Lanes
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

NUMBA_DEPENDS = {
    "cosim.lanes": "a05bf307539899f6",
    "cosim.nav._kernels.scalar": "dc8bea94ca4fe140",
}

N_CARRIED = 19  # lat, lon, h, v (3), q (4), the previous dθ and Δv (3 + 3), the f_n sum (3)


@numba.njit(cache=True)
def mechanize_in_place(lat, lon, h, v, q, dth, dv, dth_prev, dv_prev, dt, f_n_sum):  # noqa: ANN001, ANN201
    """Integrate ``T`` steps for ``R`` runs in place.

    ``lat, lon, h (R,)``, ``v (R, 3)``, ``q (R, 4)``, ``dth_prev, dv_prev (R, 3)`` are updated;
    ``dth, dv (R, T, 3)`` are the body increments [rad, m/s] over intervals of ``dt`` [s];
    ``f_n_sum (R, 3)`` accumulates the NED specific-force increments ``dv_n`` (for the EKF).
    """
    n_runs, T, w = dth.shape[0], dth.shape[1], LANES
    # a block's carried state and increments in the lane layout (cosim.lanes)
    carried, inc = np.empty(N_CARRIED * w), np.empty(T * 6 * w)
    back = np.empty(N_CARRIED)  # a lane's carried values on their way back to its run
    for r0 in range(0, n_runs, w):
        block = min(w, n_runs - r0)
        if block < MIN_RUNS:  # too few runs for the lanes to pay (R = 1, a last block)
            for r in range(r0, r0 + block):
                s = _start(_read(r, lat, lon, h, v, q, dth_prev, dv_prev, f_n_sum))
                for k in range(T):
                    a0, a1, a2 = dth[r, k, 0], dth[r, k, 1], dth[r, k, 2]
                    s = _step(s, a0, a1, a2, dv[r, k, 0], dv[r, k, 1], dv[r, k, 2], dt)
                _write(_carried(s), r, lat, lon, h, v, q, dth_prev, dv_prev, f_n_sum)
            continue
        for lane in range(w):  # a lane past the last run repeats it, unused
            r = min(r0 + lane, n_runs - 1)
            row = _read(r, lat, lon, h, v, q, dth_prev, dv_prev, f_n_sum)
            for i in range(N_CARRIED):
                carried[i * w + lane] = row[i]
            for k in range(T):
                for c in range(3):
                    inc[(k * 6 + c) * w + lane] = dth[r, k, c]
                    inc[(k * 6 + 3 + c) * w + lane] = dv[r, k, c]
        ld, x = lanes.load, carried
        s = _start((
            ld(x, 0), ld(x, w), ld(x, 2 * w), ld(x, 3 * w), ld(x, 4 * w), ld(x, 5 * w),
            ld(x, 6 * w), ld(x, 7 * w), ld(x, 8 * w), ld(x, 9 * w),
            ld(x, 10 * w), ld(x, 11 * w), ld(x, 12 * w),
            ld(x, 13 * w), ld(x, 14 * w), ld(x, 15 * w),
            ld(x, 16 * w), ld(x, 17 * w), ld(x, 18 * w),
        ))  # fmt: skip
        for k in range(T):
            o = k * 6 * w
            a0, a1, a2 = ld(inc, o), ld(inc, o + w), ld(inc, o + 2 * w)
            s = _step(s, a0, a1, a2, ld(inc, o + 3 * w), ld(inc, o + 4 * w), ld(inc, o + 5 * w), dt)
        c = _carried(s)
        for i in range(N_CARRIED):
            lanes.store(carried, i * w, c[i])
        for lane in range(block):
            for i in range(N_CARRIED):
                back[i] = carried[i * w + lane]
            _write(back, r0 + lane, lat, lon, h, v, q, dth_prev, dv_prev, f_n_sum)


@numba.njit(cache=True, inline="always")
def _read(r, lat, lon, h, v, q, dth_prev, dv_prev, f_n_sum):  # noqa: ANN001, ANN202
    """Run ``r``'s ``N_CARRIED`` carried values."""
    return (
        lat[r], lon[r], h[r], v[r, 0], v[r, 1], v[r, 2],
        q[r, 0], q[r, 1], q[r, 2], q[r, 3],
        dth_prev[r, 0], dth_prev[r, 1], dth_prev[r, 2],
        dv_prev[r, 0], dv_prev[r, 1], dv_prev[r, 2],
        f_n_sum[r, 0], f_n_sum[r, 1], f_n_sum[r, 2],
    )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _write(c, r, lat, lon, h, v, q, dth_prev, dv_prev, f_n_sum):  # noqa: ANN001, ANN202
    """:func:`_read`'s inverse: the carried values ``c`` (a tuple or an array) into run ``r``."""
    lat[r], lon[r], h[r] = c[0], c[1], c[2]
    v[r, 0], v[r, 1], v[r, 2] = c[3], c[4], c[5]
    q[r, 0], q[r, 1], q[r, 2], q[r, 3] = c[6], c[7], c[8], c[9]
    dth_prev[r, 0], dth_prev[r, 1], dth_prev[r, 2] = c[10], c[11], c[12]
    dv_prev[r, 0], dv_prev[r, 1], dv_prev[r, 2] = c[13], c[14], c[15]
    f_n_sum[r, 0], f_n_sum[r, 1], f_n_sum[r, 2] = c[16], c[17], c[18]


@numba.njit(cache=True, inline="always")
def _start(c):  # noqa: ANN001, ANN202
    """The state :func:`_step` carries, from the ``N_CARRIED`` carried values ``c``: with the
    sine and cosine of the latitude after the position."""
    return c[:3] + (math.sin(c[0]), math.cos(c[0])) + c[3:]


@numba.njit(cache=True, inline="always")
def _carried(s):  # noqa: ANN001, ANN202
    """The ``N_CARRIED`` carried values of :func:`_step`'s state (not sin, cos of the latitude)."""
    return s[:3] + s[5:]


@numba.njit(cache=True, inline="always")
def _step(s, a0, a1, a2, u0, u1, u2, dt):  # noqa: ANN001, ANN202
    """One step of the algorithm of the ``cosim.nav.strapdown`` module docstring: the state
    ``s`` (:func:`_start`) after the increments ``dθ = (a0, a1, a2)``, ``Δv = (u0, u1, u2)``
    over ``dt``. Each value a float, or a lane vector of eight runs' (the same operations)."""
    L, lam, hh, sL, cL, vN, vE, vD, q0, q1, q2, q3, ap0, ap1, ap2, up0, up1, up2, fs0, fs1, fs2 = s
    # coning: alpha = dθ_k + dθ_{k-1} × dθ_k / 12                              (Savage 7.1.1.1-11)
    c0, c1, c2 = cross(ap0, ap1, ap2, a0, a1, a2)
    al0, al1, al2 = a0 + c0 / 12.0, a1 + c1 / 12.0, a2 + c2 / 12.0
    # rotation + sculling: dv_b = dv + dθ×dv/2 + (dθ_{k-1}×dv + dv_{k-1}×dθ)/12
    r0, r1, r2 = cross(a0, a1, a2, u0, u1, u2)
    s0, s1, s2 = cross(ap0, ap1, ap2, u0, u1, u2)
    t0, t1, t2 = cross(up0, up1, up2, a0, a1, a2)
    b0 = u0 + 0.5 * r0 + (s0 + t0) / 12.0
    b1 = u1 + 0.5 * r1 + (s1 + t1) / 12.0
    b2 = u2 + 0.5 * r2 + (s2 + t2) / 12.0
    # earth and transport rate at the start of the interval               (Groves eq. 5.41, 5.44)
    RN, RE = radii(sL)
    wie0, wie2 = earth_rate_n(sL, cL)
    wen0, wen1, wen2 = transport_rate_n(vN, vE, sL, cL, RN, RE, hh)
    z0, z1, z2 = (wie0 + wen0) * dt, wen1 * dt, (wie2 + wen2) * dt  # zeta = w_in dt
    # C_nb dv_b, then the NED-frame rotation over the interval          (Groves eq. 5.84, Savage)
    x0, x1, x2 = quat_rotate(q0, q1, q2, q3, b0, b1, b2)
    e0, e1, e2 = cross(z0, z1, z2, x0, x1, x2)
    n0, n1, n2 = x0 - 0.5 * e0, x1 - 0.5 * e1, x2 - 0.5 * e2
    fs0, fs1, fs2 = fs0 + n0, fs1 + n1, fs2 + n2
    # velocity: v_k = v + dv_n + (g − (2 w_ie + w_en) × v_mid) dt                  (Groves eq. 5.54)
    g = normal_gravity(sL, hh)
    w0, w1, w2 = 2.0 * wie0 + wen0, wen1, 2.0 * wie2 + wen2
    k0, k1, k2 = cross(w0, w1, w2, vN, vE, vD)
    m0 = vN + 0.5 * (n0 - k0 * dt)
    m1 = vE + 0.5 * (n1 - k1 * dt)
    m2 = vD + 0.5 * (n2 + (g - k2) * dt)
    k0, k1, k2 = cross(w0, w1, w2, m0, m1, m2)
    vN1, vE1, vD1 = vN + n0 - k0 * dt, vE + n1 - k1 * dt, vD + n2 + (g - k2) * dt
    # position, trapezoidal                                                       (Groves eq. 5.56)
    h1 = hh - 0.5 * dt * (vD + vD1)
    L1 = L + 0.5 * dt * (vN / (RN + hh) + vN1 / (RN + h1))
    sL1, cL1 = math.sin(L1), math.cos(L1)
    _, RE1 = radii(sL1)
    lam = lam + 0.5 * dt * (vE / ((RE + hh) * cL) + vE1 / ((RE1 + h1) * cL1))
    # attitude: q_k = q(−zeta) ⊗ q_{k-1} ⊗ q(alpha)                                 (Groves eq. 5.76)
    p0, p1, p2, p3 = _rotation(al0, al1, al2)
    q0, q1, q2, q3 = quat_multiply(q0, q1, q2, q3, p0, p1, p2, p3)
    p0, p1, p2, p3 = _rotation(-z0, -z1, -z2)
    q0, q1, q2, q3 = quat_multiply(p0, p1, p2, p3, q0, q1, q2, q3)
    q0, q1, q2, q3 = quat_normalize(q0, q1, q2, q3)
    return (L1, lam, h1, sL1, cL1, vN1, vE1, vD1, q0, q1, q2, q3,
            a0, a1, a2, u0, u1, u2, fs0, fs1, fs2)  # fmt: skip


def _rotation(p0, p1, p2):  # noqa: ANN001, ANN202
    """``scalar.rotvec_to_quat`` of floats or of lane vectors (numba's overload below)."""
    raise NotImplementedError("numba only")


@overload(_rotation)
def _rotation_typed(p0, p1, p2):  # noqa: ANN001, ANN202
    if not isinstance(p0, Lanes):
        return lambda p0, p1, p2: rotvec_to_quat(p0, p1, p2)

    def in_lanes(p0, p1, p2):  # noqa: ANN001, ANN202
        # rotvec_to_quat's series in every lane, its exact branch in a lane that takes it
        a2 = p0 * p0 + p1 * p1 + p2 * p2
        w = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
        k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
        for i in range(LANES):
            x = lanes.element(a2, i)
            if not x < 1e-6:  # as rotvec_to_quat's exact branch
                a = math.sqrt(x)
                w = lanes.insert(w, i, math.cos(0.5 * a))
                k = lanes.insert(k, i, math.sin(0.5 * a) / a)
        return w, k * p0, k * p1, k * p2

    return in_lanes
