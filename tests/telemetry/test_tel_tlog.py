"""The run's telemetry.tlog: read by pymavlink's own mavlogdump.py, timestamps, signing keys."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.scenario import TelemetryConfig
from cosim.telemetry.mavlink import unix_usec
from cosim.telemetry.replay import read_tlog, tlog_to_frames
from cosim.telemetry.sinks import TelemetryStream, load_signing_key

MAVLOGDUMP = shutil.which("mavlogdump.py")


def _write(path: Path, epochs, epoch_utc, **kw) -> TelemetryStream:
    with TelemetryStream(TelemetryConfig(**kw), epoch_utc, path) as stream:
        for ep in epochs:
            stream.emit(ep)
    return stream


def _mavlogdump(tlog: Path) -> list[dict]:
    assert MAVLOGDUMP is not None, "pymavlink's mavlogdump.py is not on PATH"
    out = subprocess.run(
        [MAVLOGDUMP, "--format", "json", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert out.stderr == ""
    return [json.loads(line) for line in out.stdout.splitlines() if line.strip()]


def test_mavlogdump_reads_every_packet_with_no_bad_data(tmp_path, epochs, epoch_utc) -> None:
    tlog = tmp_path / "telemetry.tlog"
    stream = _write(tlog, epochs, epoch_utc, estimator_status_hz=5.0, integrity_hz=1.0)
    dump = _mavlogdump(tlog)
    counts = Counter(d["meta"]["type"] for d in dump)
    assert "BAD_DATA" not in counts
    assert sum(counts.values()) == stream.packets
    # 0 ... 12 s at 10 Hz epochs: floor(12 f) + 1 messages of rate f; 3 HIGHRES_IMU, 4 named
    assert counts == {
        "HEARTBEAT": 13,
        "SYSTEM_TIME": 13,
        "GLOBAL_POSITION_INT": 121,
        "ATTITUDE": 121,
        "ATTITUDE_QUATERNION": 121,
        "GPS_RAW_INT": 25,
        "HIGHRES_IMU": 363,
        "ESTIMATOR_STATUS": 61,
        "NAMED_VALUE_FLOAT": 52,
        "STATUSTEXT": 7,
    }


def test_signed_tlog_reads_with_no_bad_data(tmp_path, epochs, epoch_utc) -> None:
    tlog = tmp_path / "telemetry.tlog"
    with TelemetryStream(TelemetryConfig(), epoch_utc, tlog, signing_key=bytes(32)) as stream:
        for ep in epochs[:30]:
            stream.emit(ep)
    dump = _mavlogdump(tlog)
    assert len(dump) == stream.packets and "BAD_DATA" not in {d["meta"]["type"] for d in dump}
    assert all(m._header.incompat_flags & 1 for _, m in read_tlog(tlog))  # every one signed


def test_mavlogdump_values_equal_the_inputs(tmp_path, epochs, epoch_utc) -> None:
    tlog = tmp_path / "telemetry.tlog"
    _write(tlog, epochs, epoch_utc)
    by_ms = {round(ep.t_s * 1000): ep for ep in epochs}
    by_us = {unix_usec(epoch_utc, ep.t_s): ep for ep in epochs}
    checked = Counter()
    for d in _mavlogdump(tlog):
        kind, f, ts = d["meta"]["type"], d["data"], d["meta"]["timestamp"]
        if kind == "GLOBAL_POSITION_INT":
            ep = by_ms[f["time_boot_ms"]]
            # the record time is the simulated instant (UNIX s; 10 ms print resolution)
            assert ts == pytest.approx(epoch_utc.timestamp() + ep.t_s, abs=0.01)
            # degE7 and mm: the encoding rounds, so at most half a unit off
            assert abs(f["lat"] * 1e-7 - math.degrees(ep.lat_rad)) <= 0.5e-7
            assert abs(f["lon"] * 1e-7 - math.degrees(ep.lon_rad)) <= 0.5e-7
            assert abs(f["alt"] * 1e-3 - ep.alt_msl_m) <= 0.5e-3
        elif kind == "GPS_RAW_INT" and f["fix_type"] == 4:
            ep = by_us[f["time_usec"]]
            assert abs(f["lat"] * 1e-7 - math.degrees(ep.gbas_lat_rad)) <= 0.5e-7
            assert abs(f["alt_ellipsoid"] * 1e-3 - ep.gbas_h_m) <= 0.5e-3
            assert abs(f["v_acc"] * 1e-3 - ep.gbas_sigma_vert_m) <= 0.5e-3
            assert abs(f["h_acc"] * 1e-3 - ep.gbas_sigma_lat_m) <= 0.5e-3
        elif kind == "NAMED_VALUE_FLOAT" and f["name"] == "VPL":
            ep = by_ms[f["time_boot_ms"]]
            assert f["value"] == pytest.approx(ep.vpl_m, rel=6e-8)  # float32
        elif kind == "ESTIMATOR_STATUS":
            ep = by_us[f["time_usec"]]
            assert f["pos_vert_accuracy"] == pytest.approx(ep.sigma_ned_m[2], rel=6e-8)
        else:
            continue
        checked[kind] += 1
    assert checked == {
        "GLOBAL_POSITION_INT": 121,
        "GPS_RAW_INT": 19,
        "NAMED_VALUE_FLOAT": 25,
        "ESTIMATOR_STATUS": 25,
    }


def test_tlog_records_carry_the_simulated_unix_time(tmp_path, epochs, epoch_utc) -> None:
    tlog = tmp_path / "telemetry.tlog"
    _write(tlog, epochs[:20], epoch_utc)
    records = read_tlog(tlog)
    t_us = np.array([t for t, _ in records])
    want = {unix_usec(epoch_utc, ep.t_s) & ~3 for ep in epochs[:20]}
    assert set(t_us) == want
    assert np.all(np.diff(t_us) >= 0) and np.all(t_us % 4 == 0)  # link id 0 for pymavlink


def test_tlog_tables_per_message_type(tmp_path, epochs, epoch_utc) -> None:
    tlog = tmp_path / "telemetry.tlog"
    _write(tlog, epochs, epoch_utc)
    frames = tlog_to_frames(tlog)
    gps = frames["GPS_RAW_INT"]
    assert len(gps) == 25 and set(gps["src_system"]) == {1}
    assert list(gps["fix_type"]).count(1) == 6  # NO_FIX at 3.0, 3.5, ... 5.5 s
    imu = frames["HIGHRES_IMU"]
    assert list(imu["id"][:6]) == [0, 1, 2, 0, 1, 2]
    nav = frames["GLOBAL_POSITION_INT"]
    assert (nav["t_usec"] - nav["t_usec"].iloc[0]).iloc[-1] == 12_000_000
    assert (nav["time_boot_ms"] == np.arange(121) * 100).all()


def test_unsigned_tlog_is_reproducible(tmp_path, epochs, epoch_utc) -> None:
    a, b = tmp_path / "a.tlog", tmp_path / "b.tlog"
    _write(a, epochs, epoch_utc)
    _write(b, epochs, epoch_utc)
    assert a.read_bytes() == b.read_bytes()


def test_signing_key_file_forms(tmp_path) -> None:
    key = bytes(range(200, 232))
    (tmp_path / "raw.key").write_bytes(key)
    (tmp_path / "hex.key").write_text(key.hex().upper() + "\n")
    (tmp_path / "pass.key").write_text("  correct horse battery staple\n")
    assert load_signing_key(tmp_path / "raw.key") == key
    assert load_signing_key(tmp_path / "hex.key") == key
    # MAVProxy's "signing setup PASSPHRASE": SHA-256 of the passphrase
    assert (
        load_signing_key(tmp_path / "pass.key")
        == hashlib.sha256(b"correct horse battery staple").digest()
    )


@pytest.mark.parametrize(
    ("content", "match"),
    [(None, "cannot read"), (b"", "empty"), (b"   \n", "empty"), (b"\xff\xfe\x00" * 5, "binary")],
)
def test_bad_signing_key_files_are_input_errors(tmp_path, content, match) -> None:
    path = tmp_path / "k.key"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError, match=match):
        load_signing_key(path)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"live_url": "nonsense"}, "MAVLink URL"),
        ({"speed": 0.0}, "speed"),
        ({"speed": -2.0}, "speed"),
        ({"signing_key": b"x" * 5}, "32 bytes"),
    ],
)
def test_bad_stream_arguments_are_input_errors(tmp_path, epoch_utc, kw, match) -> None:
    with pytest.raises(InputError, match=match):
        TelemetryStream(TelemetryConfig(), epoch_utc, tmp_path / "t.tlog", **kw)
