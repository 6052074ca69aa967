"""Clocks: virtual clock over a bus with clock_wait, wall clock with an injected time source."""
from __future__ import annotations

import can
import pytest

from hil_sim.core.clock import BusLostError, VirtualClock, WallClock, make_clock


class BarrierBus:
    """Stands in for a clocked hilsim client: ticks are 1 ms, wakes round up."""

    def __init__(self):
        self.calls = []
        self.fail = False

    def clock_wait(self, t_s):
        if self.fail:
            raise can.CanOperationError("connection closed")
        self.calls.append(t_s)
        return round(-(-t_s // 0.001) * 0.001, 9)


def test_virtual_clock_waits_through_bus():
    bus = BarrierBus()
    clk = make_clock("virtual", bus)
    assert clk.kind == "virtual" and clk.now_s() == 0.0
    assert clk.wait_until(0.010) == pytest.approx(0.010)
    assert clk.now_s() == pytest.approx(0.010)
    assert clk.wait_until(0.0125) == pytest.approx(0.013)
    assert bus.calls == [0.010, 0.0125]


def test_virtual_clock_frame_time_uses_delivery_stamp():
    clk = VirtualClock(BarrierBus())
    clk.wait_until(0.020)
    assert clk.frame_time(can.Message(timestamp=0.019)) == pytest.approx(0.019)
    # a stamp from another time base (epoch) is not trusted
    assert clk.frame_time(can.Message(timestamp=1.7e9)) == pytest.approx(0.020)


def test_virtual_clock_bus_lost():
    bus = BarrierBus()
    bus.fail = True
    with pytest.raises(BusLostError):
        VirtualClock(bus).wait_until(0.01)


def test_virtual_clock_needs_clock_wait():
    with pytest.raises(ValueError, match="clock_wait"):
        make_clock("virtual", object())


def test_wall_clock_sleeps_until_deadline():
    t = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        t[0] += max(dt * 0.6, 1e-4)   # sleeps return early: the clock must loop

    clk = WallClock(monotonic=lambda: t[0], sleep=sleep)
    assert clk.now_s() == 0.0
    reached = clk.wait_until(0.010)
    assert reached >= 0.010
    assert len(slept) > 1
    assert clk.wait_until(0.005) == reached          # past deadline: no sleep
    assert clk.frame_time(can.Message(timestamp=5.0)) == clk.now_s()


def test_wall_clock_frame_time_is_the_backends_epoch_reception_stamp():
    t = [100.0]
    clk = WallClock(monotonic=lambda: t[0], sleep=lambda dt: None, epoch=lambda: 1.7e9 + t[0])
    t[0] += 0.050                                         # 50 ms into the run
    # three frames delivered 10 ms apart, read together by a process that woke up late
    stamps = [1.7e9 + 100.020, 1.7e9 + 100.030, 1.7e9 + 100.040]
    assert [clk.frame_time(can.Message(timestamp=ts)) for ts in stamps] == \
        [pytest.approx(0.020), pytest.approx(0.030), pytest.approx(0.040)]
    assert clk.frame_time(can.Message(timestamp=1.7e9 + 100.0502)) == pytest.approx(0.050)   # never ahead
    assert clk.frame_time(can.Message(timestamp=1.7e9 + 90.0)) == pytest.approx(0.050)   # 10 s old: not one
    assert clk.frame_time(can.Message(timestamp=12.5)) == pytest.approx(0.050)       # device time base
    assert clk.frame_time(can.Message(timestamp=0.0)) == pytest.approx(0.050)        # no stamp


def test_make_clock_rejects_unknown():
    with pytest.raises(ValueError, match="expected 'virtual' or 'wall'"):
        make_clock("sundial", None)
