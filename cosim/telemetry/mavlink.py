"""The navigator and its sensors as MAVLink 2 messages (MAVLink common.xml).

The co-simulation loop fills one `TelemetryEpoch` per navigator output epoch; `MavlinkEncoder`
turns it into the MAVLink 2 packets an aircraft would send at that instant, each message at its
own configured rate. The messages are those of pymavlink's generated ``common`` dialect (the
``ardupilotmega`` dialect includes it, so ground tools decode them either way), each formed as its
fields and framed into pymavlink's bytes by `cosim.telemetry.framing`; this module knows no
sockets or files (`cosim.telemetry.sinks` does).

Message mapping (MAVLink common.xml, snapshot 2026-07)
------------------------------------------------------
HEARTBEAT (0)
    MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC, armed + auto; system_status ACTIVE, or
    CRITICAL while a protection level exceeds its alert limit.
SYSTEM_TIME (2)
    ``time_unix_usec`` of the simulated instant (scenario epoch + ``t_s``), ``time_boot_ms``
    = ``t_s``: a replay shows the flight's own time.
GLOBAL_POSITION_INT (33)
    navigator lat/lon (degE7), alt MSL (mm), relative_alt = height above the LTP (mm),
    v_n (cm/s, N/E/down), hdg = yaw (cdeg).
ATTITUDE (30), ATTITUDE_QUATERNION (31)
    navigator Euler angles (rad) / ``q_nb`` (q1 = w) and body rates (rad/s).
GPS_RAW_INT (24)
    the latest GBAS fix: fix_type 4 (DGPS) while GBAS is available, 1 (NO_FIX, zero position
    and accuracy) during an outage; ``time_usec`` is the time of that fix (of the message
    during an outage); alt MSL and
    alt_ellipsoid (mm); **h_acc = σ_lat, v_acc = σ_vert, both 1-σ** of the broadcast GBAS error
    model (mm); eph/epv/vel/cog unknown (UINT16_MAX); satellites_visible = satellites used.
HIGHRES_IMU (105)
    one per IMU, extension ``id`` = 0-based IMU index; specific force (m/s²) and angular rate
    (rad/s) in the IMU's axes; ``fields_updated`` = 0x3F (acc + gyro only).
ESTIMATOR_STATUS (230)
    flags: attitude and velocity always; horizontal position relative, and absolute while
    LPL ≤ LAL, as POS_HORIZ_* while GBAS aids it and PRED_POS_HORIZ_* while the navigator coasts
    through an outage (predicted, not aided; MAVLink has no predicted vertical flag, so
    POS_VERT_ABS follows VPL ≤ VAL alone); ACCEL_ERROR while the IMU fault detector alarms.
    pos_horiz_ratio, pos_vert_ratio = the last GBAS fix's horizontal and vertical innovation
    test ratios (ν_hᵀ S_hh⁻¹ ν_h over the χ²(2) gate, ν_D²/S_DD over the χ²(1) gate);
    pos_horiz_accuracy = sqrt(σ_N² + σ_E²), pos_vert_accuracy = σ_D (1-σ, m).
NAMED_VALUE_FLOAT (251)
    no standard MAVLink message carries protection levels, so cosim sends four named values
    (time_boot_ms = ``t_s``): ``"VPL"``, ``"LPL"``, ``"VAL"``, ``"LAL"`` in metres.
STATUSTEXT (253), on events only
    CRITICAL (2) when VPL > VAL or LPL > LAL starts; NOTICE (5) when it ends; WARNING (4) at
    a GBAS outage start; INFO (6) when the GBAS fix returns; ERROR (3) when the IMU fault
    detector alarms or excludes an IMU (a redundant system failed); INFO (6) at stream start.

Rates: a message of rate ``f`` Hz goes out at the first epoch at or after each multiple of
``1/f`` s of simulated time; 0 disables it; rates above the epoch rate give one per epoch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from cosim.scenario import TelemetryConfig
from cosim.telemetry.framing import Fields, frame
from cosim.timebase import unix_time_s

UINT16_UNKNOWN = 65535
SAT_UNKNOWN = 255
HIGHRES_ACC_GYRO_FIELDS = 0x3F  # HIGHRES_IMU_UPDATED_XACC ... ZGYRO
PL_NAMES = ("VPL", "LPL", "VAL", "LAL")  # NAMED_VALUE_FLOAT names, metres
_TIME_EPS_S = 1e-6  # float tolerance of epoch times against rate multiples


class Severity(IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    EMERGENCY = mavlink2.MAV_SEVERITY_EMERGENCY
    ALERT = mavlink2.MAV_SEVERITY_ALERT
    CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL
    ERROR = mavlink2.MAV_SEVERITY_ERROR
    WARNING = mavlink2.MAV_SEVERITY_WARNING
    NOTICE = mavlink2.MAV_SEVERITY_NOTICE
    INFO = mavlink2.MAV_SEVERITY_INFO
    DEBUG = mavlink2.MAV_SEVERITY_DEBUG


@dataclass(frozen=True, slots=True)
class TelemetryEpoch:
    """What the aircraft reports at one navigator output epoch (one run, no batch axis).

    Navigator: ``t_s`` (s since scenario start); ``lat_rad, lon_rad, h_m`` (WGS-84,
    ellipsoidal); ``alt_msl_m`` (h − geoid undulation); ``h_above_ltp_m`` (h − LTP height);
    ``v_n_mps (3,)`` NED; ``q_nb (4,)`` Hamilton scalar first; ``roll_rad, pitch_rad,
    yaw_rad``; ``w_b_radps (3,)`` body rate; ``sigma_ned_m (3,)`` 1-σ position.
    GBAS: ``gbas_available``; the latest fix ``gbas_lat_rad, gbas_lon_rad, gbas_h_m,
    gbas_alt_msl_m`` (NaN allowed during outages); ``gbas_sigma_vert_m, gbas_sigma_lat_m``
    (broadcast 1-σ); ``n_sats`` used; ``gbas_fresh`` (a new fix at this epoch).
    Integrity: ``vpl_m, lpl_m, val_m, lal_m``; ``vpl_alert, lpl_alert`` (PL > AL).
    IMUs: ``imu_accel_mps2 (K, 3)`` specific force, ``imu_gyro_radps (K, 3)`` angular rate,
    each in its IMU's axes (NaN before the first reading). Estimator: ``pos_horiz_ratio``,
    ``pos_vert_ratio`` (the last fix's horizontal and vertical innovation test ratios, 1 = at
    the gate), ``fdi_alarm`` (IMU fault detected), ``excluded_imu`` (index, −1 none).
    INS monitor of the GBAS fix: ``fix_excluded`` (a fix is there and the monitor keeps it out),
    ``fix_test_ratio`` (its test statistic / threshold at the latest fix; NaN: not tested).
    """

    t_s: float
    lat_rad: float
    lon_rad: float
    h_m: float
    alt_msl_m: float
    h_above_ltp_m: float
    v_n_mps: NDArray[np.float64]
    q_nb: NDArray[np.float64]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    w_b_radps: NDArray[np.float64]
    sigma_ned_m: NDArray[np.float64]
    gbas_available: bool
    gbas_lat_rad: float
    gbas_lon_rad: float
    gbas_h_m: float
    gbas_alt_msl_m: float
    gbas_sigma_vert_m: float
    gbas_sigma_lat_m: float
    n_sats: int
    gbas_fresh: bool
    vpl_m: float
    lpl_m: float
    val_m: float
    lal_m: float
    vpl_alert: bool
    lpl_alert: bool
    imu_accel_mps2: NDArray[np.float64]
    imu_gyro_radps: NDArray[np.float64]
    pos_horiz_ratio: float
    pos_vert_ratio: float
    fdi_alarm: bool
    excluded_imu: int
    fix_excluded: bool = False
    fix_test_ratio: float = math.nan


# periodic message -> the ``[telemetry]`` scenario key of its rate (Hz of simulated time)
RATE_KEYS = {
    "HEARTBEAT": "heartbeat_hz",
    "SYSTEM_TIME": "system_time_hz",
    "GLOBAL_POSITION_INT": "global_position_hz",
    "ATTITUDE": "attitude_hz",
    "ATTITUDE_QUATERNION": "attitude_quaternion_hz",
    "GPS_RAW_INT": "gps_raw_hz",
    "HIGHRES_IMU": "highres_imu_hz",
    "ESTIMATOR_STATUS": "estimator_status_hz",
    "NAMED_VALUE_FLOAT": "integrity_hz",
}


def message_rates(config: TelemetryConfig) -> dict[str, float]:
    """Rate in Hz of each periodic message (0 = off) from the ``[telemetry]`` section."""
    return {name: float(getattr(config, key)) for name, key in RATE_KEYS.items()}


@dataclass(slots=True)
class RateScheduler:
    """Which periodic messages are due at an epoch (state: the next due time of each)."""

    rates_hz: dict[str, float]
    next_due_s: dict[str, float] = field(default_factory=dict)

    def due(self, t_s: float) -> set[str]:
        """Names of the messages due at simulated time ``t_s`` (s); advances their schedule."""
        out = set()
        t_late_s = t_s + _TIME_EPS_S
        next_due_s = self.next_due_s
        for name, rate_hz in self.rates_hz.items():
            if rate_hz <= 0.0 or t_late_s < next_due_s.get(name, -math.inf):
                continue
            out.add(name)
            # next multiple of 1/f strictly after t_s
            next_due_s[name] = (math.floor(t_late_s * rate_hz) + 1) / rate_hz
        return out


def unix_usec(epoch_utc: datetime, t_s: float) -> int:
    """UNIX time in integer µs of simulated time ``t_s`` (s) after ``epoch_utc``."""
    return int(round(float(unix_time_s(epoch_utc, t_s)) * 1e6))


def _int(value: float, scale: float, lo: int, hi: int, missing: int = 0) -> int:
    """``round(value·scale)`` clipped to the field's integer range; ``missing`` for NaN."""
    if not math.isfinite(value):
        return missing
    v = round(value * scale)
    return lo if v < lo else hi if v > hi else int(v)


