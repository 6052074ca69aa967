"""From RX supervision to fault memory and mode requests.

Each supervised message names two DTCs (lost communication: timeout or never
received; invalid data: CRC, counter sequence, repeated counter) and the mode
its loss requests; a group of messages can request a more severe mode when all
of them are lost together (the VCU: both axles). `RxDiagnostics.update` runs once per control cycle; a
message never heard counts as lost only after a start-up grace period, so an
ECU that starts before its senders does not log spurious faults.

On the wall clock the bench's ECUs start before the vehicle (the plant) and outlive it, so
they take a `RunWindow` (``--run-duration``): the run is that many seconds from the
vehicle's first frame (a frame of a supervised message whose DBC sender is not one of the
ECUs). Before it the ECU is not yet in its operation cycle (DEM enable condition: no
lost-communication monitoring, so the start-up of the others logs nothing); the start-up
grace of a message never received counts from the run's start; at its end
(``RUN_END_GUARD_S`` before the vehicle's last frame) the fault memory's operation cycle
closes (`FaultMemory.cycle_closed`, not the UDS DTC setting, which a tester's default
session turns on again) and the mode freezes,
so the vehicle leaving the bus, and the ECUs after it, is not lost communication. A message
is supervised for timeouts only after its first frame (`ecu.common.rx`: ``never`` until
then).

An ECU the bench restarts during the run (a process fault, `hil_sim.bench.launch.Launch.restart_argv`)
is a new process: its first vehicle frame is the one after its restart, so a window counted
from there would reach past the vehicle's end (the silence of every input logged as 7 lost
communications and a safe mode after the plant stopped). It is given the run's start instead
(``origin_s``, on its own clock: ``--run-start-monotonic``): its window ends where the run's
does (``origin_s + duration_s - guard_s``); its monitoring still starts at its own first vehicle
frame, and the start-up grace counts from there (its inputs had not reached it before).

DTC numbering (bench assignment, SAE J2012 layout): ``U01xx`` lost
communication with the sending module, ``U04xx`` invalid data received from
it, with the same ``xx``. Codes and descriptions come from the bench's one DTC
table (``dbc/eawd_dtc.toml``, `hil_sim.core.dtc_table`; `rx_diag` looks a
message's code up there).
"""
from __future__ import annotations

from dataclasses import dataclass

from ecu.common.fault_reactions import rx_dtc_codes
from ecu.common.modes import mode_level
from ecu.common.rx import NEVER, OK, TIMEOUT
from ecu.common.uds.tables import NODES as ECU_NODES
from hil_sim.core.dtc_table import dtc_description


_ECU_NODES = frozenset(ECU_NODES)         # the bench's ECU processes; every other sender is the vehicle
RUN_END_GUARD_S = 0.25   # the window closes this long before the vehicle's end: its first frame may
                         # have been read that late by a loaded ECU (the estimate of the start is late)
BEFORE, IN_RUN, AFTER = "before", "in", "after"


class RunWindow:
    """The run of a wall-clock ECU: ``duration_s`` from the vehicle's first frame (see the
    module). `update(now_s)` returns ``"before"``, ``"in"`` or ``"after"``; ``start_s`` is
    the estimated time of the vehicle's first frame (None before it). ``origin_s``: the run's
    start when it is known in advance (an ECU restarted during the run): the window ends
    ``duration_s`` after it, not after this ECU's first vehicle frame."""

    def __init__(self, rt, duration_s: float, guard_s: float = RUN_END_GUARD_S,
                 origin_s: float | None = None) -> None:
        self.rt = rt
        self.duration_s = float(duration_s)
        self.guard_s = guard_s
        self.origin_s = origin_s
        self.start_s: float | None = None
        self.end_s: float | None = None if origin_s is None else origin_s + self.duration_s - guard_s
        self.closed = False
        self._vehicle: list | None = None

    def attach(self, rt) -> "RunWindow":
        """The runtime of this power cycle (a UDS ECUReset builds a new one; the run goes on)."""
        self.rt, self._vehicle = rt, None
        rt.run_window = self
        if self.closed:
            rt.dtc.cycle_closed = True
            rt.mode.frozen = True
            rt.stop_lateness()
        return self

    def _vehicle_messages(self) -> list:
        rx, db = self.rt.rx, self.rt.db
        out = []
        for rm in rx.messages():
            senders = db.get_message_by_name(rm.name).senders
            if senders and _ECU_NODES.isdisjoint(senders):
                out.append(rm)
        return out

    def update(self, now_s: float) -> str:
        if self.closed:
            return AFTER
        if self.start_s is None:
            if self._vehicle is None:
                self._vehicle = self._vehicle_messages()
            first = [rm.last_rx_s - (rm.rx_count - 1) * (rm.cycle_s or 0.0)
                     for rm in self._vehicle if rm.rx_count and rm.last_rx_s is not None]
            if not first:
                if self.end_s is not None and now_s >= self.end_s:
                    return self._close()         # restarted after the run's end: no vehicle to wait for
                return BEFORE
            self.start_s = min(first)
            if self.origin_s is None:
                self.end_s = self.start_s + self.duration_s - self.guard_s
                self.rt.event("run_start", start_s=self.start_s, end_s=self.end_s)
            else:
                self.rt.event("run_start", start_s=self.start_s, end_s=self.end_s, origin_s=self.origin_s)
            self.rt.restart_lateness()           # the tasks' worst stall counts within the run
        if now_s < self.end_s:
            return IN_RUN
        return self._close()

    def _close(self) -> str:
        self.closed = True                       # the operation cycle ends: statuses and mode freeze
        self.rt.dtc.cycle_closed = True        # not the tester's DTC setting: a session change keeps it
        self.rt.mode.frozen = True
        self.rt.stop_lateness()
        self.rt.event("run_end", end_s=self.end_s)
        return AFTER


