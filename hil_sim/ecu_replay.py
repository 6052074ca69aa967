"""Process replay: run one ECU against the inputs of a recording and diff its outputs.

The ECU is the real one (`VcuProcess` / `McuProcess` on a `Runtime`, same
input side, control step and output side as on the bench); only the bus and
the clock are replaced: `ReplayBus` hands the ECU every recorded frame it did
not send itself, in recorded order and with recorded delivery times, and
captures what the ECU sends; `ReplayClock` is a virtual clock that jumps from
task release to task release. On a virtual-clock recording the replayed output
frames must equal the recorded ones bit for bit, paired by message and time
(`hil_sim.output_compare`: frames a recorded medium fault dropped or changed are
set aside, wall-clock signals left out); a difference means the ECU code (or its
calibration) changed behaviour. This is the regression safety net openpilot gets
from ``selfdrive/test/process_replay``; `hil_sim.restbus` is its counterpart
through the real bus and processes.

On a wall-clock recording (``/bench/meta`` clock ``wall``) the ECU came up when it did and the
others' frames began later still (the start gate): the replayed ECU runs on the recorded one's
own time from its first task run (`hil_sim.replay_wall.ecu_origin`), with the run window and RX
settings the bench gives a wall-clock ECU, and the verdict is its mode entries against the
recorded ones (`hil_sim.replay_wall.compare_modes`); the output table is the signal differences.
A restarted ECU's lives (`hil_sim.replay_wall.ecu_lives`) are replayed apart, each a new ECU on
its own origin, and their checks summed.
"""
from __future__ import annotations

import bisect
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import can

from hil_sim.output_compare import MessageDiff, compare_outputs, fault_windows, print_diffs

if TYPE_CHECKING:                    # only for the annotations: replay_wall is loaded on a wall recording
    from hil_sim.replay_wall import ModeCheck, ReplayOrigin

ECU_NODES = {"vcu": "VCU", "mcu-front": "MCU_F", "mcu-rear": "MCU_R"}


class ReplayBus(can.BusABC):
    """Recorded frames in, sent frames captured. Never touches a real bus."""

    def __init__(self, frames: list[can.Message], channel: str = "replay", **kwargs):
        self.channel_info = f"replay:{channel}"
        self._frames = frames
        self._times = [m.timestamp for m in frames]
        self._next = 0
        self._queue: deque = deque()
        self.sent: list[tuple[float, can.Message]] = []
        self.events: list[dict] = []
        self.now_s = 0.0
        super().__init__(channel=channel, **kwargs)

    def advance(self, t_s: float) -> None:
        """Make every frame delivered at or before t_s receivable."""
        end = bisect.bisect_right(self._times, t_s + 1e-12)
        if end > self._next:
            self._queue.extend(self._frames[self._next:end])
            self._next = end
        self.now_s = t_s

    def _recv_internal(self, timeout):
        if self._queue:
            return self._queue.popleft(), False
        return None, False

    def send(self, msg: can.Message, timeout=None) -> None:
        self.sent.append((self.now_s, msg))

    def publish_side(self, topic: str, payload: dict, t_s=None) -> None:
        if topic == "/events":
            self.events.append(payload)

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self._frames) and not self._queue

    def shutdown(self) -> None:
        super().shutdown()


class ReplayClock:
    """A virtual clock on the ECU's own time: ``zero_s`` is the recording time of its 0
    (0 on a virtual-clock recording; `hil_sim.replay_wall.ecu_origin` on a wall one),
    ``start_s`` the own time it starts at."""

    kind = "virtual"

    def __init__(self, bus: ReplayBus, zero_s: float = 0.0, start_s: float = 0.0):
        self._bus = bus
        self._zero = zero_s
        self._now = start_s

    def now_s(self) -> float:
        return self._now

    def wait_until(self, t_s: float) -> float:
        self._now = max(self._now, t_s)
        self._bus.advance(self._now + self._zero)
        return self._now

    def frame_time(self, msg: can.Message) -> float:
        ts = msg.timestamp
        if ts is None:
            return self._now
        ts = float(ts) - self._zero
        return self._now if ts > self._now else ts


@dataclass
class ReplayResult:
    ecu: str
    end_s: float
    diffs: list[MessageDiff]
    task_stats: dict = field(default_factory=dict)   # the ECU's tasks, timed as on the bench
    run_cpu_s: float = 0.0                           # thread CPU time of the ECU's runtime loop
    origin: ReplayOrigin | None = None    # wall-clock recording: the origin it ran from (its first life's)
    modes: ModeCheck | None = None        # wall-clock recording: its mode entries against the recorded ones
    lives: list = field(default_factory=list)   # wall-clock recording: (Life, ReplayOrigin) of each life replayed
    note: str = ""                        # wall-clock recording: why its lives are not replayed apart, if so

    @property
    def identical(self) -> bool:
        return all(d.ok for d in self.diffs)

    @property
    def ok(self) -> bool:
        """The replay's verdict: outputs identical (virtual-clock recording); on a wall-clock
        one no mode entry the recorded ECU did not have (`hil_sim.replay_wall`)."""
        return self.identical if self.modes is None else self.modes.ok


