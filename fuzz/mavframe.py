"""Well-formed MAVLink 2 packets from fuzz bytes, so that mutations get past the CRC.

A fuzzer that flips a byte of a real packet breaks its checksum, and the parser drops it
as BAD_DATA before any handler runs. So a chunk of fuzz input is either sent as it is
(it starts with a MAVLink magic byte, 0xFD or 0xFE: the parser's own robustness), or it
is a *structured* message: ``selector u8 | payload``, which :func:`frame` packs into a
MAVLink 2 packet of message type ``types[selector % len(types)]`` with a correct header
and CRC: any field values, NaN and infinities included, arrive at the handlers.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from types import ModuleType
from typing import Any

from pymavlink.generator.mavcrc import x25crc

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
SYSID, COMPID = 245, 190  # the sender of structured messages (a ground station)


def frame(dialect: ModuleType, types: Sequence[str], chunk: bytes, seq: int = 0) -> bytes:
    """``chunk`` as a packet: raw if it starts with a magic byte, else structured."""
    if not chunk or chunk[0] in (MAGIC_V1, MAGIC_V2):
        return chunk
    cls: Any = getattr(dialect, f"MAVLink_{types[chunk[0] % len(types)].lower()}_message")
    payload = chunk[1:256]
    header = struct.pack(
        "<BBBBBBBHB",
        MAGIC_V2,
        len(payload),
        0,
        0,
        seq & 0xFF,
        SYSID,
        COMPID,
        cls.id & 0xFFFF,
        cls.id >> 16,
    )
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def structured(types: Sequence[str], msg: Any, mav: Any) -> bytes:
    """The structured chunk of a message packed by ``mav``: what :func:`frame` turns back
    into the same message (for seed corpora)."""
    packed = bytes(msg.pack(mav))
    return bytes([types.index(msg.get_type())]) + packed[10:-2]
