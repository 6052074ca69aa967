"""Shared fixtures: the DBC, a fake clock, python-can `virtual` bus pairs."""
from __future__ import annotations

import itertools

import can
import pytest

from hil_sim.core.dbc import load_dbc

_channels = itertools.count()


class FakeClock:
    """A virtual-style clock the test drives: `wait_until` jumps, frames are stamped now."""

    kind = "virtual"

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0
        self.waits: list[float] = []

    def now_s(self) -> float:
        return self.t

    def wait_until(self, t_s: float) -> float:
        self.waits.append(t_s)
        if t_s > self.t:
            self.t = t_s
        return self.t

    def frame_time(self, msg) -> float:
        return self.t


@pytest.fixture(scope="session")
def db():
    return load_dbc()


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def bus_pair():
    """Two python-can virtual buses on a fresh channel: (a, b); b sees a's frames."""
    ch = f"ecu-rt-{next(_channels)}"
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def drain(bus, rx, t_s: float) -> int:
    """Feed every frame waiting on ``bus`` into ``rx`` at time ``t_s``."""
    n = 0
    while True:
        msg = bus.recv(timeout=0)
        if msg is None:
            return n
        rx.on_frame(msg, t_s)
        n += 1
