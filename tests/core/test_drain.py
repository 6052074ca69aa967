"""`hil_sim.core.drain.FrameDrain`: a node's drain at a wake-up takes every frame received by
then, in order, in ``recv_ready`` batches where the bus has them, else one ``recv(0)`` at a
time, at most ``limit``; a failing read is the bus's error, or `BusLostError` when asked."""
from __future__ import annotations

import can
import pytest

from hil_sim.core.clock import BusLostError
from hil_sim.core.drain import FrameDrain


class _Bus:
    """``queued``: frames a read already took (`recv_ready`); ``wire``: what ``recv(0)`` reads."""

    def __init__(self, queued, wire, fail: bool = False) -> None:
        self.queued, self.wire, self.fail = list(queued), list(wire), fail
        self.calls: list = []

    def recv_ready(self, limit: int) -> list:
        self.calls.append(("ready", limit))
        out, self.queued = self.queued[:limit], self.queued[limit:]
        return out

    def recv(self, timeout: float):
        self.calls.append(("recv", timeout))
        if self.fail:
            raise can.CanOperationError("gone")
        return self.wire.pop(0) if self.wire else None


def test_drain_takes_the_batches_then_the_wire_in_order():
    bus = _Bus([1, 2, 3], [4, 5])
    assert list(FrameDrain(bus).batches()) == [[1, 2, 3], [4], [5]]
    assert bus.calls[0] == ("ready", 1 << 30) and bus.calls[-1] == ("recv", 0.0)


def test_drain_stops_at_its_limit_and_without_recv_ready_reads_one_by_one():
    bus = _Bus([1, 2, 3, 4], [5])
    assert list(FrameDrain(bus).batches(3)) == [[1, 2, 3]]
    assert bus.queued == [4] and bus.wire == [5]

    class Plain:                          # a bus without recv_ready: python-can's recv only
        wire = [7, 8]

        def recv(self, timeout):
            return self.wire.pop(0) if self.wire else None
    assert list(FrameDrain(Plain()).batches()) == [[7], [8]]


def test_a_failing_read_is_the_bus_error_or_bus_lost():
    with pytest.raises(can.CanOperationError):
        list(FrameDrain(_Bus([], [], fail=True)).batches())
    with pytest.raises(BusLostError, match="receive failed: gone"):
        list(FrameDrain(_Bus([9], [], fail=True), lost_error=True).batches())
