"""CAN interaction layer: DBC messages in and out, with E2E and RX supervision.

`TxLayer` turns a signal dict into a frame: missing signals take their DBC
start value (``GenSigStartValue``, else 0 clamped into [min, max]), values are
saturated to the DBC range, the alive counter and CRC of E2E messages
(``E2EDataID`` attribute, profile 1) and a plain ``StatusCounter`` (0..15) are
filled in, and the frame goes out on the bus.

`RxLayer` supervises a declared list of messages, like openpilot's CANParser:
each message has a timeout of ``k`` cycle times (``GenMsgCycleTime``), E2E
(CRC, counter sequence) or status-counter checks with a debounce, and yields
physical signal values with ``valid``, ``status`` and ``age_s`` (`RxMessage`).
Signals keep their last good value while invalid. A malformed frame (wrong
length, bad CRC, remote/error frame) never raises: it is counted and flagged.

Statuses: ``ok``, ``never`` (nothing usable received yet), ``timeout``,
``crc`` (integrity: bad CRC or malformed frame), ``sequence`` (counter jumped
further than allowed), ``repeated`` (counter frozen).

Both layers pack and unpack payloads with `FrameCodec`: the same bytes and values
as cantools, computed from a precomputed bit layout (cantools itself handles
whatever the layout does not cover).
"""
from __future__ import annotations

import logging
import math
from typing import Callable, Iterable

import can
from cantools.database.conversion import (BaseConversion, IdentityConversion, LinearConversion,
                                          LinearIntegerConversion, NamedSignalConversion)

from ecu.common.clock import BusLostError
from ecu.common.e2e import E2eChecker, E2eProtector, E2eStatus, SequenceTracker

log = logging.getLogger(__name__)

E2E_ATTRIBUTE = "E2EDataID"
CYCLE_ATTRIBUTE = "GenMsgCycleTime"
STATUS_COUNTER = "StatusCounter"
E2E_SIGNALS = ("CRC", "AliveCounter")

OK, NEVER, TIMEOUT, CRC, SEQUENCE, REPEATED = "ok", "never", "timeout", "crc", "sequence", "repeated"
_E2E_TO_STATUS = {E2eStatus.WRONG_CRC: CRC, E2eStatus.WRONG_SEQUENCE: SEQUENCE,
                  E2eStatus.REPEATED: REPEATED}


def _attr(message, name: str):
    dbc = message.dbc
    if dbc is None or name not in dbc.attributes:
        return None
    return dbc.attributes[name].value


def e2e_data_id(message) -> int | None:
    """The message's E2E data ID, or None when it is not E2E protected."""
    value = _attr(message, E2E_ATTRIBUTE)
    if value is None or int(value) == 0:
        return None
    return int(value)


def cycle_time_s(message) -> float | None:
    """``GenMsgCycleTime`` in seconds (None when not cyclic)."""
    ms = message.cycle_time if message.cycle_time else _attr(message, CYCLE_ATTRIBUTE)
    return float(ms) / 1000.0 if ms else None


def _start_value(sig) -> float:
    v = sig.initial
    if v is None:
        v = 0
    if sig.minimum is not None and v < sig.minimum:
        v = sig.minimum
    if sig.maximum is not None and v > sig.maximum:
        v = sig.maximum
    return v


# ----------------------------------------------------------------------------- codec

_NUMBER = (int, float)
_IDENTITY, _LINEAR, _OTHER = 0, 1, 2  # how `FrameCodec` turns a physical value into its raw integer
_PLAIN_CONVERSIONS = (IdentityConversion, LinearConversion, LinearIntegerConversion)


class _NotFast(Exception):
    """A value the precomputed layout does not cover: cantools encodes it."""


def _plain_conversion(conv):
    """The numeric conversion cantools applies to a signal (a named-value signal scales
    like the plain conversion of its scale and offset; decode_choices=False)."""
    if isinstance(conv, NamedSignalConversion):
        return BaseConversion.factory(scale=conv.scale, offset=conv.offset, is_float=conv.is_float)
    return conv


def _fast_layout(message) -> bool:
    """True when every signal is a little-endian integer with an identity or linear
    conversion, in a plain message (no multiplexing, no container): the layouts
    `FrameCodec` computes itself."""
    if message.is_container or message.is_multiplexed() or not message.signals:
        return False
    return all(s.byte_order == "little_endian" and not s.conversion.is_float
               and type(_plain_conversion(s.conversion)) in _PLAIN_CONVERSIONS
               for s in message.signals)


