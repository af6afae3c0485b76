"""Reading ``.tlog`` files and pacing them out to ground tools (``cosim replay``).

A ``.tlog`` is a sequence of records: an 8-byte big-endian UNIX µs timestamp, then one raw MAVLink
packet (pymavlink's tlog format, docs/references.md). The reader validates every packet: its length from the header, its
CRC-16/MCRF4XX with the message's CRC_EXTRA, its incompatibility flags. Packets are decoded with
pymavlink's ``ardupilotmega`` dialect (a superset of ``common``); a packet of a message outside
that dialect cannot be CRC-checked and counts as bad. After a bad byte span the reader resyncs
at the next offset where a whole valid record starts; each skipped span counts one bad packet.
Reading is linear in the file size, so no input makes it hang.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from pymavlink.dialects.v20 import ardupilotmega as dialect
from tqdm import tqdm

from cosim.errors import InputError
from cosim.telemetry.sinks import Pacer, check_speed, open_link, wall_signing_timestamp

TIMESTAMP_LEN = 8
MARKER_V1, MARKER_V2 = 0xFE, 0xFD
SIGNATURE_LEN = 13
MAX_WAIT_GAP_S = 10.0  # longer gaps (or steps back) in log time are not waited for


@dataclass(frozen=True, slots=True)
class TlogRecord:
    """One valid record: ``t_usec`` (UNIX µs), the raw ``packet`` bytes and its decoded ``msg``."""

    t_usec: int
    packet: bytes
    msg: dialect.MAVLink_message


@dataclass(frozen=True, slots=True)
class ReplayStats:
    """What a replay did: ``packets`` sent, ``bad_packets`` skipped (bad byte spans in the
    whole file), ``duration_s`` of log time replayed, ``wall_s`` taken, ``time_jumps`` (steps
    back or gaps over `MAX_WAIT_GAP_S` in the log time, sent without waiting)."""

    packets: int
    bad_packets: int
    duration_s: float
    wall_s: float
    time_jumps: int = 0

    def as_dict(self) -> dict[str, int | float]:
        """The statistics as a JSON-ready dict (``cosim replay --json``)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def _packet_length(data: bytes, start: int) -> int | None:
    """Length of the MAVLink packet whose marker is at ``data[start]``, or None if not one."""
    if start + 3 > len(data):
        return None
    marker, payload_len, incompat = data[start], data[start + 1], data[start + 2]
    if marker == MARKER_V2:
        return 12 + payload_len + (SIGNATURE_LEN if incompat & dialect.MAVLINK_IFLAG_SIGNED else 0)
    if marker == MARKER_V1:
        return 8 + payload_len
    return None


def _record_at(mav: dialect.MAVLink, data: bytes, pos: int) -> TlogRecord | None:
    """The valid record starting at byte ``pos``, or None."""
    start = pos + TIMESTAMP_LEN
    n = _packet_length(data, start)
    if n is None or start + n > len(data):
        return None
    packet = data[start : start + n]
    if packet[0] == MARKER_V2 and packet[2] & ~dialect.MAVLINK_IFLAG_SIGNED:
        return None  # unknown incompatibility flag: the receiver must drop it
    try:
        msg = mav.decode(bytearray(packet))
    except Exception:  # any failure to decode foreign bytes is "bad data"
        return None
    if isinstance(msg, dialect.MAVLink_unknown | dialect.MAVLink_bad_data):
        return None
    return TlogRecord(int.from_bytes(data[pos:start], "big"), packet, msg)


def _next_candidate(data: bytes, pos: int) -> int:
    """The smallest record offset > ``pos`` whose packet byte is a MAVLink marker (or EOF)."""
    hits = [
        i
        for i in (data.find(bytes([m]), pos + 1 + TIMESTAMP_LEN) for m in (MARKER_V1, MARKER_V2))
        if i >= 0
    ]
    return min(hits) - TIMESTAMP_LEN if hits else len(data)


