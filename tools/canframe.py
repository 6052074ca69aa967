"""can-utils text formats for python-can messages, shared by dump, send and stats.

* :func:`parse_frame`: ``cansend`` frame syntax -> ``can.Message``;
* :func:`candump_frame`: ``candump``'s screen format of one frame
  (``123   [4]  DE AD BE EF``), :func:`log_frame` / :func:`log_line` its log
  format (``(1700000000.123456) eawd0 123#DEADBEEF``, what ``candump -L``
  prints and ``can.CanutilsLogReader`` reads);
* :class:`TimestampFormatter`: candump's ``-t a|A|d|z`` timestamps;
* :func:`parse_filters`: candump's ``ID:MASK``, ``ID~MASK``, ``#ERRMASK`` and
  ``j`` filters on one channel, applied in software so that they work on any
  python-can bus (the one parser: `hil_sim.core.frames`, re-exported here);
* :func:`format_value`: a decoded signal value with its unit.

Frames are compared against filters the way SocketCAN does: as a 32-bit
``can_id`` word carrying the flags ``0x80000000`` (extended), ``0x40000000``
(remote) and ``0x20000000`` (error) next to the identifier.
"""
from __future__ import annotations

import re
import time
from decimal import Decimal

import can

from hil_sim.core.frames import (CAN_EFF_MASK, CAN_ERR_FLAG, CAN_SFF_MASK, CANFD_LENGTHS,  # noqa: F401
                                 FILTER_SYNTAX, ChannelFilters, FilterSet, IdFilter, can_id_word, error_class,
                                 looks_like_filter, parse_channel_filters, parse_filter_item, parse_filter_list)
from hil_sim.core.frames import CAN_ERR_MASK
from hil_sim.core.frames import FilterSyntaxError as FrameSyntaxError

CAN_ERR_DLC = 8
CANFD_BRS = 0x01
CANFD_ESI = 0x02
CAN_MAX_DLEN = 8
CANFD_MAX_DLEN = 64

CANSEND_SYNTAX = ("<can_id>#{data}, <can_id>#R{len} or <can_id>##<flags>{data} with a 3-digit "
                  "(standard) or 8-digit (extended) hex ID, e.g. 123#DEADBEEF, 1F334455#11, "
                  "123#R4, 123##1DEADBEEF (see 'hil-sim send --help')")

_HEX = re.compile(r"^[0-9A-Fa-f]+$")


# --------------------------------------------------------------------------- cansend syntax

def parse_frame(text: str) -> can.Message:
    """Parse ``cansend``'s frame syntax into a message.

    ``123#DEADBEEF`` (standard), ``1F334455#11`` (extended: 8 digits),
    ``123#R`` / ``123#R4`` (remote request, optional DLC 0..8), ``123#`` (no
    data), ``123##1DEADBEEF`` (CAN FD, flags digit: 1 = bit rate switch,
    2 = error state indicator), ``20000080#0000000000000000`` (8 digits with the
    error flag 0x20000000: an error frame). Data bytes may be separated by dots
    (``11.22.33``). Raises :class:`FrameSyntaxError` naming what is wrong."""
    s = text.strip()
    if "#" not in s:
        raise FrameSyntaxError(f"no '#' between CAN ID and data in {text!r}")
    ident, rest = s.split("#", 1)
    if len(ident) not in (3, 8):
        raise FrameSyntaxError(f"CAN ID {ident!r} must be 3 hex digits (standard) or 8 (extended)")
    if not _HEX.match(ident):
        raise FrameSyntaxError(f"CAN ID {ident!r} is not hexadecimal")
    can_id = int(ident, 16)
    extended = len(ident) == 8
    is_error = False
    if extended:
        if can_id & CAN_ERR_FLAG:
            is_error = True
        elif can_id > CAN_EFF_MASK:
            raise FrameSyntaxError(f"extended CAN ID {ident} is above 1FFFFFFF")
    elif can_id > CAN_SFF_MASK:
        raise FrameSyntaxError(f"standard CAN ID {ident} is above 7FF (use 8 digits for an extended ID)")

    if rest[:1] in ("R", "r"):
        if is_error:
            raise FrameSyntaxError("an error frame cannot be a remote request")
        dlc_text = rest[1:]
        if dlc_text == "":
            dlc = 0
        elif len(dlc_text) == 1 and dlc_text.isdigit() and int(dlc_text) <= 8:
            dlc = int(dlc_text)
        else:
            raise FrameSyntaxError(f"remote request length {dlc_text!r} must be one digit 0..8")
        return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=True,
                           dlc=dlc, data=b"")

    is_fd = False
    flags = 0
    maxlen = CAN_MAX_DLEN
    if rest.startswith("#"):
        if is_error:
            raise FrameSyntaxError("an error frame cannot be a CAN FD frame")
        if len(rest) < 2 or not _HEX.match(rest[1]):
            raise FrameSyntaxError("CAN FD frame needs one hex flags digit after '##' (e.g. 123##1DEADBEEF)")
        flags = int(rest[1], 16)
        rest = rest[2:]
        is_fd = True
        maxlen = CANFD_MAX_DLEN

    data = _parse_data(rest, maxlen)
    if is_fd and len(data) not in CANFD_LENGTHS:
        raise FrameSyntaxError(f"CAN FD data length {len(data)} is not one of "
                               f"{', '.join(map(str, CANFD_LENGTHS))}")
    if is_error:
        return can.Message(arbitration_id=can_id & CAN_ERR_MASK, is_extended_id=True,
                           is_error_frame=True, data=data.ljust(CAN_ERR_DLC, b"\x00")[:CAN_ERR_DLC])
    return can.Message(arbitration_id=can_id, is_extended_id=extended, is_fd=is_fd,
                       bitrate_switch=bool(flags & CANFD_BRS),
                       error_state_indicator=bool(flags & CANFD_ESI), data=data)