class FrameCodec:
    """Payload <-> physical values of one DBC message, identical to cantools'
    ``encode(values, scaling=True, padding=False, strict=False)`` and
    ``decode_simple(data, decode_choices=False, scaling=True)``.

    For little-endian integer signals (`_fast_layout`) the shifts, masks, scales and
    raw ranges are precomputed; anything else (another layout, a value that is not a
    plain number, a raw value outside its bits, a payload of another length) goes
    through cantools, so results and errors stay cantools' own."""

    __slots__ = ("message", "length", "_tx", "_rx")

    def __init__(self, message) -> None:
        self.message = message
        self.length = message.length
        self._tx: tuple = ()     # (name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw)
        self._rx: tuple = ()     # (name, start, mask, sign_bit, scale (None: identity), offset)
        if not _fast_layout(message):
            return
        tx, rx = [], []
        for sig in message.signals:
            conv = sig.conversion
            mask = (1 << sig.length) - 1
            if sig.is_signed:
                sign_bit = 1 << (sig.length - 1)
                raw_lo, raw_hi = -sign_bit, sign_bit - 1
            else:
                sign_bit, raw_lo, raw_hi = 0, 0, mask
            # cantools' scaled -> raw: identity round(v), linear round((v - offset) / scale),
            # linear integer its own method (exact integer division when possible)
            plain = type(_plain_conversion(conv))
            kind = {IdentityConversion: _IDENTITY, LinearConversion: _LINEAR}.get(plain, _OTHER)
            tx.append((sig.name, sig.start, mask, raw_lo, raw_hi, kind, conv.scale, conv.offset,
                       conv.numeric_scaled_to_raw))
            # raw -> scaled: identity raw, (integer) linear raw * scale + offset
            rx.append((sig.name, sig.start, mask, sign_bit,
                       None if kind == _IDENTITY else conv.scale, conv.offset))
        self._tx, self._rx = tuple(tx), tuple(rx)

    @property
    def fast(self) -> bool:
        """True when the precomputed layout covers this message."""
        return bool(self._tx)

    def encode(self, values: dict) -> bytearray:
        """Payload of ``values`` (every signal; physical units, already in range)."""
        if self._tx:
            word = 0
            try:
                for name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw in self._tx:
                    v = values[name]
                    if not isinstance(v, _NUMBER):
                        raise _NotFast
                    if kind == _IDENTITY:
                        raw = round(v)
                    elif kind == _LINEAR:
                        raw = round((v - offset) / scale)
                    else:
                        raw = to_raw(v)
                    if raw.__class__ is not int or not raw_lo <= raw <= raw_hi:
                        raise _NotFast
                    word |= (raw & mask) << start
                return bytearray(word.to_bytes(self.length, "little"))
            except Exception:  # noqa: BLE001 - not covered: cantools gives the result or the error
                pass
        return bytearray(self.message.encode(values, scaling=True, padding=False, strict=False))

    def decode(self, data) -> dict:
        """Physical values of a payload (numbers, choices not decoded), in DBC signal order."""
        if self._rx and len(data) == self.length:
            word = int.from_bytes(data, "little")
            out = {}
            for name, start, mask, sign_bit, scale, offset in self._rx:
                raw = (word >> start) & mask
                if raw & sign_bit:
                    raw -= mask + 1
                out[name] = raw if scale is None else raw * scale + offset
            return out
        return self.message.decode_simple(data, decode_choices=False, scaling=True)


# ----------------------------------------------------------------------------- TX

_FLOAT_MAX = 1.7976931348623157e308   # "no DBC limit" in the fast range test (inf stays outside)


class _TxEntry:
    __slots__ = ("message", "name", "frame_id", "extended", "is_fd", "defaults", "limits",
                 "protector", "status_counter", "names", "count", "codec")

    def __init__(self, message) -> None:
        self.message = message
        self.name = message.name
        self.frame_id = message.frame_id
        self.extended = message.is_extended_frame
        self.is_fd = bool(message.is_fd)
        self.defaults = {s.name: _start_value(s) for s in message.signals}
        self.names = frozenset(self.defaults)
        # (signal, min, max, start value, low, high): [low, high] is [min, max] within the
        # finite floats (no limit: the largest float), so that one chained comparison
        # accepts exactly the values that need neither replacing nor clamping
        self.limits = tuple((s.name, s.minimum, s.maximum, self.defaults[s.name],
                             -_FLOAT_MAX if s.minimum is None else max(s.minimum, -_FLOAT_MAX),
                             _FLOAT_MAX if s.maximum is None else min(s.maximum, _FLOAT_MAX))
                            for s in message.signals
                            if s.name not in E2E_SIGNALS and s.name != STATUS_COUNTER)
        data_id = e2e_data_id(message)
        self.protector = E2eProtector(data_id) if data_id is not None else None
        self.status_counter = 0 if STATUS_COUNTER in self.names else None
        self.count = 0
        self.codec = FrameCodec(message)