def _deg_e7(angle_rad: float) -> int:
    return _int(math.degrees(angle_rad), 1e7, -(2**31), 2**31 - 1)


def _mm(length_m: float) -> int:
    return _int(length_m, 1e3, -(2**31), 2**31 - 1)


def _cm_s(speed_mps: float) -> int:
    return _int(speed_mps, 1e2, -(2**15), 2**15 - 1)


def _boot_ms(t_s: float) -> int:
    return _int(t_s, 1e3, 0, 2**32 - 1)


def _fields(cls: type[mavlink2.MAVLink_message], *values: Any) -> Fields:
    return Fields(cls, values)


def heartbeat(ep: TelemetryEpoch) -> Fields:
    """HEARTBEAT of a fixed-wing aircraft flying an automatic approach."""
    critical = ep.vpl_alert or ep.lpl_alert
    return _fields(
        mavlink2.MAVLink_heartbeat_message,
        mavlink2.MAV_TYPE_FIXED_WING,
        mavlink2.MAV_AUTOPILOT_GENERIC,
        mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED,
        0,
        mavlink2.MAV_STATE_CRITICAL if critical else mavlink2.MAV_STATE_ACTIVE,
        3,
    )


def system_time(ep: TelemetryEpoch, usec: int) -> Fields:
    """SYSTEM_TIME: UNIX µs of the simulated instant (``usec``, :func:`unix_usec`) and ms since
    scenario start."""
    return _fields(mavlink2.MAVLink_system_time_message, usec, _boot_ms(ep.t_s))


