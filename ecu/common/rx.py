"""RX supervision of DBC messages (the ECU side of the interaction layer).

`RxLayer` supervises a declared list of messages, like openpilot's CANParser:
each message has a timeout of ``k`` cycle times (``GenMsgCycleTime``), E2E
(CRC, counter sequence) or status-counter checks with a debounce, and yields
physical signal values with ``valid``, ``status`` and ``age_s`` (`RxMessage`).
Signals keep their last good value while invalid. A malformed frame (wrong
length, bad CRC, remote/error frame) never raises: it is counted and flagged.

Statuses: ``ok``, ``never`` (nothing usable received yet), ``timeout`` (no
usable frame for k cycles, or frames that arrive too late: see below), ``crc``
(integrity: bad CRC or malformed frame), ``sequence`` (counter jumped further
than allowed), ``repeated`` (counter frozen).

Data age (``max_latency_cycles``): a receiver that counts a message's counter
steps knows when each frame was due: the n-th counter step after an anchor
frame was sent n cycle times after it. ``latency_s`` is how much later than
the earliest-seen delivery of that schedule a frame arrived; a frame later
than ``max_latency_cycles`` cycles is stale (a delayed message is a lost one)
and makes the message ``timeout`` until frames arrive in time again. The
anchor is reset when the counter cannot tell (first frame, a sequence error,
or a silence of 16 cycles or more: a 4-bit counter wraps).

Payloads are unpacked with `hil_sim.core.codec.FrameCodec`; the TX side is
`hil_sim.core.tx.TxLayer`.
"""
from __future__ import annotations

import math
from typing import Callable, Iterable

import can

from hil_sim.core.codec import FrameCodec
from hil_sim.core.dbc import STATUS_COUNTER, cycle_time_s, e2e_data_id, start_value as _start_value
from hil_sim.core.e2e import (E2E_INITIAL, E2E_OK, E2E_OK_SOME_LOST, E2E_REPEATED, E2E_WRONG_CRC,
                              E2E_WRONG_SEQUENCE, E2eChecker, E2eStatus, SequenceTracker)

OK, NEVER, TIMEOUT, CRC, SEQUENCE, REPEATED = "ok", "never", "timeout", "crc", "sequence", "repeated"
_E2E_TO_STATUS = {E2E_WRONG_CRC: CRC, E2E_WRONG_SEQUENCE: SEQUENCE, E2E_REPEATED: REPEATED}



class RxMessage:
    """The supervised state of one received message (updated in place)."""

    __slots__ = ("name", "frame_id", "extended", "length", "cycle_s", "timeout_s",
                 "signals", "valid", "status", "age_s", "last_rx_s", "rx_count",
                 "errors", "lost_frames", "last_e2e", "_message", "_codec", "_checker", "_seq",
                 "_bad_run", "_good_run", "_bad_kind", "_ever", "latency_s", "_anchor_s",
                 "_steps", "_late_base_s", "_resync", "_arrival_s")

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
        self.errors = {"crc": 0, "dlc": 0, "sequence": 0, "repeated": 0, "late": 0}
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
        self.latency_s = 0.0                  # delivery later than the counter's schedule [s]
        self._anchor_s: float | None = None   # delivery time of the anchor frame
        self._steps = 0                       # counter steps since the anchor
        self._late_base_s = 0.0               # earliest delivery seen, relative to the schedule
        self._resync = False                  # a sequence error since the last usable frame
        self._arrival_s: float | None = None  # delivery of the last frame in sequence (late or not)

    def _age_step(self, step: int | None, t_s: float) -> float:
        """Advance the counter schedule by ``step`` counter steps (None: re-anchor here);
        returns the frame's latency [s] against the earliest delivery of the schedule."""
        cyc = self.cycle_s
        last, self._arrival_s = self._arrival_s, t_s
        if (step is None or self._anchor_s is None or self._resync or not cyc
                or (last is not None and t_s - last >= 16 * cyc)):
            self._anchor_s, self._steps, self._late_base_s = t_s, 0, 0.0
            self._resync = False
            self.latency_s = 0.0
            return 0.0
        self._steps += step
        late = t_s - self._anchor_s - self._steps * cyc
        if late < self._late_base_s:
            self._late_base_s = late
        self.latency_s = late - self._late_base_s
        return self.latency_s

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
                 max_latency_cycles: float | None = None,
                 on_change: StatusCallback | None = None) -> None:
        if error_debounce < 1 or recover_debounce < 1:
            raise ValueError("debounce counts must be >= 1")
        self._db = db
        self.timeout_factor = timeout_factor
        self.error_debounce = error_debounce
        self.recover_debounce = recover_debounce
        self.max_delta_counter = max_delta_counter
        self.max_latency_cycles = max_latency_cycles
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
        step = None
        if checker is not None:
            st = checker.check(data)
            rm.last_e2e = st
            if st is E2E_OK:               # the common result: one counter step, nothing lost
                step = 1
            else:
                if st is E2E_WRONG_SEQUENCE and rm.status in (TIMEOUT, NEVER):
                    st = E2E_INITIAL  # after a timeout the counter resynchronises: no error
                if not st.data_usable:
                    kind = _E2E_TO_STATUS[st]
                    rm.errors[kind] += 1
                    if kind == CRC:
                        self.bad_frames += 1
                    self._bad(rm, kind, t_s)
                    return rm
                if st is E2E_OK_SOME_LOST:
                    rm.lost_frames += checker.lost
                    step = 1 + checker.lost
                # INITIAL (the only other usable result): no step, `step` stays None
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
            if st is E2E_WRONG_SEQUENCE and rm.status in (TIMEOUT, NEVER):
                st = E2E_INITIAL
            if st is not E2E_OK and not st.data_usable:
                kind = _E2E_TO_STATUS[st]
                rm.errors[kind] += 1
                self._bad(rm, kind, t_s)
                return rm
            rm.lost_frames += seq.lost
            step = None if st is E2E_INITIAL else 1 + seq.lost
        if checker is not None or seq is not None:
            late = rm._age_step(step, t_s)
            if self.max_latency_cycles is not None and late > self.max_latency_cycles * rm.cycle_s + 1e-9:
                rm.errors["late"] += 1
                self._bad(rm, TIMEOUT, t_s)
                return rm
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
        if kind == SEQUENCE:
            rm._resync = True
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
