"""WGS-84 geodesy, local frames, normal gravity and rotations — the ground floor.

Everything is vectorised over leading axes: scalars, ``(T,)`` or ``(R, T)`` latitudes, ``(..., 3)``
vectors and ``(..., 3, 3)`` matrices. Frames and conventions are those of ``cosim`` (package
docstring): ``C_ab`` maps frame b to frame a, quaternions are Hamilton and scalar first.

References: NIMA TR8350.2 (WGS-84); Groves, 2nd ed. (2013), ch. 2 (frames, radii, gravity
eq. 2.134–2.142), ch. 5 (rotation vectors).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# WGS-84 (NIMA TR8350.2)
A_M = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
B_M = A_M * (1.0 - F)
OMEGA_IE_RADPS = 7.292115e-5
GM_M3PS2 = 3.986004418e14
G0_MPS2 = 9.80665  # standard gravity: the g and mg of sensor specifications (not normal gravity)

# Somigliana normal gravity (NIMA TR8350.2 ch. 4): equatorial and polar normal gravity, Somigliana's
# constant k = b γ_p / (a γ_e) − 1 as published (the defining values give it to 6e-12 only), and
# m = ω² a² b / GM. The one definition: the numba kernels take these too (cosim.nav._kernels).
GAMMA_EQUATOR_MPS2 = 9.7803253359
GAMMA_POLE_MPS2 = 9.8321849378
SOMIGLIANA_K = 0.00193185265241
M_GRAVITY = OMEGA_IE_RADPS**2 * A_M**2 * B_M / GM_M3PS2


def _f(x: ArrayLike) -> Array:
    return np.asarray(x, dtype=np.float64)


# --- positions -------------------------------------------------------------------------------


def lla_to_ecef(lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike) -> Array:
    """Geodetic latitude, longitude, ellipsoidal height -> ECEF position ``r_e_m (..., 3)``."""
    lat, lon, h = _f(lat_rad), _f(lon_rad), _f(h_m)
    sl, cl = np.sin(lat), np.cos(lat)
    r_e = A_M / np.sqrt(1.0 - E2 * sl**2)
    return np.stack(
        [(r_e + h) * cl * np.cos(lon), (r_e + h) * cl * np.sin(lon), (r_e * (1.0 - E2) + h) * sl],
        axis=-1,
    )


def ecef_to_lla(r_e_m: ArrayLike) -> tuple[Array, Array, Array]:
    """ECEF position ``(..., 3)`` -> ``(lat_rad, lon_rad, h_m)``.

    Bowring's initial value refined by three fixed-point steps; better than 1e-9 m from the
    earth's surface to GPS orbit, poles included.
    """
    r = _f(r_e_m)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    ep2 = E2 / (1.0 - E2)
    theta = np.arctan2(z * A_M, p * B_M)
    lat = np.arctan2(z + ep2 * B_M * np.sin(theta) ** 3, p - E2 * A_M * np.cos(theta) ** 3)
    for _ in range(3):  # fixed point on L; h from the formula that is exact at every latitude
        sl, cl = np.sin(lat), np.cos(lat)
        n = A_M / np.sqrt(1.0 - E2 * sl**2)
        h = p * cl + z * sl - A_M**2 / n
        lat = np.arctan2(z, p * (1.0 - E2 * n / (n + h)))
    sl, cl = np.sin(lat), np.cos(lat)
    h = p * cl + z * sl - A_M * np.sqrt(1.0 - E2 * sl**2)
    return lat, lon, h


def ecef_to_ned_matrix(lat_rad: ArrayLike, lon_rad: ArrayLike) -> Array:
    """The DCM ``C_ne (..., 3, 3)`` mapping ECEF vectors to the local NED frame."""
    lat, lon = _f(lat_rad), _f(lon_rad)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    z = np.zeros_like(sl * so)
    return np.stack(
        [
            np.stack([-sl * co, -sl * so, cl + z], axis=-1),
            np.stack([-so + z, co + z, z], axis=-1),
            np.stack([-cl * co, -cl * so, -sl + z], axis=-1),
        ],
        axis=-2,
    )


def ecef_to_ned(
    r_e_m: ArrayLike, lat0_rad: ArrayLike, lon0_rad: ArrayLike, h0_m: ArrayLike
) -> Array:
    """ECEF position -> NED position ``r_n_m (..., 3)`` relative to the reference point."""
    d = _f(r_e_m) - lla_to_ecef(lat0_rad, lon0_rad, h0_m)
    return np.einsum("...ij,...j->...i", ecef_to_ned_matrix(lat0_rad, lon0_rad), d)


def ned_to_ecef(
    r_n_m: ArrayLike, lat0_rad: ArrayLike, lon0_rad: ArrayLike, h0_m: ArrayLike
) -> Array:
    """NED position relative to the reference point -> ECEF position ``(..., 3)``."""
    C_ne = ecef_to_ned_matrix(lat0_rad, lon0_rad)
    return lla_to_ecef(lat0_rad, lon0_rad, h0_m) + np.einsum("...ji,...j->...i", C_ne, _f(r_n_m))


def lla_to_ned(
    lat_rad: ArrayLike,
    lon_rad: ArrayLike,
    h_m: ArrayLike,
    lat0_rad: ArrayLike,
    lon0_rad: ArrayLike,
    h0_m: ArrayLike,
) -> Array:
    """Geodetic position -> NED position ``(..., 3)`` relative to the reference point."""
    return ecef_to_ned(lla_to_ecef(lat_rad, lon_rad, h_m), lat0_rad, lon0_rad, h0_m)


def ned_to_lla(
    r_n_m: ArrayLike, lat0_rad: ArrayLike, lon0_rad: ArrayLike, h0_m: ArrayLike
) -> tuple[Array, Array, Array]:
    """NED position relative to the reference point -> ``(lat_rad, lon_rad, h_m)``."""
    return ecef_to_lla(ned_to_ecef(r_n_m, lat0_rad, lon0_rad, h0_m))


def ned_offset_to_lla(
    d_n_m: ArrayLike, lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike
) -> tuple[Array, Array, Array]:
    """The point ``d_n_m (..., 3)`` NED from ``(lat, lon, h)`` as ``(lat_rad, lon_rad, h_m)``, to
    first order in ``|d|/R`` (the curvilinear position increment, Groves eq. 2.111 with ``δr``
    for ``v δt``): within ``|d|² (1 + |tan lat|) / R`` of :func:`ned_to_lla` (the meridians
    converge), 36 µm at 10 m at 52° N, for the offsets between two points of one aircraft,
    without ``ecef_to_lla``'s iteration."""
    d, lat, h = _f(d_n_m), _f(lat_rad), _f(h_m)
    r_n, r_e = radii_of_curvature(lat)
    return (
        lat + d[..., 0] / (r_n + h),
        _f(lon_rad) + d[..., 1] / ((r_e + h) * np.cos(lat)),
        h - d[..., 2],
    )


