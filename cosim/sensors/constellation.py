"""GPS constellation geometry: almanacs, satellite positions in ECEF, elevation and azimuth.

Three sources of a constellation, all held as one :class:`Almanac` (arrays per satellite) and
propagated by one Keplerian propagator:

- ``mops_24()``: the RTCA DO-229 ("MOPS") 24-satellite almanac that SBAS/GBAS availability
  studies use, shipped as ``cosim/data/almanac-mops-24sat.yuma.txt`` (the default);
- ``sps_nominal_24()``: the nominal 24-slot constellation of the GPS SPS Performance Standard
  (2001, Table 3-1), circular orbits, a = 26 559.7 km, i = 55°, epoch 1993-07-01 00:00Z;
- ``load_yuma(path)``: any almanac in YUMA format.

GPS time comes from ``cosim.timebase`` only (``gps_seconds``). Almanac weeks in YUMA files are
usually modulo 1024; :func:`satellite_positions_ecef` resolves the rollover to the toa nearest to
the requested time (what a receiver does with a 10-bit almanac week).

References: IS-GPS-200, Table 20-IV (user algorithm for ephemeris/almanac, with
``GM = 3.986005e14`` and ``Ω̇e = 7.2921151467e-5``); GPS SPS PS (2001) Table 3-1.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim import geo, timebase
from cosim.errors import InputError

Array = NDArray[np.float64]

# IS-GPS-200 constants for orbit work (they differ in the 7th digit from WGS-84's geo.GM_M3PS2)
GM_GPS_M3PS2 = 3.986005e14
OMEGA_E_GPS_RADPS = 7.2921151467e-5
WEEK_ROLLOVER = 1024
ELEVATION_MASK_MAX_RAD = np.deg2rad(30.0)

# SPS PS 2001 Table 3-1: RAAN per plane, argument of latitude per slot, both at
# 1993-07-01 00:00Z, when the Greenwich hour angle was 279.06°.
_SPS_EPOCH_UTC = datetime(1993, 7, 1, tzinfo=UTC)
_SPS_GHA_DEG = 279.06
_SPS_A_M = 26_559_700.0
_SPS_INC_DEG = 55.0
_SPS_RAAN_DEG = {"A": 272.847, "B": 332.847, "C": 32.847, "D": 92.847, "E": 152.847, "F": 212.847}
_SPS_SLOTS_DEG = {
    "A": (268.126, 161.786, 11.676, 41.806),
    "B": (80.956, 173.336, 309.976, 204.376),
    "C": (111.876, 11.796, 339.666, 241.556),
    "D": (135.226, 265.446, 35.156, 167.356),
    "E": (197.046, 302.596, 66.066, 333.686),
    "F": (238.886, 345.226, 105.206, 135.346),
}


@dataclass(frozen=True)
class Almanac:
    """GPS almanac, one entry per satellite (all arrays ``(N,)``).

    Attributes
    ----------
    prn : PRN numbers.
    health : health word (0 = healthy; others are never used).
    week : almanac reference week (as in the file: 10-bit weeks are resolved at propagation).
    toa_s : time of applicability, seconds of ``week``.
    e : eccentricity.
    i0_rad : inclination.
    omega_dot_radps : rate of right ascension.
    sqrt_a_m05 : square root of the semi-major axis (m^0.5).
    omega0_rad : longitude of the ascending node at the start of ``week``.
    w_rad : argument of perigee.
    m0_rad : mean anomaly at toa.
    af0_s, af1_sps : clock bias and drift (kept, not used by the geometry).
    source : where the almanac came from (file path or table name).
    """

    prn: NDArray[np.int64]
    health: NDArray[np.int64]
    week: NDArray[np.int64]
    toa_s: Array
    e: Array
    i0_rad: Array
    omega_dot_radps: Array
    sqrt_a_m05: Array
    omega0_rad: Array
    w_rad: Array
    m0_rad: Array
    af0_s: Array
    af1_sps: Array
    source: str = ""

    @property
    def n_sats(self) -> int:
        """Number of satellites N."""
        return int(self.prn.size)


# YUMA field label prefixes (lower case) -> Almanac attribute; "Right Ascen at" matches both the
# "at Week" (IS-GPS-200 meaning) and the MOPS file's "at TOA" spelling of the same field.
_YUMA_FIELDS = (
    ("id", "prn"),
    ("health", "health"),
    ("eccentricity", "e"),
    ("time of applicability", "toa_s"),
    ("orbital inclination", "i0_rad"),
    ("rate of right ascen", "omega_dot_radps"),
    ("sqrt(a)", "sqrt_a_m05"),
    ("right ascen at", "omega0_rad"),
    ("argument of perigee", "w_rad"),
    ("mean anom", "m0_rad"),
    ("af0", "af0_s"),
    ("af1", "af1_sps"),
    ("week", "week"),
)
_INT_FIELDS = ("prn", "health", "week")
_HEADER = re.compile(r"^\*+.*almanac", re.IGNORECASE)


def _parse_value(text: str, attr: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{where}: field {attr!r} is not a number: {text!r}") from None
    if not np.isfinite(value) or (attr in _INT_FIELDS and value != int(value)):
        raise InputError(f"{where}: field {attr!r} must be a finite number: {text!r}")
    return value


def _close_block(block: dict[str, float], path: str, line_no: int, out: list) -> None:
    missing = [attr for _, attr in _YUMA_FIELDS if attr not in block]
    if missing:
        raise InputError(
            f"{path}:{line_no}: almanac block truncated, missing {', '.join(missing)} "
            f"(a YUMA block has {len(_YUMA_FIELDS)} fields, ID to week)"
        )
    out.append(block)


def load_yuma(path: str | Path) -> Almanac:
    """Read a YUMA almanac file.

    Parameters
    ----------
    path : the YUMA text file (blocks of 13 ``label: value`` lines, each after a ``****`` header).

    Returns
    -------
    The almanac of every satellite in the file, in file order.

    Raises
    ------
    InputError
        Missing or unreadable file, unknown or non-numeric field, a truncated block (names the
        file and line, ``path:line``), or no satellite at all.
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(f"{p}: cannot read almanac file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not a text almanac file ({exc.reason})") from None
    blocks: list[dict[str, float]] = []
    block: dict[str, float] | None = None
    start = 0
    for n, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if _HEADER.match(line):
            if block is not None:
                _close_block(block, str(p), start, blocks)
            block, start = {}, n
            continue
        label, sep, value = line.partition(":")
        attr = next((a for key, a in _YUMA_FIELDS if label.strip().lower().startswith(key)), None)
        if block is None or not sep or attr is None:
            raise InputError(f"{p}:{n}: not a YUMA almanac line: {raw!r}")
        block[attr] = _parse_value(value.strip(), attr, f"{p}:{n}")
    if block is not None:
        _close_block(block, str(p), start, blocks)
    if not blocks:
        raise InputError(f"{p}:1: no almanac block found (expected '******** Week ... ****')")
    return _almanac_from_columns(
        {attr: [b[attr] for b in blocks] for _, attr in _YUMA_FIELDS}, str(p)
    )


