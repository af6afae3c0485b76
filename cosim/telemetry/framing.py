"""MAVLink 2 framing of a message given as its fields, without building pymavlink's message object.

The bytes are pymavlink's (``MAVLink_message.pack``, MAVLink 2 serialization): the 10-byte
header (magic 0xFD, payload length, incompatibility flags, compatibility flags, sequence, system
and component id, 24-bit message id), the payload in wire order (fields sorted by type size,
extensions last) with its trailing zero bytes cut, the CRC-16/MCRF4XX of header and payload
seeded with the message's CRC_EXTRA, and, when signing, the 13-byte signature (link id, 48-bit
timestamp, the first 6 bytes of SHA-256(key + packet)). The field layout comes from pymavlink's
generated class, so the dialect stays the one source; a test compares every packet of an approach
with pymavlink's, signed and unsigned. Per message type the constant parts are formed once (the
wire order, the zeros of the extensions left out, the 3-byte id, the CRC_EXTRA byte); a packet
is then one ``struct`` pack of its payload, one of its header and one CRC.
"""

from __future__ import annotations

import hashlib
import operator
import struct
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

MAGIC_V2 = 0xFD
IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED
_MAGIC = bytes((MAGIC_V2,))
_x25crc = mavlink2.x25crc  # CRC-16/MCRF4XX (pymavlink's, C when fastcrc is installed)
_CRC = struct.Struct("<H")
_LINK_TIME = struct.Struct("<BQ")  # link id, then the timestamp's low 6 bytes (the first 7 bytes)


class Fields(NamedTuple):
    """One message before framing: its pymavlink class and its field values in the class's
    constructor order (common.xml order, extensions last; extensions left out are zero)."""

    cls: type[mavlink2.MAVLink_message]
    values: tuple[Any, ...]

    def message(self) -> mavlink2.MAVLink_message:
        """The pymavlink message object of these fields."""
        return self.cls(*self.values)


class _Layout:
    """How a class's constructor fields go on the wire: the wire order, number arrays
    flattened, the extensions left out filled with zeros; its id and CRC_EXTRA as bytes."""

    def __init__(self, cls: type[mavlink2.MAVLink_message]) -> None:
        self.msg_id, self.crc_extra, self.struct = cls.id, bytes((cls.crc_extra,)), cls.unpacker
        self.id_bytes = bytes((cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16))  # 24-bit LE
        names = list(cls.fieldnames)
        length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # wire order
        ctype = dict(zip(names, cls.fieldtypes, strict=True))  # constructor order
        self.wire = operator.itemgetter(*(names.index(f) for f in cls.ordered_fieldnames))
        self.arrays = any(length[f] and ctype[f] != "char" for f in names)
        self.zeros = tuple(
            b"" if ctype[f] == "char" else (0,) * length[f] if length[f] else 0 for f in names
        )
        self.n_fields = len(names)

    def payload(self, values: tuple[Any, ...]) -> bytes:
        if len(values) < self.n_fields:
            values = (*values, *self.zeros[len(values) :])
        fields = self.wire(values)
        if self.arrays:  # a number array goes on the wire as its elements
            fields = [x for v in fields for x in (v if isinstance(v, list | tuple) else (v,))]
        return self.struct.pack(*fields)


_LAYOUTS: dict[type[mavlink2.MAVLink_message], _Layout] = {}


def _layout(cls: type[mavlink2.MAVLink_message]) -> _Layout:
    if cls not in _LAYOUTS:
        _LAYOUTS[cls] = _Layout(cls)
    return _LAYOUTS[cls]


def frame(mav: mavlink2.MAVLink, fields: Fields) -> bytes:
    """The packet ``fields.message().pack(mav)`` gives, with ``mav``'s sequence number, ids and
    signing state (a signed packet advances ``mav.signing.timestamp`` by one, as pymavlink does);
    the caller advances ``mav.seq``."""
    lay = _LAYOUTS.get(fields.cls) or _layout(fields.cls)
    full = lay.payload(fields.values)
    payload = full.rstrip(b"\x00") or full[:1]  # MAVLink 2 cuts trailing zeros, keeps one byte
    signing = mav.signing
    signed = signing.sign_outgoing
    # the header after the magic: length, flags, seq, system, component, 24-bit id
    body = (
        bytes(
            (
                len(payload),
                IFLAG_SIGNED if signed else 0,
                0,
                mav.seq,
                mav.srcSystem,
                mav.srcComponent,
            )
        )
        + lay.id_bytes
        + payload
    )
    packet = _MAGIC + body + _CRC.pack(_x25crc(body + lay.crc_extra).crc)
    if signed:
        packet += _LINK_TIME.pack(signing.link_id, signing.timestamp)[:7]
        packet += hashlib.sha256(signing.secret_key + packet).digest()[:6]
        signing.timestamp += 1
    return packet
