"""Traffic replay on a virtual-clock bus: the replayer is a clocked participant.

A frame recorded as delivered at ``t`` began its transmission at ``t - d``
(``d``: its duration on the wire at the bus's bitrate, `hil_sim.bus.medium.bits_of`);
its sender queued it in the tick ``floor(t - d)`` on the 1 ms grid. The replayer
asks the clock for that tick (``clock_wait``), sends the frames due in it and
asks for the next one, so the bus queues each frame in the tick its sender
queued it and the medium delivers it at the recorded time (when the same
frames compete; a frame that waited for the bus is queued in the tick it
started, which changes no arbitration it lost). 10 ms messages then arrive
10 ms apart in virtual time, whatever the speed.

Wall pace: ``rate`` x real time (the recorded pace at 1.0): the replayer holds
its tick until the wall time of its next frame, at most ``HOLD_MAX_S`` at a
time (then it lets the clock run to the virtual time matching the wall time,
so the server's participant timeout never fires); ``rate`` 0: as fast as the
bus and the other participants go.

Times: a bench recording (``keep_time``) keeps its recorded bus times when the
bus is not past them (a fresh bus: the capture has the recording's
timestamps); otherwise the first frame goes in the first tick after joining
and the others keep their offsets from it (whole grid steps, so the phase of
each frame within its millisecond is kept).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import can

GRID_NS = 1_000_000          # the virtual clock's tick grid (hil_sim.bus.clock.GRID_NS)
HOLD_MAX_S = 0.5             # longest wall time the replayer holds one tick while pacing


def frame_duration_ns(msg: can.Message, bitrate: int) -> int:
    """Time ``msg`` occupies the bus at ``bitrate`` (0: unlimited, 0 ns), as the medium models it."""
    if not bitrate:
        return 0
    from hil_sim.bus.frame import BusFrame
    from hil_sim.bus.medium import bits_of
    from hil_sim.bus.protocol import F_ERR, F_EXT, F_FD, F_RTR

    flags = ((F_EXT if msg.is_extended_id else 0) | (F_RTR if msg.is_remote_frame else 0)
             | (F_ERR if msg.is_error_frame else 0) | (F_FD if msg.is_fd else 0))
    bits = bits_of(BusFrame(msg.arbitration_id, flags, msg.dlc, bytes(msg.data or b"")))
    return (bits * 1_000_000_000 + bitrate - 1) // bitrate


def send_ticks_ns(frames: Sequence, bitrate: int) -> list[int]:
    """The grid tick each frame's sender queued it in: floor(delivery - duration)."""
    out = []
    last = None
    for f in frames:
        start = int(round(f.t_s * 1e9)) - frame_duration_ns(f.msg, bitrate)
        tick = (start // GRID_NS) * GRID_NS
        if last is not None and tick < last:      # a log out of order: never back in time
            tick = last
        out.append(tick)
        last = tick
    return out


@dataclass
class VirtualStats:
    sent: int = 0
    failed: int = 0
    loops: int = 0
    wall_s: float = 0.0
    first_tick_s: float = 0.0       # virtual time of the first frame's tick
    last_tick_s: float = 0.0
    shift_s: float = 0.0            # virtual time - recorded time
    late_ticks: int = 0             # frames whose tick had passed (the bus was ahead)


def replay_virtual(buses: dict, frames: Sequence, targets: Sequence[str], *, rate: float = 1.0,
                   loops: int = 1, keep_time: bool = False, stop=None, outgoing=None,
                   clock=time.monotonic, sleep=time.sleep) -> VirtualStats:
    """Send ``frames`` (``RecordedFrame``: ``t_s``, ``msg``) on ``buses[targets[i]]`` (clocked
    hilsim buses on virtual-clock servers), each in the tick its sender queued it
    (module docstring). Several buses (a multi-channel log): each has its own clock and
    the replayer waits on the one of the next frame (its other clocks hold their tick
    meanwhile: they advance in step)."""
    stats = VirtualStats()
    if not frames:
        return stats
    outgoing = outgoing or (lambda m: m)
    bitrates = {ch: b.server_bitrate for ch, b in buses.items()}
    ticks_by_ch = {ch: send_ticks_ns([f for f, t in zip(frames, targets) if t == ch], bitrates[ch])
                   for ch in buses}
    ticks, pos = [], dict.fromkeys(buses, 0)
    for t in targets:
        ticks.append(ticks_by_ch[t][pos[t]])
        pos[t] += 1
    first, last = ticks[0], max(ticks)
    span = last - first + GRID_NS
    # join: the first tick each bus opens for us (a fresh bus: time 0, or the tick we ask for)
    now = {}
    for ch, bus in buses.items():
        t_join = int(getattr(bus, "_welcome", {}).get("t_ns", 0))
        want = -(-t_join // GRID_NS) * GRID_NS
        now[ch] = int(round(bus.clock_wait(want / 1e9) * 1e9))
    base = max(now.values())
    shift = 0 if keep_time and base <= first else base - first
    stats.shift_s = shift / 1e9
    stats.first_tick_s = (first + shift) / 1e9
    wall0 = clock()
    v0 = first + shift
    k = 0
    while loops == 0 or k < loops:
        for f, ch, tick in zip(frames, targets, ticks):
            if stop is not None and stop.is_set():
                stats.wall_s = clock() - wall0
                return stats
            due = tick + shift + k * span
            bus = buses[ch]
            if due > now[ch]:
                if rate > 0:
                    _pace(buses, now, due, v0, wall0, rate, clock, sleep)
                if due > now[ch]:
                    now[ch] = int(round(bus.clock_wait(due / 1e9) * 1e9))
            if now[ch] > due:
                stats.late_ticks += 1
            try:
                bus.send(outgoing(f.msg))
                stats.sent += 1
            except can.CanError:
                stats.failed += 1
            stats.last_tick_s = now[ch] / 1e9
        k += 1
        stats.loops = k
    stats.wall_s = clock() - wall0
    return stats


def _pace(buses: dict, now: dict, due_ns: int, v0_ns: int, wall0: float, rate: float, clock, sleep) -> None:
    """Hold the tick until the wall time of ``due_ns`` (virtual runs at ``rate`` x wall),
    letting the clocks run in steps when that is more than HOLD_MAX_S away."""
    while True:
        left = wall0 + (due_ns - v0_ns) / 1e9 / rate - clock()
        if left <= 0:
            return
        if left <= HOLD_MAX_S:
            sleep(left)
            return
        sleep(HOLD_MAX_S)
        mid = v0_ns + int((clock() - wall0) * rate * 1e9)
        mid = (mid // GRID_NS) * GRID_NS
        if mid < due_ns:
            for ch, bus in buses.items():
                if now[ch] < mid:
                    now[ch] = int(round(bus.clock_wait(mid / 1e9) * 1e9))
