"""``cosim replay``: pacing, windows, a real ground station (MAVProxy), corrupt logs."""

from __future__ import annotations

import json
import math
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.errors import InputError
from cosim.scenario import TelemetryConfig
from cosim.telemetry import sinks
from cosim.telemetry.replay import ReplayStats, load_tlog, read_tlog, replay_log
from cosim.telemetry.sinks import Pacer, TelemetryStream

MAVPROXY = shutil.which("mavproxy.py")
DEAD_URL = "udpout:127.0.0.1:9"  # discard port; nobody listens, UDP writes are fire and forget


@pytest.fixture(scope="module")
def tlog_bytes(tmp_path_factory, epochs, epoch_utc) -> bytes:
    """The synthetic approach as a tlog image (unsigned, 1069 packets)."""
    path = tmp_path_factory.mktemp("tlog") / "telemetry.tlog"
    with TelemetryStream(TelemetryConfig(), epoch_utc, path) as stream:
        for ep in epochs:
            stream.emit(ep)
    return path.read_bytes()


@pytest.fixture()
def tlog(tmp_path, tlog_bytes) -> Path:
    path = tmp_path / "telemetry.tlog"
    path.write_bytes(tlog_bytes)
    return path


def _receiver(cmd: list[str], port: int, out: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [*cmd, f"udpin:127.0.0.1:{port}", str(out), "--idle-s", "1.5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "READY"
    return proc


def test_replay_sends_the_log_packets_in_order(tmp_path, tlog, free_udp_port, receiver_cmd) -> None:
    out = tmp_path / "rx.json"
    proc = _receiver(receiver_cmd, free_udp_port, out)
    try:
        stats = replay_log(tlog, f"udpout:127.0.0.1:{free_udp_port}", speed=30.0, progress=False)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    rx = json.loads(out.read_text())
    logged = read_tlog(tlog)
    assert stats == ReplayStats(len(logged), 0, 12.0, stats.wall_s, 0)
    assert [(m["type"], m["seq"]) for m in rx["msgs"]] == [
        (msg.get_type(), msg.get_seq()) for _, msg in logged
    ]


def test_replay_window(tlog) -> None:
    records, _ = load_tlog(tlog)
    t0 = records[0].t_usec
    inside = [r for r in records if 3.0 <= (r.t_usec - t0) * 1e-6 <= 6.0]
    stats = replay_log(tlog, DEAD_URL, speed=math.inf, from_s=3.0, to_s=6.0, progress=False)
    assert (stats.packets, stats.bad_packets, stats.duration_s) == (len(inside), 0, 3.0)


class FakeClock:
    """Stands in for `time` in the sink module: sleeping advances the monotonic clock."""

    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.now += s


def test_pacer_follows_log_time_at_the_speed(monkeypatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(sinks, "time", clock)
    pacer = Pacer(2.0)
    for t_s in (10.0, 10.0, 11.0, 13.0):
        pacer.wait(t_s)
    assert clock.slept == pytest.approx([0.5, 1.0])  # log s / speed after the first packet
    clock.now += 5.0  # a slow consumer: late packets go out at once, no catch-up sleeps
    pacer.wait(14.0)
    assert len(clock.slept) == 2


def test_replay_does_not_wait_over_time_jumps(tmp_path, tlog_bytes, monkeypatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(sinks, "time", clock)
    records, _ = load_tlog_bytes(tmp_path, tlog_bytes)
    # one record stamped an hour later, the next back in time: neither may stall the replay
    jumped = bytearray(tlog_bytes)
    offset = sum(8 + len(r.packet) for r in records[:500])
    jumped[offset : offset + 8] = (records[500].t_usec + 3_600_000_000).to_bytes(8, "big")
    path = tmp_path / "jump.tlog"
    path.write_bytes(bytes(jumped))
    stats = replay_log(path, DEAD_URL, speed=1.0, progress=False)
    assert stats.time_jumps == 2 and stats.packets == len(records)
    assert sum(clock.slept) == pytest.approx(12.0, abs=0.2)  # the flight's 12 s, not an hour


def load_tlog_bytes(tmp_path: Path, data: bytes):
    path = tmp_path / "x.tlog"
    path.write_bytes(data)
    return load_tlog(path)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (None, "cannot read"),
        (b"", "empty"),
        (b"hello, not a tlog\n" * 40, "no valid MAVLink"),
        (bytes(64), "no valid MAVLink"),
    ],
)
def test_unreadable_or_empty_logs_are_input_errors(tmp_path, content, match) -> None:
    path = tmp_path / "bad.tlog"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError, match=match):
        replay_log(path, DEAD_URL, speed=math.inf, progress=False)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"speed": 0.0}, "speed"),
        ({"from_s": -1.0}, "from_s"),
        ({"from_s": 5.0, "to_s": 1.0}, "before"),
        ({"to_s": math.nan}, "to_s"),
    ],
)
def test_bad_replay_options_are_input_errors(tlog, kw, match) -> None:
    with pytest.raises(InputError, match=match):
        replay_log(tlog, DEAD_URL, progress=False, **{"speed": math.inf, **kw})