def global_position_int(ep: TelemetryEpoch) -> Fields:
    """GLOBAL_POSITION_INT of the navigator: degE7, mm MSL, mm above LTP, cm/s NED, cdeg."""
    vn, ve, vd = ep.v_n_mps.tolist()
    hdg_cdeg = _int(math.degrees(ep.yaw_rad) % 360.0, 1e2, 0, 36000, UINT16_UNKNOWN) % 36000
    return _fields(
        mavlink2.MAVLink_global_position_int_message,
        _boot_ms(ep.t_s),
        _deg_e7(ep.lat_rad),
        _deg_e7(ep.lon_rad),
        _mm(ep.alt_msl_m),
        _mm(ep.h_above_ltp_m),
        _cm_s(vn),
        _cm_s(ve),
        _cm_s(vd),
        hdg_cdeg,
    )


def attitude(ep: TelemetryEpoch) -> Fields:
    """ATTITUDE: Euler angles (rad) and body rates (rad/s)."""
    p, q, r = ep.w_b_radps.tolist()
    values = (_boot_ms(ep.t_s), ep.roll_rad, ep.pitch_rad, ep.yaw_rad, p, q, r)
    return _fields(mavlink2.MAVLink_attitude_message, *values)


def attitude_quaternion(ep: TelemetryEpoch) -> Fields:
    """ATTITUDE_QUATERNION: q_nb (q1 = w) and body rates (rad/s)."""
    w, x, y, z = ep.q_nb.tolist()
    p, q, r = ep.w_b_radps.tolist()
    values = (_boot_ms(ep.t_s), w, x, y, z, p, q, r, [0.0, 0.0, 0.0, 0.0])
    return _fields(mavlink2.MAVLink_attitude_quaternion_message, *values)


