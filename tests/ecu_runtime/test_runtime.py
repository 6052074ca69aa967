"""Runtime: task order and periods on a fake clock, RX before tasks, events, stop, bus loss."""
from __future__ import annotations

import can
import pytest

from hil_sim.core.clock import BusLostError, WallClock
from hil_sim.core.tx import TxLayer
from ecu.common.runtime import Runtime

from .conftest import FakeClock


class SideBus:
    """Wraps a python-can bus and records side-channel publishes like hilsim does."""

    def __init__(self, bus):
        self._bus = bus
        self.side = []

    def publish_side(self, topic, payload):
        self.side.append((topic, payload))

    def send(self, msg):
        self._bus.send(msg)

    def recv(self, timeout=None):
        return self._bus.recv(timeout)


def test_task_order_and_periods(db, bus_pair, clock):
    rt = Runtime("VCU", bus_pair[0], clock, db, handle_signals=False)
    runs = []
    rt.every(0.010, lambda t: runs.append(("a10", round(t, 6))), name="a10")
    rt.every(0.020, lambda t: runs.append(("b20", round(t, 6))), name="b20")
    rt.every(0.005, lambda t: runs.append(("c5", round(t, 6))), offset_s=0.0025, name="c5")
    assert rt.run(until_s=0.030) == "until"
    assert runs == [
        ("a10", 0.0), ("b20", 0.0), ("c5", 0.0025), ("c5", 0.0075),
        ("a10", 0.01), ("c5", 0.0125), ("c5", 0.0175),
        ("a10", 0.02), ("b20", 0.02), ("c5", 0.0225), ("c5", 0.0275), ("a10", 0.03)]
    # the clock went straight from release to release, never in 1 ms steps
    assert clock.waits == [0.0, 0.0025, 0.0075, 0.01, 0.0125, 0.0175, 0.02, 0.0225, 0.0275, 0.03]
    st = rt.task_stats()
    assert st["a10"]["runs"] == 4 and st["b20"]["runs"] == 2 and st["c5"]["runs"] == 6
    assert st["c5"]["p99_s"] >= st["c5"]["p50_s"] >= 0.0
    assert st["a10"]["deadline_misses"] == 0 and st["a10"]["skipped"] == 0


def test_late_start_rebases_phase(db, bus_pair):
    clock = FakeClock(t0=1.0037)
    rt = Runtime("VCU", bus_pair[0], clock, db, handle_signals=False)
    runs = []
    rt.every(0.010, lambda t: runs.append(round(t, 6)), name="a")
    rt.run(until_s=1.03)
    assert runs == [1.01, 1.02, 1.03]


