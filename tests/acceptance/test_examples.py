"""The scripts in examples/ run as a user runs them (a fresh interpreter, the working directory
outside the checkout) and print their results; the streaming one to a real UDP receiver."""

import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run_example(name: str, *args: str, cwd: Path) -> str:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_every_example_is_tested():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == [
        "compare_imu_counts.py",
        "stream_to_ground_station.py",
        "sweep_outage_height.py",
    ]


@pytest.mark.slow
def test_compare_imu_counts(tmp_path):
    out = run_example("compare_imu_counts.py", "5", cwd=tmp_path)
    err = {
        int(k): float(v)
        for k, v in re.findall(r"K = (\d): horizontal error in the outage ([\d.]+) ±", out)
    }
    assert set(err) == {1, 3}, out
    factor = float(re.search(r"improvement factor K = 1 / K = 3: ([\d.]+)", out).group(1))
    assert factor == pytest.approx(err[1] / err[3], abs=0.01)
    # seeded, so deterministic (1.87 measured over 5 paired runs); three IMUs average the
    # accelerometer errors down, so the factor is above 1 whatever the runs
    assert factor > 1.2, out
    assert list(tmp_path.iterdir()) == []  # in-memory runs: nothing written


@pytest.mark.slow
def test_sweep_outage_height(tmp_path):
    out = run_example("sweep_outage_height.py", "2", cwd=tmp_path)
    rows = re.findall(r"^\s+(\d+) m\s+([\d.]+)m\s+([\d.]+)m  (.*)$", out, re.M)
    assert [int(h) for h, *_ in rows] == [800, 400, 200, 100], out
    val_m = [float(v) for _, _, v, _ in rows]
    assert val_m == sorted(val_m, reverse=True)  # the alert limit tightens towards the runway
    assert rows[0][3].startswith("approach flown, integrity kept")
    assert "PL > AL" in rows[-1][3]  # 20 s of coasting from 100 m no longer fits CAT I


@pytest.mark.slow
def test_stream_to_ground_station_reaches_a_real_udp_receiver(tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    port = rx.getsockname()[1]
    datagrams: list[bytes] = []
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            try:
                datagrams.append(rx.recv(65535))
            except TimeoutError:
                continue

    ground = threading.Thread(target=receive, daemon=True)
    ground.start()
    try:
        out = run_example(
            "stream_to_ground_station.py",
            f"udpout:127.0.0.1:{port}",
            "--out",
            str(tmp_path / "run"),
            cwd=tmp_path,
        )
    finally:
        stop.set()
        ground.join(timeout=5)
        rx.close()
    sent = int(re.search(r"streamed (\d+) MAVLink packets of edve-rwy26", out).group(1))
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    received = []
    for d in datagrams:
        received += [m for m in parser.parse_buffer(d) or [] if m.get_type() != "BAD_DATA"]
    kinds = {m.get_type() for m in received}
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "NAMED_VALUE_FLOAT"} <= kinds
    assert {m.name for m in received if m.get_type() == "NAMED_VALUE_FLOAT"} >= {"VPL", "VAL"}
    # loopback UDP loses a datagram only when the receive buffer overflows; this receiver
    # drains an 8 MiB buffer in its own thread, so 1 % is room for an overloaded machine
    assert 0.99 * sent <= len(received) <= sent, (len(received), sent)
    assert "approach flown" in out and (tmp_path / "run" / "telemetry.tlog").is_file()
