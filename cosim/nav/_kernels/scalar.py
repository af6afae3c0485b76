"""The one scalar earth-model, rotation and small-matrix helper set of every ``cosim.nav`` kernel.

Scalar forms of ``cosim.geo`` for numba (``inline="always"``: they compile into their callers,
so a kernel's arithmetic is the same whichever kernel calls them). The constants are
``cosim.geo``'s (WGS-84 and Somigliana's normal gravity, one definition); the tests check every
helper against its ``cosim.geo`` counterpart.

These helpers compile into kernels of other files, which therefore declare this module's
digest in ``NUMBA_DEPENDS`` (package docstring).

References: Groves, 2nd ed. (2013) eq. 2.105–2.106 (radii), 2.134–2.139 (normal gravity), 5.41,
5.44 (earth and transport rate), 2.34 and 6.x (quaternions, Hamilton, scalar first).
"""

from __future__ import annotations

import math

import numba

from cosim import geo

NUMBA_DEPENDS = {"cosim.geo": "87714c70f6430633"}

_A, _E2, _F, _WIE = geo.A_M, geo.E2, geo.F, geo.OMEGA_IE_RADPS
_GE, _K, _M = geo.GAMMA_EQUATOR_MPS2, geo.SOMIGLIANA_K, geo.M_GRAVITY


# --- earth model -------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def radii(sl):  # noqa: ANN001, ANN201
    """Meridian and transverse radii ``(R_N, R_E)`` [m] from sin(lat) (Groves eq. 2.105–2.106)."""
    d = 1.0 - _E2 * sl * sl
    sd = math.sqrt(d)
    return _A * (1.0 - _E2) / (d * sd), _A / sd


@numba.njit(cache=True, inline="always")
def normal_gravity(sl, h):  # noqa: ANN001, ANN201
    """Somigliana normal gravity with the height series [m/s²] (``geo.normal_gravity``)."""
    s2 = sl * sl
    g0 = _GE * (1.0 + _K * s2) / math.sqrt(1.0 - _E2 * s2)
    return g0 * (1.0 - 2.0 / _A * (1.0 + _F * (1.0 - 2.0 * s2) + _M) * h + 3.0 * h * h / (_A * _A))


@numba.njit(cache=True, inline="always")
def earth_rate_n(sl, cl):  # noqa: ANN001, ANN201
    """``ω_ie^n = ω_e [cos L, 0, −sin L]`` [rad/s]: its north and down parts (Groves eq. 5.41)."""
    return _WIE * cl, -_WIE * sl


@numba.njit(cache=True, inline="always")
def transport_rate_n(v_n, v_e, sl, cl, r_n, r_e, h):  # noqa: ANN001, ANN201
    """``ω_en^n = [v_E/(R_E+h), −v_N/(R_N+h), −v_E tan L/(R_E+h)]`` [rad/s] (Groves eq. 5.44)."""
    return v_e / (r_e + h), -v_n / (r_n + h), -v_e * sl / cl / (r_e + h)


# --- vectors, quaternions, 3 × 3 matrices ------------------------------------------------------


@numba.njit(cache=True, inline="always")
def cross(a0, a1, a2, b0, b1, b2):  # noqa: ANN001, ANN201
    """``a × b``."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True, inline="always")
def rotvec_to_quat(p0, p1, p2):  # noqa: ANN001, ANN201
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
def quat_multiply(a0, a1, a2, a3, b0, b1, b2, b3):  # noqa: ANN001, ANN201
    """Hamilton product ``a ⊗ b`` of scalar-first quaternions."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@numba.njit(cache=True, inline="always")
def quat_normalize(q0, q1, q2, q3):  # noqa: ANN001, ANN201
    """``q / |q|``."""
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    return q0 / n, q1 / n, q2 / n, q3 / n


@numba.njit(cache=True, inline="always")
def quat_to_dcm(q0, q1, q2, q3, C):  # noqa: ANN001, ANN201
    """``C (3, 3) = C_nb(q)`` in place (``geo.quat_to_dcm``)."""
    C[0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    C[0, 1] = 2 * (q1 * q2 - q0 * q3)
    C[0, 2] = 2 * (q1 * q3 + q0 * q2)
    C[1, 0] = 2 * (q1 * q2 + q0 * q3)
    C[1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    C[1, 2] = 2 * (q2 * q3 - q0 * q1)
    C[2, 0] = 2 * (q1 * q3 - q0 * q2)
    C[2, 1] = 2 * (q2 * q3 + q0 * q1)
    C[2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3


@numba.njit(cache=True, inline="always")
def quat_rotate(q0, q1, q2, q3, b0, b1, b2):  # noqa: ANN001, ANN201
    """``C_nb(q) b``: the rows of :func:`quat_to_dcm` times ``b``."""
    return (
        (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * b0
        + 2 * (q1 * q2 - q0 * q3) * b1
        + 2 * (q1 * q3 + q0 * q2) * b2,
        2 * (q1 * q2 + q0 * q3) * b0
        + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * b1
        + 2 * (q2 * q3 - q0 * q1) * b2,
        2 * (q1 * q3 - q0 * q2) * b0
        + 2 * (q2 * q3 + q0 * q1) * b1
        + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * b2,
    )


@numba.njit(cache=True, inline="always")
def inverse3(S, Si):  # noqa: ANN001, ANN201
    """``Si = S⁻¹`` of a 3 × 3 ``S`` by its adjugate; False (Si untouched) if ``det S ≤ 0``."""
    c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
    c01 = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
    c02 = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
    det = S[0, 0] * c00 + S[0, 1] * c01 + S[0, 2] * c02
    if not det > 0.0:
        return False
    Si[0, 0], Si[1, 0], Si[2, 0] = c00 / det, c01 / det, c02 / det
    Si[0, 1] = (S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]) / det
    Si[1, 1] = (S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]) / det
    Si[2, 1] = (S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]) / det
    Si[0, 2] = (S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]) / det
    Si[1, 2] = (S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]) / det
    Si[2, 2] = (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) / det
    return True