@dataclass(frozen=True)
class RxDiag:
    """Diagnosis of one supervised message."""

    message: str
    lost_code: str           # e.g. "U0125"
    mode: str = "degraded"   # mode requested while the message is not valid

    @property
    def invalid_code(self) -> str:
        return "U04" + self.lost_code[3:]


def rx_diag(message: str, node: str, mode: str = "degraded") -> RxDiag:
    """The `RxDiag` of ``message`` received by ``node``, its code from the DTC table."""
    return RxDiag(message, rx_dtc_codes(message, node), mode)


class RxDiagnostics:
    """Keeps DTCs and mode reasons in step with the RX status of declared messages."""

    def __init__(self, rt, table: list[RxDiag], grace_s: float = 0.3,
                 groups: dict[str, tuple[tuple[str, ...], str]] | None = None) -> None:
        self.rt = rt
        self.table = list(table)
        self.grace_s = grace_s
        # reason -> (messages, mode): the mode is requested while *all* of them are faulty
        self.groups = dict(groups or {})
        self.faulty: set[str] = set()
        self._t0: float | None = None
        # per table row: (row, its lost DTC, its invalid DTC); the RxMessage is added on the
        # first update (the messages may be supervised after this constructor)
        self._dtcs = [(d, rt.dtc.define(d.lost_code, dtc_description(d.lost_code)),
                       rt.dtc.define(d.invalid_code, dtc_description(d.invalid_code)))
                      for d in self.table]
        self._rows: list | None = None
        # the codes this table monitors, one tuple (FaultMemory.tests_completed knows it again)
        self._codes = tuple(c for d in self.table for c in (d.lost_code, d.invalid_code))
        self.window: RunWindow | None = getattr(rt, "run_window", None)

    def update(self, now_s: float) -> None:
        """Set/clear each message's DTCs and mode request from its RX status now."""
        if self.window is not None:
            if self.window.update(now_s) != IN_RUN:
                self.faulty = set()
                return
            if self._t0 is None:
                self._t0 = self.window.start_s      # the start-up grace counts from the run's start
        if self._t0 is None:
            self._t0 = now_s
        in_grace = now_s - self._t0 < self.grace_s
        rx, dtc, mode = self.rt.rx, self.rt.dtc, self.rt.mode
        if self._rows is None:
            # per row: its message, the mode its loss requests, its RxMessage and DTCs;
            # per group: its reason, messages and mode likewise
            self._rows = [(d, d.message, d.mode, rx.get(d.message), lost_dtc, invalid_dtc)
                          for d, lost_dtc, invalid_dtc in self._dtcs]
            self._group_rows = [(reason, messages, level)
                                for reason, (messages, level) in self.groups.items()]
            for level in [d.mode for d in self.table] + [lv for _, lv in self.groups.values()]:
                mode_level(level)                   # an unknown mode is an error at once

        faulty = self.faulty = set()
        request = mode.request          # a request that changes nothing returns at once
        with mode.batch(now_s):
            for d, message, level, rm, lost_dtc, invalid_dtc in self._rows:
                st = rm.status
                lost = st == TIMEOUT or (st == NEVER and not in_grace)
                invalid = st not in (OK, NEVER, TIMEOUT)
                # dtc.set changes nothing while a DTC already is in that state: skip the call
                if lost_dtc.active != lost:
                    dtc.set(d.lost_code, lost, now_s)
                if invalid_dtc.active != invalid:
                    dtc.set(d.invalid_code, invalid, now_s)
                bad = lost or invalid
                if bad:
                    faulty.add(message)
                request(message, level, bad, now_s)
            for reason, messages, level in self._group_rows:
                # all(m in faulty for m in messages), without a generator closed early (every update)
                request(reason, level, faulty.issuperset(messages), now_s)
        if not in_grace and dtc.untested:      # every monitor has a result now (ISO 14229 TNC bits)
            dtc.tests_completed(self._codes, now_s)
