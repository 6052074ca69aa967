"""ECU runtime: periodic tasks on a `Clock`, RX before tasks, TX, DTCs, modes, events.

One `Runtime` per ECU process (interfaces.md §3). Each wake-up:

1. wait for the next task release: virtual clock -> ``clock.wait_until`` (the
   bus server's barrier; the clock jumps straight to the earliest release);
   wall clock -> block in ``bus.recv`` until the release, handling frames as
   they arrive;
2. drain every frame already received into the `RxLayer`, then advance RX
   supervision (timeouts) to the current time;
3. run every task due, in a fixed order: release time, then registration
   order. A task scheduled at ``offset + k * period`` runs once per release.
   Releases that passed while the ECU was busy are never run in a burst: in
   wall mode the latest passed release runs at once (late) and older ones
   are skipped and counted; in virtual mode a tick past several releases runs
   the task once and counts the rest as skipped.

Task execution is measured on ``time.perf_counter`` (the only wall-time read,
and only for statistics): p50/p99/max, and in wall mode start jitter,
deadline misses (a task not finished by ``release + deadline``) and the largest start
lateness (release to start) with the time it happened: a stalled machine, not the
controller, when it is many periods (hil_sim/bench/realtime.py). With a `RunWindow`
(ecu.common.diagnostics) the lateness counts from the run's start and not after its end
(`restart_lateness`, `stop_lateness`): the start-up and shutdown of the others are no run.
"""
from __future__ import annotations

import json
import logging
import math
import time
from array import array
from collections import deque
from typing import Callable

import can

from hil_sim.core.clock import BusLostError, Clock
from hil_sim.core.drain import FrameDrain
from ecu.common.dtc import Dtc, FaultMemory
from ecu.common.rx import RxLayer, RxMessage
from hil_sim.core.jsonsafe import jsonable
from hil_sim.core.tx import TxLayer
from ecu.common.modes import ModeManager
from hil_sim.core.signals import install as install_stop_handler

log = logging.getLogger("ecu.runtime")

_NS = 1_000_000_000
MAX_SAMPLES = 500_000          # per task; beyond that the oldest are dropped
MAX_DRAIN = 20_000             # frames handled per wake-up before tasks get their turn


_thread_time, _perf_counter = time.thread_time, time.perf_counter


def _ns(t_s: float) -> int:
    return int(round(t_s * _NS))


def _release_order(task: "Task") -> tuple[int, int]:
    """Tasks due at one wake-up run by release time, then registration order."""
    return task.next_ns, task.index


def _percentile(sorted_vals, q: float) -> float:
    if not sorted_vals:
        return math.nan
    i = min(len(sorted_vals) - 1, max(0, int(math.ceil(q * len(sorted_vals))) - 1))
    return sorted_vals[i]