def scan_tlog(data: bytes) -> Iterator[TlogRecord | int]:
    """The records of a tlog image, in order; an ``int`` (its byte count) for each bad span."""
    mav = dialect.MAVLink(None)
    pos, bad_from = 0, None
    while pos + TIMESTAMP_LEN < len(data):
        rec = _record_at(mav, data, pos)
        if rec is None:
            bad_from = pos if bad_from is None else bad_from
            pos = _next_candidate(data, pos)
            continue
        if bad_from is not None:
            yield pos - bad_from
            bad_from = None
        yield rec
        pos += TIMESTAMP_LEN + len(rec.packet)
    if bad_from is not None or pos < len(data):
        yield len(data) - (pos if bad_from is None else bad_from)


def _read_bytes(path: Path) -> bytes:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the telemetry log ({exc.strerror})") from None
    if not data:
        raise InputError(f"{path}: the telemetry log is empty")
    return data


def _no_packets(path: Path, size: int) -> InputError:
    return InputError(
        f"{path}: no valid MAVLink packet in {size} bytes (not a telemetry log, or corrupt "
        f"throughout)"
    )


def load_tlog(path: Path) -> tuple[list[TlogRecord], int]:
    """All valid records of a ``.tlog`` and the number of bad spans skipped.

    Raises `InputError` if the file cannot be read, is empty or holds no valid MAVLink packet.
    """
    data = _read_bytes(path)
    records: list[TlogRecord] = []
    bad = 0
    for item in scan_tlog(data):
        if isinstance(item, int):
            bad += 1
        else:
            records.append(item)
    if not records:
        raise _no_packets(path, len(data))
    return records, bad


def read_tlog(path: Path) -> list[tuple[int, dialect.MAVLink_message]]:
    """``(t_usec, message)`` of every valid packet of a ``.tlog``, in file order."""
    records, _ = load_tlog(path)
    return [(r.t_usec, r.msg) for r in records]


def tlog_to_frames(path: Path) -> dict[str, pd.DataFrame]:
    """One table per message type of a ``.tlog``, rows in file order.

    Columns: ``t_usec`` (record time, UNIX µs), ``src_system``, ``src_component``, ``seq``,
    then the message's fields in MAVLink units (``lat`` in degE7, ``alt`` in mm, ...).
    """
    rows: dict[str, list[dict[str, object]]] = {}
    for t_usec, msg in read_tlog(path):
        row: dict[str, object] = {
            "t_usec": t_usec,
            "src_system": msg.get_srcSystem(),
            "src_component": msg.get_srcComponent(),
            "seq": msg.get_seq(),
        }
        row.update((name, getattr(msg, name)) for name in msg.get_fieldnames())
        rows.setdefault(msg.get_type(), []).append(row)
    return {kind: pd.DataFrame(r) for kind, r in rows.items()}


def _check_window(from_s: float | None, to_s: float | None) -> None:
    for name, v in (("from_s", from_s), ("to_s", to_s)):
        if v is not None and not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"{name} = {v!r}: must be a time in s since the log start, >= 0")
    if from_s is not None and to_s is not None and to_s < from_s:
        raise InputError(f"to_s = {to_s:g} s is before from_s = {from_s:g} s")


class _Resigner:
    """Signs packets again with a key and fresh wall-clock signing timestamps (MAVLink 2
    signing: a receiver rejects a timestamp more than a minute behind its own clock, so a signed
    log replayed later is rejected unless signed again). Source system, component and sequence
    number are the packet's own."""

    def __init__(self, key: bytes) -> None:
        self.mav = dialect.MAVLink(None)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = 0

    def __call__(self, rec: TlogRecord) -> bytes:
        m, mav = rec.msg, self.mav
        mav.srcSystem, mav.srcComponent, mav.seq = (
            m.get_srcSystem(),
            m.get_srcComponent(),
            m.get_seq(),
        )
        mav.signing.timestamp = max(mav.signing.timestamp + 1, wall_signing_timestamp())
        return bytes(m.pack(mav))