def _parse_data(text: str, maxlen: int) -> bytes:
    if text.startswith(".") or text.endswith(".") or ".." in text:
        raise FrameSyntaxError(f"misplaced '.' in data {text!r}: dots go only between bytes")
    groups = text.split(".") if text else []
    out = bytearray()
    for g in groups:
        if not _HEX.match(g):
            raise FrameSyntaxError(f"data {text!r} is not hexadecimal")
        if len(g) % 2:
            raise FrameSyntaxError(f"data {text!r} has an odd number of hex digits (two per byte)")
        out += bytes.fromhex(g)
    if len(out) > maxlen:
        raise FrameSyntaxError(f"{len(out)} data bytes, at most {maxlen} allowed")
    return bytes(out)


# --------------------------------------------------------------------------- candump output

def payload(msg: can.Message) -> bytes:
    """The data bytes as candump shows them (error frames always 8 bytes)."""
    data = bytes(msg.data or b"")
    if msg.is_error_frame:
        return data.ljust(CAN_ERR_DLC, b"\x00")[:CAN_ERR_DLC]
    return data[:CANFD_MAX_DLEN if msg.is_fd else CAN_MAX_DLEN]


def format_id(msg: can.Message) -> str:
    """``123`` (standard), ``1F334455`` (extended), ``20000080`` (error frame)."""
    if msg.is_error_frame:
        return f"{CAN_ERR_FLAG | error_class(msg):08X}"
    if msg.is_extended_id:
        return f"{msg.arbitration_id & CAN_EFF_MASK:08X}"
    return f"{msg.arbitration_id & CAN_SFF_MASK:03X}"


def candump_frame(msg: can.Message, *, indent_sff: bool = False, ascii_: bool = False) -> str:
    """candump's screen format of one frame, without timestamp and interface.

    ``123   [4]  DE AD BE EF``; extended IDs with 8 digits (once one has been
    seen candump indents standard IDs by 5 columns: ``indent_sff``);
    ``123   [0]  remote request``; CAN FD ``123  [12]  ...``; error frames
    ``20000080   [8]  00 ... 00   ERRORFRAME``; ``ascii_`` adds the
    printable characters like ``candump -a``."""
    if msg.is_error_frame or msg.is_extended_id:
        text = format_id(msg) + "  "
    else:
        text = ("     " if indent_sff else "") + format_id(msg) + "  "
    if msg.is_remote_frame and not msg.is_fd:
        return text + f" [{msg.dlc}]  remote request"
    data = payload(msg)
    n = len(data)
    text += f"[{n:02d}] " if msg.is_fd and not msg.is_error_frame else f" [{n}] "
    text += "".join(f" {b:02X}" for b in data)
    if n <= CAN_MAX_DLEN:
        if msg.is_error_frame:
            text += "ERRORFRAME".rjust(3 * (CAN_MAX_DLEN - n) + 13)
        elif ascii_:
            text += "'".rjust(3 * (CAN_MAX_DLEN - n) + 4)
            text += "".join(chr(b) if 0x1F < b < 0x7F else "." for b in data) + "'"
    return text


_ERROR_CLASSES = ("tx-timeout", "lost-arbitration", "controller-problem", "protocol-violation",
                  "transceiver-status", "no-acknowledgement-on-tx", "bus-off", "bus-error",
                  "restarted-after-bus-off")
_CONTROLLER_PROBLEMS = ("rx-overflow", "tx-overflow", "rx-error-warning", "tx-error-warning",
                        "rx-error-passive", "tx-error-passive")
_PROTOCOL_TYPES = ("single-bit-error", "frame-format-error", "bit-stuffing-error",
                   "tx-dominant-bit-error", "tx-recessive-bit-error", "bus-overload",
                   "back-to-error-active", "error-on-tx")