class TxLayer:
    """Packs and sends DBC messages as ``node``.

    ``check_sender`` (default: when ``node`` is a DBC node) refuses messages
    whose DBC senders do not include ``node``. Transient send errors are
    counted; ``max_send_errors`` consecutive ones, or a closed connection,
    raise `BusLostError`.
    """

    def __init__(self, db, bus, node: str | None = None, *, check_sender: bool | None = None,
                 max_send_errors: int = 100) -> None:
        self._db = db
        self._bus = bus
        self.node = node
        node_names = {n.name for n in db.nodes}
        self._check_sender = (node in node_names) if check_sender is None else check_sender
        self._entries: dict[str, _TxEntry] = {}
        self.max_send_errors = max_send_errors
        self.send_errors = 0
        self._consecutive_errors = 0
        self.saturations = 0          # values clamped into the DBC range
        self.invalid_values = 0       # NaN/inf replaced by the start value
        self.saturated: dict[str, int] = {}   # "Message.Signal" -> clamped or replaced count

    def entry(self, name: str) -> _TxEntry:
        e = self._entries.get(name)
        if e is None:
            try:
                message = self._db.get_message_by_name(name)
            except KeyError:
                raise KeyError(f"TX message {name!r} is not in the DBC") from None
            if self._check_sender and self.node not in message.senders:
                raise ValueError(f"TX message {name!r}: node {self.node!r} is not a DBC sender "
                                 f"(senders: {', '.join(message.senders) or 'none'})")
            e = self._entries[name] = _TxEntry(message)
        return e

    def declare(self, names: Iterable[str]) -> None:
        """Resolve messages up front (fail at start, not in the first task)."""
        for name in names:
            self.entry(name)

    def encode(self, name: str, signals: dict | None = None) -> bytearray:
        """Payload for ``name`` with counters/CRC filled; advances the counters."""
        e = self.entry(name)
        values = dict(e.defaults)
        if signals:
            values.update(signals)
            if len(values) != len(e.defaults):
                unknown = sorted(set(signals) - e.names)
                raise KeyError(f"TX message {name!r}: unknown signal(s) {', '.join(unknown)}")
        for sig, lo, hi, default, low, high in e.limits:
            v = values[sig]
            try:
                if low <= v <= high:            # the common case: finite and in range
                    continue
            except TypeError:                   # not a number: the checks below decide
                pass
            if v.__class__ is bool:
                continue
            if v != v or v in (math.inf, -math.inf):
                values[sig] = default
                self.invalid_values += 1
            elif lo is not None and v < lo:
                values[sig] = lo
                self.saturations += 1
            elif hi is not None and v > hi:
                values[sig] = hi
                self.saturations += 1
            else:
                continue
            key = f"{name}.{sig}"
            self.saturated[key] = self.saturated.get(key, 0) + 1
        if e.status_counter is not None and (not signals or STATUS_COUNTER not in signals):
            values[STATUS_COUNTER] = e.status_counter
            e.status_counter = (e.status_counter + 1) & 0x0F
        data = e.codec.encode(values)
        if e.protector is not None:
            e.protector.protect(data)
        return data

    def send(self, name: str, signals: dict | None = None) -> can.Message:
        """Encode and send one frame; returns the message handed to the bus."""
        e = self.entry(name)
        data = self.encode(name, signals)
        msg = can.Message(arbitration_id=e.frame_id, is_extended_id=e.extended, data=data,
                          is_fd=e.is_fd, check=False)
        try:
            self._bus.send(msg)
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            self._consecutive_errors += 1
            cause = exc if isinstance(exc, OSError) else exc.__cause__
            if isinstance(cause, (ConnectionError, EOFError)) or \
                    self._consecutive_errors >= self.max_send_errors:
                raise BusLostError(f"cannot send {name}: {exc}") from exc
            log.debug("send %s failed: %s", name, exc)
            return msg
        self._consecutive_errors = 0
        e.count += 1
        return msg

    def counts(self) -> dict[str, int]:
        """Frames sent per message name."""
        return {n: e.count for n, e in self._entries.items()}


