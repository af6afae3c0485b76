"""The final approach segment (FAS): data block, approach frame, deviations and alert limits.

The approach frame ``a`` is the DO-253 one (Annex 10 App. B 3.6.5.5.1): a Cartesian frame in the
local level tangent plane at the LTP/FTP, x along the FAS course (forward, so negative before the
threshold), y cross track positive *left*, z up. The glide path is the straight line through the
GPIP at the glide path angle in that frame, so the earth's curvature (≈ 38 m at 12 NM) is part of
the geometry, as it is for a real GLS receiver.

References: ICAO Annex 10 Vol. I Att. D Table D-1 (FAS data block), App. B Tables B-68/B-69
(CAT I alert-limit scaling, 3.6.5.6).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import geo

if TYPE_CHECKING:
    from cosim.scenario import ApproachConfig

Array = NDArray[np.float64]

FT_M = 0.3048
GARP_BEYOND_FPAP_M = 305.0  # GNSS azimuth reference point, Annex 10 Att. D 7.5
VERTICAL_DOT_DEG = 0.35  # one dot of vertical deviation about the GPIP (flight issue)


@dataclass(frozen=True)
class Fas:
    """FAS data block in SI (Annex 10 Att. D Table D-1). Heights are WGS-84 ellipsoidal."""

    ltp_lat_rad: float
    ltp_lon_rad: float
    ltp_h_m: float
    fpap_lat_rad: float
    fpap_lon_rad: float
    gpa_rad: float
    tch_m: float
    course_width_m: float
    fasval_m: float
    faslal_m: float

    @classmethod
    def from_config(cls, approach: ApproachConfig) -> Fas:
        """From the scenario's ``[approach]`` section (degrees and metres)."""
        return cls(
            ltp_lat_rad=np.radians(approach.ltp_lat_deg),
            ltp_lon_rad=np.radians(approach.ltp_lon_deg),
            ltp_h_m=float(approach.ltp_h_m),
            fpap_lat_rad=np.radians(approach.fpap_lat_deg),
            fpap_lon_rad=np.radians(approach.fpap_lon_deg),
            gpa_rad=np.radians(approach.glide_path_angle_deg),
            tch_m=float(approach.tch_m),
            course_width_m=float(approach.course_width_m),
            fasval_m=float(approach.fasval_m),
            faslal_m=float(approach.faslal_m),
        )

    @property
    def _fpap_n_m(self) -> Array:
        return geo.lla_to_ned(
            self.fpap_lat_rad,
            self.fpap_lon_rad,
            self.ltp_h_m,
            self.ltp_lat_rad,
            self.ltp_lon_rad,
            self.ltp_h_m,
        )

    @property
    def course_rad(self) -> float:
        """True course of the FAS, LTP -> FPAP in the tangent plane at the LTP (landing direction)."""
        r = self._fpap_n_m
        return float(np.arctan2(r[1], r[0]) % (2 * np.pi))

    @property
    def ltp_to_fpap_m(self) -> float:
        """Horizontal distance LTP -> FPAP (about the runway length)."""
        return float(np.hypot(*self._fpap_n_m[:2]))

    @property
    def gpip_beyond_ltp_m(self) -> float:
        """Along-track distance from the LTP to the glide path intercept point."""
        return self.tch_m / np.tan(self.gpa_rad)


def approach_to_ned_matrix(fas: Fas) -> Array:
    """``C_na (3, 3)``: approach-frame vectors to NED at the LTP."""
    c, s = np.cos(fas.course_rad), np.sin(fas.course_rad)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def lla_to_approach(fas: Fas, lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike) -> Array:
    """Geodetic position -> approach-frame position ``r_a_m (..., 3)`` relative to the LTP."""
    r_n = geo.lla_to_ned(lat_rad, lon_rad, h_m, fas.ltp_lat_rad, fas.ltp_lon_rad, fas.ltp_h_m)
    return r_n @ approach_to_ned_matrix(fas)  # C_an = C_naᵀ, applied on the last axis


def approach_to_lla(fas: Fas, r_a_m: ArrayLike) -> tuple[Array, Array, Array]:
    """Approach-frame position -> ``(lat_rad, lon_rad, h_m)``."""
    r_n = np.asarray(r_a_m, dtype=np.float64) @ approach_to_ned_matrix(fas).T
    return geo.ned_to_lla(r_n, fas.ltp_lat_rad, fas.ltp_lon_rad, fas.ltp_h_m)


