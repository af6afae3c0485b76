"""Where telemetry goes: the run's ``telemetry.tlog`` and, optionally, a live MAVLink link.

The ``.tlog`` is written directly, one record per packet: ``struct.pack('>Q', t_usec)`` (8-byte
big-endian UNIX µs of the *simulated* instant, so a replay shows the flight's own time) followed
by the raw MAVLink 2 packet (pymavlink's tlog format). Timestamps are rounded down to a multiple of 4 µs, as
pymavlink writes them, because pymavlink's log reader takes ``t_usec & 3`` as the link id.

The live link is any pymavlink connection URL (``udpout:127.0.0.1:14550``, ``tcp:host:port``,
``udpin:...``); the tlog and the link carry the same bytes. With ``speed`` set the stream is paced
against the wall clock (1.0 = real time), else it goes as fast as the run produces it.

MAVLink 2 signing: `load_signing_key` reads a key file holding either exactly 32 raw bytes (the
key), or text: 64 hexadecimal digits (the key), or any other text, a passphrase whose SHA-256 is
the key (what MAVProxy's ``signing setup PASSPHRASE`` uses; surrounding whitespace stripped).
Signing timestamps start at the wall clock (10 µs units since 2015-01-01 UTC, as pymavlink does)
because receivers reject a new stream more than a minute behind their own clock; a signed tlog
therefore differs from run to run and cannot be replayed to a receiver that checks signatures.
"""

from __future__ import annotations

import hashlib
import string
import struct
import time
from datetime import datetime
from pathlib import Path
from types import TracebackType
from typing import Any

from cosim.errors import InputError
from cosim.scenario import TelemetryConfig
from cosim.telemetry.mavlink import MavlinkEncoder, TelemetryEpoch, message_rates, unix_usec

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink 2 signing time origin
LINK_ID_MASK = ~3  # pymavlink's tlog reader takes t_usec & 3 as the link id


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing key of a key file (see the module docstring).

    Raises `InputError` if the file is missing, unreadable or empty.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read the signing key file ({exc.strerror})") from None
    if len(raw) == 32:
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise InputError(
            f"{p}: a signing key file holds 32 raw bytes, 64 hex digits or a "
            f"text passphrase; got {len(raw)} bytes of binary data"
        ) from None
    if not text:
        raise InputError(f"{p}: the signing key file is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def wall_signing_timestamp() -> int:
    """The current wall-clock time as a MAVLink 2 signing timestamp (10 µs since 2015)."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 1e5)


def tlog_record(t_usec: int, packet: bytes) -> bytes:
    """One ``.tlog`` record: 8-byte big-endian µs timestamp (link id 0) + the packet."""
    return struct.pack(">Q", t_usec & LINK_ID_MASK) + packet


def open_link(url: str, system_id: int = 255, component_id: int = 0) -> Any:
    """A pymavlink connection for writing raw packets to ``url``; `InputError` if it fails."""
    from pymavlink import mavutil  # imported on use: mavutil loads a dialect when imported

    if ":" not in url:
        raise InputError(
            f"MAVLink URL {url!r}: expected a pymavlink URL such as "
            f"udpout:127.0.0.1:14550 or tcp:127.0.0.1:5760"
        )
    try:
        return mavutil.mavlink_connection(
            url, source_system=system_id, source_component=component_id
        )
    except Exception as exc:  # pymavlink raises assorted OSError/ValueError/serial errors
        raise InputError(f"MAVLink URL {url!r}: cannot open ({exc})") from None


def check_speed(speed: float | None) -> None:
    """`InputError` unless ``speed`` is None (no pacing) or a positive factor (may be inf)."""
    if speed is not None and not speed > 0.0:
        raise InputError(f"speed = {speed!r}: must be a positive factor (1.0 = real time)")


class Pacer:
    """Sleeps so that log time ``t_s`` passes at ``speed`` × the wall clock."""

    def __init__(self, speed: float | None) -> None:
        self.speed = speed
        self._anchor: tuple[float, float] | None = None  # (log t_s, wall monotonic s)

    def reanchor(self, t_s: float) -> None:
        """Let ``t_s`` be now (after a gap in the log that must not be waited for)."""
        self._anchor = (t_s, time.monotonic())

    def wait(self, t_s: float) -> None:
        """Block until log time ``t_s`` (s) is due."""
        if self.speed is None or self.speed == float("inf"):
            return
        if self._anchor is None:
            self.reanchor(t_s)
            return
        t0, wall0 = self._anchor
        delay = wall0 + (t_s - t0) / self.speed - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)


class TelemetryStream:
    """The telemetry of one run: always a ``.tlog``, optionally a live link.

    Parameters
    ----------
    config : the scenario's ``[telemetry]`` section (ids and message rates).
    epoch_utc : the scenario epoch (aware UTC) at ``t_s = 0``.
    tlog_path : the ``.tlog`` to write (replaced if it exists; parent directories created).
    live_url : pymavlink URL of a live link (``udpout:127.0.0.1:14550``), or None.
    speed : pacing of the live link, simulated s per wall s (1.0 = ``--realtime``); None =
        as fast as the run goes.
    signing_key : 32-byte MAVLink 2 signing key (`load_signing_key`), or None: unsigned.

    Use as a context manager, or call `close`. `InputError` for a bad URL, speed or key.
    """

    def __init__(
        self,
        config: TelemetryConfig,
        epoch_utc: datetime,
        tlog_path: Path,
        live_url: str | None = None,
        speed: float | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        check_speed(speed)
        if signing_key is not None and len(signing_key) != 32:
            raise InputError(f"signing key: must be 32 bytes, got {len(signing_key)}")
        self.epoch_utc = epoch_utc
        self.encoder = MavlinkEncoder(
            message_rates(config),
            epoch_utc,
            config.system_id,
            config.component_id,
            signing_key=signing_key,
            signing_timestamp=wall_signing_timestamp(),
        )
        self.packets = 0
        self._pacer = Pacer(speed)
        self._link = (
            None if live_url is None else open_link(live_url, config.system_id, config.component_id)
        )
        tlog_path = Path(tlog_path)
        tlog_path.parent.mkdir(parents=True, exist_ok=True)
        self._tlog = tlog_path.open("wb")

    def emit(self, epoch: TelemetryEpoch) -> None:
        """Send and log the packets of one navigator epoch (pacing the live link if asked)."""
        packets = self.encoder.encode(epoch)
        if packets:  # one record per packet (tlog_record), all stamped with this epoch's time
            stamp = tlog_record(unix_usec(self.epoch_utc, epoch.t_s), b"")
            self._tlog.write(stamp + stamp.join(packets))
        if self._link is not None:
            self._pacer.wait(epoch.t_s)
            for p in packets:
                self._link.write(p)
        self.packets += len(packets)

    def close(self) -> None:
        """Flush and close the tlog and the live link (idempotent)."""
        if not self._tlog.closed:
            self._tlog.close()
        if self._link is not None:
            self._link.close()
            self._link = None

    def __enter__(self) -> TelemetryStream:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
