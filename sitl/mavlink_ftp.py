"""MAVLink FTP (FILE_TRANSFER_PROTOCOL, 110) for a vehicle with no files.

Ground stations try FTP before the parameter protocol: MAVProxy and Mission Planner open
``@PARAM/param.pck`` (ArduPilot's packed parameter file) and fall back to
PARAM_REQUEST_LIST when that fails. Without an answer they wait out their FTP timeout
first, so the shim answers every request at once. It serves no files: each request is
refused with the protocol's NAK and error code, so a client falls back immediately; the
parameters themselves come over PARAM_REQUEST_LIST. (Serving a real ``param.pck`` would
only make the download faster; refusing is what a vehicle without that file does.)

The answers follow the MAVLink FTP spec and ArduPilot's server (``GCS_FTP.cpp``): the reply
carries ``seq`` + 1, the request's ``session``, ``req_opcode`` = the request's opcode, and a
NAK carries its error code in ``data[0]`` (``size`` 1). Terminate/ResetSessions and the
no-op are ACKed (there is nothing to close); opening, listing or checksumming a path is
FileNotFound; reading or writing without an open file is FileNotFound, as ArduPilot
answers; creating files or directories fails (Fail: read-only, nothing to write to);
an oversized request is InvalidDataSize; unknown opcodes are UnknownCommand.
"""

from __future__ import annotations

import struct
from typing import Any

from sitl.mavlink_core import EndpointCore
from sitl.mavlink_link import Addr, Link

# Opcodes (MAVLink FTP spec).
OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_LIST_DIRECTORY = 0, 1, 2, 3
OP_OPEN_FILE_RO, OP_READ_FILE, OP_CREATE_FILE, OP_WRITE_FILE = 4, 5, 6, 7
OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO = 8, 9, 10, 11
OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE = 12, 13, 14, 15
OP_ACK, OP_NAK = 128, 129
# NAK error codes.
ERR_FAIL, ERR_INVALID_DATA_SIZE, ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 1, 3, 7, 10

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset
PAYLOAD_LEN = 251
DATA_MAX = PAYLOAD_LEN - HEADER.size  # 239

_ACKED = frozenset({OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS})
_NOT_FOUND = frozenset(
    {
        OP_LIST_DIRECTORY,
        OP_OPEN_FILE_RO,
        OP_READ_FILE,
        OP_WRITE_FILE,
        OP_REMOVE_FILE,
        OP_REMOVE_DIRECTORY,
        OP_OPEN_FILE_WO,
        OP_TRUNCATE_FILE,
        OP_RENAME,
        OP_CALC_FILE_CRC32,
        OP_BURST_READ_FILE,
    }
)
_READ_ONLY = frozenset({OP_CREATE_FILE, OP_CREATE_DIRECTORY})


def ftp_reply(request: bytes) -> bytes | None:
    """The 251-byte reply payload to one request payload; None for replies (ACK/NAK)
    that reached us, which a server eats."""
    raw = bytes(request[:PAYLOAD_LEN]).ljust(PAYLOAD_LEN, b"\x00")
    seq, session, opcode, size, _, _, _, _ = HEADER.unpack_from(raw)
    if opcode in (OP_ACK, OP_NAK):
        return None
    if size > DATA_MAX:
        error: int | None = ERR_INVALID_DATA_SIZE
    elif opcode in _ACKED:
        error = None
    elif opcode in _NOT_FOUND:
        error = ERR_FILE_NOT_FOUND
    elif opcode in _READ_ONLY:
        error = ERR_FAIL
    else:
        error = ERR_UNKNOWN_COMMAND
    reply_op, data = (OP_ACK, b"") if error is None else (OP_NAK, bytes([error]))
    header = HEADER.pack((seq + 1) & 0xFFFF, session, reply_op, len(data), opcode, 0, 0, 0)
    return (header + data).ljust(PAYLOAD_LEN, b"\x00")


class FtpMixin(EndpointCore):
    """FILE_TRANSFER_PROTOCOL handler of the endpoint."""

    def _on_file_transfer_protocol(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        reply = ftp_reply(bytes(m.payload))
        if reply is None:
            return
        self.stats["ftp_nak" if reply[3] == OP_NAK else "ftp_ack"] += 1
        msg = self.mav.file_transfer_protocol_encode(
            0, m.get_srcSystem(), m.get_srcComponent(), list(reply)
        )
        self._send(link, msg, addr)