def _almanac_from_columns(cols: dict[str, Any], source: str) -> Almanac:
    arrays: dict[str, Any] = {
        attr: np.asarray(v, dtype=np.int64 if attr in _INT_FIELDS else np.float64)
        for attr, v in cols.items()
    }
    return Almanac(**arrays, source=source)


@functools.cache
def mops_24() -> Almanac:
    """The RTCA DO-229 24-satellite almanac shipped with cosim (the default constellation), read
    once per process (every run's GBAS geometry starts from it: 5 ms of a 0.2 s single run); its
    arrays are read-only, as the one instance is shared."""
    ref = resources.files("cosim") / "data" / "almanac-mops-24sat.yuma.txt"
    with resources.as_file(ref) as path:
        alm = load_yuma(path)
    for value in alm.__dict__.values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return Almanac(**{**alm.__dict__, "source": "mops-24"})


def sps_nominal_24() -> Almanac:
    """The GPS SPS Performance Standard nominal 24-slot constellation as an almanac.

    Circular orbits (e = 0, ω = 0, so M0 = u0), no nodal drift (J2 ignored, about −0.04°/day).
    The node longitude at the epoch, ``RAAN − GHA``, is carried to the start of the GPS week:
    ``Ω0 = RAAN − GHA + Ω̇e·toa`` so that IS-GPS-200's ``Ω = Ω0 − Ω̇e·toa`` at ``tk = 0``.
    """
    week, toa = timebase.gps_time(_SPS_EPOCH_UTC, 0.0)
    raan, u0 = [], []
    for plane, slots in _SPS_SLOTS_DEG.items():
        raan += [_SPS_RAAN_DEG[plane]] * len(slots)
        u0 += list(slots)
    n = len(u0)
    toa_s = float(toa)
    omega0 = np.deg2rad(np.asarray(raan) - _SPS_GHA_DEG) + OMEGA_E_GPS_RADPS * toa_s
    cols: dict[str, Any] = {
        "prn": list(range(1, n + 1)),
        "health": [0] * n,
        "week": [int(week)] * n,
        "toa_s": [toa_s] * n,
        "e": [0.0] * n,
        "i0_rad": [np.deg2rad(_SPS_INC_DEG)] * n,
        "omega_dot_radps": [0.0] * n,
        "sqrt_a_m05": [np.sqrt(_SPS_A_M)] * n,
        "omega0_rad": list(np.mod(omega0, 2.0 * np.pi)),
        "w_rad": [0.0] * n,
        "m0_rad": list(np.deg2rad(u0)),
        "af0_s": [0.0] * n,
        "af1_sps": [0.0] * n,
    }
    return _almanac_from_columns(cols, "sps-24")


