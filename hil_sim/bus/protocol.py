"""Wire format between hilsim bus clients and the bus server (Unix stream socket).

Every record is ``u32 length | u8 type | body`` (little endian; ``length`` counts
the body only). CAN frames are struct-packed: ``f64 timestamp_s | u32 id |
u8 flags | u8 dlc | u16 sender | data``; control records carry small integers
or a JSON object. Times on the wire are integer nanoseconds of bus time
(virtual, or monotonic since server start). Anything malformed or out of
bounds (``CLIENT_LIMITS``, ``MAX_TIME_NS``, ``MAX_NODE_NAME``, ``MAX_TOPIC``...)
raises :class:`ProtocolError`, and the server drops the peer that sent it.

Records (C = client, S = server):

========  ====  ==========================================================
HELLO     C->S  JSON: node, role ("participant"|"monitor"|"recorder"|"control"; "can":
                from the flags), clocked, monitor, lossless, receive_own, filters,
                pid, token (the control token, if the client can read it); must
                come first. A refused HELLO is answered by REPLY {"ok": false}
WELCOME   S->C  JSON: channel, clock, bitrate, id, node, role, control, t_ns, mono0_ns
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

import re
import struct

from hil_sim.core.jsonsafe import compact_dumps, dumps_reads_back, loads

MAX_BODY = 16 * 1024 * 1024             # any record a client accepts from its server

# Bounds of what a client may send (documented in the README); a record outside them closes
# the client's connection with a logged reason.
MAX_TIME_NS = 10**15                     # bus times and wakes: 1e6 s (11.6 days) of bus time
MAX_NODE_NAME = 64                       # bytes of a node name (printable ASCII)
MAX_TOPIC = 128                          # bytes of a side-channel topic
MAX_SIDE_BODY = 1 << 20                  # a side-channel record (topic + JSON): 1 MiB
MAX_JSON_BODY = 64 * 1024                # HELLO, FILTERS, FAULTS
MAX_FILTERS = 512
_NODE_RE = re.compile(r"^[\x21-\x7e]([\x20-\x7e]*[\x21-\x7e])?$")
_TOPIC_RE = re.compile(r"^/[\x21-\x7e]*$")

# record types
HELLO, WELCOME, FRAME, TICK, DONE, SIDE, STATS, FAULTS, SHUTDOWN, BYE, NODE, FILTERS, REPLY, EVENTS = range(1, 15)
TYPE_NAMES = {v: k for k, v in dict(HELLO=HELLO, WELCOME=WELCOME, FRAME=FRAME, TICK=TICK, DONE=DONE,
                                    SIDE=SIDE, STATS=STATS, FAULTS=FAULTS, SHUTDOWN=SHUTDOWN, BYE=BYE,
                                    NODE=NODE, FILTERS=FILTERS, REPLY=REPLY, EVENTS=EVENTS).items()}

# largest body per record type: what a client accepts from the server (ANY_LIMITS) and what the
# server accepts from a client (CLIENT_LIMITS; -1: a type a client never sends). The header is
# checked before the body is buffered.
ANY_LIMITS = (-1,) + (MAX_BODY,) * EVENTS
CLIENT_LIMITS = tuple({HELLO: MAX_JSON_BODY, FRAME: 16 + 64, DONE: 8, SIDE: MAX_SIDE_BODY, STATS: 0,
                       FAULTS: MAX_JSON_BODY, SHUTDOWN: 0, BYE: 0, FILTERS: MAX_JSON_BODY,
                       EVENTS: 0}.get(t, -1) for t in range(EVENTS + 1))

# frame flags
F_EXT, F_RTR, F_ERR, F_FD, F_BRS, F_ESI, F_OWN = 1, 2, 4, 8, 16, 32, 64
F_ALL = 127
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))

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
    return pack(rtype, compact_dumps(obj))


def unpack_json(body) -> object:
    """The JSON value of a record's body (`hil_sim.core.jsonsafe.loads`: msgspec, and `json.loads`
    for the NaN tokens `pack_side` writes)."""
    try:
        return loads(bytes(body))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"bad JSON body: {exc}") from None


def pack_frame(timestamp_s: float, arbitration_id: int, flags: int, dlc: int, sender: int, data: bytes) -> bytes:
    return FRAME_HEAD.pack(FRAME_BODY.size + len(data), FRAME, timestamp_s, arbitration_id, flags, dlc,
                           sender, ) + data


def check_frame(arbitration_id: int, flags: int, dlc: int, data_len: int) -> None:
    """Raise ProtocolError unless the fields form a valid CAN 2.0 / CAN FD frame."""
    if flags & ~F_ALL:
        raise ProtocolError(f"unknown frame flags 0x{flags:02X}")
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
    return pack_side_reads_back(topic, t_ns, payload)[0]


def pack_side_reads_back(topic: str, t_ns: int, payload) -> tuple[bytes, bool]:
    """``(pack_side(...), reads_back)``: whether reading the record's JSON gives ``payload`` again
    exactly (`hil_sim.core.jsonsafe.dumps_reads_back`)."""
    t = topic.encode()
    # dumps_reads_back: json.dumps(payload, separators=(",", ":"), default=json_default), the same bytes
    text, back = dumps_reads_back(payload)
    return pack(SIDE, SIDE_HEAD.pack(t_ns, len(t)) + t + text), back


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


class ObjectSide(bytes):
    """A SIDE record that an in-process client packed from a dict (`pack_side`: ``json.dumps`` of
    a dict is a JSON object, which `unpack_json` reads back), handed over as it is on the
    structured lane: the server checks it as any SIDE record but need not parse its JSON to
    know that the payload is an object (``check_side(..., known_object=True)``)."""

    __slots__ = ()


class PayloadSide(ObjectSide):
    """An `ObjectSide` (or, from the server to an in-process monitor, the SIDE record it made of
    one) with ``payload``: a copy of the dict its JSON was made from, which is exactly what
    reading that JSON gives (`hil_sim.core.jsonsafe.reads_back`: a flat record of str keys and
    finite numbers, the plant's truth), so an in-process monitor need not parse it."""

    payload: dict


def payload_side(rec: bytes, payload: dict) -> PayloadSide:
    out = PayloadSide(rec)
    out.payload = payload
    return out


def check_side(topic: str, t_ns: int, payload: bytes, known_object: bool = False) -> None:
    """Raise ProtocolError unless a client's side-channel record is within bounds: a topic of
    printable ASCII starting with '/', a time of -1 (server stamps) or 0..MAX_TIME_NS, a JSON
    object as payload (``known_object``: the sender made it from a dict, `ObjectSide`)."""
    if len(topic) > MAX_TOPIC or not _TOPIC_RE.match(topic):
        raise ProtocolError(f"side-channel topic {topic[:40]!r}: expected '/' and printable ASCII, "
                            f"at most {MAX_TOPIC} bytes")
    check_time(t_ns, "side-channel time", allow_none=True)
    if not known_object and not isinstance(unpack_json(payload), dict):
        raise ProtocolError("side-channel payload is not a JSON object")


def check_time(t_ns: int, what: str, allow_none: bool = False) -> int:
    """``t_ns`` if it lies in 0..MAX_TIME_NS (or is -1 with ``allow_none``), else ProtocolError."""
    if not (0 <= t_ns <= MAX_TIME_NS or (allow_none and t_ns == -1)):
        raise ProtocolError(f"{what} {t_ns} ns out of range (0..{MAX_TIME_NS}"
                            + (", or -1)" if allow_none else ")"))
    return t_ns


def check_node_name(name) -> str:
    """A node name: printable ASCII, no leading/trailing blank, 1..MAX_NODE_NAME bytes."""
    if not isinstance(name, str) or len(name) > MAX_NODE_NAME or not _NODE_RE.match(name):
        shown = repr(name[:40]) if isinstance(name, str) else type(name).__name__
        raise ProtocolError(f"node name {shown}: expected 1..{MAX_NODE_NAME} printable ASCII characters")
    return name


def parse_filters(raw) -> list | None:
    """python-can filters as JSON -> ``[(can_id, can_mask, extended or None)]`` (None: all frames)."""
    if raw is None or raw == []:
        return None
    if not isinstance(raw, list) or len(raw) > MAX_FILTERS:
        raise ProtocolError(f"filters: expected a list of at most {MAX_FILTERS} objects")
    out = []
    for f in raw:
        if not isinstance(f, dict):
            raise ProtocolError("filter is not an object")
        can_id, mask, ext = f.get("can_id"), f.get("can_mask"), f.get("extended")
        for v in (can_id, mask):
            if type(v) is not int or not 0 <= v <= 0x1FFFFFFF:
                raise ProtocolError(f"filter can_id/can_mask {v!r}: expected an integer 0..0x1FFFFFFF")
        if ext is not None and not isinstance(ext, bool):
            raise ProtocolError(f"filter extended {ext!r}: expected true, false or null")
        out.append((can_id, mask, ext))
    return out


def repack_side_time(body, t_ns: int) -> bytes:
    """A SIDE record with the same topic and payload, stamped ``t_ns``."""
    return HEADER.pack(len(body), SIDE) + I64.pack(t_ns) + bytes(body[8:])


def pack_i64(rtype: int, value: int) -> bytes:
    return HEADER.pack(8, rtype) + I64.pack(value)


def unpack_i64(body) -> int:
    if len(body) != 8:
        raise ProtocolError("integer record of wrong length")
    return I64.unpack(body)[0]


def unpack_done(body) -> int:
    """A DONE record's next wake: NO_WAKE or 0..MAX_TIME_NS."""
    return check_time(unpack_i64(body), "DONE wake", allow_none=True)


class RecordReader:
    """Splits a byte stream into ``(type, body)`` records.

    ``limits[type]`` is the largest body accepted (-1: a type not accepted); a header outside
    them is an error before any of its body is buffered. An incomplete record grows one buffer
    in place (amortised O(1) per byte) and is parsed once it is complete, so a large record
    costs linear time, not a copy per chunk."""

    __slots__ = ("buf", "error", "strict", "limits", "need")

    def __init__(self, strict: bool = True, limits: tuple = ANY_LIMITS) -> None:
        self.buf = bytearray()
        self.error: str | None = None    # set (non-strict) when the stream went bad
        self.strict = strict
        self.limits = limits
        self.need = 0                    # bytes the buffered record needs to be complete

    def feed(self, chunk: bytes) -> list[tuple[int, bytes]]:
        """The complete records in the stream so far. A malformed header raises
        ProtocolError (``strict``) or ends the records returned and sets ``error``."""
        if self.error is not None:
            return []
        buf = self.buf
        if buf:
            if len(buf) + len(chunk) < self.need:
                buf += chunk             # still incomplete: nothing to parse yet
                return []
            data = bytes(buf) + chunk
        else:                            # the usual chunk holds whole records: parse it as it is
            data = chunk
        out = []
        pos = 0
        end = len(data)
        unpack_from = HEADER.unpack_from
        limits = self.limits
        top = len(limits)
        need = 5
        while end - pos >= 5:
            length, rtype = unpack_from(data, pos)
            if rtype >= top or length > limits[rtype]:
                self.error = (f"bad record header (type {rtype}, length {length})" if rtype >= top
                              or limits[rtype] < 0 else
                              f"{TYPE_NAMES.get(rtype, rtype)} record of {length} bytes "
                              f"(max {limits[rtype]})")
                self.buf = bytearray(data[pos:]) if self.strict else bytearray()
                if self.strict:
                    raise ProtocolError(self.error)
                return out
            stop = pos + 5 + length
            if stop > end:
                need = 5 + length
                break
            out.append((rtype, data[pos + 5:stop]))
            pos = stop
        if pos < end:
            self.buf = bytearray(data[pos:])
            self.need = need
        elif buf:
            self.buf = bytearray()
        return out

    @property
    def pending(self) -> int:
        """Bytes of an incomplete record still buffered (a truncated record at EOF)."""
        return len(self.buf)
