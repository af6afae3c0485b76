"""The MAVLink mapping: schedule, values within the encoding resolution, events, signing."""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from datetime import UTC, datetime

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from cosim.errors import InputError
from cosim.scenario import TelemetryConfig, validate_scenario
from cosim.telemetry.mavlink import (
    RATE_KEYS,
    MavlinkEncoder,
    RateScheduler,
    Severity,
    message_rates,
    unix_usec,
)

EPOCH_UTC = datetime(2009, 11, 27, 10, 0, 0, tzinfo=UTC)  # as in conftest.py
N_EPOCHS, K_IMU = 121, 3  # the synthetic approach of conftest.py: 0 ... 12 s at 10 Hz, 3 IMUs
T_END_S = (N_EPOCHS - 1) * 0.1


def _decode_all(packets: list[bytes], key: bytes | None = None) -> list:
    mav = mavlink2.MAVLink(None)
    if key is not None:
        mav.signing.secret_key = key
    return [mav.decode(bytearray(p)) for p in packets]


def _encode(epochs, **kw) -> tuple[list[bytes], list]:
    enc = MavlinkEncoder(message_rates(TelemetryConfig()), EPOCH_UTC, **kw)
    packets, epoch_of = [], []
    for ep in epochs:
        new = enc.encode(ep)
        packets += new
        epoch_of += [ep] * len(new)
    return packets, epoch_of


def test_scheduler_counts_follow_the_rates() -> None:
    # epochs at 10 Hz over 0..12 s; a message of rate f goes out at the first epoch at or after
    # each multiple of 1/f: floor(12 f) + 1 times; above the epoch rate, once per epoch
    sched = RateScheduler({"A": 1.0, "B": 3.0, "C": 25.0, "D": 0.0, "E": 2.5})
    times = defaultdict(list)
    for i in range(N_EPOCHS):
        t = round(i * 0.1, 10)
        for name in sched.due(t):
            times[name].append(t)
    assert {k: len(v) for k, v in times.items()} == {"A": 13, "B": 37, "C": 121, "E": 31}
    assert times["B"][:4] == [0.0, 0.4, 0.7, 1.0]
    assert np.allclose(np.diff(times["E"]), 0.4)


def test_default_stream_has_every_message_at_its_rate(epochs) -> None:
    packets, _ = _encode(epochs)
    counts = Counter(m.get_type() for m in _decode_all(packets))
    cfg = TelemetryConfig()
    n = lambda f: math.floor(T_END_S * f + 1e-9) + 1  # noqa: E731
    assert counts == {
        "HEARTBEAT": n(cfg.heartbeat_hz),
        "SYSTEM_TIME": n(cfg.system_time_hz),
        "GLOBAL_POSITION_INT": n(cfg.global_position_hz),
        "ATTITUDE": n(cfg.attitude_hz),
        "ATTITUDE_QUATERNION": n(cfg.attitude_quaternion_hz),
        "GPS_RAW_INT": n(cfg.gps_raw_hz),
        "HIGHRES_IMU": K_IMU * n(cfg.highres_imu_hz),
        "ESTIMATOR_STATUS": n(cfg.estimator_status_hz),
        "NAMED_VALUE_FLOAT": 4 * n(cfg.integrity_hz),
        "STATUSTEXT": 7,
    }


def _half_lsb(value: float, encoded: int, lsb: float) -> bool:
    # rounding to the field's resolution leaves at most half a least significant bit
    return abs(encoded * lsb - value) <= 0.5 * lsb * (1 + 1e-9)


def test_navigator_values_within_encoding_resolution(epochs) -> None:
    packets, epoch_of = _encode(epochs)
    seen = Counter()
    for m, ep in zip(_decode_all(packets), epoch_of, strict=True):
        kind = m.get_type()
        seen[kind] += 1
        if kind == "GLOBAL_POSITION_INT":
            assert m.time_boot_ms == round(ep.t_s * 1000)
            assert _half_lsb(math.degrees(ep.lat_rad), m.lat, 1e-7)
            assert _half_lsb(math.degrees(ep.lon_rad), m.lon, 1e-7)
            assert _half_lsb(ep.alt_msl_m, m.alt, 1e-3)
            assert _half_lsb(ep.h_above_ltp_m, m.relative_alt, 1e-3)
            for v, e in zip(ep.v_n_mps, (m.vx, m.vy, m.vz), strict=True):
                assert _half_lsb(v, e, 1e-2)
            assert _half_lsb(math.degrees(ep.yaw_rad) % 360.0, m.hdg, 1e-2)
        elif kind == "ATTITUDE":
            got = [m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed]
            want = [ep.roll_rad, ep.pitch_rad, ep.yaw_rad, *ep.w_b_radps]
            np.testing.assert_allclose(got, want, rtol=6e-8, atol=1e-12)  # float32: 2^-24
        elif kind == "ATTITUDE_QUATERNION":
            np.testing.assert_allclose([m.q1, m.q2, m.q3, m.q4], ep.q_nb, rtol=6e-8, atol=1e-12)
        elif kind == "ESTIMATOR_STATUS":
            assert m.pos_horiz_accuracy == pytest.approx(math.hypot(*ep.sigma_ned_m[:2]), 6e-8)
            assert m.pos_vert_accuracy == pytest.approx(ep.sigma_ned_m[2], rel=6e-8)
            assert m.pos_horiz_ratio == pytest.approx(ep.pos_horiz_ratio, rel=6e-8)
            assert m.pos_vert_ratio == pytest.approx(ep.pos_vert_ratio, rel=6e-8)
            aided = bool(m.flags & mavlink2.ESTIMATOR_POS_HORIZ_REL)
            predicted = bool(m.flags & mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL)
            assert aided == ep.gbas_available and predicted == (not ep.gbas_available)
            assert bool(m.flags & mavlink2.ESTIMATOR_POS_VERT_ABS) == (not ep.vpl_alert)
            assert bool(m.flags & mavlink2.ESTIMATOR_ACCEL_ERROR) == ep.fdi_alarm
            assert m.time_usec == unix_usec(EPOCH_UTC, ep.t_s)
        elif kind == "NAMED_VALUE_FLOAT":
            want = {"VPL": ep.vpl_m, "LPL": ep.lpl_m, "VAL": ep.val_m, "LAL": ep.lal_m}
            assert m.value == pytest.approx(want[m.name], rel=6e-8)
        elif kind == "SYSTEM_TIME":
            assert m.time_unix_usec == round((EPOCH_UTC.timestamp() + ep.t_s) * 1e6)
    assert seen["ATTITUDE"] == seen["GLOBAL_POSITION_INT"] == N_EPOCHS