def constellation(name_or_path: str, base_dir: Path | None = None) -> Almanac:
    """The almanac the scenario names: ``"mops-24"``, ``"sps-24"`` or a YUMA file path.

    A relative path is taken relative to ``base_dir`` (the scenario file's folder) when given.
    """
    if name_or_path == "mops-24":
        return mops_24()
    if name_or_path == "sps-24":
        return sps_nominal_24()
    p = Path(name_or_path)
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    return load_yuma(p)


def _solve_kepler(m_rad: Array, e: Array) -> Array:
    """Eccentric anomaly E from ``M = E − e sin E`` (8 Newton steps, converged to 1e-15 rad for
    e < 0.1).

    An element whose step left it unchanged is at the iteration's fixed point and keeps it, so
    each step is taken only where the last one moved E (after three or four steps a few elements
    that alternate between neighbouring doubles): the 8 full steps bit for bit, at a third of
    the sines and cosines.
    """
    ecc = np.broadcast_to(e, m_rad.shape).ravel()
    m = m_rad.ravel()
    E = m + ecc * np.sin(m)
    moving = np.arange(E.size)
    for _ in range(8):
        Em, em = E[moving], ecc[moving]
        step = Em - (Em - em * np.sin(Em) - m[moving]) / (1.0 - em * np.cos(Em))
        E[moving] = step
        moving = moving[step != Em]
    return E.reshape(m_rad.shape)