# --- earth model ------------------------------------------------------------------------------


def radii_of_curvature(lat_rad: ArrayLike) -> tuple[Array, Array]:
    """Meridian and transverse radii of curvature ``(R_N_m, R_E_m)`` (Groves eq. 2.105–2.106)."""
    s2 = np.sin(_f(lat_rad)) ** 2
    d = 1.0 - E2 * s2
    return A_M * (1.0 - E2) / d**1.5, A_M / np.sqrt(d)


def normal_gravity(lat_rad: ArrayLike, h_m: ArrayLike) -> Array:
    """Magnitude of WGS-84 normal gravity ``gamma_mps2`` (Somigliana with the height series).

    ``γ0 = γ_e (1 + k sin²L) / sqrt(1 − e² sin²L)`` and
    ``γ = γ0 [1 − 2/a (1 + f (1 − 2 sin²L) + m) h + 3 h²/a²]`` (NIMA TR8350.2 ch. 4; Groves eq. 2.134, 2.139).
    """
    s2 = np.sin(_f(lat_rad)) ** 2
    h = _f(h_m)
    g0 = GAMMA_EQUATOR_MPS2 * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (
        1.0 - 2.0 / A_M * (1.0 + F * (1.0 - 2.0 * s2) + M_GRAVITY) * h + 3.0 * h**2 / A_M**2
    )