def describe_error_frame(msg: can.Message) -> list[str]:
    """Human-readable error classes of an error frame (``candump -e``)."""
    cls = error_class(msg)
    data = payload(msg)
    out = []
    for i, name in enumerate(_ERROR_CLASSES):
        if not cls & (1 << i):
            continue
        if name == "lost-arbitration":
            name += f"{{at bit {data[0]}}}"
        elif name == "controller-problem":
            name += "{" + ",".join(p for j, p in enumerate(_CONTROLLER_PROBLEMS) if data[1] & (1 << j)) + "}"
        elif name == "protocol-violation":
            name += "{{" + ",".join(p for j, p in enumerate(_PROTOCOL_TYPES) if data[2] & (1 << j)) + "}}"
        out.append(name)
    if data[6] or data[7]:
        out.append(f"error-counter-tx-rx{{{{{data[6]}}}{{{data[7]}}}}}")
    return out


def log_frame(msg: can.Message) -> str:
    """The frame part of candump's log format: ``123#DEADBEEF``, ``1F334455#11``,
    ``123#R``, ``123#R4``, ``123##1DEADBEEF``, ``20000080#0000000000000000``."""
    head = format_id(msg) + "#"
    if msg.is_remote_frame and not msg.is_fd and not msg.is_error_frame:
        return head + (f"R{msg.dlc}" if 0 < msg.dlc <= CAN_MAX_DLEN else "R")
    if msg.is_fd and not msg.is_error_frame:
        flags = (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)
        head += f"#{flags:X}"
    return head + payload(msg).hex().upper()


def split_timestamp(ts: float | None) -> tuple[int, int]:
    """Seconds and microseconds of a timestamp, rounded to the microsecond."""
    us = int(round((ts or 0.0) * 1_000_000))
    return divmod(us, 1_000_000)


def log_line(msg: can.Message, channel: str) -> str:
    """One line of candump's log format: ``(1700000000.123456) eawd0 123#11223344``."""
    sec, usec = split_timestamp(msg.timestamp)
    return f"({sec:010d}.{usec:06d}) {channel} {log_frame(msg)}"


class TimestampFormatter:
    """candump's ``-t`` timestamps: ``a`` absolute ``(1700000000.123456)``,
    ``A`` absolute with local date ``(2023-11-14 22:13:20.123456)``, ``d`` delta
    to the previous frame ``(000.010000)``, ``z`` since the first frame; ``""``
    or None: no timestamp. Each call returns the prefix including its trailing
    space."""

    MODES = ("a", "A", "d", "z")

    def __init__(self, mode: str | None) -> None:
        if mode and mode not in self.MODES:
            raise ValueError(f"timestamp type {mode!r}: expected one of a, A, d, z")
        self.mode = mode or ""
        self._ref_us: int | None = None

    def __call__(self, ts: float | None) -> str:
        if not self.mode:
            return ""
        us = int(round((ts or 0.0) * 1_000_000))
        if self.mode == "a":
            sec, usec = divmod(us, 1_000_000)
            return f"({sec:010d}.{usec:06d}) "
        if self.mode == "A":
            sec, usec = divmod(us, 1_000_000)
            return f"({time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(sec))}.{usec:06d}) "
        if self._ref_us is None:
            self._ref_us = us
        diff = max(0, us - self._ref_us)
        if self.mode == "d":
            self._ref_us = us
        sec, usec = divmod(diff, 1_000_000)
        return f"({sec:03d}.{usec:06d}) "


# --------------------------------------------------------------------------- filters

def parse_filters(tokens: list[str], channel: str | None = None) -> tuple[str | None, FilterSet]:
    """candump-style filter arguments on one channel: ``(channel named first or None,
    FilterSet)``. The parsing is `hil_sim.core.frames.parse_channel_filters`; several
    channels are `FrameSyntaxError` here (``hil-sim dump`` takes them)."""
    groups = parse_channel_filters(tokens)
    names = [n for g in groups for n in (g.channels or [])]
    if len(names) > 1 or len(groups) > 1:
        raise FrameSyntaxError(f"several channels in {' '.join(tokens)!r}: expected one")
    return (names[0] if names else channel), groups[0].filters


# --------------------------------------------------------------------------- decoded values

def _decimals(x) -> int:
    exp = Decimal(str(x)).normalize().as_tuple().exponent
    return max(0, -int(exp))


def format_value(signal, value) -> str:
    """A decoded signal value with as many decimals as its scaling has, plus unit."""
    if not isinstance(value, (int, float)):      # NamedSignalValue (choices) or str
        return str(value)
    if isinstance(value, float) or not float(signal.scale).is_integer() or not float(signal.offset).is_integer():
        n = max(_decimals(signal.scale), _decimals(signal.offset))
        text = f"{value:.{n}f}" if n else f"{round(value):d}"
    else:
        text = str(value)
    return f"{text} {signal.unit}" if signal.unit else text
