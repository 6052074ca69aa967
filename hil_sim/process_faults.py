"""Process faults (kill, restart) at their exact virtual time: a clocked participant of the bench.

On the virtual clock the bench's supervisor cannot act "at t = 2.2 s" by watching the
recording: by the time it sees 2.2 s, the simulation has run on (tens of milliseconds of
wall time are hundreds of milliseconds of simulation). `ProcessFaultTimer` joins the
barrier as the participant ``FAULTS`` and asks for a wake in the first 1 ms tick at or
after each fault time that no bench task uses (the ECUs and the plant run on the slots of
the DBC cycle times, multiples of 10 ms), so nobody else runs in that tick: a fault at
2.2 s acts at 2.201 s, after the tasks released at 2.2 s. ``apply(fault, "start", t_s)``
kills the process and waits until it has exited before the timer reports done; the next
tick then opens without it. The same run with the same faults gives the same trace.

Faults sent while the bench runs (`hil-sim inject`, `ProcessFaultTimer.add`) take the same
path: the timer is a participant of every virtual-clock bench and runs in every tick the
tasks open (it asks for no wake of its own) until a fault is due before the next slot; then
it asks for that fault's free tick. A fault that arrives before the task slot preceding its
time therefore acts in exactly the tick a ``--fault`` one would; one that arrives later (the
virtual clock does not wait for a command in flight) acts in the first free tick after it
arrives, and its event's ``t_s`` says when.

``pause`` has no such form: a paused clocked participant holds the barrier, so virtual
time stops with it. `check_virtual_clock_faults` refuses it there (use ``--clock wall``).
"""
from __future__ import annotations

import math
import threading
from typing import Callable, Iterable

GRID_NS = 1_000_000                # the virtual clock's tick grid (hil_sim/bus/clock.py)
TIMED_KINDS = ("kill", "restart")  # the process faults this timer applies


class ProcessFaultError(ValueError):
    """A process fault that cannot be applied on this clock (one-line message)."""


def task_slot_s(db) -> float:
    """The slot grid of the bench's tasks: the gcd of the DBC cycle times [s] (10 ms)."""
    cycles = [int(m.cycle_time) for m in db.messages if m.cycle_time]
    return math.gcd(*cycles) / 1000.0 if cycles else GRID_NS / 1e9