def gps_raw_int(ep: TelemetryEpoch, fix_unix_usec: int) -> Fields:
    """GPS_RAW_INT of the latest GBAS fix; h_acc = σ_lat, v_acc = σ_vert (1-σ, mm)."""
    sats = min(max(int(ep.n_sats), 0), SAT_UNKNOWN)
    if not ep.gbas_available:
        return _fields(
            mavlink2.MAVLink_gps_raw_int_message,
            fix_unix_usec,
            mavlink2.GPS_FIX_TYPE_NO_FIX,
            0,
            0,
            0,
            UINT16_UNKNOWN,
            UINT16_UNKNOWN,
            UINT16_UNKNOWN,
            UINT16_UNKNOWN,
            sats,
        )
    acc_max = 2**32 - 1
    return _fields(
        mavlink2.MAVLink_gps_raw_int_message,
        fix_unix_usec,
        mavlink2.GPS_FIX_TYPE_DGPS,
        _deg_e7(ep.gbas_lat_rad),
        _deg_e7(ep.gbas_lon_rad),
        _mm(ep.gbas_alt_msl_m),
        UINT16_UNKNOWN,
        UINT16_UNKNOWN,
        UINT16_UNKNOWN,
        UINT16_UNKNOWN,
        sats,
        _mm(ep.gbas_h_m),  # alt_ellipsoid
        _int(ep.gbas_sigma_lat_m, 1e3, 0, acc_max),
        _int(ep.gbas_sigma_vert_m, 1e3, 0, acc_max),
    )


def highres_imu(ep: TelemetryEpoch, usec: int) -> list[Fields]:
    """One HIGHRES_IMU per IMU k (``id`` = k) at UNIX µs ``usec`` (:func:`unix_usec`): m/s² and
    rad/s, mag/pressure/temperature unset; none before the IMUs' first reading (NaN)."""
    acc = np.asarray(ep.imu_accel_mps2, dtype=np.float64).reshape(-1, 3).tolist()
    gyro = np.asarray(ep.imu_gyro_radps, dtype=np.float64).reshape(-1, 3).tolist()
    if not all(math.isfinite(x) for row in (*acc, *gyro) for x in row):
        return []
    unset = (0.0,) * 7  # xmag ... temperature
    return [
        Fields(
            mavlink2.MAVLink_highres_imu_message,
            (usec, *a, *g, *unset, HIGHRES_ACC_GYRO_FIELDS, k),  # k: the extension ``id``
        )
        for k, (a, g) in enumerate(zip(acc, gyro, strict=True))
    ]


