"""What process replay of a wall-clock recording needs: the replayed ECU's time origin, and
the comparison of its mode entries with the recorded ECU's.

On the virtual clock every node's time 0 is the bus's, and the replay starts there. On the
wall clock each ECU has a clock of its own (`hil_sim.core.clock.WallClock`, near 0 when the
process made it), the ECUs come up at different times and the plant waits at the start gate
(`hil_sim.core.start_gate`): the other nodes' frames begin seconds into the recording. The
replayed ECU must run on the recorded one's own time, so that its task releases fall where the
recorded ones did (the runtime releases each task on multiples of its period from its clock's
0, `ecu.common.runtime.Task.rebase`) and its first task run is the recorded first one.

The origin rule (`ecu_origin`), in recording (bus) time:

- the zero of the ECU's clock: the bus's ``client_connected`` event of the node in
  ``/events`` (the ECU makes its clock right after it connects, `ecu.common.process`; of a
  restarted ECU, each life's own connection, see below), when its own frames keep
  to that clock's grid (each message's median delivery within the first half cycle after a
  release);
- else (a loaded machine made the clock late, or no bus events) from the ECU's own frames: the
  median phase of its first message against that message's cycle, the other messages' phases
  choosing among the candidates a cycle apart (the status task's longer period), the one
  nearest the connection (without one: a longest cycle before the first own frame). The
  replayed releases then lie at the frames' median delivery, a little later than the recorded
  ones (the task's run to its send and the bus);
- the replay starts half a cycle before the release its first own frame left in (the
  multiple of that message's cycle on its clock at or before the frame; the nearest one on the
  frames' grid), so that its first task run is the recorded first one (the ``process_start``
  event is not used: the first run is the next release after it, and it can lie a hair before
  one).

A restarted ECU (``--fault restart:...``, or any process that connected again) lived more than
once, each life on a clock of its own made when it connected, with its state built afresh
(`ecu_lives`): a life is the node's ``client_connected`` event to its ``client_dropped`` (the
next connection for its own frames), with the node's own events from its ``process_start`` on.
Each life is replayed apart, as the recorded one ran: a new ECU on that life's origin
(`ecu_origin` on the life's own frames and connection), fed the inputs delivered while it was
connected, its mode entries compared with that life's recorded ones and its outputs within that
life's window. When the lives cannot be told apart (the node's ``process_start`` events do not
pair with its connections), the replay says so and runs one life on the first origin
(`Life.note`).

A wall-clock replay cannot be bit for bit: the recorded ECU read its inputs when the
scheduler let it, the replayed one at its releases; an overloaded ECU skipped releases the
replay runs. So on a wall recording the check is the ECU's behaviour (`compare_modes`): every
safe-mode entry of the replayed ECU (with its reasons) the recorded one had too, within
``MODE_TOLERANCE_S``; other mode entries it did not have are listed (a one-task degraded
entry can be the replay's input timing), and the output table is reported alongside, as the
signal differences. For that table a replayed frame is stamped with its release plus the
recorded frames' median delivery after their releases (per message, `delivery_lag`): the
recorded frames are delivery times, the replayed ones release times.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MODE_TOLERANCE_S = 0.1       # a replayed mode entry matches a recorded one this close in time
VERDICT_MODES = ("safe",)    # an unmatched entry into these fails the replay; others are reported


@dataclass(frozen=True)
class ReplayOrigin:
    zero_s: float            # recording time of the ECU clock's 0 [s]
    start_s: float           # the ECU's own time at which the replay starts [s]
    how: str                 # which rule found them

    def describe(self) -> str:
        return (f"replayed on its own clock: its 0 at recording time {self.zero_s:.6f} s ({self.how}), "
                f"started at its t = {self.start_s:.3f} s (recording time {self.zero_s + self.start_s:.3f} s)")


def _wrap(x: np.ndarray, period_s: float) -> np.ndarray:
    return (x + period_s / 2) % period_s - period_s / 2


def _phase(times: np.ndarray, period_s: float) -> float:
    """A time on the grid of period ``period_s`` that ``times`` keep: the median of their
    offsets from the first, wrapped into one period (twice: the second around the first's median)."""
    t0 = float(times[0])
    t0 += float(np.median(_wrap(times - t0, period_s)))
    return t0 + float(np.median(_wrap(times - t0, period_s)))


def _cycles(own: dict, db) -> dict:
    """Frame ID -> cycle time [s] of the ECU's own cyclic messages (two frames at least)."""
    from hil_sim.core.dbc import cycle_time_s

    out = {}
    for fid, times in own.items():
        try:
            c = cycle_time_s(db.get_message_by_frame_id(fid))
        except KeyError:
            c = None
        if c and len(times) >= 2:
            out[fid] = c
    return out


def _frames_zero(own: dict, cycles: dict, near_s: float) -> float:
    """The clock zero from the ECU's own frames: the median phase of its first (else fastest)
    message against its cycle, the other messages' phases choosing among the candidates that
    cycle apart (their tasks' longer periods), the one nearest ``near_s``."""
    first = min(own, key=lambda f: own[f][0])
    fast = first if first in cycles else min(cycles, key=cycles.get)
    c_fast, c_slow = cycles[fast], max(cycles.values())
    grid = _phase(np.asarray(own[fast], float), c_fast)
    phases = {fid: _phase(np.asarray(own[fid], float), c) for fid, c in cycles.items()}

    def misfit(cand: float) -> float:
        return sum(abs(float(_wrap(np.asarray(phases[f] - cand), c))) for f, c in cycles.items())

    n = max(1, int(round(c_slow / c_fast)))
    cand = min((grid + j * c_fast for j in range(n)), key=misfit)
    return cand + round((near_s - cand) / c_slow) * c_slow


def _median_offsets(own: dict, cycles: dict, zero_s: float) -> dict:
    """Frame ID -> the median of its frames' offsets from the releases of a clock with this
    zero [s], wrapped into half a cycle either side (the messages with a cycle)."""
    return {fid: float(np.median(_wrap(np.asarray(own[fid], float) - zero_s, c))) for fid, c in cycles.items()}


def _keeps_grid(own: dict, cycles: dict, zero_s: float) -> bool:
    """Each own message's frames, in the median, within the first half cycle after the
    releases of a clock with this zero (they are delivered after their task ran)."""
    return all(0.0 <= med < cycles[fid] / 2 for fid, med in _median_offsets(own, cycles, zero_s).items())


def _connections(events, node: str) -> list[dict]:
    return [e for e in events if e.get("source") == "bus" and e.get("kind") == "client_connected"
            and e.get("node") == node and isinstance(e.get("t_s"), (int, float))]


@dataclass(frozen=True)
class Life:
    """One life of a wall-clock ECU process (module docstring), in recording time."""
    index: int                       # 0: the first process, 1: after the first restart, ...
    connect: dict | None             # the bus's client_connected event of this life
    start_s: float                   # inputs delivered from here (-inf for the first life)
    end_s: float                     # ... up to here: its client_dropped (inf: to the end)
    own: dict                        # frame ID -> times of the frames it sent
    events: list                     # the node's own events of this life (own clock)
    note: str = ""                   # why lives after the first are not replayed apart, if so

    @property
    def frames_span(self) -> tuple[float, float]:
        """Recording time of its first and last own frame."""
        return (min(t[0] for t in self.own.values()), max(t[-1] for t in self.own.values()))


def ecu_lives(rec, node: str, own: dict) -> list[Life]:
    """The lives of ``node`` in a wall-clock recording (module docstring): one per connection of
    the node when its own events have a ``process_start`` for each (an ECUReset's, with
    ``ecu_resets``, not counted), in order; else one life
    (the whole recording) with a ``note`` when it connected more than once. ``own``: the
    node's recorded frames, frame ID -> times in order. Lives that sent nothing are left out."""
    events = rec.events or []
    conns = _connections(events, node)
    mine = [e for e in events if e.get("node") == node and e.get("source") is None]
    groups: list[list] = []
    for e in mine:
        # a UDS ECUReset's process_start (``ecu_resets`` > 0) is the same process, connection and
        # clock (ecu.common.process.run_ecu): not a new life
        if (e.get("kind") == "process_start" and not e.get("ecu_resets")) or not groups:
            groups.append([])
        groups[-1].append(e)
    if len(conns) <= 1 or len(groups) != len(conns):
        note = ""
        if len(conns) > 1:
            t1 = float(conns[1]["t_s"])
            note = (f"{node} connected {len(conns)} times but its events show {len(groups)} process starts: "
                    f"the lives are not told apart, all compared on the first life's origin "
                    f"(frames and modes from recording time {t1:.3f} s on are another life's)")
        return [Life(0, conns[0] if conns else None, -math.inf, math.inf, own, mine, note)]
    drops = {e.get("client"): float(e["t_s"]) for e in events
             if e.get("source") == "bus" and e.get("kind") == "client_dropped" and e.get("node") == node
             and isinstance(e.get("t_s"), (int, float))}
    lives = []
    for i, (conn, evs) in enumerate(zip(conns, groups)):
        t0 = float(conn["t_s"])
        t_next = float(conns[i + 1]["t_s"]) if i + 1 < len(conns) else math.inf
        end = min(drops.get(conn.get("client"), t_next), t_next)
        frames = {}
        for fid, times in own.items():
            sel = [t for t in times if (i == 0 or t >= t0) and t < t_next]
            if sel:
                frames[fid] = sel
        if frames:
            lives.append(Life(i, conn, -math.inf if i == 0 else t0, end, frames, evs))
    return lives


def ecu_origin(rec, node: str, own: dict, db, connect: dict | None = None) -> ReplayOrigin:
    """Where the replay of ``node`` starts on a wall-clock recording (module docstring).
    ``own``: the node's recorded frames, frame ID -> times in order; ``connect``: the bus's
    ``client_connected`` event of the life replayed (default: the node's first)."""
    events = rec.events or []
    if connect is None:
        connect = next(iter(_connections(events, node)), None)
    cycles = _cycles(own, db)
    first = min(own, key=lambda f: own[f][0])
    first_t = float(own[first][0])
    cycle = cycles.get(first) or (min(cycles.values()) if cycles else 0.0)
    to_release = math.floor              # the frames come after their release
    if connect is not None and (not cycles or _keeps_grid(own, cycles, float(connect["t_s"]))):
        zero, how = float(connect["t_s"]), f"{node} connected to the bus then"
    elif cycles:
        near = float(connect["t_s"]) if connect is not None else first_t - max(cycles.values())
        zero = _frames_zero(own, cycles, near)
        how = (f"the median phase of {node}'s own frames"
               + (", nearest to where it connected" if connect is not None else ""))
        to_release = round               # this grid is at the frames' median latency
    else:
        zero, how = first_t, f"{node}'s first own frame"
    # the first task run: the release its first own frame left in; start half a cycle before it
    if cycle > 0.0:
        release = to_release((first_t - zero) / cycle + 1e-9) * cycle
        start = max(0.0, release - cycle / 2)
    else:
        start = max(0.0, first_t - zero)
    return ReplayOrigin(zero, start, how)


def delivery_lag(own: dict, db, zero_s: float) -> dict:
    """Frame ID -> the median of the recorded frames' delivery after their releases on a clock
    with this zero [s] (wrapped into half a cycle either side; 0 for a message without a cycle)."""
    offsets = _median_offsets(own, _cycles(own, db), zero_s)
    return {fid: offsets.get(fid, 0.0) for fid in own}


@dataclass
class ModeCheck:
    recorded: list = field(default_factory=list)     # (t own [s], mode, reasons) the recorded ECU entered
    replayed: list = field(default_factory=list)     # the same, of the replayed ECU
    unmatched: list = field(default_factory=list)    # replayed entries with no recorded counterpart
    have_events: bool = True                         # the recording has the node's events
    unmatched_zero: list = field(default_factory=list)   # per unmatched entry: its life's clock zero [s]

    def add_life(self, other: "ModeCheck", zero_s: float) -> None:
        """One life's check (its own clock, zero at recording time ``zero_s``) into this one."""
        self.recorded += other.recorded
        self.replayed += other.replayed
        self.unmatched += other.unmatched
        self.unmatched_zero += [zero_s] * len(other.unmatched)
        self.have_events = self.have_events and other.have_events

    @property
    def ok(self) -> bool:
        return self.have_events and not self.failing

    @property
    def failing(self) -> list:
        """The unmatched entries into a `VERDICT_MODES` mode."""
        return [u for u in self.unmatched if u[1] in VERDICT_MODES]


def _entries(events, node: str | None) -> list:
    out = []
    for e in events:
        if e.get("kind") != "mode" or (node is not None and e.get("node") != node):
            continue
        reasons = e.get("reasons") or {}
        out.append((float(e.get("t_s", 0.0)), str(e.get("mode")), tuple(sorted(reasons.items()))))
    return out


def compare_modes(rec, node: str, replayed_events, tolerance_s: float = MODE_TOLERANCE_S,
                  recorded_events: list | None = None) -> ModeCheck:
    """Every mode entry of the replayed ECU (own time, mode, reasons) against the recorded
    ECU's mode events (its own time too; ``recorded_events``: those of one life, default all
    of the recording's): one with the same mode and reasons within ``tolerance_s`` matches it."""
    events = (rec.events or []) if recorded_events is None else recorded_events
    chk = ModeCheck(have_events=any(e.get("node") == node and e.get("source") is None for e in events))
    chk.recorded = _entries(events, node)
    chk.replayed = _entries(replayed_events, None)
    for t, mode, reasons in chk.replayed:
        if not any(m == mode and r == reasons and abs(tr - t) <= tolerance_s for tr, m, r in chk.recorded):
            chk.unmatched.append((t, mode, reasons))
    return chk


def print_modes(ecu: str, chk: ModeCheck, origin: ReplayOrigin, lives: list | None = None,
                note: str = "") -> None:
    """``lives``: (life, origin) of each life replayed apart (a restarted ECU); ``note``: why
    the lives after the first are not (`Life.note`)."""
    def fmt(entry, zero_s) -> str:
        t, mode, reasons = entry
        why = ", ".join(f"{k}->{v}" for k, v in reasons) or "no active reasons"
        return f"{mode} at t = {t:.3f} s (recording {zero_s + t:.3f} s; {why})"

    if lives and len(lives) > 1:
        print(f"wall-clock recording: {ecu} lived {len(lives)} times (restarted); each life replayed apart, "
              "a new ECU on its own clock:")
        for life, o in lives:
            a, b = life.frames_span
            print(f"  life {life.index + 1} (its frames at recording time {a:.3f}-{b:.3f} s): {o.describe()}")
    else:
        print(f"wall-clock recording: {ecu} {origin.describe()}")
    if note:
        print(f"NOTE: {note}")
    print(f"compared: the mode entries (mode and reasons, within {MODE_TOLERANCE_S:g} s; an entry into "
          f"{'/'.join(VERDICT_MODES)} the recorded ECU did not have fails); the outputs below are the signal "
          "differences, not a criterion (task phases and input timing differ from the recorded run; replayed "
          "frames stamped at their release plus the recorded median delivery lag)")
    if not chk.have_events:
        print(f"the recording has no events of {ecu}: its mode entries cannot be compared")
        return
    print(f"mode entries: {len(chk.recorded)} recorded, {len(chk.replayed)} replayed, "
          f"{len(chk.unmatched)} not in the recording, {len(chk.failing)} of them into "
          f"{'/'.join(VERDICT_MODES)} (a brief degraded entry can be the replay's input timing)")
    zeros = chk.unmatched_zero or [origin.zero_s] * len(chk.unmatched)
    for entry, zero in list(zip(chk.unmatched, zeros))[:10]:
        print(f"  replayed, not recorded: {fmt(entry, zero)}")
