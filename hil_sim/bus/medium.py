"""The CAN medium: arbitration, frame timing and bus statistics (no sockets, no clock).

Time is integer nanoseconds of bus time. Frames are queued at a time; the bus
serialises them. At every instant the bus is idle, the frames queued at or
before that instant compete and the lowest arbitration key wins
(:func:`hil_sim.bus.frame.arbitration_key`; ties: sender name, then the
sender's own order). A frame occupies the bus for
``frame_bits * 1e9 / bitrate`` ns (bits from :mod:`hil_sim.bus.timing`, exact
stuffing, IFS included) and is delivered at its end. ``bitrate=0`` is an
unlimited bus: zero duration, still identifier order within one instant. A
frame that has started keeps the bus until it ends (no pre-emption), so frames
in flight across a tick boundary compete correctly with later ones.

Usage: ``enqueue(frame, t)`` with non-decreasing ``t`` (fault delays may queue
later), then ``run_until(T)`` makes every arbitration decision at instants
before ``T`` (``inclusive=True``: up to and including ``T``) and returns the
frames whose transmission ended at or before ``T`` as ``(end_ns, frame)``.
``max_pending`` bounds the frames waiting for the bus; beyond it a frame is
dropped and counted in ``dropped``.
"""
from __future__ import annotations

import heapq
from collections import deque

from .frame import BusFrame
from .medium_faults import FaultSet
from .protocol import F_ERR, F_EXT, F_FD, F_RTR
from .timing import ERROR_FRAME_BITS, exact_frame_bits, fd_frame_bits, frame_bits
from .timing_compiled import compiled_frame_bits


_ERR_OR_FD = F_ERR | F_FD


def bits_of(frame: BusFrame) -> int:
    """Bits on the wire of a server frame (exact stuffing, IFS included)."""
    flags = frame.flags
    if flags & _ERR_OR_FD:
        if flags & F_ERR:
            return ERROR_FRAME_BITS
        return fd_frame_bits((flags & F_EXT) != 0, len(frame.data))
    # the flags as bools by comparison, not bool() calls (every frame)
    return exact_frame_bits(frame.can_id, (flags & F_EXT) != 0, frame.dlc, frame.data, (flags & F_RTR) != 0)


class BusStats:
    """Bus load over fixed windows, per-ID and per-sender frame counts."""

    def __init__(self, window_ns: int = 1_000_000_000, keep_windows: int = 60) -> None:
        self.window_ns = window_ns
        self.frames = 0
        self.bits = 0
        self.busy_ns = 0
        self.per_id: dict[tuple[int, bool], int] = {}
        self.per_sender: dict[str, int] = {}
        self.error_frames = 0
        self._win_index = 0
        self._win_busy = 0
        self.windows: deque[float] = deque(maxlen=keep_windows)   # load fraction of completed windows

    def add(self, frame: BusFrame, start_ns: int, end_ns: int, bits: int) -> None:
        self.frames += 1
        self.bits += bits
        flags = frame.flags
        key = (frame.can_id, bool(flags & F_EXT))
        per_id, per_sender = self.per_id, self.per_sender
        per_id[key] = per_id.get(key, 0) + 1
        per_sender[frame.sender_name] = per_sender.get(frame.sender_name, 0) + 1
        if flags & F_ERR:
            self.error_frames += 1
        if end_ns > start_ns:
            self.busy_ns += end_ns - start_ns
            if start_ns // self.window_ns == self._win_index and end_ns <= (self._win_index + 1) * self.window_ns:
                self._win_busy += end_ns - start_ns      # within the current window (the usual case)
            else:
                self._add_busy(start_ns, end_ns)

    def _add_busy(self, start_ns: int, end_ns: int) -> None:
        w = self.window_ns
        while start_ns < end_ns:
            idx = start_ns // w
            self.roll(idx * w)
            stop = min(end_ns, (idx + 1) * w)
            self._win_busy += stop - start_ns
            start_ns = stop

    def roll(self, t_ns: int) -> None:
        """Close the windows that ended at or before ``t_ns``."""
        idx = t_ns // self.window_ns
        while self._win_index < idx:
            self.windows.append(self._win_busy / self.window_ns)
            self._win_busy = 0
            self._win_index += 1
            if idx - self._win_index > self.windows.maxlen:   # long idle gap: skip ahead
                self.windows.extend([0.0] * self.windows.maxlen)
                self._win_index = idx

    def snapshot(self, t_ns: int) -> dict:
        self.roll(t_ns)
        return {
            "frames": self.frames,
            "bits": self.bits,
            "error_frames": self.error_frames,
            "load_mean": (self.busy_ns / t_ns) if t_ns > 0 else 0.0,
            "load_last_window": self.windows[-1] if self.windows else None,
            "load_windows": list(self.windows),
            "window_s": self.window_ns / 1e9,
            "per_id": {(f"0x{i:08X}" if ext else f"0x{i:03X}"): n for (i, ext), n in sorted(self.per_id.items())},
            "per_sender": dict(sorted(self.per_sender.items())),
        }


