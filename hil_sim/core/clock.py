"""The ECU's only source of time (docs/design.md §3 "Time").

ECU code never reads the system clock; it gets time from its `Runtime`, which
gets it from one of these clocks:

- `VirtualClock`: the hilsim bus server is the simulation master. Waiting is
  ``bus.clock_wait(t)`` ("done with this tick, wake me at t"), which returns
  the tick the server opened; every frame delivered at or before that tick is
  then readable with ``recv(timeout=0)``. Frame timestamps are virtual seconds.
- `WallClock`: free running on ``time.monotonic``; waiting sleeps (or, in the
  runtime, blocks in ``bus.recv`` until the deadline). A frame is stamped with its
  reception time when the backend gives one in epoch seconds (python-can's convention:
  hilsim's delivery time, socketcan's kernel stamp), converted to this clock; a stamp
  that is not recent epoch time (another time base) gives the time it was read. So a
  process that was descheduled and reads three frames at once sees them 10 ms apart,
  as they were on the bus, not together.

Times are seconds as float; the wall clock starts near 0 at construction.
"""
from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

import can


class BusLostError(RuntimeError):
    """The bus (or its server) went away; the ECU cannot continue."""


@runtime_checkable
class Clock(Protocol):
    """What the runtime needs from a clock."""

    kind: str          # "virtual" | "wall"

    def now_s(self) -> float:
        """Current time [s]."""

    def wait_until(self, t_s: float) -> float:
        """Block until ``t_s`` (or later); return the time reached [s]."""

    def frame_time(self, msg: can.Message) -> float:
        """Reception time of a frame just read from the bus, on this clock [s]."""


class VirtualClock:
    """Simulation time from the hilsim bus server's clock barrier (interfaces.md §2)."""

    kind = "virtual"

    def __init__(self, bus) -> None:
        if not hasattr(bus, "clock_wait"):
            raise ValueError(
                f"--clock virtual needs a clocked hilsim bus; interface "
                f"{type(bus).__name__} has no clock_wait (use --clock wall)")
        self._bus = bus
        self._now = 0.0
        self.registered = False

    def now_s(self) -> float:
        return self._now

    def wait_until(self, t_s: float) -> float:
        try:
            t = float(self._bus.clock_wait(t_s))
        except (can.CanError, OSError, EOFError) as exc:
            raise BusLostError(f"bus clock lost: {exc}") from exc
        self.registered = True
        if t > self._now:
            self._now = t
        return self._now

    def frame_time(self, msg: can.Message) -> float:
        # The server stamps delivery in virtual seconds; never later than the tick.
        ts = msg.timestamp
        if ts is None or ts > self._now or ts < 0.0:
            return self._now
        return float(ts)


class WallClock:
    """Free-running monotonic clock; `wait_until` sleeps."""

    kind = "wall"

    def __init__(self, bus=None, *, monotonic=time.monotonic, sleep=time.sleep, epoch=time.time) -> None:
        self._monotonic = monotonic
        self._sleep = sleep
        self._t0 = monotonic()
        self._epoch_t0 = epoch() - (monotonic() - self._t0)     # epoch time of this clock's 0

    def now_s(self) -> float:
        return self._monotonic() - self._t0

    def at_monotonic(self, t_mono_s: float) -> float:
        """A reading of ``time.monotonic`` (CLOCK_MONOTONIC: one clock for every process on the
        machine, e.g. the bench's) on this clock [s]."""
        return t_mono_s - self._t0

    def wait_until(self, t_s: float) -> float:
        while True:
            remaining = t_s - self.now_s()
            if remaining <= 0.0:
                return self.now_s()
            self._sleep(remaining)

    def frame_time(self, msg: can.Message) -> float:
        now = self.now_s()
        ts = msg.timestamp
        if ts:
            t = ts - self._epoch_t0
            if now - EPOCH_STAMP_WINDOW_S <= t <= now + EPOCH_STAMP_WINDOW_S:
                return min(t, now)        # a stamp microseconds ahead: the two clocks' readings
        return now


EPOCH_STAMP_WINDOW_S = 1.0      # a reception stamp further than this from now is another time base


def make_clock(kind: str, bus=None) -> Clock:
    """``make_clock("virtual", bus)`` or ``make_clock("wall", bus)``."""
    if kind == "virtual":
        return VirtualClock(bus)
    if kind == "wall":
        return WallClock(bus)
    raise ValueError(f"clock {kind!r}: expected 'virtual' or 'wall'")