def test_gps_raw_int_carries_the_gbas_fix(epochs) -> None:
    packets, epoch_of = _encode(epochs)
    fixes = [
        (m, ep)
        for m, ep in zip(_decode_all(packets), epoch_of, strict=True)
        if m.get_type() == "GPS_RAW_INT"
    ]
    assert len(fixes) == 25
    for m, ep in fixes:
        if not ep.gbas_available:
            assert (m.fix_type, m.lat, m.lon, m.h_acc, m.v_acc) == (1, 0, 0, 0, 0)
            assert m.time_usec == unix_usec(EPOCH_UTC, ep.t_s)  # no fix: the report's time
            continue
        assert m.fix_type == mavlink2.GPS_FIX_TYPE_DGPS
        assert m.time_usec == unix_usec(EPOCH_UTC, ep.t_s)  # fixes at 2 Hz: fresh at these
        assert _half_lsb(math.degrees(ep.gbas_lat_rad), m.lat, 1e-7)
        assert _half_lsb(math.degrees(ep.gbas_lon_rad), m.lon, 1e-7)
        assert _half_lsb(ep.gbas_alt_msl_m, m.alt, 1e-3)
        assert _half_lsb(ep.gbas_h_m, m.alt_ellipsoid, 1e-3)
        assert (m.h_acc, m.v_acc, m.satellites_visible) == (650, 1300, 9)  # 1-σ in mm
    assert [m.fix_type for m, _ in fixes].count(1) == 6  # 3.0, 3.5, ... 5.5 s


def test_gps_raw_int_faster_than_the_fixes_repeats_the_fix_time(epochs) -> None:
    enc = MavlinkEncoder(message_rates(TelemetryConfig(gps_raw_hz=10.0)), EPOCH_UTC)
    fix_t = []
    for ep in epochs[:10]:
        msgs = _decode_all(enc.encode(ep))
        fix_t += [m.time_usec for m in msgs if m.get_type() == "GPS_RAW_INT"]
    t0 = unix_usec(EPOCH_UTC, 0.0)
    assert [t - t0 for t in fix_t] == [0] * 5 + [500_000] * 5  # 2 Hz fixes at 0.0 and 0.5 s


def test_highres_imu_one_per_imu_with_its_id(epochs) -> None:
    packets, epoch_of = _encode(epochs[:5])
    imus = [
        (m, ep)
        for m, ep in zip(_decode_all(packets), epoch_of, strict=True)
        if m.get_type() == "HIGHRES_IMU"
    ]
    assert [m.id for m, _ in imus] == [0, 1, 2] * 5
    for m, ep in imus:
        np.testing.assert_allclose([m.xacc, m.yacc, m.zacc], ep.imu_accel_mps2[m.id], rtol=6e-8)
        np.testing.assert_allclose([m.xgyro, m.ygyro, m.zgyro], ep.imu_gyro_radps[m.id], rtol=6e-8)
        assert m.fields_updated == 0x3F


def test_statustext_events_and_severities(epochs) -> None:
    packets, epoch_of = _encode(epochs)
    texts = [
        (Severity(m.severity), m.text, round(ep.t_s, 1))
        for m, ep in zip(_decode_all(packets), epoch_of, strict=True)
        if m.get_type() == "STATUSTEXT"
    ]
    assert [(s, t) for s, _, t in texts] == [
        (Severity.INFO, 0.0),
        (Severity.WARNING, 3.0),
        (Severity.CRITICAL, 4.6),
        (Severity.INFO, 6.0),
        (Severity.NOTICE, 6.0),
        (Severity.ERROR, 8.0),
        (Severity.ERROR, 8.5),
    ]
    assert texts[1][1].startswith("GBAS outage start")
    assert texts[2][1] == "VPL alert 10.1m > VAL 10.0m"  # 5 + 2·1.6² m
    assert texts[3][1].startswith("GBAS fix restored")
    assert texts[4][1].startswith("VPL alert cleared")
    assert texts[6][1].startswith("IMU 2 excluded")
    assert all(len(t) <= 50 for _, t, _ in texts)


