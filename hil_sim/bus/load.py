"""Bus load, per-ID frame rates and cycle-time jitter of a list of frames (the
library behind `hil-sim stats` and the benchmarks).

Pure computation, no I/O and no clock: :class:`StatsAccumulator` /
:func:`compute_stats` turn :class:`Frame` records into a :class:`Report`;
:func:`nominal_bus_load` gives a DBC's nominal load.

Frame lengths are :func:`hil_sim.bus.timing.bits_on_wire` (the model the virtual
bus server uses): "exact" counts the stuff bits of the real bit stream (CRC-15
computed), "worst case" is the classic bound, both including the 3 IFS bits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from hil_sim.bus import timing
from hil_sim.core.busargs import DEFAULT_BITRATE

Key = tuple  # (arbitration_id, is_extended)


@dataclass(frozen=True)
class Frame:
    """What the statistics need of one frame."""

    t: float
    arbitration_id: int = 0
    is_extended: bool = False
    dlc: int = 0
    data: bytes = b""
    is_remote: bool = False
    is_error: bool = False
    is_fd: bool = False

    @classmethod
    def from_message(cls, msg, t: float | None = None) -> "Frame":
        return cls(t=msg.timestamp if t is None else t, arbitration_id=msg.arbitration_id,
                   is_extended=bool(msg.is_extended_id), dlc=int(msg.dlc),
                   data=bytes(msg.data or b""), is_remote=bool(msg.is_remote_frame),
                   is_error=bool(msg.is_error_frame), is_fd=bool(msg.is_fd))

    @property
    def key(self) -> Key:
        return (self.arbitration_id, self.is_extended)


def frame_bits(frame: Frame, worst_case: bool = False) -> int:
    """Bits on the wire for one frame, including stuff bits and the 3 IFS bits."""
    return timing.bits_on_wire(frame.arbitration_id, frame.is_extended, frame.dlc, frame.data,
                               is_remote=frame.is_remote, is_error=frame.is_error, is_fd=frame.is_fd,
                               worst_case=worst_case)


def format_key(key: Key) -> str:
    ident, ext = key
    return f"{ident:08X}" if ext else f"{ident:03X}"


# --------------------------------------------------------------------------- DBC side

@dataclass(frozen=True)
class Nominal:
    name: str
    cycle_ms: float | None          # None/0: not cyclic


def cycle_table(db) -> dict[Key, Nominal]:
    """(ID, extended) -> message name and GenMsgCycleTime from a cantools database."""
    return {(m.frame_id, bool(m.is_extended_frame)): Nominal(m.name, m.cycle_time or None)
            for m in db.messages}


@dataclass(frozen=True)
class NominalLoad:
    bitrate: int
    bits_per_s: float               # worst-case stuffing x nominal rates
    bits_per_s_exact_zero: float    # same rates, all-zero payloads with exact stuffing
    rows: tuple                     # (name, key, dlc, cycle_ms, worst_bits, bits_per_s)

    @property
    def load(self) -> float:
        return self.bits_per_s / self.bitrate

    @property
    def load_exact_zero(self) -> float:
        return self.bits_per_s_exact_zero / self.bitrate


def nominal_bus_load(db, bitrate: int = DEFAULT_BITRATE) -> NominalLoad:
    """Nominal bus load of a DBC: every cyclic message at 1000/GenMsgCycleTime
    frames per second, each with the worst-case stuffed length of its DLC."""
    rows = []
    total = exact = 0.0
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        if not m.cycle_time:
            continue
        rate = 1000.0 / m.cycle_time
        worst = timing.frame_bits(m.frame_id, bool(m.is_extended_frame), m.length, worst_case=True)
        ex = timing.frame_bits(m.frame_id, bool(m.is_extended_frame), m.length, bytes(m.length))
        rows.append((m.name, (m.frame_id, bool(m.is_extended_frame)), m.length, m.cycle_time,
                     worst, worst * rate))
        total += worst * rate
        exact += ex * rate
    return NominalLoad(bitrate, total, exact, tuple(rows))


# --------------------------------------------------------------------------- accumulation

class _Periods:
    """Running mean / variance / min / max of the gaps between frames (Welford)."""

    __slots__ = ("n", "mean", "m2", "lo", "hi")

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.lo = math.inf
        self.hi = -math.inf

    def add(self, dt: float) -> None:
        self.n += 1
        d = dt - self.mean
        self.mean += d / self.n
        self.m2 += d * (dt - self.mean)
        self.lo = min(self.lo, dt)
        self.hi = max(self.hi, dt)

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / self.n) if self.n else 0.0


@dataclass
class IdStats:
    key: Key
    name: str                       # DBC message name, "" if unknown
    frames: int
    rate_hz: float
    cycle_ms: float | None          # DBC GenMsgCycleTime
    periods: int                    # number of measured gaps
    period_mean_ms: float | None
    period_std_ms: float | None
    period_min_ms: float | None
    period_max_ms: float | None
    err_mean_ms: float | None       # mean period - cycle
    err_max_ms: float | None        # max |period - cycle|
    flag: str                       # "", "PERIOD", "JITTER", "PERIOD+JITTER", "MISSING", "not in DBC", "no cycle"

    @property
    def deviates(self) -> bool:
        return self.flag in ("PERIOD", "JITTER", "PERIOD+JITTER", "MISSING")


@dataclass
class Report:
    t_start: float
    t_end: float
    bitrate: int
    frames: int
    error_frames: int
    data_bytes: int
    bits_exact: int
    bits_worst: int
    ids: list[IdStats] = field(default_factory=list)

    @property
    def window_s(self) -> float:
        return max(self.t_end - self.t_start, 0.0)

    @property
    def load_exact(self) -> float:
        return self.bits_exact / (self.bitrate * self.window_s) if self.window_s > 0 else 0.0

    @property
    def load_worst(self) -> float:
        return self.bits_worst / (self.bitrate * self.window_s) if self.window_s > 0 else 0.0

    @property
    def flagged(self) -> list[IdStats]:
        return [s for s in self.ids if s.deviates]


class StatsAccumulator:
    """Collects frames of one window (or a whole run) and makes a :class:`Report`.

    ``last_seen`` carries the last timestamp per ID over from the previous
    window, so that the gap across a window boundary is measured too."""

    def __init__(self, bitrate: int = DEFAULT_BITRATE, nominal: dict[Key, Nominal] | None = None,
                 last_seen: dict[Key, float] | None = None) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate {bitrate}: expected a positive number of bit/s")
        self.bitrate = int(bitrate)
        self.nominal = nominal or {}
        self.last_seen: dict[Key, float] = dict(last_seen or {})
        self.counts: dict[Key, int] = {}
        self.periods: dict[Key, _Periods] = {}
        self.frames = 0
        self.error_frames = 0
        self.data_bytes = 0
        self.bits_exact = 0
        self.bits_worst = 0

    def add(self, frame: Frame) -> None:
        self.frames += 1
        self.bits_exact += frame_bits(frame, worst_case=False)
        self.bits_worst += frame_bits(frame, worst_case=True)
        if frame.is_error:
            self.error_frames += 1
            return
        if not frame.is_remote:
            self.data_bytes += len(frame.data)
        key = frame.key
        self.counts[key] = self.counts.get(key, 0) + 1
        last = self.last_seen.get(key)
        if last is not None and frame.t >= last:
            self.periods.setdefault(key, _Periods()).add(frame.t - last)
        self.last_seen[key] = frame.t

    def report(self, t_start: float, t_end: float, period_tolerance: float = 0.10,
               jitter_tolerance: float = 0.50) -> Report:
        """Statistics of the frames added, over the window ``[t_start, t_end]``.

        A cyclic DBC message is flagged ``PERIOD`` when its mean period differs
        from GenMsgCycleTime by more than ``period_tolerance`` (fraction of the
        cycle), ``JITTER`` when one gap differs by more than ``jitter_tolerance``,
        ``MISSING`` when it was not seen although other DBC messages were and
        the window spans at least two of its cycles."""
        window = max(t_end - t_start, 0.0)
        rows: list[IdStats] = []
        dbc_seen = any(k in self.nominal for k in self.counts)
        keys = set(self.counts)
        if dbc_seen:
            keys |= {k for k, n in self.nominal.items()
                     if n.cycle_ms and window * 1000.0 >= 2 * n.cycle_ms}
        for key in sorted(keys, key=lambda k: (k[1], k[0])):
            nom = self.nominal.get(key)
            count = self.counts.get(key, 0)
            p = self.periods.get(key)
            cycle = nom.cycle_ms if nom else None
            mean = std = lo = hi = err_mean = err_max = None
            if p is not None and p.n:
                mean, std, lo, hi = p.mean * 1e3, p.std * 1e3, p.lo * 1e3, p.hi * 1e3
                if cycle:
                    err_mean = mean - cycle
                    err_max = max(abs(hi - cycle), abs(lo - cycle))
            if nom is None:
                flag = "not in DBC"
            elif not cycle:
                flag = "no cycle"
            elif count == 0:
                flag = "MISSING"
            else:
                parts = []
                if err_mean is not None and abs(err_mean) > period_tolerance * cycle:
                    parts.append("PERIOD")
                if err_max is not None and err_max > jitter_tolerance * cycle:
                    parts.append("JITTER")
                flag = "+".join(parts)
            rows.append(IdStats(key=key, name=nom.name if nom else "", frames=count,
                                rate_hz=count / window if window > 0 else 0.0, cycle_ms=cycle,
                                periods=p.n if p else 0, period_mean_ms=mean, period_std_ms=std,
                                period_min_ms=lo, period_max_ms=hi, err_mean_ms=err_mean,
                                err_max_ms=err_max, flag=flag))
        return Report(t_start=t_start, t_end=t_end, bitrate=self.bitrate, frames=self.frames,
                      error_frames=self.error_frames, data_bytes=self.data_bytes,
                      bits_exact=self.bits_exact, bits_worst=self.bits_worst, ids=rows)


def compute_stats(frames, bitrate: int = DEFAULT_BITRATE, nominal: dict[Key, Nominal] | None = None,
                  t_start: float | None = None, t_end: float | None = None,
                  period_tolerance: float = 0.10, jitter_tolerance: float = 0.50) -> Report:
    """:class:`Report` of the frames in the window [t_start, t_end) (half open, so that
    adjacent windows count each frame once); without ``t_end`` the window runs to the last
    frame, included. Frames outside the window are not counted."""
    frames = list(frames)
    if t_start is None:
        t_start = min((f.t for f in frames), default=0.0)
    last_included = t_end is None
    if t_end is None:
        t_end = max((f.t for f in frames), default=t_start)
    acc = StatsAccumulator(bitrate, nominal)
    for f in sorted(frames, key=lambda f: f.t):
        if t_start <= f.t and (f.t < t_end or (last_included and f.t == t_end)):
            acc.add(f)
    return acc.report(t_start, t_end, period_tolerance, jitter_tolerance)
