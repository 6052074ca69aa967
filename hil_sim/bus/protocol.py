"""Wire format between hilsim bus clients and the bus server (Unix stream socket).

Every record is ``u32 length | u8 type | body`` (little endian; ``length`` counts
the body only). CAN frames are struct-packed: ``f64 timestamp_s | u32 id |
u8 flags | u8 dlc | u16 sender | data``; control records carry small integers
or a JSON object. Times on the wire are integer nanoseconds of bus time
(virtual, or monotonic since server start). Anything malformed raises
:class:`ProtocolError`, and the server drops the peer that sent it.

Records (C = client, S = server):

========  ====  ==========================================================
HELLO     C->S  JSON: node, role ("can"|"control"), clocked, monitor, lossless,
                receive_own, filters, pid; must come first
WELCOME   S->C  JSON: channel, clock, bitrate, id, node, t_ns, mono0_ns
FRAME     both  a CAN frame (S->C: timestamp = delivery time, sender = client id)
NODE      S->C  u16 client id + node name (names the ``sender`` of frames)
TICK      S->C  i64: the tick the participant is due in is open
DONE      C->S  i64 next wake (-1: none); the first one joins the clock
SIDE      both  i64 t_ns (-1: server stamps) + u16 topic length + topic + JSON
FILTERS   C->S  JSON list of python-can filters (answered by REPLY)
STATS     C->S  request; EVENTS: request for the recent events
FAULTS    C->S  JSON list of medium faults (replaces the current ones)
SHUTDOWN  C->S  stop the server
REPLY     S->C  JSON {"ok": bool, ...} answering FILTERS/STATS/EVENTS/FAULTS/SHUTDOWN
BYE       both  orderly goodbye
========  ====  ==========================================================
"""
from __future__ import annotations

import json
import struct

from hil_sim.core.jsonsafe import json_default

MAX_BODY = 16 * 1024 * 1024

# record types
HELLO, WELCOME, FRAME, TICK, DONE, SIDE, STATS, FAULTS, SHUTDOWN, BYE, NODE, FILTERS, REPLY, EVENTS = range(1, 15)
TYPE_NAMES = {v: k for k, v in dict(HELLO=HELLO, WELCOME=WELCOME, FRAME=FRAME, TICK=TICK, DONE=DONE,
                                    SIDE=SIDE, STATS=STATS, FAULTS=FAULTS, SHUTDOWN=SHUTDOWN, BYE=BYE,
                                    NODE=NODE, FILTERS=FILTERS, REPLY=REPLY, EVENTS=EVENTS).items()}

# frame flags
F_EXT, F_RTR, F_ERR, F_FD, F_BRS, F_ESI, F_OWN = 1, 2, 4, 8, 16, 32, 64

HEADER = struct.Struct("<IB")
FRAME_BODY = struct.Struct("<dIBBH")
FRAME_HEAD = struct.Struct("<IBdIBBH")   # header + frame body, for one-shot packing
I64 = struct.Struct("<q")
SIDE_HEAD = struct.Struct("<qH")
U16 = struct.Struct("<H")
NO_WAKE = -1                             # DONE(next_wake) meaning "no further wake-up needed"


class ProtocolError(Exception):
    """A record that does not follow this wire format."""


def pack(rtype: int, body: bytes = b"") -> bytes:
    return HEADER.pack(len(body), rtype) + body


def pack_json(rtype: int, obj) -> bytes:
    return pack(rtype, json.dumps(obj, separators=(",", ":"), default=json_default).encode())


def unpack_json(body) -> object:
    try:
        return json.loads(bytes(body))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"bad JSON body: {exc}") from None


def pack_frame(timestamp_s: float, arbitration_id: int, flags: int, dlc: int, sender: int, data: bytes) -> bytes:
    return FRAME_HEAD.pack(FRAME_BODY.size + len(data), FRAME, timestamp_s, arbitration_id, flags, dlc,
                           sender, ) + data