def test_rx_drained_before_tasks(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("VCU", b, clock, db, handle_signals=False)
    rt.rx.supervise(["APP_Pedal"])
    sender = TxLayer(db, a, "APP")
    seen = []

    def task(t):
        m = rt.rx.get("APP_Pedal")
        seen.append((round(t, 3), m.valid, round(m.signals["PedalPosition"], 1)))
        sender.send("APP_Pedal", {"PedalPosition": 10.0 * (len(seen))})

    rt.every(0.010, task, name="ctl")
    rt.run(until_s=0.030)
    # each task sees the frame sent by the previous one (drained at its wake-up)
    assert seen == [(0.0, False, 0.0), (0.01, True, 10.0), (0.02, True, 20.0), (0.03, True, 30.0)]
    assert rt.frames_rx == 3


def test_events_side_channel_and_log_fallback(db, bus_pair, clock, caplog):
    side = SideBus(bus_pair[0])
    rt = Runtime("MCU_F", side, clock, db, handle_signals=False)
    rt.dtc.set("U0140", True, 0.5, description="lost VCU")
    rt.mode.request("req_timeout", "safe", True, 0.5)
    kinds = [p["kind"] for topic, p in side.side]
    assert [t for t, _ in side.side] == ["/events"] * 2
    assert kinds == ["dtc", "mode"]
    assert side.side[0][1]["code"] == "U0140" and side.side[0][1]["node"] == "MCU_F"
    assert side.side[1][1]["mode"] == "safe" and side.side[1][1]["previous"] == "normal"
    # no side channel (socketcan, virtual): events are logged
    rt2 = Runtime("MCU_F", bus_pair[1], clock, db, handle_signals=False)
    with caplog.at_level("INFO", logger="ecu.runtime"):
        rt2.event("hello", x=1.5)
    assert any('"kind": "hello"' in r.getMessage() for r in caplog.records)


def test_rx_status_change_is_an_event(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("VCU", b, clock, db, handle_signals=False)
    rt.rx.supervise(["APP_Pedal"])
    TxLayer(db, a, "APP").send("APP_Pedal", {"PedalPosition": 5.0})
    rt.every(0.010, lambda t: None, name="idle")
    rt.run(until_s=0.05)
    ev = [(e["message"], e["status"]) for e in rt.events if e["kind"] == "rx_status"]
    assert ev == [("APP_Pedal", "ok"), ("APP_Pedal", "timeout")]


def test_stop_from_task_and_task_stats_event(db, bus_pair, clock):
    side = SideBus(bus_pair[0])
    rt = Runtime("VCU", side, clock, db, handle_signals=False)
    n = []

    def task(t):
        n.append(t)
        if len(n) == 3:
            rt.stop()

    rt.every(0.01, task, name="t")
    assert rt.run() == "stopped"
    assert len(n) == 3
    payload = rt.publish_task_stats()
    assert payload["kind"] == "task_stats" and payload["tasks"]["t"]["runs"] == 3
    assert side.side[-1][0] == "/events"


def test_bus_lost_ends_run(db, clock):
    class DeadBus:
        def recv(self, timeout=None):
            raise can.CanOperationError("hilsim bus server on channel 'x' shut down")

        def send(self, msg):
            raise can.CanOperationError("gone")

    rt = Runtime("VCU", DeadBus(), clock, db, handle_signals=False)
    rt.every(0.01, lambda t: None, name="t")
    assert rt.run(until_s=1.0) == "bus_lost"


def test_clock_bus_lost_ends_run(db, bus_pair):
    class LostClock(FakeClock):
        def wait_until(self, t_s):
            raise BusLostError("server gone")

    rt = Runtime("VCU", bus_pair[0], LostClock(), db, handle_signals=False)
    rt.every(0.01, lambda t: None, name="t")
    assert rt.run(until_s=1.0) == "bus_lost"


def test_wall_mode_runs_and_measures(db, bus_pair):
    """Real wall clock for ~60 ms: periods hold on average; misses are counted, not asserted."""
    a, b = bus_pair
    rt = Runtime("VCU", b, WallClock(), db, handle_signals=False)
    rt.rx.supervise(["APP_Pedal"])
    tx = TxLayer(db, a, "APP")
    runs = []
    rt.every(0.005, lambda t: (runs.append(t), tx.send("APP_Pedal", {"PedalPosition": 1.0})),
             name="fast")
    assert rt.run(until_s=0.06) == "until"
    st = rt.task_stats()["fast"]
    assert st["runs"] + st["skipped"] >= 5
    assert st["jitter_p99_s"] is not None
    assert rt.rx.get("APP_Pedal").rx_count >= 1
    assert all(t2 > t1 for t1, t2 in zip(runs, runs[1:]))


def test_every_validates(db, bus_pair, clock):
    rt = Runtime("VCU", bus_pair[0], clock, db, handle_signals=False)
    with pytest.raises(ValueError):
        rt.every(0.0, lambda t: None)
    rt.every(0.01, lambda t: None, name="x")
    with pytest.raises(ValueError, match="used twice"):
        rt.every(0.01, lambda t: None, name="x")
    with pytest.raises(RuntimeError, match="no tasks"):
        Runtime("VCU", bus_pair[0], clock, db).run()


def test_virtual_jump_runs_once_and_counts_skipped(db, bus_pair):
    class JumpClock(FakeClock):
        def wait_until(self, t_s):
            if abs(t_s - 0.02) < 1e-9:
                t_s = 0.045                 # the server opened a later tick
            return super().wait_until(t_s)

    rt = Runtime("VCU", bus_pair[0], JumpClock(), db, handle_signals=False)
    runs = []
    rt.every(0.01, lambda t: runs.append(round(t, 3)), name="a")
    rt.run(until_s=0.08)
    assert runs == [0.0, 0.01, 0.045, 0.05, 0.06, 0.07, 0.08]
    assert rt.task_stats()["a"]["skipped"] == 2        # releases 0.03 and 0.04


def test_wall_overrun_runs_late_once_then_skips(db, bus_pair):
    """A wall clock driven by the test: one 25 ms step of a 10 ms task."""
    t = [0.0]
    clock = WallClock(monotonic=lambda: t[0], sleep=lambda dt: t.__setitem__(0, t[0] + dt))

    class Bus:
        def recv(self, timeout=None):
            if timeout:
                t[0] += timeout           # nothing arrives while waiting
            return None

        def send(self, msg):
            pass

    rt = Runtime("VCU", Bus(), clock, db, handle_signals=False)
    starts = []

    def task(now):
        starts.append(round(now, 4))
        if len(starts) == 2:
            t[0] += 0.025                 # this run overruns

    rt.every(0.010, task, name="a")
    rt.run(until_s=0.06)
    assert starts == [0.0, 0.01, 0.035, 0.04, 0.05, 0.06]
    st = rt.task_stats()["a"]
    assert st["skipped"] == 1 and st["deadline_misses"] == 1      # release 0.02 skipped
    assert st["jitter_max_s"] == pytest.approx(0.005)              # 0.03 started at 0.035


def _driven_wall_runtime(db):
    """A runtime on a wall clock the test drives (``t[0]``): waiting advances it, nothing arrives."""
    t = [0.0]
    clock = WallClock(monotonic=lambda: t[0], sleep=lambda dt: t.__setitem__(0, t[0] + dt))

    class Bus:
        def recv(self, timeout=None):
            if timeout:
                t[0] += timeout
            return None

        def send(self, msg):
            pass

    return t, Runtime("VCU", Bus(), clock, db, handle_signals=False)


def test_wall_largest_start_lateness_and_when(db):
    """A 10 ms task whose second run (at 0.01) stalls the ECU for 47 ms: the next run (release
    0.02) starts at 0.057, 37 ms late, the largest lateness, kept with its start time; a smaller
    stall later does not replace it."""
    t, rt = _driven_wall_runtime(db)
    starts = []

    def task(now):
        starts.append(round(now, 4))
        if len(starts) == 2:
            t[0] += 0.047                 # the machine stalls this task
        if len(starts) == 6:
            t[0] += 0.013

    rt.every(0.010, task, name="a")
    rt.run(until_s=0.15)
    st = rt.task_stats()["a"]
    assert st["late_max_s"] == pytest.approx(0.037)
    assert st["late_max_at_s"] == pytest.approx(0.057)


def test_lateness_restarts_with_the_run_and_stops_at_its_end(db):
    """`restart_lateness` forgets a stall before the run; after `stop_lateness` a stall is not kept."""
    t, rt = _driven_wall_runtime(db)
    n = [0]

    def task(now):
        n[0] += 1
        if n[0] in (2, 8):
            t[0] += 0.030                 # stalls before the run and after its end
        if n[0] == 5:
            t[0] += 0.014                 # in the run: the next run starts 4 ms late
        if n[0] == 3:
            rt.restart_lateness()         # the run starts (RunWindow)
        if n[0] == 7:
            rt.stop_lateness()            # the run ends

    rt.every(0.010, task, name="a")
    rt.run(until_s=0.2)
    st = rt.task_stats()["a"]
    assert st["late_max_s"] == pytest.approx(0.004)


def test_virtual_clock_keeps_no_lateness(db, bus_pair):
    rt = Runtime("VCU", bus_pair[0], FakeClock(), db, handle_signals=False)
    rt.every(0.010, lambda now: None, name="a")
    rt.run(until_s=0.05)
    st = rt.task_stats()["a"]
    assert st["late_max_s"] is None and st["late_max_at_s"] is None