def fault_tick_ns(t_s: float, slot_s: float) -> int:
    """The first grid tick at or after ``t_s`` that is not a task slot [ns]."""
    slot_ns = int(round(slot_s * 1e9))
    if slot_ns <= GRID_NS or slot_ns % GRID_NS:
        raise ProcessFaultError(f"task slots of {slot_s * 1e3:g} ms leave no free 1 ms tick for process faults")
    tick = -(-max(int(round(t_s * 1e9)), 0) // GRID_NS) * GRID_NS
    while tick % slot_ns == 0:
        tick += GRID_NS
    return tick


def check_virtual_clock_faults(faults: Iterable) -> None:
    """Raise `ProcessFaultError` for process faults the virtual clock cannot honour."""
    for f in faults:
        if f.domain == "process" and f.kind not in TIMED_KINDS:
            raise ProcessFaultError(
                f"{f.kind}:{f.target}: a paused process holds the virtual clock (every tick waits for "
                f"it), so '{f.kind}' needs --clock wall; kill and restart work on both clocks")


class ProcessFaultTimer(threading.Thread):
    """Apply kill/restart faults in a free barrier tick right after their time (virtual clock).

    ``bus_factory()`` opens the clocked bus; it is called in the constructor so that the
    participant has joined before the server opens the first tick (count it in the server's
    ``--expect-participants``). ``apply(fault, phase, t_s)`` runs in this thread and must
    return only when the fault has taken effect (the process has exited). ``error``: what
    ``apply`` raised; ``bus_error``: the bus went away (the bench stopped). `add` takes a
    fault while the bench runs (any thread).

    The thread stays in the barrier until the bench stops (a fault may come at any time), and
    lives on until `release()`: a process restarted from it gets PR_SET_PDEATHSIG
    (hil_sim/bench/launch.py), which Linux ties to the thread that started it, so this thread
    must outlive the restarted process."""

    def __init__(self, faults: Iterable, bus_factory: Callable[[], object],
                 apply: Callable[[object, str, float], None], slot_s: float) -> None:
        super().__init__(name="process-faults", daemon=True)
        faults = sorted((f for f in faults if f.domain == "process"), key=lambda f: f.start_s)
        check_virtual_clock_faults(faults)
        self.slot_s = slot_s
        self._slot_ns = int(round(slot_s * 1e9))
        fault_tick_ns(0.0, slot_s)                 # a slot grid with no free tick: refused here
        self.apply = apply
        self.error: BaseException | None = None
        self.bus_error: BaseException | None = None
        self.faults: list = []                                  # every fault given, in order
        self.applied: list[tuple[str, str, float]] = []      # (kind, target, tick time [s])
        self._lock = threading.Lock()
        self._pending: list[tuple[int, int, object]] = []     # (tick [ns], order, fault)
        for f in faults:
            self._push(f)
        self._released = threading.Event()
        self._cancelled = threading.Event()
        self.bus = bus_factory()

    def _push(self, fault) -> int:
        tick = fault_tick_ns(max(fault.start_s, 0.0), self.slot_s)
        with self._lock:
            self.faults.append(fault)
            self._pending.append((tick, len(self.faults), fault))
            self._pending.sort(key=lambda item: item[:2])
        return tick

    def add(self, fault) -> float:
        """A process fault sent while the bench runs; returns the time of the tick it is due in
        [s]. Raises `ProcessFaultError` for one the virtual clock cannot honour (pause)."""
        check_virtual_clock_faults([fault])
        return self._push(fault) / 1e9

    def cancel(self) -> None:
        """The bench stops: apply nothing more and leave the barrier (closing the bus ends a
        blocked ``clock_wait``)."""
        self._cancelled.set()
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - closing anyway
            pass

    def release(self) -> None:
        """Let the thread end (the bench has stopped the processes it may have started)."""
        self._released.set()

    def _next_wake_s(self, now_ns: int):
        """The tick to ask for: a due fault's free tick when it comes before the next task
        slot (a late one: the first free tick after now), else None (the next tick anyone
        opens, at the latest the next slot)."""
        with self._lock:
            if not self._pending:
                return None
            tick = self._pending[0][0]
        if tick <= now_ns:
            tick = fault_tick_ns((now_ns + 1) / 1e9, self.slot_s)
        next_slot_ns = (now_ns // self._slot_ns + 1) * self._slot_ns
        return tick / 1e9 if tick < next_slot_ns else None

    def _due(self, now_ns: int) -> list:
        with self._lock:
            due = [f for tick, _, f in self._pending if tick <= now_ns]
            self._pending = [item for item in self._pending if item[0] > now_ns]
        return due

    def run(self) -> None:
        now_ns = 0
        try:
            while not self._cancelled.is_set():
                try:
                    now_ns = int(round(self.bus.clock_wait(self._next_wake_s(now_ns)) * 1e9))
                except Exception as exc:  # noqa: BLE001 - the server is gone: the bench is stopping
                    self.bus_error = exc
                    return
                if now_ns % self._slot_ns == 0:
                    continue                    # a task slot: faults act only in a free tick
                for f in self._due(now_ns):
                    if self._cancelled.is_set():
                        return
                    self.apply(f, "start", now_ns / 1e9)
                    self.applied.append((f.kind, f.target, now_ns / 1e9))
        except Exception as exc:  # noqa: BLE001 - reported by the supervisor
            self.error = exc
        finally:
            try:
                self.bus.shutdown()             # leave the barrier
            except Exception:  # noqa: BLE001
                pass
            self._released.wait()
