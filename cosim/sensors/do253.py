"""DO-253 / Annex 10 GBAS airborne error model and protection levels, as pure functions.

Per satellite the error budget σ_i² = σ²_pr_gnd + σ²_tropo + σ²_pr_air + σ²_iono (ground accuracy
designator, troposphere, airborne accuracy designator with multipath, ionosphere); the weighted
least-squares projection S in the approach frame; σ_vert / σ_lat with the glide-path term; the
fault-free (H0) and single-reference-receiver-fault (H1) protection levels with the K multipliers.
Arrays broadcast over leading axes (epochs ``T``, satellites ``N``, receivers ``M``).

References: ICAO Annex 10 Vol. I App. B 3.6.5.5 (error budget, projection, protection levels),
3.6.7.1.1.1 Table B-74 (GAD); Att. D 7.5 / RTCA DO-253 (AAD, multipath).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.authorities import K_FFMD, K_MD

Array = NDArray[np.float64]

__all__ = ["K_FFMD", "K_MD"]  # the CAT I K multipliers (cosim.authorities), used with the PLs
# GAD (a0 m, a1 m, θ0 deg, a2 m), Annex 10 App. B Table B-74; GAD C has two elevation ranges
GAD_COEFFICIENTS = {
    "A": (0.50, 1.65, 14.3, 0.08),
    "B": (0.16, 1.07, 15.5, 0.08),
    "C": (0.15, 0.84, 15.5, 0.04),
}
_GAD_C_LOW = (0.24, 0.0, 15.5, 0.04)  # 5° ≤ θ ≤ 35°
_GAD_C_SPLIT_RAD = np.deg2rad(35.0)
# AAD receiver noise (a0 m, a1 m, θ0 deg), Att. D 7.5 / DO-253; airframe multipath (DO-229 curve)
AAD_COEFFICIENTS = {"A": (0.15, 0.43, 6.9), "B": (0.11, 0.13, 4.0)}
_MULTIPATH = (0.13, 0.53, 10.0)
# Ionosphere thin-shell model (App. B 3.6.5.5.1.1)
IONO_EARTH_RADIUS_M = 6378.1363e3
IONO_SHELL_HEIGHT_M = 350e3
MIN_SATS_H0 = 4  # a position solution
MIN_SATS_H1 = 5  # H1 level formed only with a redundant satellite (a fault of one satellite must be detectable: one more than a position needs)


def check_choice(name: str, value: Any, allowed: Any) -> None:
    if value not in allowed:
        raise ValueError(f"gbas.{name} = {value!r}: allowed {', '.join(map(str, allowed))}")


# --- error model (σ per satellite) -----------------------------------------------------------


def _ramp(el_rad: Array, a0: float, a1: float, theta0_deg: float) -> Array:
    return a0 + a1 * np.exp(-np.rad2deg(el_rad) / theta0_deg)


def sigma_pr_gnd_rx_m(el_rad: ArrayLike, gad: str) -> tuple[Array, Array]:
    """The two terms of the GAD curve: per-receiver ``a0 + a1·e^(−θ/θ0)`` and common ``a2``, m."""
    check_choice("gad", gad, GAD_COEFFICIENTS)
    el = np.asarray(el_rad, dtype=np.float64)
    rx, a2 = _ramp(el, *GAD_COEFFICIENTS[gad][:3]), np.full_like(el, GAD_COEFFICIENTS[gad][3])
    if gad == "C":
        low = el <= _GAD_C_SPLIT_RAD
        rx = np.where(low, _ramp(el, *_GAD_C_LOW[:3]), rx)
        a2 = np.where(low, _GAD_C_LOW[3], a2)
    return rx, a2


def sigma_pr_gnd_m(el_rad: ArrayLike, gad: str, m_receivers: int) -> Array:
    """Ground accuracy ``σ_pr_gnd = sqrt((a0 + a1·e^(−θ/θ0))²/M + a2²)``, m (Table B-74).

    Parameters
    ----------
    el_rad : elevation, rad, any shape.
    gad : ground accuracy designator "A", "B" or "C".
    m_receivers : number of reference receivers M (1–4).
    """
    check_choice("reference_receivers", m_receivers, K_FFMD)
    rx, a2 = sigma_pr_gnd_rx_m(el_rad, gad)
    return np.sqrt(rx**2 / m_receivers + a2**2)


def sigma_pr_air_m(el_rad: ArrayLike, aad: str) -> Array:
    """Airborne accuracy ``σ_pr_air = sqrt(σ_noise² + σ_multipath²)``, m (Att. D 7.5, DO-253).

    ``σ_noise = a0 + a1·e^(−θ/θ0)`` by AAD "A" or "B"; ``σ_multipath = 0.13 + 0.53·e^(−θ/10°)``.
    """
    check_choice("aad", aad, AAD_COEFFICIENTS)
    el = np.asarray(el_rad, dtype=np.float64)
    return np.hypot(_ramp(el, *AAD_COEFFICIENTS[aad]), _ramp(el, *_MULTIPATH))


def sigma_tropo_m(
    el_rad: ArrayLike, dh_m: ArrayLike, sigma_n: float, scale_height_m: float
) -> Array:
    """Residual troposphere ``σ_N·h0·1e-6/sqrt(0.002 + sin²θ)·(1 − e^(−Δh/h0))``, m.

    App. B 3.6.5.3. ``dh_m``: aircraft height above the GBAS reference point (the magnitude is
    used, so a wheel-height below the reference point gives a small positive σ).
    """
    el = np.asarray(el_rad, dtype=np.float64)
    dh = np.abs(np.asarray(dh_m, dtype=np.float64))
    return (
        sigma_n
        * scale_height_m
        * 1e-6
        / np.sqrt(0.002 + np.sin(el) ** 2)
        * (1.0 - np.exp(-dh / scale_height_m))
    )


def iono_obliquity(el_rad: ArrayLike) -> Array:
    """Thin-shell obliquity ``F_pp = [1 − (R_e·cosθ/(R_e + h_I))²]^(−1/2)`` (3.6.5.5.1.1)."""
    c = IONO_EARTH_RADIUS_M * np.cos(np.asarray(el_rad, dtype=np.float64))
    return 1.0 / np.sqrt(1.0 - (c / (IONO_EARTH_RADIUS_M + IONO_SHELL_HEIGHT_M)) ** 2)


def sigma_iono_m(
    el_rad: ArrayLike,
    x_air_m: ArrayLike,
    v_air_mps: ArrayLike,
    sigma_vig_mpm: float,
    tau_s: float,
) -> Array:
    """Residual ionosphere ``F_pp·σ_vig·(x_air + 2·τ·v_air)``, m (3.6.5.5.1.1).

    Parameters
    ----------
    el_rad : elevation, rad.
    x_air_m : slant range aircraft – GBAS reference point, m (broadcasts against ``el_rad``).
    v_air_mps : horizontal approach speed, m/s.
    sigma_vig_mpm : vertical ionospheric gradient σ, m/m (4 mm/km = 4e-6).
    tau_s : carrier smoothing time constant, s (100).
    """
    dist = np.asarray(x_air_m) + 2.0 * tau_s * np.asarray(v_air_mps)
    return iono_obliquity(el_rad) * sigma_vig_mpm * dist


# --- weighted least squares in the approach frame ----------------------------------------------


def approach_design_matrix(el_rad: ArrayLike, az_rad: ArrayLike, course_rad: float) -> Array:
    """Rows ``G_i = [−cosθ·cosAz, −cosθ·sinAz, −sinθ, 1]`` in the approach frame, ``(..., N, 4)``.

    ``az_rad`` is clockwise from north; the approach azimuth, counter-clockwise from the course
    (x forward, y left), is ``course − az`` (App. B 3.6.5.5.1.1). Elevation and azimuth are taken
    in the aircraft's local level; the meridian convergence to the LTP's (0.26° at 22 km out)
    rotates the error by < 0.5 % and is neglected.
    """
    el = np.asarray(el_rad, dtype=np.float64)
    az_a = course_rad - np.asarray(az_rad, dtype=np.float64)
    ce = np.cos(el)
    return np.stack([-ce * np.cos(az_a), -ce * np.sin(az_a), -np.sin(el), np.ones_like(el)], -1)


def weighted_projection(
    G: ArrayLike, sigma_m: ArrayLike, used: ArrayLike
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Weighted least-squares ``S = (GᵀWG)⁻¹GᵀW`` with ``W⁻¹ = diag(σ_i²)`` over used satellites.

    Parameters
    ----------
    G : ``(T, N, 4)`` design matrix rows (x, y, up, clock).
    sigma_m : ``(T, N)`` σ_i, m (finite where used).
    used : ``(T, N)`` bool, the satellites in the solution (others get zero weight).

    Returns
    -------
    S : ``(T, 4, N)``, m of position (x, y, up) and clock per m of pseudorange; zero columns for
        unused satellites and all zero where the solution does not exist.
    P : ``(T, 4, 4)`` ``(GᵀWG)⁻¹``, m²; NaN where the solution does not exist.
    solvable : ``(T,)`` at least 4 used satellites and a regular ``GᵀWG``.
    """
    G = np.asarray(G, dtype=np.float64)
    used = np.asarray(used, dtype=bool)
    w = np.where(used, 1.0 / np.where(used, np.asarray(sigma_m), 1.0) ** 2, 0.0)
    GtW = np.swapaxes(G, -1, -2) * w[..., None, :]  # (T, 4, N)
    A = GtW @ G  # GᵀWG
    solvable = (used.sum(axis=-1) >= MIN_SATS_H0) & (np.linalg.cond(A) < 1e12)
    A = np.where(solvable[:, None, None], A, np.eye(4))
    P = np.linalg.inv(A)
    S = np.where(solvable[:, None, None], P @ GtW, 0.0)
    return S, np.where(solvable[:, None, None], P, np.nan), solvable


