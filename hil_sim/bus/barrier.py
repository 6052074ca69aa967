"""The bus server's clock: bus time, the virtual clock's barrier and its backpressure.

`BarrierMixin` (a part of `hil_sim.bus.server.BusServer`): the wall clock runs the medium
up to now; the virtual clock (:class:`hil_sim.bus.clock.VirtualClock`, integer
nanoseconds on a 1 ms grid) opens the next tick when no clocked participant is
outstanding (`_advance`, `_open_tick`: first the medium up to the tick, then ``TICK`` to
the participants due), within ``pace`` x wall time, and follows the medium when nobody
asks for a wake; a participant late with its ``DONE`` is dropped (`_check_deadlines`).
A lossless monitor whose queue is full holds the clock (`_held`) until it reads, or is
dropped after ``stall_timeout_s`` (`_drop_stalled`).
"""
from __future__ import annotations

import time

from . import protocol as P
from .peer import Peer
from .sessions import SIDE_QUEUE_BYTES


class BarrierMixin:
    """Bus time and the virtual clock's ticks (see the module docstring)."""

    def wall_ns(self) -> int:
        return time.monotonic_ns() - self._mono0_ns

    def bus_time_ns(self) -> int:
        return self.now_ns if self.clock == "virtual" else self.wall_ns()

    @property
    def now_ns(self) -> int:
        """Virtual time: the last tick opened (or the end of the last frame while idle)."""
        return self.vclock.now_ns

    @property
    def ticks(self) -> int:
        return self.vclock.ticks

    def _on_done(self, c: Peer, next_wake_ns: int) -> None:
        if not c.clocked:
            raise P.ProtocolError("DONE from a client that is not clocked")
        if self.clock != "virtual":
            return
        self.vclock.done(c.cid, None if next_wake_ns < 0 else next_wake_ns)

    def _advance(self) -> None:
        if self.clock == "wall":
            now = self.wall_ns()
            self._fault_transitions(now)
            self._deliver(self.medium.run_until(now, inclusive=True))
            return
        vc = self.vclock
        if self._lossless and self._held():
            return
        while len(vc) and vc.barrier_free():
            t = vc.next_tick()
            if t is None:
                break
            if self.pace is not None and t > self._paced_wall_ns() * self.pace:
                return
            self._open_tick(t)
            if self._lossless and self._held():
                return
        if not len(vc) or (vc.barrier_free() and vc.next_tick() is None):
            # nobody waits for a wake: the clock follows the medium
            if self.medium.pending and not (self.medium.faults and self.medium.faults.has_babble()):
                delivered = self.medium.run_until(1 << 62, inclusive=True)
                if delivered:
                    vc.now_ns = max(vc.now_ns, delivered[-1][0])
                self._deliver(delivered)

    def _paced_wall_ns(self) -> int:
        """Wall time since the first tick (so start-up does not count against --pace)."""
        now = self.wall_ns()
        if self._pace_origin_ns is None:
            return 0
        return now - self._pace_origin_ns

    def _open_tick(self, t: int) -> None:
        if self._pace_origin_ns is None:
            self._pace_origin_ns = self.wall_ns() - (int(t / self.pace) if self.pace else 0)
        self._fault_transitions(t)
        self._deliver(self.medium.run_until(t))
        rec = P.pack_i64(P.TICK, t)
        for cid in self.vclock.open(t, time.monotonic()):
            c = self._clients[cid]
            c.chunks.append(t if c.lane else rec)    # the lane's TICK: its time, an int
            self._dirty[c] = None

    def _check_deadlines(self) -> None:
        for cid, joined in self.vclock.expired(time.monotonic()):
            c = self._clients.get(cid)
            if c is None:
                self.vclock.leave(cid)
                continue
            what = f"DONE for tick {self.now_ns / 1e9:.3f} s" if joined else "its first clock_wait"
            self.event("participant_timeout", node=c.node, client=c.cid,
                       waited_s=self.participant_timeout_s if joined or self.vclock.opened
                       else self.join_timeout_s)
            self._drop(c, f"participant timeout: no {what}")

    def _held(self) -> bool:
        """Whether a lossless client's queue is full: the virtual clock then waits for it."""
        for c in self._lossless:
            if len(c.chunks) >= c.limit or c.side_bytes >= SIDE_QUEUE_BYTES:
                if self._held_since is None:
                    self._held_since = time.monotonic()
                return True
        self._held_since = None
        return False

    def _drop_stalled(self, now: float) -> None:
        for c in list(self._lossless):
            if len(c.chunks) >= c.limit or c.side_bytes >= SIDE_QUEUE_BYTES:
                self.event("monitor_timeout", node=c.node, client=c.cid, waited_s=self.stall_timeout_s,
                           queued=len(c.chunks))
                self._drop(c, f"stalled: its full queue held the clock for {self.stall_timeout_s:g} s")
        self._held_since = None