class Task:
    """One periodic task: ``fn(now_s)`` at ``offset_s + k * period_s``."""

    def __init__(self, name: str, period_s: float, fn: Callable[[float], None], offset_s: float,
                 deadline_s: float | None, index: int) -> None:
        if period_s <= 0:
            raise ValueError(f"task {name!r}: period {period_s} s must be > 0")
        if offset_s < 0:
            raise ValueError(f"task {name!r}: offset {offset_s} s must be >= 0")
        self.name = name
        self.fn = fn
        self.period_ns = _ns(period_s)
        self.offset_ns = _ns(offset_s)
        self.deadline_s = period_s if deadline_s is None else deadline_s
        self.index = index
        self.next_ns = self.offset_ns
        self.runs = 0
        self.skipped = 0            # releases that passed without a run
        self.deadline_misses = 0    # wall mode: finished after release + deadline
        self.exec_s = array("d")    # execution wall time per run
        self.cpu_s = array("d")     # CPU time of this thread per run (immune to preemption; with
                                    # the runtime's bookkeeping of the task before it: _run_task)
        self.jitter_s = array("d")  # wall mode: start - release
        self.late_max_s: float | None = None      # wall mode: the largest start lateness ...
        self.late_max_at_s: float | None = None   # ... and the start time (this ECU's clock)
        self.owed_ns: int | None = None           # wall mode: the first release an overrun skipped

    @property
    def period_s(self) -> float:
        return self.period_ns / _NS

    def rebase(self, t_ns: int) -> None:
        """Move the next release to the first one at or after ``t_ns`` (phase kept)."""
        if self.next_ns < t_ns:
            k = -(-(t_ns - self.offset_ns) // self.period_ns)
            self.next_ns = self.offset_ns + k * self.period_ns

    def _record(self, arr: array, value: float) -> None:
        if len(arr) >= MAX_SAMPLES:
            del arr[: MAX_SAMPLES // 10]
        arr.append(value)

    def stats(self) -> dict:
        ex = sorted(self.exec_s)
        jit = sorted(self.jitter_s)
        return {
            "period_s": self.period_s,
            "runs": self.runs,
            "p50_s": _percentile(ex, 0.50),
            "p99_s": _percentile(ex, 0.99),
            "max_s": ex[-1] if ex else math.nan,
            "cpu_p99_s": _percentile(sorted(self.cpu_s), 0.99) if self.cpu_s else None,
            "mean_s": (sum(ex) / len(ex)) if ex else math.nan,
            "jitter_p99_s": _percentile(jit, 0.99) if jit else None,
            "jitter_max_s": jit[-1] if jit else None,
            "late_max_s": self.late_max_s,
            "late_max_at_s": self.late_max_at_s,
            "deadline_misses": self.deadline_misses,
            "skipped": self.skipped,
        }


class _Measure:
    """The context manager of `Runtime.measure` for one name: a plain class, reused, rather
    than a ``contextlib.contextmanager`` generator per use (it times every control step).
    The start times are a stack, so a nested use of the same name times each level."""

    __slots__ = ("samples", "_t0")

    def __init__(self, samples: array) -> None:
        self.samples = samples
        self._t0: list[float] = []

    def __enter__(self) -> None:
        self._t0.append(time.perf_counter())

    def __exit__(self, *exc) -> None:
        dt = time.perf_counter() - self._t0.pop()
        samples = self.samples
        if len(samples) >= MAX_SAMPLES:
            del samples[: MAX_SAMPLES // 10]
        samples.append(dt)


class _SilentBus:
    """What the TX layer sends to while CommunicationControl disabled transmission."""

    def send(self, msg, timeout=None) -> None:
        pass


class _Interrupted(Exception):
    """Raised from the signal handler to leave a blocking wait."""


class Runtime:
    """Periodic tasks, RX/TX layers, fault memory, modes and events of one ECU.

    ``node`` is the DBC node name (sender check, events). RX supervision options
    (``rx_timeout_factor``, ``rx_error_debounce``, ``rx_recover_debounce``,
    ``max_delta_counter``, ``rx_max_latency_cycles``) go to `RxLayer`.
    """

    def __init__(self, node: str, bus: can.BusABC, clock: Clock, db, *,
                 rx_timeout_factor: float = 3.0, rx_error_debounce: int = 2,
                 rx_recover_debounce: int = 2, max_delta_counter: int = 2,
                 rx_max_latency_cycles: float | None = None,
                 check_sender: bool | None = None, handle_signals: bool = True) -> None:
        self.node = node
        self.bus = bus
        self.clock = clock
        self.db = db
        self.rx = RxLayer(db, timeout_factor=rx_timeout_factor, error_debounce=rx_error_debounce,
                          recover_debounce=rx_recover_debounce,
                          max_delta_counter=max_delta_counter, max_latency_cycles=rx_max_latency_cycles,
                          on_change=self._on_rx_change)
        self.tx = TxLayer(db, bus, node, check_sender=check_sender)
        self.dtc = FaultMemory(on_change=self._on_dtc_change)
        self.mode = ModeManager(on_change=self._on_mode_change)
        self.events: deque = deque(maxlen=2000)   # the latest events, for tests and reports
        self._tasks: list[Task] = []
        self._stop_reason: str | None = None
        self._in_wait = False
        self._started = False
        self.handle_signals = handle_signals
        self.frames_rx = 0
        self.wakeups = 0
        self._publish = getattr(bus, "publish_side", None)
        self._frames = FrameDrain(bus, lost_error=True)    # every wake-up takes what has arrived
        self._side_failed = False
        self.bus_lost_error: str | None = None
        self._measures: dict[str, array] = {}
        self._measure_cms: dict[str, _Measure] = {}
        self._hooks: dict[int, Callable] = {}     # 11-bit ID -> fn(msg, t_s): frames outside RX supervision
        self.rx_on = True                          # CommunicationControl: normal frames received
        self._tx_bus = None                        # CommunicationControl: the real bus while TX is off
        self._track_late = True                    # wall mode: the tasks' largest lateness is kept

    # -- configuration ---------------------------------------------------------------

    def every(self, period_s: float, fn: Callable[[float], None], offset_s: float = 0.0, *,
              name: str | None = None, deadline_s: float | None = None) -> Task:
        """Run ``fn(now_s)`` every ``period_s`` from ``offset_s`` on; returns the `Task`."""
        task = Task(name or getattr(fn, "__name__", f"task{len(self._tasks)}"), period_s, fn,
                    offset_s, deadline_s, len(self._tasks))
        if any(t.name == task.name for t in self._tasks):
            raise ValueError(f"task name {task.name!r} used twice")
        self._tasks.append(task)
        return task

    def listen(self, frame_id: int, fn: Callable[[can.Message, float], None]) -> None:
        """Hand frames of the 11-bit ``frame_id`` to ``fn(msg, t_s)`` instead of RX supervision
        (the diagnostic requests)."""
        self._hooks[int(frame_id)] = fn

    def can_filters(self) -> list[dict]:
        """Receive filters: the supervised messages and the `listen` IDs."""
        return self.rx.can_filters() + [{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                        for i in sorted(self._hooks)]

    def set_communication(self, rx_on: bool, tx_on: bool) -> None:
        """CommunicationControl: stop/resume receiving (RX supervision sees nothing) and sending
        the normal messages. `listen` frames and what their handlers send are not affected."""
        self.rx_on = bool(rx_on)
        if not tx_on and self._tx_bus is None:
            self._tx_bus, self.tx._bus = self.tx._bus, _SilentBus()
        elif tx_on and self._tx_bus is not None:
            self.tx._bus, self._tx_bus = self._tx_bus, None

    def _dispatch(self, msg: can.Message, t_s: float) -> None:
        """A received frame to its `listen` hook (an 11-bit ID), else, while receiving is on
        (CommunicationControl), to RX supervision: the one rule for every frame received."""
        hook = self._hooks.get(msg.arbitration_id)
        if hook is not None and not msg.is_extended_id:
            hook(msg, t_s)
        elif self.rx_on:
            self.rx.on_frame(msg, t_s)

    def _frame_handler(self) -> Callable[[can.Message, float], None]:
        """`_dispatch`, or RX supervision's ``on_frame`` itself when no ID is hooked and receiving
        is on (what `_dispatch` would call for every frame; only a hook can change either)."""
        return self._dispatch if self._hooks or not self.rx_on else self.rx.on_frame

    @property
    def tasks(self) -> list[Task]:
        return list(self._tasks)

    def now_s(self) -> float:
        return self.clock.now_s()

    # -- events ---------------------------------------------------------------------------

    def event(self, kind: str, **fields) -> dict:
        """Publish an event on the side channel ``/events`` (hilsim) or log it."""
        payload = jsonable({"t_s": self.clock.now_s(), "node": self.node, "kind": kind,
                                **fields})
        self.events.append(payload)
        if self._publish is not None and not self._side_failed:
            try:
                self._publish("/events", payload)
                log.debug("event %s", payload)
                return payload
            except Exception as exc:  # noqa: BLE001 - the side channel is best effort
                self._side_failed = True
                log.warning("%s: side channel failed (%s); events go to the log", self.node, exc)
        log.info("event %s", json.dumps(payload, sort_keys=True))
        return payload

    def _on_rx_change(self, rm: RxMessage, old: str, t_s: float) -> None:
        self.event("rx_status", message=rm.name, status=rm.status, previous=old, valid=rm.valid,
                   age_s=rm.age_s)

    def _on_dtc_change(self, d: Dtc, now_s: float) -> None:
        self.event("dtc", code=d.code, description=d.description, active=d.active,
                   count=d.count, first_s=d.first_s, last_s=d.last_s)

    def _on_mode_change(self, old: str, new: str, reasons: dict, now_s: float) -> None:
        why = ", ".join(f"{r}->{m}" for r, m in sorted(reasons.items())) or "no active reasons"
        level = logging.INFO if new == "normal" else logging.WARNING
        log.log(level, "%s mode %s -> %s at t=%.3f s (%s)", self.node, old, new, now_s, why)
        self.event("mode", previous=old, mode=new, reasons=reasons)

    # -- stop -------------------------------------------------------------------------------

    def stop(self, reason: str = "stopped") -> None:
        """Ask `run` to return after the current task (thread- and signal-safe)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    @property
    def stop_reason(self) -> str | None:
        return self._stop_reason

    def _on_signal(self, signum, frame) -> None:
        self.stop("signal")
        if self._in_wait:
            raise _Interrupted()

    # -- main loop ---------------------------------------------------------------------------

    def run(self, until_s: float | None = None) -> str:
        """Run tasks until ``until_s``, `stop`, SIGTERM/SIGINT or loss of the bus.

        Returns why it ended: ``"until"``, ``"stopped"``, ``"signal"``, ``"bus_lost"``.
        """
        if not self._tasks:
            raise RuntimeError(f"{self.node}: no tasks to run")
        if self._stop_reason == "until":      # a previous run ended at its horizon: go on
            self._stop_reason = None
        restore = install_stop_handler(self._on_signal) if self.handle_signals else None
        try:
            self._loop(until_s)
        except _Interrupted:
            pass
        except BusLostError as exc:
            log.debug("%s: bus lost: %s", self.node, exc)
            self.bus_lost_error = str(exc)
            self._side_failed = True          # later events (task_stats) go to the log
            self.stop("bus_lost")
        finally:
            if restore is not None:
                restore()
        return self._stop_reason or "until"

    def _loop(self, until_s: float | None) -> None:
        wall = self.clock.kind == "wall"
        until_ns = None if until_s is None else _ns(until_s)
        while self._stop_reason is None:
            release_ns = min(t.next_ns for t in self._tasks)
            if until_ns is not None and release_ns > until_ns:
                self.stop("until")
                return
            self._in_wait = True
            try:
                if wall:
                    self._wait_receiving(release_ns / _NS)
                else:
                    self.clock.wait_until(release_ns / _NS)
            finally:
                self._in_wait = False
            if self._stop_reason is not None:
                return
            now = self.clock.now_s()
            now_ns = _ns(now)
            if not self._started:
                self._started = True
                for t in self._tasks:
                    t.rebase(now_ns)
            self.wakeups += 1
            self._drain()
            self.rx.update(now)
            due = [t for t in self._tasks if t.next_ns <= now_ns]
            if len(due) > 1:
                due.sort(key=_release_order)
            cpu_mark = _thread_time()
            for task in due:
                cpu_mark = self._run_task(task, wall, cpu_mark)
                if self._stop_reason is not None:
                    return

    def _wait_receiving(self, t_s: float) -> None:
        clock, dispatch = self.clock, self._frame_handler()
        while self._stop_reason is None:
            remaining = t_s - clock.now_s()
            if remaining <= 0.0:
                return
            msg = self._recv(remaining)
            if msg is not None:
                self.frames_rx += 1
                dispatch(msg, clock.frame_time(msg))

    def _recv(self, timeout: float):
        try:
            return self.bus.recv(timeout)
        except (can.CanError, OSError, EOFError) as exc:
            raise BusLostError(f"receive failed: {exc}") from exc

    def _drain(self) -> None:
        frame_time, on_frame = self.clock.frame_time, self.rx.on_frame
        if not self._hooks and self.rx_on:          # `_frame_handler`: RX supervision itself
            for msgs in self._frames.batches(MAX_DRAIN):
                self.frames_rx += len(msgs)
                for msg in msgs:
                    on_frame(msg, frame_time(msg))
            return
        hooks = self._hooks
        for msgs in self._frames.batches(MAX_DRAIN):
            self.frames_rx += len(msgs)
            for msg in msgs:
                # `_dispatch`, inline (every frame of an ECU with UDS hooks: one call less per frame)
                t_s = frame_time(msg)
                hook = hooks.get(msg.arbitration_id)
                if hook is not None and not msg.is_extended_id:
                    hook(msg, t_s)
                elif self.rx_on:
                    on_frame(msg, t_s)

    def _run_task(self, task: Task, wall: bool, c0: float) -> float:
        """Run ``task`` once; ``c0``: the thread's CPU time when the previous task of this
        wake-up ended (or before the first); returns it at this one's end. Chained so, a
        wake-up reads the thread's CPU clock (a system call) once per task plus once, the
        runtime's bookkeeping of a task (a few microseconds) counting for the next."""
        release_ns = task.next_ns
        start_s = self.clock.now_s()
        if wall:
            # lateness: from the first release this run stands for (an overrun's skipped ones
            # included: a stall inside a task counts as one between tasks does); before the
            # task, which may start or end the run (RunWindow)
            owed = task.owed_ns
            late = start_s - (release_ns if owed is None else owed) / _NS
            task.owed_ns = None
            if self._track_late and (task.late_max_s is None or late > task.late_max_s):
                task.late_max_s, task.late_max_at_s = max(0.0, late), start_s
        t0 = _perf_counter()
        task.fn(start_s)
        dt = _perf_counter() - t0
        c1 = _thread_time()
        cpu = c1 - c0
        task.runs += 1
        exec_s, cpu_s = task.exec_s, task.cpu_s      # Task._record, inline (every task run)
        if len(exec_s) >= MAX_SAMPLES:
            del exec_s[: MAX_SAMPLES // 10]
        exec_s.append(dt)
        if len(cpu_s) >= MAX_SAMPLES:
            del cpu_s[: MAX_SAMPLES // 10]
        cpu_s.append(cpu)
        if wall:
            end_s = self.clock.now_s()
            release_s = release_ns / _NS
            task._record(task.jitter_s, max(0.0, start_s - release_s))
            if end_s > release_s + task.deadline_s:
                task.deadline_misses += 1
        task.next_ns = release_ns + task.period_ns
        if wall:
            now_ns = _ns(self.clock.now_s())
            if task.next_ns < now_ns:
                # overran: run the latest passed release at once (late, jitter recorded), skip older
                missed = (now_ns - task.next_ns) // task.period_ns
                task.owed_ns = task.next_ns
                task.skipped += missed
                task.next_ns += missed * task.period_ns
        elif task.next_ns <= (start_ns := int(round(start_s * _NS))):        # _ns, inline
            # virtual: the tick jumped past several releases; run once, skip the rest
            before = task.next_ns
            task.rebase(start_ns + 1)
            task.skipped += (task.next_ns - before) // task.period_ns
        return c1

    # -- statistics -----------------------------------------------------------------------------

    def measure(self, name: str) -> "_Measure":
        """Time a part of a task (e.g. the control step alone) into `step_stats`:
        ``with rt.measure("control"): ...``."""
        m = self._measure_cms.get(name)
        if m is None:
            samples = self._measures.get(name)
            if samples is None:
                samples = self._measures[name] = array("d")
            m = self._measure_cms[name] = _Measure(samples)
        return m

    def step_stats(self) -> dict[str, dict]:
        """Per `measure` name: count and p50/p99/max/mean wall time [s]."""
        out = {}
        for name, samples in self._measures.items():
            v = sorted(samples)
            out[name] = {"count": len(v), "p50_s": _percentile(v, 0.5), "p99_s": _percentile(v, 0.99),
                         "max_s": v[-1] if v else math.nan,
                         "mean_s": (sum(v) / len(v)) if v else math.nan}
        return out

    def restart_lateness(self) -> None:
        """Forget the tasks' largest start lateness so far (the run starts now) and keep it again."""
        for t in self._tasks:
            t.late_max_s = t.late_max_at_s = None
        self._track_late = True

    def stop_lateness(self) -> None:
        """Keep the tasks' largest start lateness as it is now (the run has ended)."""
        self._track_late = False

    def task_stats(self) -> dict[str, dict]:
        """Per task: period, runs, p50/p99/max/mean execution wall time [s],
        start jitter, deadline misses and the largest start lateness with its start time
        (``late_max_s``, ``late_max_at_s``; wall mode), skipped releases."""
        return {t.name: t.stats() for t in self._tasks}

    def publish_task_stats(self) -> dict:
        """Emit the ``task_stats`` event (task timing, RX and TX counters)."""
        return self.event("task_stats", clock=self.clock.kind, tasks=self.task_stats(),
                          steps=self.step_stats(),
                          frames_rx=self.frames_rx, wakeups=self.wakeups, rx=self.rx.stats(),
                          tx=self.tx.counts(), tx_errors=self.tx.send_errors,
                          tx_saturated=dict(self.tx.saturated),
                          dtcs=[d.as_dict() for d in self.dtc.entries()])