def vertical_lateral_rows(S: ArrayLike, gpa_rad: float) -> tuple[Array, Array]:
    """``s_vert,i = s_v,i + s_x,i·tan(GPA)`` and ``s_lat,i = s_y,i`` (3.6.5.5.1.1), ``(T, N)``."""
    S = np.asarray(S, dtype=np.float64)
    return S[..., 2, :] + S[..., 0, :] * np.tan(gpa_rad), S[..., 1, :]


def projected_sigma_m(s_row: ArrayLike, sigma_m: ArrayLike) -> Array:
    """``sqrt(Σ_i s_i²·σ_i²)`` over the satellite axis (σ_vert, σ_lat), m, ``(T,)``."""
    s = np.asarray(s_row, dtype=np.float64)
    return np.sqrt(np.sum(s**2 * np.nan_to_num(np.asarray(sigma_m)) ** 2, axis=-1))


def protection_levels_h0(
    sigma_vert_m: ArrayLike, sigma_lat_m: ArrayLike, k_ffmd: float
) -> tuple[Array, Array]:
    """Fault-free ``VPL_H0 = K_ffmd·σ_vert``, ``LPL_H0 = K_ffmd·σ_lat``, m (3.6.5.5.1.1)."""
    return k_ffmd * np.asarray(sigma_vert_m), k_ffmd * np.asarray(sigma_lat_m)


