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
    ``apply`` raised; ``bus_error``: the bus went away first (the bench stopped early).

    After the last fault the thread leaves the barrier but lives on until `release()`: a
    process restarted from it gets PR_SET_PDEATHSIG (hil_sim/bench/launch.py), which Linux ties
    to the thread that started it, so this thread must outlive the restarted process."""

    def __init__(self, faults: Iterable, bus_factory: Callable[[], object],
                 apply: Callable[[object, str, float], None], slot_s: float) -> None:
        super().__init__(name="process-faults", daemon=True)
        self.faults = sorted((f for f in faults if f.domain == "process"), key=lambda f: f.start_s)
        check_virtual_clock_faults(self.faults)
        self.apply = apply
        self.error: BaseException | None = None
        self.bus_error: BaseException | None = None
        self.applied: list[tuple[str, str, float]] = []      # (kind, target, tick time [s])
        self._by_tick: dict[int, list] = {}
        for f in self.faults:
            self._by_tick.setdefault(fault_tick_ns(f.start_s, slot_s), []).append(f)
        self._released = threading.Event()
        self._cancelled = threading.Event()
        self.bus = bus_factory()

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

    def run(self) -> None:
        try:
            for tick_ns in sorted(self._by_tick):
                try:
                    t_s = self.bus.clock_wait(tick_ns / 1e9)
                except Exception as exc:  # noqa: BLE001 - the server is gone: the bench is stopping
                    self.bus_error = exc
                    return
                for f in self._by_tick[tick_ns]:
                    if self._cancelled.is_set():
                        return
                    self.apply(f, "start", t_s)
                    self.applied.append((f.kind, f.target, t_s))
        except Exception as exc:  # noqa: BLE001 - reported by the supervisor
            self.error = exc
        finally:
            try:
                self.bus.shutdown()             # leave the barrier
            except Exception:  # noqa: BLE001
                pass
            self._released.wait()