def satellite_positions_ecef(alm: Almanac, t_gps_s: ArrayLike) -> Array:
    """Satellite positions in ECEF at GPS times.

    Parameters
    ----------
    alm : the almanac (N satellites).
    t_gps_s : ``(T,)`` continuous GPS seconds since 1980-01-06 (``timebase.gps_seconds``).

    Returns
    -------
    r_sat_e_m : ``(T, N, 3)`` ECEF positions, m (IS-GPS-200 Table 20-IV, almanac terms only).
    """
    t = np.atleast_1d(np.asarray(t_gps_s, dtype=np.float64))[:, None]  # (T, 1)
    t_oa = alm.week * timebase.SECONDS_PER_WEEK + alm.toa_s  # (N,)
    tk = t - t_oa
    period = WEEK_ROLLOVER * timebase.SECONDS_PER_WEEK
    ambiguous = alm.week < WEEK_ROLLOVER  # 10-bit week: nearest rollover to t
    tk = np.where(ambiguous, tk - np.round(tk / period) * period, tk)
    a = alm.sqrt_a_m05**2
    n0 = np.sqrt(GM_GPS_M3PS2 / a**3)  # mean motion
    E = _solve_kepler(alm.m0_rad + n0 * tk, alm.e)  # Kepler's equation M = E − e sin E
    sin_E, cos_E = np.sin(E), np.cos(E)
    nu = np.arctan2(np.sqrt(1.0 - alm.e**2) * sin_E, cos_E - alm.e)  # true anomaly
    phi = nu + alm.w_rad  # argument of latitude
    r = a * (1.0 - alm.e * cos_E)
    omega = (
        alm.omega0_rad
        + (alm.omega_dot_radps - OMEGA_E_GPS_RADPS) * tk
        - OMEGA_E_GPS_RADPS * alm.toa_s
    )  # corrected longitude of the ascending node
    xp, yp = r * np.cos(phi), r * np.sin(phi)
    ci, si = np.cos(alm.i0_rad), np.sin(alm.i0_rad)
    co, so = np.cos(omega), np.sin(omega)
    return np.stack([xp * co - yp * ci * so, xp * so + yp * ci * co, yp * si], axis=-1)


def elevation_azimuth(
    r_sat_e_m: ArrayLike, lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike
) -> tuple[Array, Array]:
    """Elevation and azimuth of satellites seen from a receiver.

    Parameters
    ----------
    r_sat_e_m : ``(T, N, 3)`` satellite ECEF positions, m.
    lat_rad, lon_rad, h_m : ``(T,)`` receiver geodetic position (rad, rad, ellipsoidal m).

    Returns
    -------
    el_rad : ``(T, N)`` elevation above the local level (geodetic normal), rad, in [−π/2, π/2].
    az_rad : ``(T, N)`` azimuth from true north, clockwise (towards east), rad, in [0, 2π).
    """
    lat, lon, h = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (lat_rad, lon_rad, h_m))
    r_rx = geo.lla_to_ecef(lat, lon, h)  # (T, 3)
    los_e = np.asarray(r_sat_e_m, dtype=np.float64) - r_rx[:, None, :]
    los_n = np.einsum("tij,tnj->tni", geo.ecef_to_ned_matrix(lat, lon), los_e)
    rng_m = np.linalg.norm(los_n, axis=-1)
    el = np.arcsin(np.clip(-los_n[..., 2] / rng_m, -1.0, 1.0))
    az = np.mod(np.arctan2(los_n[..., 1], los_n[..., 0]), 2.0 * np.pi)
    return el, np.where(az >= 2.0 * np.pi, 0.0, az)  # mod of −1e-17 rounds to 2π


def check_mask(mask_rad: float) -> None:
    """Raise :class:`InputError` for an elevation mask outside 0–30° (GAD curves start at 5°)."""
    if not 0.0 <= mask_rad <= ELEVATION_MASK_MAX_RAD:
        raise InputError(
            f"elevation mask {np.rad2deg(mask_rad):.3f} deg is outside the allowed 0-30 deg"
        )


def visible(el_rad: ArrayLike, mask_rad: float) -> NDArray[np.bool_]:
    """Satellites at or above the elevation mask (same shape as ``el_rad``).

    Raises
    ------
    InputError
        A mask outside 0–30° (:func:`check_mask`).
    """
    check_mask(mask_rad)
    return np.asarray(el_rad) >= mask_rad