def _vcu_options(meta: dict):
    """The VCU options the bench ran with: the scenario's [ecu] table in /bench/meta."""
    from ecu.vcu.options import VcuOptions
    from hil_sim.core.config import convert

    ecu = (meta.get("scenario") or {}).get("ecu") or {}
    return convert(ecu, VcuOptions, "recording /bench/meta scenario.ecu")


def replay_ecu(rec, ecu: str, db, calibration=None, end_s: float | None = None,
               options: dict | None = None, include_wallclock: bool = False) -> ReplayResult:
    """Run ECU ``ecu`` ("vcu", "mcu-front", "mcu-rear") against recording ``rec`` and compare
    its outputs with the recorded ones (`hil_sim.output_compare`: by message and time;
    frames under the run's medium faults set aside; wall-clock signals left out unless
    ``include_wallclock``)."""
    from ecu.control.calibration import load_calibration

    node = ECU_NODES[ecu]
    fr = rec.frames
    inputs, recorded = [], {}
    last_own = 0.0
    for i in range(len(fr.t_s)):
        if fr.error_frame[i]:
            continue
        msg = can.Message(timestamp=float(fr.t_s[i]), arbitration_id=int(fr.id[i]),
                          is_extended_id=bool(fr.extended[i]), dlc=int(fr.dlc[i]), data=bytes(fr.data[i]),
                          is_remote_frame=bool(fr.remote_frame[i]))
        if fr.sender[i] == node:
            recorded.setdefault(msg.arbitration_id, []).append(msg)
            last_own = msg.timestamp
        else:
            inputs.append(msg)
    if not recorded:
        raise ValueError(f"the recording has no frames sent by {node}")
    horizon = end_s if end_s is not None else last_own
    meta = rec.meta or {}
    cal = load_calibration(calibration)
    opts = None
    if ecu == "vcu":
        opts = _vcu_options(meta)
        if options:
            from hil_sim.core.config import replace

            opts = replace(opts, **options)
    rec_out = {fid: [(x.timestamp, bytes(x.data)) for x in frames] for fid, frames in recorded.items()}
    faults = fault_windows(rec, db)
    if meta.get("clock") != "wall":
        bus = ReplayBus(inputs)
        # the RX supervision the bench ECU had: a recorded CRC error or late frame, same reaction
        rt = _ecu(ecu, node, bus, ReplayClock(bus), db, cal, opts, "virtual", None)
        replayed, run_cpu_s = _run(rt, bus, horizon)
        diffs = compare_outputs(rec_out, replayed, db, start_s=0.0, end_s=horizon, faults=faults,
                                include_wallclock=include_wallclock)
        return ReplayResult(ecu, horizon, diffs, rt.task_stats(), run_cpu_s)
    # wall clock: each life of the ECU (one unless it was restarted) on its own time, its tasks'
    # releases and its first run as recorded; the RX and run window settings the bench gives a
    # wall-clock ECU (ecu.common.process, hil_sim.bench.launch)
    from hil_sim.replay_wall import ModeCheck, compare_modes, delivery_lag, ecu_lives, ecu_origin

    rec_times = {fid: [m.timestamp for m in f] for fid, f in recorded.items()}
    duration = (meta.get("scenario") or {}).get("duration_s")
    run_s = float(duration) if isinstance(duration, (int, float)) and duration > 0 else None
    res = ReplayResult(ecu, horizon, [], modes=ModeCheck())
    per_life = []
    for life in ecu_lives(rec, node, rec_times):
        first_s, last_s = life.frames_span
        if first_s > horizon and per_life:      # --end before this life
            break
        origin = ecu_origin(rec, node, life.own, db, connect=life.connect)
        zero = origin.zero_s
        bus = ReplayBus([m for m in inputs if life.start_s <= m.timestamp <= life.end_s])
        rt = _ecu(ecu, node, bus, ReplayClock(bus, zero, origin.start_s), db, cal, opts, "wall", run_s,
                  run_origin_s=_run_origin(life.events))
        end = horizon if life.end_s == math.inf else min(horizon, last_s)
        replayed, cpu_s = _run(rt, bus, end - zero)
        # release times -> the recorded frames' median delivery after their releases (the pairing)
        lag = delivery_lag(life.own, db, zero)
        replayed = {fid: [(t + lag.get(fid, 0.0), d) for t, d in frames] for fid, frames in replayed.items()}
        start = zero + origin.start_s
        mine = {fid: [x for x in frames if first_s <= x[0] <= last_s] for fid, frames in rec_out.items()}
        per_life.append(compare_outputs(mine, replayed, db, start_s=start, end_s=end, faults=faults,
                                        include_wallclock=include_wallclock))
        res.modes.add_life(compare_modes(rec, node, bus.events, recorded_events=life.events), zero)
        res.lives.append((life, origin))
        res.note = res.note or life.note
        res.run_cpu_s += cpu_s
        if not res.task_stats:
            res.task_stats = rt.task_stats()
    res.origin = res.lives[0][1]
    res.diffs = merge_diffs(per_life)
    return res


