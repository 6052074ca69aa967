"""ISO-TP (ISO 15765-2) for an ECU's UDS server, on can-isotp, driven by the ECU's task.

`IsoTpLink` wraps ``isotp.TransportLayerLogic`` (no threads): the runtime hands
it the frames of the physical request ID (`on_frame`), the UDS task calls
`process` once per run, which consumes them, sends flow control and
consecutive frames and returns the complete requests. Its timers (N_Bs, N_Cr,
STmin) run on the ECU's clock (virtual or wall), not on ``time.perf_counter``,
so the link behaves the same at any simulation speed.

Functional requests (0x7DF) are single frames only (ISO 15765-2 9.6.1): a
valid single frame is returned as a request, anything else on that ID is
dropped and counted. Malformed physical frames (unknown PCI, wrong sequence
number, a consecutive frame without a first frame) are dropped by can-isotp
and counted in `errors`; a first frame longer than ``max_request_bytes`` gets
a flow control with status overflow.
"""
from __future__ import annotations

import logging
from collections import deque
from typing import Callable

import can
import isotp
from isotp.tools import Timer

_MAX_PASSES = 16        # process() passes per task run: rx -> flow control -> rx ...
# can-isotp logs every dropped frame as a warning; they are counted in IsoTpLink.errors instead
logging.getLogger("ecu.isotp").setLevel(logging.ERROR)


class _ClockTimer(Timer):
    """can-isotp's timer on an ECU clock (``now_s()`` in seconds)."""

    def __init__(self, timeout: float, now_s: Callable[[], float]) -> None:
        self._now_s = now_s
        super().__init__(timeout)

    def start(self, timeout: float | None = None) -> None:
        if timeout is not None:
            self.set_timeout(timeout)
        self.start_time = int(round(self._now_s() * 1e9))

    def elapsed_ns(self) -> int:
        if self.start_time is None:
            return 0
        return int(round(self._now_s() * 1e9)) - self.start_time

    def elapsed(self) -> float:
        return self.elapsed_ns() / 1e9


class _ClockedTransport(isotp.TransportLayerLogic):
    """TransportLayerLogic whose timers read the ECU clock."""

    def __init__(self, *args, now_s: Callable[[], float], **kwargs) -> None:
        self._clock_now_s = now_s
        super().__init__(*args, **kwargs)

    def load_params(self) -> None:
        super().load_params()
        now = self._clock_now_s
        self.timer_rx_fc = _ClockTimer(float(self.params.rx_flowcontrol_timeout) / 1000, now)
        self.timer_rx_cf = _ClockTimer(float(self.params.rx_consecutive_frame_timeout) / 1000, now)
        self.timer_tx_stmin = _ClockTimer(0, now)


class IsoTpLink:
    def __init__(self, rx_id: int, tx_id: int, send_frame: Callable[[can.Message], None],
                 now_s: Callable[[], float], *, padding: int = 0xAA, max_request_bytes: int = 256,
                 n_bs_ms: int = 1000, n_cr_ms: int = 1000) -> None:
        self.rx_id, self.tx_id = rx_id, tx_id
        self._send_frame = send_frame
        self._rxq: deque = deque(maxlen=4096)
        self.errors: dict[str, int] = {}
        self.frames_in = self.frames_out = 0
        self.functional_dropped = 0
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=tx_id, rxid=rx_id)
        params = {"stmin": 0, "blocksize": 0, "tx_padding": padding, "tx_data_length": 8,
                  "tx_data_min_length": 8, "max_frame_size": int(max_request_bytes),
                  "rx_flowcontrol_timeout": int(n_bs_ms), "rx_consecutive_frame_timeout": int(n_cr_ms),
                  "wait_func": lambda s: None, "logger_name": "ecu.isotp"}
        self.stack = _ClockedTransport(self._rxfn, self._txfn, address, error_handler=self._on_error,
                                       params=params, now_s=now_s)
        # `_idle` held since it was last found true: nothing has reached the stack since (a frame,
        # a response), and an idle stack runs no timer, so `process` would change nothing still
        self._quiet = False

    # -- can-isotp callbacks -----------------------------------------------------------
    def _rxfn(self, timeout: float):
        q = self._rxq
        return q.popleft() if q else None

    def _txfn(self, msg: isotp.CanMessage) -> None:
        self.frames_out += 1
        self._send_frame(can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                                     is_extended_id=False, is_fd=False))

    def _on_error(self, error: Exception) -> None:
        name = type(error).__name__
        self.errors[name] = self.errors.get(name, 0) + 1

    # -- the ECU side ---------------------------------------------------------------------
    def on_frame(self, msg: can.Message) -> None:
        """A frame of the physical request ID (from the runtime's receive path)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            self._on_error(ValueError("not a classic data frame"))
            return
        self.frames_in += 1
        self._quiet = False
        self._rxq.append(isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=len(msg.data),
                                          data=bytes(msg.data), extended_id=False))

    def functional_request(self, msg: can.Message) -> bytes | None:
        """The payload of a functional single frame, or None (dropped)."""
        data = bytes(msg.data or b"")
        if (msg.is_error_frame or msg.is_remote_frame or msg.is_fd or not data or data[0] >> 4 != 0
                or not 1 <= (data[0] & 0x0F) <= 7 or len(data) < 1 + (data[0] & 0x0F)):
            self.functional_dropped += 1
            return None
        return data[1:1 + (data[0] & 0x0F)]

    def _idle(self) -> bool:
        """True when can-isotp's ``process`` would change nothing: no frame queued, both state
        machines idle with nothing to send or hand out, no flow control pending, no timer
        running (it would only read its empty input and prune its rate limiter's window, which
        the next pass that runs prunes before it transmits: the same window then). The UDS
        task runs every 10 ms and is idle nearly always."""
        s = self.stack
        return (not self._rxq and s.rx_state is s.RxState.IDLE and s.tx_state is s.TxState.IDLE
                and not s.pending_flow_control_tx and s.last_flow_control_frame is None
                and s.timer_rx_cf.start_time is None and s.timer_rx_fc.start_time is None
                and s.tx_queue.empty() and s.rx_queue.empty())

    def process(self) -> list[bytes]:
        """Run the ISO-TP state machines; returns the complete requests received."""
        if self._quiet:
            return []
        if self._idle():
            self._quiet = True
            return []
        stack = self.stack
        for _ in range(_MAX_PASSES):
            before = len(self._rxq)
            stack.process()
            if not self._rxq or len(self._rxq) == before:
                break
        out = []
        while stack.available():
            data = stack.recv()
            if data is not None:
                out.append(bytes(data))
        return out

    def send(self, payload: bytes) -> None:
        """Queue a response; its frames leave in this and the following `process` calls."""
        self._quiet = False
        if self.stack.transmitting():
            self.stack.stop_sending()           # a new response replaces one the tester abandoned
        self.stack.send(bytes(payload))
        self.stack.process(do_rx=False)

    @property
    def busy(self) -> bool:
        return self.stack.transmitting()