def check_frame(arbitration_id: int, flags: int, dlc: int, data_len: int) -> None:
    """Raise ProtocolError unless the fields form a valid CAN 2.0 / CAN FD frame."""
    limit = 0x1FFFFFFF if flags & F_EXT else 0x7FF
    if arbitration_id > limit:
        raise ProtocolError(f"identifier 0x{arbitration_id:X} out of range")
    if flags & F_FD:
        if data_len > 64 or dlc > 64:
            raise ProtocolError(f"CAN FD frame with {data_len} data bytes (max 64)")
    elif data_len > 8 or dlc > 15:
        raise ProtocolError(f"classic CAN frame with dlc {dlc} and {data_len} data bytes (max 8)")


def unpack_frame(body) -> tuple[float, int, int, int, int, bytes]:
    """``(timestamp_s, id, flags, dlc, sender, data)`` of a FRAME body, validated."""
    if len(body) < FRAME_BODY.size:
        raise ProtocolError("truncated frame record")
    ts, can_id, flags, dlc, sender = FRAME_BODY.unpack_from(body)
    data = bytes(body[FRAME_BODY.size:])
    check_frame(can_id, flags, dlc, len(data))
    return ts, can_id, flags, dlc, sender, data


def pack_side(topic: str, t_ns: int, payload) -> bytes:
    t = topic.encode()
    body = SIDE_HEAD.pack(t_ns, len(t)) + t + json.dumps(payload, separators=(",", ":"),
                                                        default=json_default).encode()
    return pack(SIDE, body)


def unpack_side(body) -> tuple[str, int, bytes]:
    """``(topic, t_ns, json_bytes)``; the JSON is left for the consumer to parse."""
    if len(body) < SIDE_HEAD.size:
        raise ProtocolError("truncated side-channel record")
    t_ns, n = SIDE_HEAD.unpack_from(body)
    if SIDE_HEAD.size + n > len(body):
        raise ProtocolError("side-channel topic longer than its record")
    try:
        topic = bytes(body[SIDE_HEAD.size:SIDE_HEAD.size + n]).decode()
    except UnicodeDecodeError:
        raise ProtocolError("side-channel topic is not UTF-8") from None
    return topic, t_ns, bytes(body[SIDE_HEAD.size + n:])


def repack_side_time(body, t_ns: int) -> bytes:
    """A SIDE record with the same topic and payload, stamped ``t_ns``."""
    return HEADER.pack(len(body), SIDE) + I64.pack(t_ns) + bytes(body[8:])


def pack_i64(rtype: int, value: int) -> bytes:
    return HEADER.pack(8, rtype) + I64.pack(value)


def unpack_i64(body) -> int:
    if len(body) != 8:
        raise ProtocolError("integer record of wrong length")
    return I64.unpack(body)[0]


class RecordReader:
    """Splits a byte stream into ``(type, body)`` records."""

    __slots__ = ("buf", "error", "strict")

    def __init__(self, strict: bool = True) -> None:
        self.buf = bytearray()
        self.error: str | None = None    # set (non-strict) when the stream went bad
        self.strict = strict

    def feed(self, chunk: bytes) -> list[tuple[int, bytes]]:
        """The complete records in the stream so far. A malformed header raises
        ProtocolError (``strict``) or ends the records returned and sets ``error``."""
        if self.error is not None:
            return []
        # the usual chunk holds whole records: parse it as it is, buffer only an incomplete tail
        data = bytes(self.buf) + chunk if self.buf else bytes(chunk)
        out = []
        pos = 0
        end = len(data)
        unpack_from = HEADER.unpack_from
        while end - pos >= 5:
            length, rtype = unpack_from(data, pos)
            if length > MAX_BODY or not 1 <= rtype <= EVENTS:
                self.error = f"bad record header (type {rtype}, length {length})"
                if self.strict:
                    self.buf = bytearray(data)
                    raise ProtocolError(self.error)
                break
            stop = pos + 5 + length
            if stop > end:
                break
            out.append((rtype, data[pos + 5:stop]))
            pos = stop
        if pos < end:
            self.buf = bytearray(data[pos:])
        elif self.buf:
            self.buf = bytearray()
        return out

    @property
    def pending(self) -> int:
        """Bytes of an incomplete record still buffered (a truncated record at EOF)."""
        return len(self.buf)