# ----------------------------------------------------------------------------- RX


class RxMessage:
    """The supervised state of one received message (updated in place)."""

    __slots__ = ("name", "frame_id", "extended", "length", "cycle_s", "timeout_s",
                 "signals", "valid", "status", "age_s", "last_rx_s", "rx_count",
                 "errors", "lost_frames", "last_e2e", "_message", "_codec", "_checker", "_seq",
                 "_bad_run", "_good_run", "_bad_kind", "_ever")

    def __init__(self, message, timeout_s: float | None, max_delta_counter: int) -> None:
        self._message = message
        self._codec = FrameCodec(message)
        self.name = message.name
        self.frame_id = message.frame_id
        self.extended = message.is_extended_frame
        self.length = message.length
        self.cycle_s = cycle_time_s(message)
        self.timeout_s = timeout_s
        self.signals: dict[str, float] = {s.name: _start_value(s) for s in message.signals}
        self.valid = False
        self.status = NEVER
        self.age_s = math.inf
        self.last_rx_s: float | None = None   # time of the last usable frame
        self.rx_count = 0                     # usable frames
        self.errors = {"crc": 0, "dlc": 0, "sequence": 0, "repeated": 0}
        self.lost_frames = 0
        self.last_e2e: E2eStatus | None = None
        data_id = e2e_data_id(message)
        self._checker = E2eChecker(data_id, max_delta_counter) if data_id is not None else None
        has_counter = any(s.name == STATUS_COUNTER for s in message.signals)
        self._seq = SequenceTracker(16, max_delta_counter) \
            if (self._checker is None and has_counter) else None
        self._bad_run = 0
        self._good_run = 0
        self._bad_kind = None
        self._ever = False

    @property
    def e2e(self) -> bool:
        return self._checker is not None

    def __repr__(self) -> str:
        return (f"RxMessage({self.name}, status={self.status}, valid={self.valid}, "
                f"age_s={self.age_s:.3f})")


StatusCallback = Callable[[RxMessage, str, float], None]