class _Sender:
    """Paces records out to a link by their timestamps and keeps the replay statistics."""

    def __init__(self, link: Any, speed: float, resign: _Resigner | None = None) -> None:
        self.link, self.pacer, self.resign = link, Pacer(speed), resign
        self.packets, self.jumps, self.wall0 = 0, 0, time.monotonic()
        self.first_usec: int | None = None
        self.prev_usec: int | None = None

    def send(self, rec: TlogRecord) -> None:
        t_s = rec.t_usec * 1e-6
        if self.prev_usec is not None and not 0.0 <= t_s - self.prev_usec * 1e-6 <= MAX_WAIT_GAP_S:
            self.pacer.reanchor(t_s)  # a step back or a long gap: go on without waiting
            self.jumps += 1
        self.pacer.wait(t_s)
        self.link.write(rec.packet if self.resign is None else self.resign(rec))
        self.first_usec = rec.t_usec if self.first_usec is None else self.first_usec
        self.prev_usec = rec.t_usec
        self.packets += 1

    def stats(self, bad_packets: int) -> ReplayStats:
        span_s = 0.0
        if self.first_usec is not None and self.prev_usec is not None:
            span_s = (self.prev_usec - self.first_usec) * 1e-6
        return ReplayStats(
            self.packets, bad_packets, span_s, time.monotonic() - self.wall0, self.jumps
        )


def replay_log(
    tlog: Path,
    to_url: str,
    speed: float = 1.0,
    from_s: float | None = None,
    to_s: float | None = None,
    progress: bool = True,
    resign_key: bytes | None = None,
) -> ReplayStats:
    """Pace a ``.tlog`` out to a MAVLink URL by its own timestamps (``cosim replay``).

    Parameters
    ----------
    tlog : the telemetry log (``telemetry.tlog`` of a run, or any MAVLink ``.tlog``).
    to_url : pymavlink URL to send to, e.g. ``udpout:127.0.0.1:14550`` (QGroundControl and
        MAVProxy listen there by default).
    speed : log seconds per wall second (1.0 = as recorded, ``math.inf`` = no pacing).
    from_s, to_s : replay only the window of these times (s since the first packet).
    progress : show a progress bar on stderr.
    resign_key : sign every packet again with this 32-byte key and fresh timestamps (a signed
        log replayed more than a minute after it was written is otherwise rejected).

    Returns
    -------
    ReplayStats : packets sent, bad packets skipped, log and wall duration, time jumps.

    Raises
    ------
    InputError : unreadable, empty or packet-free log, bad speed/window or URL (exit 2).
        A log with some bad packets is replayed; the bad ones are skipped and counted.
    """
    check_speed(speed)
    _check_window(from_s, to_s)
    data = _read_bytes(tlog)
    lo = -math.inf if from_s is None else from_s
    hi = math.inf if to_s is None else to_s
    sender = _Sender(
        open_link(to_url), speed, None if resign_key is None else _Resigner(resign_key)
    )
    bar = tqdm(
        total=len(data),
        desc=f"replay {Path(tlog).name}",
        unit="B",
        unit_scale=True,
        file=sys.stderr,
        disable=not progress,
        mininterval=0.5,
    )
    t_first, bad = None, 0
    try:
        for item in scan_tlog(data):  # streamed: memory does not grow with the log
            if isinstance(item, int):
                bad += 1
                bar.update(item)
                continue
            bar.update(TIMESTAMP_LEN + len(item.packet))
            t_first = item.t_usec if t_first is None else t_first
            if lo <= (item.t_usec - t_first) * 1e-6 <= hi:
                sender.send(item)
    finally:
        bar.close()
        sender.link.close()
    if t_first is None:
        raise _no_packets(tlog, len(data))
    return sender.stats(bad)
