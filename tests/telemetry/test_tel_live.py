"""Live telemetry over loopback UDP, received by a separate pymavlink process; signing."""

from __future__ import annotations

import json
import subprocess
from collections import Counter
from pathlib import Path

import pytest

from cosim.scenario import TelemetryConfig
from cosim.telemetry.mavlink import RATE_KEYS
from cosim.telemetry.replay import read_tlog
from cosim.telemetry.sinks import TelemetryStream

KEY = bytes.fromhex("6b" * 16 + "3a" * 16)
SPEED = 30.0  # 12 s of flight in 0.4 s: paced, so the loopback socket never overflows


def start_receiver(
    cmd: list[str], port: int, out: Path, key: bytes | None = None, idle_s: float = 1.5
) -> subprocess.Popen:
    """Start the receiver process and wait (bounded) until it listens."""
    args = [*cmd, f"udpin:127.0.0.1:{port}", str(out), "--idle-s", str(idle_s), "--max-s", "40"]
    if key is not None:
        args += ["--key", key.hex()]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # bounded: the receiver prints READY or exits
    assert line.strip() == "READY", proc.stderr.read() if proc.stderr else line
    return proc


def finish_receiver(proc: subprocess.Popen, out: Path) -> dict:
    """Wait (bounded) for the receiver to go idle and return what it received."""
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0, err
    return json.loads(out.read_text())


def stream_live(tmp_path: Path, epochs, epoch_utc, port: int, key: bytes | None) -> Path:
    tlog = tmp_path / "telemetry.tlog"
    with TelemetryStream(
        TelemetryConfig(),
        epoch_utc,
        tlog,
        live_url=f"udpout:127.0.0.1:{port}",
        speed=SPEED,
        signing_key=key,
    ) as stream:
        for ep in epochs:
            stream.emit(ep)
    return tlog


def test_live_udp_stream_is_received_complete(
    tmp_path, epochs, epoch_utc, free_udp_port, receiver_cmd
) -> None:
    out = tmp_path / "rx.json"
    proc = start_receiver(receiver_cmd, free_udp_port, out)
    tlog = stream_live(tmp_path, epochs, epoch_utc, free_udp_port, key=None)
    rx = finish_receiver(proc, out)
    msgs = rx["msgs"]
    assert rx["bad"] == []
    assert set(Counter(m["type"] for m in msgs)) == {*RATE_KEYS, "STATUSTEXT"}
    seqs = [m["seq"] for m in msgs]
    assert seqs == [(seqs[0] + i) % 256 for i in range(len(seqs))]  # no gaps, no reordering
    logged = read_tlog(tlog)
    assert len(msgs) == len(logged)
    for m, (_, ref) in zip(msgs, logged, strict=True):  # the live link carries the tlog's bytes
        assert (m["type"], m["seq"], m["sys"], m["comp"]) == (ref.get_type(), ref.get_seq(), 1, 1)


@pytest.mark.parametrize(
    ("tx_key", "rx_key", "accepted"),
    [
        (KEY, KEY, True),  # the receiver with the key accepts the signed stream
        (KEY, bytes(32), False),  # one without it (another key) rejects every packet
        (None, KEY, False),  # a receiver that requires signing rejects an unsigned stream
    ],
    ids=["with-key-accepts", "other-key-rejects", "unsigned-rejected"],
)
def test_signing_accepted_with_the_key_rejected_without(
    tmp_path, epochs, epoch_utc, free_udp_port, receiver_cmd, tx_key, rx_key, accepted
) -> None:
    out = tmp_path / "rx.json"
    proc = start_receiver(receiver_cmd, free_udp_port, out, key=rx_key, idle_s=1.0)
    tlog = stream_live(tmp_path, epochs[:30], epoch_utc, free_udp_port, key=tx_key)
    rx = finish_receiver(proc, out)
    n = len(read_tlog(tlog))
    if accepted:
        assert len(rx["msgs"]) == rx["goodsig"] == n and rx["bad"] == []
        assert all(m["signed"] for m in rx["msgs"])
    else:
        assert rx["msgs"] == [] and len(rx["bad"]) == n
        assert all("signature" in reason for reason in rx["bad"])