class RxLayer:
    """RX supervision of declared messages.

    ``timeout_factor`` k: a message times out when no usable frame arrived for
    ``k * GenMsgCycleTime`` (default 3: a lost 10 ms message is noticed within
    ~30 ms). ``error_debounce``: consecutive bad frames (CRC, sequence,
    repeated) before the message turns invalid; ``recover_debounce``:
    consecutive good frames before an invalid message is valid again (the very
    first frame after start is accepted at once). ``max_delta_counter``: the
    largest accepted counter jump. ``on_change(msg, old_status, t_s)`` is called
    on every status change.
    """

    def __init__(self, db, *, timeout_factor: float = 3.0, error_debounce: int = 2,
                 recover_debounce: int = 2, max_delta_counter: int = 2,
                 on_change: StatusCallback | None = None) -> None:
        if error_debounce < 1 or recover_debounce < 1:
            raise ValueError("debounce counts must be >= 1")
        self._db = db
        self.timeout_factor = timeout_factor
        self.error_debounce = error_debounce
        self.recover_debounce = recover_debounce
        self.max_delta_counter = max_delta_counter
        self.on_change = on_change
        self._by_name: dict[str, RxMessage] = {}
        self._by_id: dict[int, RxMessage] = {}
        self._list: list[RxMessage] = []
        self.unknown_frames = 0        # frames with an ID nobody supervises
        self.bad_frames = 0            # malformed frames of supervised IDs
        self.now_s = 0.0

    # -- declaration -----------------------------------------------------------

    def supervise(self, names: Iterable[str], *, timeout_factor: float | None = None,
                  timeout_s: float | None = None) -> list[RxMessage]:
        """Declare messages to receive; returns their `RxMessage` objects.

        ``timeout_s`` overrides the cycle-based timeout (needed for messages
        without ``GenMsgCycleTime``; those never time out otherwise)."""
        out = []
        k = self.timeout_factor if timeout_factor is None else timeout_factor
        for name in names:
            if name in self._by_name:
                out.append(self._by_name[name])
                continue
            try:
                message = self._db.get_message_by_name(name)
            except KeyError:
                raise KeyError(f"RX message {name!r} is not in the DBC") from None
            cyc = cycle_time_s(message)
            tmo = timeout_s if timeout_s is not None else (k * cyc if cyc else None)
            rm = RxMessage(message, tmo, self.max_delta_counter)
            if rm.frame_id in self._by_id:
                raise ValueError(f"RX message {name!r}: frame ID 0x{rm.frame_id:X} already "
                                 f"supervised as {self._by_id[rm.frame_id].name}")
            self._by_name[name] = rm
            self._by_id[rm.frame_id] = rm
            self._list.append(rm)
            out.append(rm)
        return out

    def get(self, name: str) -> RxMessage:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"RX message {name!r} is not supervised") from None

    def messages(self) -> list[RxMessage]:
        return list(self._list)

    @property
    def frame_ids(self) -> list[int]:
        return sorted(self._by_id)

    def can_filters(self) -> list[dict]:
        """python-can filters accepting exactly the supervised IDs."""
        return [{"can_id": rm.frame_id, "can_mask": 0x1FFFFFFF if rm.extended else 0x7FF,
                 "extended": rm.extended} for rm in self._list]

    # -- hot path ----------------------------------------------------------------

    def on_frame(self, msg: can.Message, t_s: float) -> RxMessage | None:
        """Process one received frame stamped ``t_s``; never raises on bad frames."""
        rm = self._by_id.get(msg.arbitration_id)
        if rm is None or msg.is_extended_id != rm.extended:
            self.unknown_frames += 1
            return None
        data = msg.data
        if msg.is_error_frame or msg.is_remote_frame or data is None or len(data) != rm.length:
            rm.errors["dlc"] += 1
            self.bad_frames += 1
            self._bad(rm, CRC, t_s)
            return rm
        checker = rm._checker
        if checker is not None:
            st = checker.check(data)
            rm.last_e2e = st
            if not st.data_usable:
                kind = _E2E_TO_STATUS[st]
                rm.errors[kind] += 1
                if kind == CRC:
                    self.bad_frames += 1
                self._bad(rm, kind, t_s)
                return rm
            if st is E2eStatus.OK_SOME_LOST:
                rm.lost_frames += checker.lost
        try:
            values = rm._codec.decode(data)
        except Exception:     # noqa: BLE001 - garbage must never take the ECU down
            rm.errors["dlc"] += 1
            self.bad_frames += 1
            self._bad(rm, CRC, t_s)
            return rm
        seq = rm._seq
        if seq is not None:
            st = seq.classify(int(values[STATUS_COUNTER]))
            if not st.data_usable:
                kind = _E2E_TO_STATUS[st]
                rm.errors[kind] += 1
                self._bad(rm, kind, t_s)
                return rm
            rm.lost_frames += seq.lost
        rm.signals = values
        rm.last_rx_s = t_s
        rm.age_s = 0.0
        rm.rx_count += 1
        rm._bad_run = 0
        if rm.valid:
            return rm
        rm._good_run += 1
        if not rm._ever or rm._good_run >= self.recover_debounce:
            rm._ever = True
            self._set(rm, OK, True, t_s)
        return rm

    def _bad(self, rm: RxMessage, kind: str, t_s: float) -> None:
        rm._good_run = 0
        rm._bad_run += 1
        rm._bad_kind = kind
        if rm._bad_run >= self.error_debounce and rm.status != kind:
            self._set(rm, kind, False, t_s)

    def _set(self, rm: RxMessage, status: str, valid: bool, t_s: float) -> None:
        old = rm.status
        rm.status = status
        rm.valid = valid
        if not valid:
            rm._good_run = 0
        if old != status and self.on_change is not None:
            self.on_change(rm, old, t_s)

    def update(self, t_s: float) -> None:
        """Advance supervision to ``t_s``: ages and timeouts (call once per wake-up)."""
        self.now_s = t_s
        for rm in self._list:
            last = rm.last_rx_s
            if last is None:
                continue
            age = t_s - last
            rm.age_s = age if age > 0.0 else 0.0
            if rm.status == OK and rm.timeout_s is not None and age > rm.timeout_s + 1e-9:
                self._set(rm, TIMEOUT, False, t_s)

    def stats(self) -> dict:
        """Counters per message, for reports and the `task_stats` event."""
        return {
            "unknown_frames": self.unknown_frames,
            "bad_frames": self.bad_frames,
            "messages": {rm.name: {"status": rm.status, "rx": rm.rx_count,
                                   "lost": rm.lost_frames, **rm.errors} for rm in self._list},
        }