def _run_origin(events: list) -> float | None:
    """The run's start a restarted life was given (its ``run_start`` event's ``origin_s``, own
    clock; ecu.common.diagnostics.RunWindow), else None (its window counts from its first vehicle
    frame, as a first life's)."""
    for e in events:
        if e.get("kind") == "run_start" and isinstance(e.get("origin_s"), (int, float)):
            return float(e["origin_s"])
    return None


def _ecu(ecu: str, node: str, bus, clock, db, cal, opts, clock_kind: str, run_s: float | None,
         run_origin_s: float | None = None):
    """A fresh ECU (runtime and process, as a new process of it builds them) on ``bus``/``clock``;
    ``run_s``/``run_origin_s``: its run window (wall clock), as the bench gave the recorded life."""
    from ecu.common.process import rx_settings
    from ecu.common.runtime import Runtime

    rt = Runtime(node=node, bus=bus, clock=clock, db=db, **rx_settings(clock_kind))
    if run_s is not None:
        from ecu.common.diagnostics import RunWindow

        RunWindow(None, run_s, origin_s=run_origin_s).attach(rt)
    rt.handle_signals = False
    if ecu == "vcu":
        from ecu.vcu.control import VcuController
        from ecu.vcu.process import VcuProcess

        VcuProcess(rt, VcuController(cal, opts))
    else:
        from ecu.mcu.control import McuController
        from ecu.mcu.process import McuProcess

        axle = "F" if ecu == "mcu-front" else "R"
        McuProcess(rt, McuController(cal, axle), axle)
    return rt


def _run(rt, bus, until_s: float) -> tuple[dict, float]:
    """Run ``rt`` to its own time ``until_s``: (frame ID -> [(own time, data)] it sent, its CPU time)."""
    cpu0 = time.thread_time()
    try:
        rt.run(until_s=until_s)
    finally:
        run_cpu_s = time.thread_time() - cpu0
        bus.shutdown()
    replayed: dict[int, list] = {}
    for t, msg in bus.sent:
        replayed.setdefault(msg.arbitration_id, []).append((t, bytes(msg.data)))
    return replayed, run_cpu_s


def merge_diffs(parts: list[list[MessageDiff]]) -> list[MessageDiff]:
    """Per message, the diffs of several windows (a restarted ECU's lives) as one: counts
    summed, the first difference the earliest, each signal's largest difference."""
    if len(parts) == 1:
        return parts[0]
    out: dict[str, MessageDiff] = {}
    for part in parts:
        for d in part:
            m = out.get(d.name)
            if m is None:
                out[d.name] = MessageDiff(d.name, ignored_signals=d.ignored_signals)
                m = out[d.name]
            for k in ("recorded", "replayed", "identical", "compared", "missing", "extra", "under_fault"):
                setattr(m, k, getattr(m, k) + getattr(d, k))
            if d.first_mismatch_s is not None and (m.first_mismatch_s is None
                                                   or d.first_mismatch_s < m.first_mismatch_s):
                m.first_mismatch_s, m.first_detail = d.first_mismatch_s, d.first_detail
            for sig, v in d.max_abs_diff.items():
                m.max_abs_diff[sig] = max(v, m.max_abs_diff.get(sig, v))
    return [out[n] for n in sorted(out)]


def print_result(res: ReplayResult) -> None:
    title = f"process replay of {res.ecu} up to t = {res.end_s:.3f} s"
    if res.modes is None:
        print_diffs(title, res.diffs, res.identical)
        return
    from hil_sim.replay_wall import print_modes

    print_modes(res.ecu, res.modes, res.origin, res.lives, res.note)
    print_diffs(title + " (recording time)", res.diffs, res.identical)
    if res.ok:
        print(f"replay consistent with the wall-clock recording: {res.ecu} entered safe mode only where "
              "the recorded one did")
    elif res.modes.have_events:
        print(f"REPLAY DIFFERS from the wall-clock recording: {res.ecu} entered safe mode where the recorded "
              f"one did not ({len(res.modes.failing)} times)")
    else:
        print(f"REPLAY NOT CHECKED: the wall-clock recording has no events of {res.ecu} to compare its modes with")
