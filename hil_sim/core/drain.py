"""A node's drain at a wake-up: every frame its bus has received by now, in order.

Both node loops (the ECU runtime, ecu/common/runtime.py, and the plant, plant/process.py) take
their frames so at each wake-up, before their tasks run. `FrameDrain` looks the bus's reading
calls up once: on a hilsim bus ``recv_ready`` hands what the client has already read in one
call (the frames ``recv(0)`` would return one by one, same order, filters and receive log);
``recv(0)`` then reads the connection for the rest, and ends the drain when it has nothing.
"""
from __future__ import annotations

from typing import Iterator

import can

from hil_sim.core.clock import BusLostError

_ALL = 1 << 30          # no limit


class FrameDrain:
    """``batches(limit)`` yields the received frames in order, as lists (a ``recv_ready`` batch, or
    the one frame ``recv(0)`` returned), at most ``limit`` frames in all; it ends when ``recv(0)``
    returns None. ``lost_error``: a failing read raises `BusLostError` (the ECU runtime's rule)
    instead of the bus's own error."""

    __slots__ = ("_ready", "_recv", "_lost_error")

    def __init__(self, bus: can.BusABC, lost_error: bool = False) -> None:
        self._ready = getattr(bus, "recv_ready", None)
        self._recv = bus.recv
        self._lost_error = lost_error

    def batches(self, limit: int = _ALL) -> Iterator[list]:
        ready, recv = self._ready, self._recv
        n = 0
        while n < limit:
            msgs = ready(limit - n) if ready is not None else None
            if not msgs:
                try:
                    msg = recv(0.0)
                except (can.CanError, OSError, EOFError) as exc:
                    if not self._lost_error:
                        raise
                    raise BusLostError(f"receive failed: {exc}") from exc
                if msg is None:
                    return
                msgs = [msg]
            n += len(msgs)
            yield msgs
