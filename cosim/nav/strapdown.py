"""Strapdown inertial navigation in the local NED frame, batched over runs (paper eq. (3)).

The mechanization integrates the IMU increments ``dtheta = ∫ w_ib^b dt`` and ``dv = ∫ f^b dt``
(each over one IMU interval, in the rotating body frame) into geodetic position, NED velocity and
the body-to-NED quaternion, for ``R`` runs at once:

- attitude: rotation-vector update with the two-sample coning correction that uses the previous
  increment, ``alpha_k = dtheta_k + dtheta_{k-1} × dtheta_k / 12`` (Savage 1998, eq. 7.1.1.1-11;
  Groves eq. 5.97 form), and the rotation of the NED frame ``zeta = w_in^n dt`` (Groves eq. 5.76):
  ``q_k = q(−zeta) ⊗ q_{k-1} ⊗ q(alpha_k)``;
- velocity: rotation and sculling compensation ``dv_b = dv + dtheta × dv / 2 + (dtheta_{k-1} × dv +
  dv_{k-1} × dtheta) / 12`` (Savage eq. 7.2.2.2-22), the NED-frame rotation over the interval
  ``dv_n = (I − [zeta×] / 2) C_nb dv_b`` and the Coriolis/transport and normal-gravity terms at
  the mid-interval velocity (Groves eq. 5.54):
  ``v_k = v_{k-1} + dv_n + (g_n − (2 w_ie^n + w_en^n) × v_mid) dt``;
- position: trapezoidal latitude, longitude and height update (Groves eq. 5.56).

Earth model, gravity and rotations follow ``cosim.geo`` (WGS-84, Somigliana normal gravity with
the height series); the numba kernel re-states those formulas in scalar form and the tests check
that both agree.

References: Groves, *Principles of GNSS, Inertial and Multisensor Integrated Navigation
Systems*, 2nd ed. (2013), ch. 5; P. G. Savage, "Strapdown inertial navigation integration
algorithm design", J. Guid. Control Dyn. 21(1–2), 1998; the paper, eq. (3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import geo

Array = NDArray[np.float64]

# Somigliana's constant and m = ω²a²b/GM, derived from the WGS-84 defining values (DOMAIN.md 5)
SOMIGLIANA_K = geo.B_M * geo.GAMMA_POLE_MPS2 / (geo.A_M * geo.GAMMA_EQUATOR_MPS2) - 1.0
M_GRAVITY = geo.OMEGA_IE_RADPS**2 * geo.A_M**2 * geo.B_M / geo.GM_M3PS2
_A, _E2, _F, _WIE, _GE = geo.A_M, geo.E2, geo.F, geo.OMEGA_IE_RADPS, geo.GAMMA_EQUATOR_MPS2


@dataclass(frozen=True)
class NavState:
    """Navigation state of ``R`` runs.

    Attributes
    ----------
    lat_rad, lon_rad : (R,) geodetic latitude and longitude, rad.
    h_m : (R,) WGS-84 ellipsoidal height, m.
    v_n_mps : (R, 3) velocity over the earth in NED, m/s.
    q_nb : (R, 4) body -> NED attitude quaternion, Hamilton, scalar first.
    """

    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n_mps: Array
    q_nb: Array

    @property
    def runs(self) -> int:
        """Number of runs ``R``."""
        return int(self.lat_rad.shape[0])

    @classmethod
    def from_arrays(
        cls,
        lat_rad: ArrayLike,
        lon_rad: ArrayLike,
        h_m: ArrayLike,
        v_n_mps: ArrayLike,
        q_nb: ArrayLike,
    ) -> NavState:
        """Build a state from (broadcastable) arrays; scalars and ``(3,)``/``(4,)`` give ``R = 1``."""
        lat = np.atleast_1d(np.asarray(lat_rad, dtype=np.float64))
        v = np.asarray(v_n_mps, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(q_nb, dtype=np.float64).reshape(-1, 4)
        R = max(lat.shape[0], v.shape[0], q.shape[0])
        return cls(
            lat_rad=np.ascontiguousarray(np.broadcast_to(lat, (R,))),
            lon_rad=np.ascontiguousarray(np.broadcast_to(np.atleast_1d(lon_rad), (R,)), np.float64),
            h_m=np.ascontiguousarray(np.broadcast_to(np.atleast_1d(h_m), (R,)), np.float64),
            v_n_mps=np.ascontiguousarray(np.broadcast_to(v, (R, 3))),
            q_nb=np.ascontiguousarray(np.broadcast_to(geo.quat_normalize(q), (R, 4))),
        )

    def take(self, runs: ArrayLike) -> NavState:
        """The sub-batch of the given run positions."""
        i = np.asarray(runs)
        return NavState(
            self.lat_rad[i], self.lon_rad[i], self.h_m[i], self.v_n_mps[i], self.q_nb[i]
        )


# --- scalar helpers of the kernel (numba) ----------------------------------------------------


@numba.njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True, inline="always")
def _rotvec_quat(p0, p1, p2):
    """Exact unit quaternion of a rotation vector; Taylor series below 1e-3 rad (error < 1e-19)."""
    a2 = p0 * p0 + p1 * p1 + p2 * p2
    if a2 < 1e-6:
        w = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
        k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    else:
        a = math.sqrt(a2)
        w = math.cos(0.5 * a)
        k = math.sin(0.5 * a) / a
    return w, k * p0, k * p1, k * p2


@numba.njit(cache=True, inline="always")
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@numba.njit(cache=True, inline="always")
def _radii(sl):
    """Meridian and transverse radii from sin(lat) (Groves eq. 2.105–2.106)."""
    d = 1.0 - _E2 * sl * sl
    sd = math.sqrt(d)
    return _A * (1.0 - _E2) / (d * sd), _A / sd


@numba.njit(cache=True, inline="always")
def _gravity(sl, h):
    """Somigliana normal gravity with the height series (DOMAIN.md 5)."""
    s2 = sl * sl
    g0 = _GE * (1.0 + SOMIGLIANA_K * s2) / math.sqrt(1.0 - _E2 * s2)
    return g0 * (
        1.0 - 2.0 / _A * (1.0 + _F * (1.0 - 2.0 * s2) + M_GRAVITY) * h + 3.0 * h * h / (_A * _A)
    )


@numba.njit(cache=True)
def mechanize_in_place(lat, lon, h, v, q, dth, dv, dth_prev, dv_prev, dt, f_n_sum):  # noqa: E501
    """Integrate ``T`` steps for ``R`` runs in place (the numba kernel of :func:`mechanize`).

    One function on purpose: a step reads top to bottom as the algorithm of the module
    docstring, with ~20 scalars of state that a split would have to pass around.

    ``lat, lon, h (R,)``, ``v (R, 3)``, ``q (R, 4)``, ``dth_prev, dv_prev (R, 3)`` are updated;
    ``f_n_sum (R, 3)`` accumulates the NED specific-force increments ``dv_n`` (for the EKF).
    Each run is computed alone, in the same order whatever ``R``: results are batch invariant.
    """
    R, T = dth.shape[0], dth.shape[1]
    for r in range(R):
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
            c0, c1, c2 = _cross(ap0, ap1, ap2, a0, a1, a2)
            al0, al1, al2 = a0 + c0 / 12.0, a1 + c1 / 12.0, a2 + c2 / 12.0
            # rotation + sculling: dv_b = dv + dθ×dv/2 + (dθ_{k-1}×dv + dv_{k-1}×dθ)/12
            r0, r1, r2 = _cross(a0, a1, a2, u0, u1, u2)
            s0, s1, s2 = _cross(ap0, ap1, ap2, u0, u1, u2)
            t0, t1, t2 = _cross(up0, up1, up2, a0, a1, a2)
            b0 = u0 + 0.5 * r0 + (s0 + t0) / 12.0
            b1 = u1 + 0.5 * r1 + (s1 + t1) / 12.0
            b2 = u2 + 0.5 * r2 + (s2 + t2) / 12.0
            # earth and transport rate at the start of the interval       (Groves eq. 5.41, 5.44)
            RN, RE = _radii(sL)
            wie0, wie2 = _WIE * cL, -_WIE * sL
            wen0, wen1, wen2 = vE / (RE + hh), -vN / (RN + hh), -vE * sL / cL / (RE + hh)
            z0, z1, z2 = (wie0 + wen0) * dt, wen1 * dt, (wie2 + wen2) * dt  # zeta = w_in dt
            # C_nb dv_b, then the NED-frame rotation over the interval  (Groves eq. 5.84, Savage)
            x0 = (
                (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * b0
                + 2 * (q1 * q2 - q0 * q3) * b1
                + 2 * (q1 * q3 + q0 * q2) * b2
            )
            x1 = (
                2 * (q1 * q2 + q0 * q3) * b0
                + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * b1
                + 2 * (q2 * q3 - q0 * q1) * b2
            )
            x2 = (
                2 * (q1 * q3 - q0 * q2) * b0
                + 2 * (q2 * q3 + q0 * q1) * b1
                + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * b2
            )
            e0, e1, e2 = _cross(z0, z1, z2, x0, x1, x2)
            n0, n1, n2 = x0 - 0.5 * e0, x1 - 0.5 * e1, x2 - 0.5 * e2
            fs0, fs1, fs2 = fs0 + n0, fs1 + n1, fs2 + n2
            # velocity: v_k = v + dv_n + (g − (2 w_ie + w_en) × v_mid) dt          (Groves eq. 5.54)
            g = _gravity(sL, hh)
            w0, w1, w2 = 2.0 * wie0 + wen0, wen1, 2.0 * wie2 + wen2
            k0, k1, k2 = _cross(w0, w1, w2, vN, vE, vD)
            m0 = vN + 0.5 * (n0 - k0 * dt)
            m1 = vE + 0.5 * (n1 - k1 * dt)
            m2 = vD + 0.5 * (n2 + (g - k2) * dt)
            k0, k1, k2 = _cross(w0, w1, w2, m0, m1, m2)
            vN1, vE1, vD1 = vN + n0 - k0 * dt, vE + n1 - k1 * dt, vD + n2 + (g - k2) * dt
            # position, trapezoidal                                               (Groves eq. 5.56)
            h1 = hh - 0.5 * dt * (vD + vD1)
            L1 = L + 0.5 * dt * (vN / (RN + hh) + vN1 / (RN + h1))
            sL1, cL1 = math.sin(L1), math.cos(L1)
            _, RE1 = _radii(sL1)
            lam = lam + 0.5 * dt * (vE / ((RE + hh) * cL) + vE1 / ((RE1 + h1) * cL1))
            L, hh, sL, cL = L1, h1, sL1, cL1
            vN, vE, vD = vN1, vE1, vD1
            # attitude: q_k = q(−zeta) ⊗ q_{k-1} ⊗ q(alpha)                         (Groves eq. 5.76)
            p0, p1, p2, p3 = _rotvec_quat(al0, al1, al2)
            q0, q1, q2, q3 = _qmul(q0, q1, q2, q3, p0, p1, p2, p3)
            p0, p1, p2, p3 = _rotvec_quat(-z0, -z1, -z2)
            q0, q1, q2, q3 = _qmul(p0, p1, p2, p3, q0, q1, q2, q3)
            nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            q0, q1, q2, q3 = q0 / nq, q1 / nq, q2 / nq, q3 / nq
            ap0, ap1, ap2, up0, up1, up2 = a0, a1, a2, u0, u1, u2
        lat[r], lon[r], h[r] = L, lam, hh
        v[r, 0], v[r, 1], v[r, 2] = vN, vE, vD
        q[r, 0], q[r, 1], q[r, 2], q[r, 3] = q0, q1, q2, q3
        dth_prev[r, 0], dth_prev[r, 1], dth_prev[r, 2] = ap0, ap1, ap2
        dv_prev[r, 0], dv_prev[r, 1], dv_prev[r, 2] = up0, up1, up2
        f_n_sum[r, 0], f_n_sum[r, 1], f_n_sum[r, 2] = fs0, fs1, fs2


def _as_increments(x: ArrayLike, R: int, name: str) -> Array:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] != R or a.shape[2] != 3:
        raise ValueError(f"{name} must have shape (R={R}, T, 3), got {a.shape}")
    return a


def mechanize(
    state: NavState,
    dtheta_b_rad: ArrayLike,
    dv_b_mps: ArrayLike,
    dt_s: float,
    dtheta_prev_b_rad: ArrayLike | None = None,
    dv_prev_b_mps: ArrayLike | None = None,
) -> NavState:
    """Integrate ``T`` IMU intervals for ``R`` runs (paper eq. (3); Groves ch. 5).

    Parameters
    ----------
    state : navigation state at the start, ``R`` runs.
    dtheta_b_rad : (R, T, 3) attitude increments ``∫ w_ib^b dt`` per interval, body axes, rad.
    dv_b_mps : (R, T, 3) velocity increments ``∫ f^b dt`` per interval, body axes, m/s.
    dt_s : IMU interval, s.
    dtheta_prev_b_rad, dv_prev_b_mps : (R, 3) the increments of the interval before the first,
        for the coning and sculling corrections; zero (a start from rest of the algorithm) if None.

    Returns
    -------
    NavState
        The state after the ``T`` intervals (a new object; the input is not changed).
    """
    R = state.runs
    dth = _as_increments(dtheta_b_rad, R, "dtheta_b_rad")
    dv = _as_increments(dv_b_mps, R, "dv_b_mps")
    if dth.shape != dv.shape:
        raise ValueError(f"dtheta_b_rad {dth.shape} and dv_b_mps {dv.shape} differ in shape")
    prev_th = np.zeros((R, 3)) if dtheta_prev_b_rad is None else np.array(dtheta_prev_b_rad, float)
    prev_v = np.zeros((R, 3)) if dv_prev_b_mps is None else np.array(dv_prev_b_mps, float)
    lat, lon, h = state.lat_rad.copy(), state.lon_rad.copy(), state.h_m.copy()
    v, q = state.v_n_mps.copy(), state.q_nb.copy()
    mechanize_in_place(lat, lon, h, v, q, dth, dv, prev_th, prev_v, float(dt_s), np.zeros((R, 3)))
    return NavState(lat, lon, h, v, q)