def test_bad_url_is_an_input_error(tlog) -> None:
    with pytest.raises(InputError, match="MAVLink URL"):
        replay_log(tlog, "tcp:127.0.0.1:1", speed=math.inf, progress=False)


def _record_ends(data: bytes) -> list[int]:
    ends, pos = [], 0
    while pos < len(data):
        pos += 8 + 12 + data[pos + 9]  # our records: timestamp + unsigned MAVLink 2 packet
        ends.append(pos)
    return ends


BOUNDED = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


@BOUNDED
@given(cut=st.integers(min_value=0, max_value=46_000))
def test_truncated_logs_replay_what_is_whole(tmp_path, tlog_bytes, cut) -> None:
    data = tlog_bytes[: min(cut, len(tlog_bytes))]
    path = tmp_path / "cut.tlog"
    path.write_bytes(data)
    whole = sum(1 for e in _record_ends(tlog_bytes) if e <= len(data))
    if whole == 0:
        with pytest.raises(InputError):
            replay_log(path, DEAD_URL, speed=math.inf, progress=False)
        return
    stats = replay_log(path, DEAD_URL, speed=math.inf, progress=False)
    partial = len(data) not in (0, *_record_ends(tlog_bytes))
    assert (stats.packets, stats.bad_packets) == (whole, int(partial))


@BOUNDED
@given(data=st.binary(min_size=1, max_size=4096))
def test_random_bytes_are_an_input_error_or_skipped(tmp_path, data) -> None:
    path = tmp_path / "random.tlog"
    path.write_bytes(data)
    try:
        stats = replay_log(path, DEAD_URL, speed=math.inf, progress=False)
    except InputError as exc:
        assert "no valid MAVLink packet" in str(exc)
    else:
        assert stats.packets >= 1 and stats.bad_packets >= 0


@BOUNDED
@given(
    flips=st.lists(st.tuples(st.integers(0, 10**9), st.integers(1, 255)), min_size=1, max_size=20),
    junk=st.binary(min_size=1, max_size=300),
)
def test_corrupted_logs_skip_and_count_bad_packets(tmp_path, tlog_bytes, flips, junk) -> None:
    data = bytearray(tlog_bytes)
    for pos, x in flips:
        data[pos % len(data)] ^= x
    path = tmp_path / "corrupt.tlog"
    path.write_bytes(junk + bytes(data) + junk)
    stats = replay_log(path, DEAD_URL, speed=math.inf, progress=False)
    n = len(_record_ends(tlog_bytes))
    # each flip spoils at most the record it hits (CRC or header), the junk two more spans
    assert n - len(flips) <= stats.packets <= n
    assert 2 <= stats.bad_packets <= len(flips) + 2