def estimator_status(ep: TelemetryEpoch, usec: int) -> Fields:
    """ESTIMATOR_STATUS at UNIX µs ``usec`` (:func:`unix_usec`): solution flags, innovation test
    ratio, 1-σ accuracies (m)."""
    flags = (
        mavlink2.ESTIMATOR_ATTITUDE
        | mavlink2.ESTIMATOR_VELOCITY_HORIZ
        | mavlink2.ESTIMATOR_VELOCITY_VERT
    )
    if not ep.gbas_available:  # coasting: the horizontal position is predicted, not aided
        flags |= mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL
        if not ep.lpl_alert:
            flags |= mavlink2.ESTIMATOR_PRED_POS_HORIZ_ABS
    else:
        flags |= mavlink2.ESTIMATOR_POS_HORIZ_REL
        if not ep.lpl_alert:
            flags |= mavlink2.ESTIMATOR_POS_HORIZ_ABS
    if not ep.vpl_alert:
        flags |= mavlink2.ESTIMATOR_POS_VERT_ABS
    if ep.fdi_alarm:
        flags |= mavlink2.ESTIMATOR_ACCEL_ERROR
    if ep.fix_excluded:  # the INS monitor keeps the GBAS fix out: a GNSS glitch
        flags |= mavlink2.ESTIMATOR_GPS_GLITCH
    s_n, s_e, s_d = ep.sigma_ned_m.tolist()
    return _fields(
        mavlink2.MAVLink_estimator_status_message,
        usec,
        flags,
        0.0,
        float(ep.pos_horiz_ratio),
        float(ep.pos_vert_ratio),
        0.0,
        0.0,
        0.0,
        math.hypot(s_n, s_e),
        s_d,
    )


def named_values(ep: TelemetryEpoch) -> list[Fields]:
    """NAMED_VALUE_FLOAT "VPL", "LPL", "VAL", "LAL" (m): protection and alert limits."""
    values = (ep.vpl_m, ep.lpl_m, ep.val_m, ep.lal_m)
    boot_ms = _boot_ms(ep.t_s)
    return [
        Fields(mavlink2.MAVLink_named_value_float_message, (boot_ms, name, float(v)))
        for name, v in zip(_PL_NAMES_ASCII, values, strict=True)
    ]


_PL_NAMES_ASCII = tuple(name.encode() for name in PL_NAMES)


def events(prev: TelemetryEpoch | None, ep: TelemetryEpoch) -> list[tuple[Severity, str]]:
    """STATUSTEXT events between the previous epoch (None at stream start) and this one.

    Returns ``(severity, text)`` pairs, text at most 50 characters.
    """
    out: list[tuple[Severity, str]] = []
    if prev is None:
        out.append((Severity.INFO, f"cosim telemetry start t={ep.t_s:.1f}s"))
    was_available = True if prev is None else prev.gbas_available
    if was_available and not ep.gbas_available:
        out.append((Severity.WARNING, f"GBAS outage start t={ep.t_s:.1f}s"))
    elif prev is not None and not was_available and ep.gbas_available:
        out.append((Severity.INFO, f"GBAS fix restored t={ep.t_s:.1f}s"))
    for pl, al, name, now, before in (
        (ep.vpl_m, ep.val_m, "VPL", ep.vpl_alert, prev is not None and prev.vpl_alert),
        (ep.lpl_m, ep.lal_m, "LPL", ep.lpl_alert, prev is not None and prev.lpl_alert),
    ):
        limit = "VAL" if name == "VPL" else "LAL"
        if now and not before:
            out.append((Severity.CRITICAL, f"{name} alert {pl:.1f}m > {limit} {al:.1f}m"))
        elif before and not now:
            out.append((Severity.NOTICE, f"{name} alert cleared {pl:.1f}m <= {al:.1f}m"))
    if ep.fdi_alarm and (prev is None or not prev.fdi_alarm):
        out.append((Severity.ERROR, f"IMU fault detected t={ep.t_s:.1f}s"))
    if ep.excluded_imu >= 0 and (prev is None or prev.excluded_imu != ep.excluded_imu):
        out.append((Severity.ERROR, f"IMU {ep.excluded_imu} excluded t={ep.t_s:.1f}s"))
    if ep.fix_excluded and (prev is None or not prev.fix_excluded):
        out.append((Severity.ERROR, f"GBAS fault: fix excluded by INS t={ep.t_s:.1f}s"))
    return out