class Medium:
    """One CAN bus segment: see the module docstring. ``enqueue(frame, t_ns)`` queues a frame
    (through the faults when there are any: the `faults` setter binds it)."""

    def __init__(self, bitrate: int = 500_000, faults: FaultSet | None = None,
                 stats: BusStats | None = None, max_pending: int | None = None) -> None:
        if bitrate < 0:
            raise ValueError(f"bitrate {bitrate}: expected >= 0 bit/s (0 = unlimited)")
        self.bitrate = int(bitrate)
        self.faults = faults if faults is not None else FaultSet()
        self.stats = stats if stats is not None else BusStats()
        self._arrivals: list = []        # heap (t_ns, n, frame, bits)
        self._eligible: list = []        # heap (key, sender_name, seq, n, frame, bits)
        self._inflight: deque = deque()  # (end_ns, frame) in start order
        self._n = 0
        self.bus_free_ns = 0             # end of the last transmission
        self._decided_to = -1            # last instant already decided
        self._babble_from = 0
        self.max_pending = max_pending   # frames waiting for the bus (None: unbounded)
        self.dropped = 0                 # frames refused because max_pending were waiting
        self._compiled_bits = None       # `use_compiled_bits`: the compiled exact length, else the Python form

    def use_compiled_bits(self) -> bool:
        """Compute classic frames' exact lengths with the compiled form from now on, where it is
        on and available (a numba host, its check passed: `hil_sim.bus.timing_compiled`; the same
        numbers as the Python form). True when it is."""
        self._compiled_bits = compiled_frame_bits()
        return self._compiled_bits is not None

    @property
    def faults(self) -> FaultSet:
        return self._faults

    @faults.setter
    def faults(self, faults: FaultSet) -> None:
        self._faults = faults
        # ``enqueue(frame, t_ns)``: queue ``frame`` for transmission from bus time ``t_ns``; bound
        # here (every frame calls it): straight to the queue without faults, through them with
        self.enqueue = self._enqueue_faulty if faults else self._queue

    def set_faults(self, faults: FaultSet) -> None:
        self.faults = faults
        self._babble_from = self._decided_to + 1

    def duration_ns(self, bits: int) -> int:
        return 0 if self.bitrate == 0 else (bits * 1_000_000_000 + self.bitrate - 1) // self.bitrate

    def _enqueue_faulty(self, frame: BusFrame, t_ns: int) -> None:
        """`enqueue` through the faults: what they make of the frame (dropped, delayed, changed...)."""
        for f, t in self._faults.apply(frame, t_ns):
            self._queue(f, t)

    def _queue(self, frame: BusFrame, t_ns: int) -> None:
        # the frame's length is computed on arrival rather than when it wins the bus: with the
        # virtual clock that is while other participants still run their tick, so off the
        # serial path from the last DONE to the next TICK
        arrivals = self._arrivals
        if self.max_pending is not None and len(arrivals) + len(self._eligible) >= self.max_pending:
            self.dropped += 1
            return
        self._n += 1
        if not self.bitrate:
            bits = 0
        elif frame.flags & _ERR_OR_FD:
            bits = bits_of(frame)
        else:                   # `bits_of` of a classic frame, inline (every frame)
            flags = frame.flags
            data = frame.data
            if self._compiled_bits is not None and data.__class__ is bytes:
                bits = self._compiled_bits(frame.can_id, flags, frame.dlc, data)
            else:
                bits = exact_frame_bits(frame.can_id, (flags & F_EXT) != 0, frame.dlc, data, (flags & F_RTR) != 0)
        heapq.heappush(arrivals, (t_ns, self._n, frame, bits))

    @property
    def pending(self) -> int:
        """Frames queued or in flight."""
        return len(self._arrivals) + len(self._eligible) + len(self._inflight)

    def next_event_ns(self) -> int | None:
        """Earliest time something happens (a frame ends, or one can start), or None."""
        cands = []
        if self._inflight:
            cands.append(self._inflight[0][0])
        if self._eligible:
            cands.append(max(self.bus_free_ns, self._decided_to + 1))
        elif self._arrivals:
            cands.append(max(self.bus_free_ns, self._arrivals[0][0]))
        return min(cands) if cands else None

    def run_until(self, t_ns: int, inclusive: bool = False) -> list[tuple[int, BusFrame]]:
        limit = t_ns if inclusive else t_ns - 1
        if self._faults and self._faults.has_babble() and limit >= self._babble_from:
            babble_ns = self.duration_ns(frame_bits(0, False, 8, bytes(8)))
            for f, t in self.faults.babble(self._babble_from, limit, babble_ns):
                self._queue(f, t)
            self._babble_from = limit + 1
        arrivals, eligible, inflight = self._arrivals, self._eligible, self._inflight
        heappush, heappop = heapq.heappush, heapq.heappop
        bitrate = self.bitrate
        unlimited = bitrate == 0
        stats = self.stats
        bus_free = self.bus_free_ns
        while True:
            if eligible:
                instant = bus_free
            elif arrivals:
                instant = arrivals[0][0]         # max(bus_free, arrivals[0][0]), spelt out (every frame)
                if not instant > bus_free:
                    instant = bus_free
            else:
                break
            if instant > limit:
                break
            while arrivals and arrivals[0][0] <= instant:
                _, n, f, bits = heappop(arrivals)
                heappush(eligible, (f.key, f.sender_name, f.seq, n, f, bits))
            _, _, _, _, frame, bits = heappop(eligible)
            if unlimited:
                bus_free = instant
                stats.add(frame, instant, instant, 0)
            else:
                bus_free = instant + (bits * 1_000_000_000 + bitrate - 1) // bitrate    # duration_ns, inline
                stats.add(frame, instant, bus_free, bits)
            inflight.append((bus_free, frame))
        self.bus_free_ns = bus_free
        self._decided_to = max(self._decided_to, limit)
        out = []
        while inflight and inflight[0][0] <= t_ns:
            out.append(inflight.popleft())
        return out