def test_cli_replay_of_a_corrupt_log_exits_2_with_one_line(tmp_path) -> None:
    path = tmp_path / "garbage.tlog"
    path.write_bytes(os.urandom(2000))
    out = subprocess.run(
        [sys.executable, "-m", "cosim", "replay", str(path), "--to", DEAD_URL, "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and "no valid MAVLink packet" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_cli_replay_of_a_truncated_log_exits_0_and_counts(tmp_path, tlog_bytes) -> None:
    path = tmp_path / "cut.tlog"
    path.write_bytes(tlog_bytes[: len(tlog_bytes) // 2])
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim",
            "replay",
            str(path),
            "--to",
            DEAD_URL,
            "--speed",
            "1e6",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["bad_packets"] == 1 and "Traceback" not in out.stderr


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> str:
    """Read proc's stdout until a line holds ``needle`` (bounded by ``timeout_s``)."""
    seen, deadline = [], time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if needle in line:
                return line
    raise AssertionError(f"no {needle!r} from MAVProxy in {timeout_s} s: {''.join(seen)}")


def _ours_in(log: Path) -> list[bytes]:
    """The packets of our aircraft (system 1) in a tlog, raw bytes (none if not readable yet)."""
    try:
        return [bytes(m.get_msgbuf()) for _, m in read_tlog(log) if m.get_srcSystem() == 1]
    except InputError:
        return []


def _wait_for_log(log: Path, n: int, timeout_s: float) -> None:
    """Poll (bounded) until MAVProxy's log holds ``n`` of our packets; its writer is a thread."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(_ours_in(log)) < n:
        time.sleep(0.25)


@pytest.mark.slow
@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy (test extra) not installed")
def test_mavproxy_logs_what_replay_sent(tmp_path, tlog, free_udp_port) -> None:
    mp_log = tmp_path / "mavproxy.tlog"
    proc = subprocess.Popen(
        [
            str(MAVPROXY),
            f"--master=udpin:127.0.0.1:{free_udp_port}",
            f"--logfile={mp_log}",
            "--non-interactive",
            "--default-modules=",
            "--mav20",
            "--streamrate=-1",
            "--cmd=set flushlogs 1",  # write each packet through, so the log can be polled
            f"--state-basedir={tmp_path}",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
    )
    try:
        _wait_for_line(proc, "Waiting for heartbeat", 60.0)
        # 10x: MAVProxy 1.8.75 writes each packet through (flushlogs 1) and, at 30x, its UDP
        # socket overflowed in bursts on this machine (27, 56 and 156 of the 1069 packets lost
        # in three tries); at 10x none in three
        stats = replay_log(tlog, f"udpout:127.0.0.1:{free_udp_port}", speed=10.0, progress=False)
        _wait_for_line(proc, "GBAS fix restored", 30.0)  # MAVProxy shows our STATUSTEXT
        _wait_for_log(mp_log, stats.packets, 30.0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate(timeout=10)
    ours = [bytes(m.get_msgbuf()) for _, m in read_tlog(tlog)]
    theirs = _ours_in(mp_log)
    assert stats.packets == len(ours)
    assert theirs == ours  # every packet, byte for byte, in order


def _replay_to_receiver(tmp_path, tlog, port, receiver_cmd, key: bytes, **kw) -> dict:
    out = tmp_path / f"rx-{port}.json"
    proc = subprocess.Popen(
        [*receiver_cmd, f"udpin:127.0.0.1:{port}", str(out), "--idle-s", "1.5", "--key", key.hex()],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "READY"
        replay_log(tlog, f"udpout:127.0.0.1:{port}", speed=math.inf, progress=False, **kw)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    return json.loads(out.read_text())


def test_a_signed_log_replayed_late_needs_resigning(
    tmp_path, epochs, epoch_utc, free_udp_port, receiver_cmd, monkeypatch
) -> None:
    """A log signed two minutes ago is rejected by a receiver checking signatures (its timestamps
    are more than a minute old); ``resign_key`` signs it again with fresh timestamps."""
    key = bytes(range(32))
    late = sinks.wall_signing_timestamp() - 120 * 100_000  # 10 µs units
    monkeypatch.setattr(sinks, "wall_signing_timestamp", lambda: late)
    path = tmp_path / "signed.tlog"
    with TelemetryStream(TelemetryConfig(), epoch_utc, path, signing_key=key) as stream:
        for ep in epochs[:20]:
            stream.emit(ep)
    monkeypatch.undo()
    sent = len(read_tlog(path))
    stale = _replay_to_receiver(tmp_path, path, free_udp_port, receiver_cmd, key)
    assert stale["msgs"] == [] and stale["goodsig"] == 0
    fresh = _replay_to_receiver(tmp_path, path, free_udp_port, receiver_cmd, key, resign_key=key)
    assert len(fresh["msgs"]) == sent and fresh["goodsig"] == sent
    assert [m["seq"] for m in fresh["msgs"]] == [msg.get_seq() for _, msg in read_tlog(path)]