def test_heartbeat_is_critical_while_an_alert_is_active(epochs) -> None:
    packets, epoch_of = _encode(epochs)
    for m, ep in zip(_decode_all(packets), epoch_of, strict=True):
        if m.get_type() == "HEARTBEAT":
            assert m.type == mavlink2.MAV_TYPE_FIXED_WING
            want = mavlink2.MAV_STATE_CRITICAL if ep.vpl_alert else mavlink2.MAV_STATE_ACTIVE
            assert m.system_status == want


def test_sequence_and_bytes_are_deterministic(epochs) -> None:
    with np.errstate(all="raise"):
        a, _ = _encode(epochs, system_id=7, component_id=3)
        b, _ = _encode(epochs, system_id=7, component_id=3)
    assert a == b
    msgs = _decode_all(a)
    assert [m.get_seq() for m in msgs] == [i % 256 for i in range(len(msgs))]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(7, 3)}
    assert all(p[0] == mavlink2.PROTOCOL_MARKER_V2 for p in a)


def test_signed_packets_verify_with_the_key_only(epochs) -> None:
    key, wrong = bytes(range(32)), bytes(range(1, 33))
    packets, _ = _encode(epochs[:20], signing_key=key, signing_timestamp=10**12)
    assert all(p[2] & mavlink2.MAVLINK_IFLAG_SIGNED for p in packets)
    stamps = [int.from_bytes(p[-12:-6], "little") for p in packets]
    assert stamps == list(range(10**12, 10**12 + len(packets)))  # one tick per packet
    assert all(m._signed for m in _decode_all(packets, key))
    with pytest.raises(mavlink2.MAVError, match="signature"):
        _decode_all(packets[:1], wrong)


def test_bad_signing_key_length_is_refused() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkEncoder(message_rates(TelemetryConfig()), EPOCH_UTC, signing_key=b"short")


@pytest.mark.parametrize("rate", [math.inf, 1001.0, -1.0])
def test_bad_rates_in_the_scenario_name_the_field(rate) -> None:
    with pytest.raises(InputError, match=r"telemetry\.gps_raw_hz"):
        validate_scenario({"telemetry": {"gps_raw_hz": rate}})


def test_gbas_fix_excluded_by_the_ins_monitor_is_a_glitch_and_one_statustext(epochs) -> None:
    """From 9 s the INS monitor keeps the GBAS fix out: ESTIMATOR_STATUS carries
    ESTIMATOR_GPS_GLITCH from then on, and one ERROR STATUSTEXT says so when it starts."""
    from dataclasses import replace

    marked = [replace(ep, fix_excluded=ep.t_s >= 9.0 - 1e-9) for ep in epochs]
    packets, epoch_of = _encode(marked)
    msgs = list(zip(_decode_all(packets), epoch_of, strict=True))
    texts = [m.text for m, _ in msgs if m.get_type() == "STATUSTEXT" and "GBAS fault" in m.text]
    assert texts == ["GBAS fault: fix excluded by INS t=9.0s"]
    status = [(m, ep) for m, ep in msgs if m.get_type() == "ESTIMATOR_STATUS"]
    assert status and all(
        bool(m.flags & mavlink2.ESTIMATOR_GPS_GLITCH) == ep.fix_excluded for m, ep in status
    )
    assert any(ep.fix_excluded for _, ep in status) and not all(ep.fix_excluded for _, ep in status)


@pytest.mark.parametrize("key", [None, bytes(range(32))], ids=["unsigned", "signed"])
def test_encode_gives_pymavlinks_bytes_for_every_message(epochs, key) -> None:
    # encode frames each message from its fields (cosim.telemetry.framing), without pymavlink's
    # message objects; pymavlink packing the same messages gives the same bytes, signed or not,
    # over an approach with every message, event and the outage (a GPS_RAW_INT without a fix)
    kw = {} if key is None else {"signing_key": key, "signing_timestamp": 10**12}
    ours, pymavlink = (
        MavlinkEncoder(message_rates(TelemetryConfig()), EPOCH_UTC, **kw) for _ in "ab"
    )
    names = Counter()
    for ep in epochs:
        framed = ours.encode(ep)
        packed = []
        for msg in pymavlink.messages(ep):
            packed.append(msg.pack(pymavlink.mav))
            pymavlink.mav.seq = (pymavlink.mav.seq + 1) % 256
            names[msg.get_type()] += 1
        assert framed == packed, ep.t_s
    assert set(names) >= set(RATE_KEYS) | {"STATUSTEXT"}, names
    assert ours.mav.signing.timestamp == pymavlink.mav.signing.timestamp