def gravity_n(lat_rad: ArrayLike, h_m: ArrayLike) -> Array:
    """Normal gravity vector in NED ``g_n_mps2 (..., 3) = [0, 0, γ]`` (north term neglected)."""
    g = normal_gravity(lat_rad, h_m)
    z = np.zeros_like(g)
    return np.stack([z, z, g], axis=-1)


def earth_rate_n(lat_rad: ArrayLike) -> Array:
    """Earth rotation rate in NED ``w_ie_n_radps (..., 3) = ω_e [cos L, 0, −sin L]``."""
    lat = _f(lat_rad)
    return OMEGA_IE_RADPS * np.stack([np.cos(lat), np.zeros_like(lat), -np.sin(lat)], axis=-1)


def transport_rate_n(lat_rad: ArrayLike, h_m: ArrayLike, v_n_mps: ArrayLike) -> Array:
    """Transport rate ``w_en_n_radps (..., 3)`` (Groves eq. 5.44)."""
    lat, h, v = _f(lat_rad), _f(h_m), _f(v_n_mps)
    R_N, R_E = radii_of_curvature(lat)
    vn, ve = v[..., 0], v[..., 1]
    return np.stack([ve / (R_E + h), -vn / (R_N + h), -ve * np.tan(lat) / (R_E + h)], axis=-1)


# --- rotations --------------------------------------------------------------------------------


def skew(v: ArrayLike) -> Array:
    """Skew-symmetric cross-product matrix ``[v×] (..., 3, 3)``, so that ``[v×] u = v × u``."""
    v = _f(v)
    K = np.zeros((*v.shape[:-1], 3, 3))  # filled element by element: no stacked temporaries
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return K


def euler_to_dcm(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> Array:
    """Aerospace z-y-x Euler angles -> ``C_nb (..., 3, 3)`` (body -> NED)."""
    r, p, y = _f(roll_rad), _f(pitch_rad), _f(yaw_rad)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], -1),
            np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], -1),
            np.stack([-sp, sr * cp, cr * cp], -1),
        ],
        axis=-2,
    )


def dcm_to_euler(C_nb: ArrayLike) -> tuple[Array, Array, Array]:
    """``C_nb (..., 3, 3)`` -> ``(roll_rad, pitch_rad, yaw_rad)``, yaw in (−π, π].

    Pitch uses ``atan2`` of the full row norm, so it stays accurate near ±90°.
    """
    C = _f(C_nb)
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = np.arctan2(-C[..., 2, 0], np.hypot(C[..., 2, 1], C[..., 2, 2]))
    yaw = np.arctan2(C[..., 1, 0], C[..., 0, 0])
    return roll, pitch, yaw