def statustext(severity: Severity, text: str) -> Fields:
    """STATUSTEXT of one event (text cut to the 50-character field)."""
    return _fields(
        mavlink2.MAVLink_statustext_message,
        int(severity),
        text.encode("ascii", errors="replace")[:50],
    )


class MavlinkEncoder:
    """Turns `TelemetryEpoch` s into MAVLink 2 packets (state: schedule, sequence, events).

    Parameters
    ----------
    rates_hz : rate in Hz of each periodic message (`message_rates`); missing ones are off.
    epoch_utc : the scenario epoch (aware UTC), ``t_s = 0``.
    system_id, component_id : MAVLink source ids of the aircraft.
    signing_key : 32-byte MAVLink 2 signing key, or None for unsigned packets.
    signing_timestamp : initial signing timestamp (10 µs units since 2015-01-01 UTC); the
        sink passes wall-clock time so that receivers accept the stream as a new one.
    link_id : signing link id.
    """

    def __init__(
        self,
        rates_hz: dict[str, float],
        epoch_utc: datetime,
        system_id: int = 1,
        component_id: int = 1,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        link_id: int = 0,
    ) -> None:
        self.epoch_utc = epoch_utc
        self.scheduler = RateScheduler(dict(rates_hz))
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"a MAVLink 2 signing key has 32 bytes, not {len(signing_key)}")
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int(signing_timestamp)
            self.mav.signing.link_id = int(link_id)
        self._prev: TelemetryEpoch | None = None
        self._fix_usec: int | None = None

    def fields(self, ep: TelemetryEpoch) -> list[Fields]:
        """The messages of one epoch, in send order (events first, then periodic ones)."""
        now_usec = unix_usec(self.epoch_utc, ep.t_s)
        if ep.gbas_fresh or self._fix_usec is None:
            self._fix_usec = now_usec
        fix_usec = self._fix_usec if ep.gbas_available else now_usec
        msgs = [statustext(sev, text) for sev, text in events(self._prev, ep)]
        self._prev = ep
        due = self.scheduler.due(ep.t_s)
        # in send order (the periodic messages' order of RATE_KEYS)
        if "HEARTBEAT" in due:
            msgs.append(heartbeat(ep))
        if "SYSTEM_TIME" in due:
            msgs.append(system_time(ep, now_usec))
        if "GLOBAL_POSITION_INT" in due:
            msgs.append(global_position_int(ep))
        if "ATTITUDE" in due:
            msgs.append(attitude(ep))
        if "ATTITUDE_QUATERNION" in due:
            msgs.append(attitude_quaternion(ep))
        if "GPS_RAW_INT" in due:
            msgs.append(gps_raw_int(ep, fix_usec))
        if "HIGHRES_IMU" in due:
            msgs.extend(highres_imu(ep, now_usec))
        if "ESTIMATOR_STATUS" in due:
            msgs.append(estimator_status(ep, now_usec))
        if "NAMED_VALUE_FLOAT" in due:
            msgs.extend(named_values(ep))
        return msgs

    def messages(self, ep: TelemetryEpoch) -> list[mavlink2.MAVLink_message]:
        """:meth:`fields` as pymavlink message objects (what :meth:`encode` frames)."""
        return [f.message() for f in self.fields(ep)]

    def encode(self, ep: TelemetryEpoch) -> list[bytes]:
        """The MAVLink 2 packets of one epoch (signed if a key was given), sequence numbered:
        pymavlink's bytes, framed without its message objects (cosim.telemetry.framing)."""
        packets = []
        for f in self.fields(ep):
            packets.append(frame(self.mav, f))
            self.mav.seq = (self.mav.seq + 1) % 256
        return packets