@dataclass(frozen=True)
class Deviations:
    """Where the aircraft is against the FAS; arrays of the input's shape.

    ``dist_to_ltp_m`` is the along-track distance still to go to the LTP (negative past it);
    ``h_above_ltp_m`` the height above the LTP in the approach frame; ``vert_dev_m`` the height
    above the glide path; ``xtrack_dev_m`` the distance right of the course; the angular deviations
    are about the GPIP (vertical) and the GARP (lateral); ``vert_dot_m`` / ``xtrack_dot_m`` are the
    metres of one dot at that distance (0.35° vertical; a quarter of the course width at the
    threshold, splayed from the GARP, lateral).
    """

    dist_to_ltp_m: Array
    h_above_ltp_m: Array
    vert_dev_m: Array
    xtrack_dev_m: Array
    vert_dev_deg: Array
    xtrack_dev_deg: Array
    vert_dot_m: Array
    xtrack_dot_m: Array


def deviations(fas: Fas, lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike) -> Deviations:
    """GLS deviations of a position from the FAS path."""
    r_a = lla_to_approach(fas, lat_rad, lon_rad, h_m)
    dist = -r_a[..., 0]
    up = r_a[..., 2]
    to_gpip = dist + fas.gpip_beyond_ltp_m
    to_garp = dist + fas.ltp_to_fpap_m + GARP_BEYOND_FPAP_M
    garp_at_ltp = fas.ltp_to_fpap_m + GARP_BEYOND_FPAP_M
    vert_dev, right = linear_deviations_m(fas, r_a)
    return Deviations(
        dist_to_ltp_m=dist,
        h_above_ltp_m=up,
        vert_dev_m=vert_dev,
        xtrack_dev_m=right,
        vert_dev_deg=np.degrees(np.arctan2(up, to_gpip) - fas.gpa_rad),
        xtrack_dev_deg=np.degrees(np.arctan2(right, to_garp)),
        vert_dot_m=np.abs(to_gpip) * np.tan(np.radians(VERTICAL_DOT_DEG)),
        xtrack_dot_m=fas.course_width_m / 4.0 * to_garp / garp_at_ltp,
    )


def linear_deviations_m(fas: Fas, r_a_m: Array) -> tuple[Array, Array]:
    """``(vert_dev_m, xtrack_dev_m)`` of :func:`deviations` at the approach-frame position
    ``r_a_m (..., 3)`` (:func:`lla_to_approach`): the height above the glide path, the distance
    right of the course."""
    to_gpip = -r_a_m[..., 0] + fas.gpip_beyond_ltp_m
    return r_a_m[..., 2] - to_gpip * np.tan(fas.gpa_rad), -r_a_m[..., 1]


def path_point(
    fas: Fas, dist_to_ltp_m: ArrayLike, h_offset_m: ArrayLike = 0.0
) -> tuple[Array, Array, Array]:
    """The point on the glide path ``dist_to_ltp_m`` before the LTP, raised by ``h_offset_m``."""
    d = np.asarray(dist_to_ltp_m, dtype=np.float64)
    up = (d + fas.gpip_beyond_ltp_m) * np.tan(fas.gpa_rad) + np.asarray(h_offset_m)
    return approach_to_lla(fas, np.stack([-d, np.zeros_like(d), up + 0 * d], axis=-1))


def cat1_alert_limits(
    fas: Fas, dist_to_ltp_m: ArrayLike, h_above_ltp_m: ArrayLike
) -> tuple[Array, Array]:
    """CAT I (GAST C) ``(val_m, lal_m)`` scaled with height and distance.

    Annex 10 App. B Tables B-68 (LAL vs D) and B-69 (VAL vs H in feet), 3.6.5.6. Below the
    tables' first rows (D ≤ 291 m, H ≤ 100 ft) the limits stay at FASLAL / FASVAL.
    """
    d = np.asarray(dist_to_ltp_m, dtype=np.float64)
    h_ft = np.asarray(h_above_ltp_m, dtype=np.float64) / FT_M
    lal = np.where(
        d <= 873.0,
        fas.faslal_m,
        np.where(d <= 7500.0, 0.0044 * d + fas.faslal_m - 3.85, fas.faslal_m + 29.15),
    )
    val = np.where(
        h_ft <= 200.0,
        fas.fasval_m,
        np.where(h_ft <= 1340.0, 0.02925 * h_ft + fas.fasval_m - 5.85, fas.fasval_m + 33.35),
    )
    return val, lal