def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion with a non-negative scalar part."""
    u = _f(q)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return np.where(u[..., :1] < 0.0, -u, u)


def quat_multiply(p: ArrayLike, q: ArrayLike) -> Array:
    """Hamilton product ``p ⊗ q`` of scalar-first quaternions ``(..., 4)``."""
    p, q = _f(p), _f(q)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> Array:
    """Conjugate (inverse of a unit quaternion) ``[w, −x, −y, −z]``."""
    return _f(q) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_dcm(q_nb: ArrayLike) -> Array:
    """Unit quaternion ``q_nb (..., 4)`` -> ``C_nb (..., 3, 3)``."""
    q = _f(q_nb)
    if q.size == 4:  # one quaternion (a single run): Python floats, ~5× faster than 1-element
        return np.array(_dcm_rows(*q.ravel().tolist())).reshape(*q.shape[:-1], 3, 3)
    from cosim._geo_kernels import quat_to_dcm_into  # _dcm_rows element by element

    C = np.empty((*q.shape[:-1], 3, 3))
    quat_to_dcm_into(np.ascontiguousarray(q).reshape(-1, 4), C.reshape(-1, 3, 3))
    return C


def _dcm_rows(w: Any, x: Any, y: Any, z: Any) -> list[list[Any]]:
    """The rows of ``C_nb`` of ``q_nb = [w, x, y, z]``: floats or arrays alike, the same
    operations in the same order (a single run is bit-identical to its row of a batch)."""
    return [
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ]


def dcm_to_quat(C_nb: ArrayLike) -> Array:
    """``C_nb (..., 3, 3)`` -> unit quaternion ``q_nb (..., 4)`` (Shepperd's method, all branches)."""
    C = _f(C_nb)
    tr = C[..., 0, 0] + C[..., 1, 1] + C[..., 2, 2]
    cands = np.stack(
        [
            np.stack(
                [
                    1 + tr,
                    C[..., 2, 1] - C[..., 1, 2],
                    C[..., 0, 2] - C[..., 2, 0],
                    C[..., 1, 0] - C[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    C[..., 2, 1] - C[..., 1, 2],
                    1 + 2 * C[..., 0, 0] - tr,
                    C[..., 0, 1] + C[..., 1, 0],
                    C[..., 0, 2] + C[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    C[..., 0, 2] - C[..., 2, 0],
                    C[..., 0, 1] + C[..., 1, 0],
                    1 + 2 * C[..., 1, 1] - tr,
                    C[..., 1, 2] + C[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    C[..., 1, 0] - C[..., 0, 1],
                    C[..., 0, 2] + C[..., 2, 0],
                    C[..., 1, 2] + C[..., 2, 1],
                    1 + 2 * C[..., 2, 2] - tr,
                ],
                -1,
            ),
        ],
        axis=-2,
    )  # row i is 4 q_i q  (i = w, x, y, z): pick the best-conditioned row
    diag = np.stack(
        [1 + tr, 1 + 2 * C[..., 0, 0] - tr, 1 + 2 * C[..., 1, 1] - tr, 1 + 2 * C[..., 2, 2] - tr],
        -1,
    )
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def euler_to_quat(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> Array:
    """Aerospace z-y-x Euler angles -> ``q_nb (..., 4)``."""
    hr, hp, hy = _f(roll_rad) / 2, _f(pitch_rad) / 2, _f(yaw_rad) / 2
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    return quat_normalize(
        np.stack(
            [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ],
            axis=-1,
        )
    )


def heading_deg(yaw_rad: ArrayLike) -> Array:
    """Yaw (true heading) ``[rad]`` as degrees on ``0 ≤ ψ < 360`` (every table's convention,
    docs/conventions.md)."""
    d = np.mod(np.degrees(np.asarray(yaw_rad, dtype=np.float64)), 360.0)
    return np.where(d >= 360.0, 0.0, d)  # mod of a tiny negative angle rounds up to 360


def quat_to_euler(q_nb: ArrayLike) -> tuple[Array, Array, Array]:
    """``q_nb (..., 4)`` -> ``(roll_rad, pitch_rad, yaw_rad)``."""
    return dcm_to_euler(quat_to_dcm(q_nb))


def rotvec_to_quat(phi_rad: ArrayLike) -> Array:
    """Rotation vector ``(..., 3)`` -> unit quaternion (exact; series below 1e-4 rad)."""
    phi = _f(phi_rad)
    a = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = a / 2
    small = a < 1e-4
    # sin(a/2)/a, with its Taylor series for small angles
    k = np.where(small, 0.5 - a**2 / 48.0, np.sin(half) / np.where(small, 1.0, a))
    return np.concatenate([np.cos(half), k * phi], axis=-1)


def rotvec_to_dcm(phi_rad: ArrayLike) -> Array:
    """Rotation vector ``(..., 3)`` -> DCM, Rodrigues' formula (exact)."""
    phi = _f(phi_rad)
    a = np.linalg.norm(phi, axis=-1)[..., None, None]
    small = a < 1e-4
    safe = np.where(small, 1.0, a)
    s = np.where(small, 1.0 - a**2 / 6.0, np.sin(a) / safe)
    c = np.where(small, 0.5 - a**2 / 24.0, (1.0 - np.cos(a)) / safe**2)
    K = skew(phi)
    return np.eye(3) + s * K + c * (K @ K)