def b_values_m(prc_rx_m: ArrayLike) -> Array:
    """``B_i,j = PRC_i − (1/U_i)·Σ_{k≠j} PRC_i,k`` with ``U_i = M − 1`` (3.6.5.5.1.2).

    ``prc_rx_m``: ``(..., N, M)`` correction of each satellite by each reference receiver, m;
    ``PRC_i`` is the mean over the M receivers. Returns B of the same shape, m.
    """
    prc = np.asarray(prc_rx_m, dtype=np.float64)
    m = prc.shape[-1]
    total = prc.sum(axis=-1, keepdims=True)
    return total / m - (total - prc) / (m - 1)


def sigma2_h1_m2(sigma_gnd_m: ArrayLike, sigma_other2_m2: ArrayLike, m_receivers: int) -> Array:
    """``σ²_i,H1 = (M/U)·σ²_pr_gnd + σ²_tropo + σ²_pr_air + σ²_iono`` with ``U = M − 1``, m²."""
    g = np.asarray(sigma_gnd_m, dtype=np.float64)
    return m_receivers / (m_receivers - 1) * g**2 + np.asarray(sigma_other2_m2)


def protection_levels_h1(
    s_vert: ArrayLike, s_lat: ArrayLike, b_m: ArrayLike, sigma2_h1: ArrayLike, k_md: float
) -> tuple[Array, Array]:
    """``VPL_H1 = max_j(|B_j,vert| + K_md·sqrt(Σ s_vert,i²·σ²_i,H1))``, LPL_H1 with s_lat, m.

    Parameters
    ----------
    s_vert, s_lat : ``(T, N)`` projection rows.
    b_m : ``(T, N, M)`` B-values of each satellite for each reference receiver j, m.
    sigma2_h1 : ``(T, N)`` σ²_i,H1, m² (any value where the s rows are zero).
    k_md : missed-detection multiplier for M receivers.
    """
    sv, sl = np.asarray(s_vert), np.asarray(s_lat)
    b = np.asarray(b_m, dtype=np.float64)
    s2 = np.nan_to_num(np.asarray(sigma2_h1))
    b_vert = np.abs(np.einsum("tn,tnj->tj", sv, b)).max(axis=-1)  # max_j |Σ_i s_vert,i B_i,j|
    b_lat = np.abs(np.einsum("tn,tnj->tj", sl, b)).max(axis=-1)
    return (
        b_vert + k_md * np.sqrt(np.sum(sv**2 * s2, axis=-1)),
        b_lat + k_md * np.sqrt(np.sum(sl**2 * s2, axis=-1)),
    )
