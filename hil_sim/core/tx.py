"""CAN TX interaction layer: DBC messages out, with E2E protection and counters.

`TxLayer` turns a signal dict into a frame: missing signals take their DBC
start value (``GenSigStartValue``, else 0 clamped into [min, max]), values are
saturated to the DBC range, the alive counter and CRC of E2E messages
(``E2EDataID`` attribute, profile 1) and a plain ``StatusCounter`` (0..15) are
filled in, and the frame goes out on the bus. Payloads are packed with
`hil_sim.core.codec.FrameCodec`. Used by the ECUs and the plant.
"""
from __future__ import annotations

import logging
import math
from typing import Iterable

import can

from hil_sim.core.clock import BusLostError
from hil_sim.core.codec import FrameCodec, gated_encoder
from hil_sim.core.dbc import E2E_SIGNALS, STATUS_COUNTER, e2e_data_id, start_value as _start_value
from hil_sim.core.e2e import E2eProtector

log = logging.getLogger(__name__)

_FLOAT_MAX = 1.7976931348623157e308   # "no DBC limit" in the fast range test (inf stays outside)
_NO_SIGNALS: dict = {}


class _TxEntry:
    __slots__ = ("message", "name", "frame_id", "extended", "is_fd", "defaults", "limits",
                 "protector", "status_counter", "names", "count", "codec", "gated")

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
        # the common case in one pass (`TxLayer._encode`): every value a float or an int within
        # [low, high], nothing to replace or clamp
        self.gated = gated_encoder(self.codec, self.defaults, {lim[0]: lim[4:] for lim in self.limits},
                                   STATUS_COUNTER if self.status_counter is not None else None)


def prepare(db) -> None:
    """Build each of ``db``'s messages' codec and one-pass encoder once (`FrameCodec`,
    `gated_encoder`: kept per message and per source text), so that the TX and RX layers built
    later in this process, or in its forks, find them (the campaign's fork server calls it)."""
    for message in db.messages:
        _TxEntry(message)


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
        return self._encode(self.entry(name), name, signals)

    def _encode(self, e: _TxEntry, name: str, signals: dict | None) -> bytearray:
        gated = e.gated
        data = None
        if gated is not None and (not signals or signals.keys() <= e.names):
            # values in range and known: the payload in one pass (`gated_encoder`); the same
            # bytes as the general path (`_encode_checked`), which takes everything else
            data = gated(signals or _NO_SIGNALS, e.status_counter)
        if data is None:
            data = self._encode_checked(e, name, signals)
        # both paths: the status counter they packed advances, then the E2E counter and CRC
        if e.status_counter is not None and (not signals or STATUS_COUNTER not in signals):
            e.status_counter = (e.status_counter + 1) & 0x0F
        if e.protector is not None:
            e.protector.protect(data)
        return data

    def _encode_checked(self, e: _TxEntry, name: str, signals: dict | None) -> bytearray:
        """The payload with every value checked: unknown signals refused, NaN/inf replaced by the
        start value, values clamped into the DBC range (counted); the status counter packed (it
        advances in `_encode`)."""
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
        return e.codec.encode(values)

    @property
    def _bus(self):
        return self._bus_obj

    @_bus.setter
    def _bus(self, bus) -> None:
        """The bus frames go to (CommunicationControl swaps it); a hilsim bus takes a classic
        frame's fields (``send_fields``: the same frame without a ``can.Message``)."""
        self._bus_obj = bus
        self._send_fields = getattr(bus, "send_fields", None)

    def send(self, name: str, signals: dict | None = None) -> None:
        """Encode and send one frame."""
        e = self._entries.get(name) or self.entry(name)
        data = self._encode(e, name, signals)
        try:
            if self._send_fields is not None and not e.is_fd:
                self._send_fields(e.frame_id, e.extended, data)
            else:
                self._bus_obj.send(can.Message(arbitration_id=e.frame_id, is_extended_id=e.extended, data=data,
                                               is_fd=e.is_fd, check=False))
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            self._consecutive_errors += 1
            cause = exc if isinstance(exc, OSError) else exc.__cause__
            if isinstance(cause, (ConnectionError, EOFError)) or \
                    self._consecutive_errors >= self.max_send_errors:
                raise BusLostError(f"cannot send {name}: {exc}") from exc
            log.debug("send %s failed: %s", name, exc)
            return
        self._consecutive_errors = 0
        e.count += 1

    def counts(self) -> dict[str, int]:
        """Frames sent per message name."""
        return {n: e.count for n, e in self._entries.items()}
