"""The bench on the wall clock (issue 15): `--clock wall` is how it runs with SocketCAN and
hardware, tasks drifting in phase and starting late. One launch and one lane change there,
held to behaviour only (what the car does, never how fast the machine was): the launch's slip
limiter acts (without it the ice launch spins the wheels to slip 25, `launch-low-mu-no-slip-
control`) and the car pulls, the lane change passes its own [pass] criteria. The launch is cut
to 4 s (the first saturation, the settling of the slip regulation) to keep the wall time short."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from benchrun import ROOT, bench, bench_many, channel, no_processes_left

from hil_sim.recording import read_recording

MU_M_G = 0.3 * 1371.0 * 9.81          # launch-low-mu: mu 0.3, calibration mass
TIMEOUT_MS = 30.0                     # the receivers' lost-communication timeout: 3 x the 10 ms cycle


def _descheduled_ms(summary: dict) -> float:
    """The longest wall time any task of the run took (``max_ms`` of the summary's task timing):
    a task's step costs about 1 ms of CPU, so anything near the timeout is time off the core."""
    return max((float(t.get("max_ms") or 0.0) for t in (summary.get("task_timing") or {}).values()), default=0.0)


def _stall_ms(s: dict, rec) -> float:
    """The longest time the machine held an ECU off the bus in the run [ms]: a task's longest wall
    time (`_descheduled_ms`), or a gap between an ECU's frames on the bus longer than their
    receivers' timeout (3 cycles of the message), from the vehicle's first record to its last. A
    process held between two tasks shows in the second only: a dlc-high-mu run at load 6 had every
    ECU's frames 33-50 ms apart at its start, no task over 9 ms, and DTCs at the start."""
    import numpy as np

    from hil_sim.core.dbc import load_dbc

    db = load_dbc()
    t = rec.truth.t_s
    lo, hi = float(t[0]), float(t[-1])
    gap = 0.0
    for name in ("VCU_AxleReq_F", "VCU_AxleReq_R", "VCU_Status", "MCU_F_InvCmd", "MCU_R_InvCmd",
                 "MCU_F_Status", "MCU_R_Status"):
        timeout_ms = 3.0 * float(db.get_message_by_name(name).cycle_time)
        ts = np.asarray(rec.message(name).t_s)
        ts = ts[(ts >= lo - 0.1) & (ts <= hi)]
        if ts.size > 1 and 1000.0 * float(np.diff(ts).max()) > timeout_ms:
            gap = max(gap, 1000.0 * float(np.diff(ts).max()))
    return max(_descheduled_ms(s), gap)


@pytest.fixture(scope="module")
def wall_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("wall")
    launch, dlc = bench_many([
        (out / "launch", ("--scenario", "launch-low-mu", "--clock", "wall", "--duration", "4", "--no-plots")),
        (out / "dlc", ("--scenario", "dlc-high-mu", "--clock", "wall", "--no-plots")),
    ], parallel=1)                  # one at a time: two wall-clock benches on 2 cores jitter each other
    for proc, s in (launch, dlc):
        assert s, proc.stderr
        assert proc.returncode in (0, 1), proc.stderr       # the bench ran (1: a criterion failed)
        assert s["clock"] == "wall" and s["completed"]
    return {"launch": launch, "dlc": dlc}


@pytest.mark.slow
def test_a_lane_change_on_the_wall_clock_passes_its_criteria(wall_runs):
    proc, s = wall_runs["dlc"]
    assert proc.returncode == 0, proc.stderr[-500:]
    assert s["max_abs_beta_deg"] <= 3.0


@pytest.mark.slow
def test_a_launch_on_the_wall_clock_is_slip_limited_and_pulls(wall_runs):
    _, s = wall_runs["launch"]
    assert s["max_slip_front"] <= 0.5 and s["max_slip_rear"] <= 0.5, s
    assert s["mean_traction_force_n"] >= 0.75 * MU_M_G, s
    assert s["final_speed_kph"] >= 10.0, s


@pytest.mark.slow
@pytest.mark.parametrize("run", ["launch", "dlc"])
def test_a_clean_wall_clock_run_stores_no_dtc_and_ends_in_normal_mode(wall_runs, run):
    """Issue 11 item 3 on the wall clock: the ECUs run before the vehicle (its time 0 waits at the
    start gate) and outlive it; neither the start-up nor the plant leaving first is lost communication (the ECUs
    monitor within the run only, ecu.common.diagnostics.RunWindow). The ECUs' DTCs: an INV_x
    DTC on the wall clock means an MCU's commands were late on the bus (the MCU descheduled for
    30 ms on a loaded machine), a property of the machine, not a behaviour this test holds."""
    _, s = wall_runs[run]
    events = read_recording(s["recording"]).events
    dtcs = [(e.get("node"), e.get("code"), e.get("t_s")) for e in events
            if e.get("kind") == "dtc" and e.get("node") in ("VCU", "MCU_F", "MCU_R")]
    stalled = _stall_ms(s, read_recording(s["recording"]))
    if dtcs and stalled > TIMEOUT_MS:
        # the machine, not the bench: an ECU was held off its core for longer than the receivers'
        # timeout, so its frames were late for everyone (seen at load 6: 305 ms)
        pytest.skip(f"the machine descheduled a task for {stalled:.0f} ms (> the {TIMEOUT_MS:.0f} ms "
                    f"timeout): {len(dtcs)} DTCs are the machine's; this run cannot tell")
    assert dtcs == []
    for node in ("VCU", "MCU_F", "MCU_R"):
        modes = [e["mode"] for e in events if e.get("kind") == "mode" and e.get("node") == node]
        assert not modes or modes[-1] == "normal", (node, modes)
        assert any(e.get("kind") == "run_end" and e.get("node") == node for e in events), node
    stops = [e for e in events if e.get("kind") == "task_stats"]
    assert len(stops) == 3 and all(e["dtcs"] == [] for e in stops)


# ---------------------------------------------------------------- the start barrier
# On the wall clock nothing holds time 0: the plant's manoeuvre starts when its loop does. The
# bench starts every process at once and the plant behind a gate (hil_sim.core.start_gate) that
# opens once every ECU sends (any interface: the recorder sees their frames by DBC sender).
LATE_NODE = Path(__file__).with_name("late_node.py")


def _late_bench(out: Path, node: str, delay_s: float, *args: str):
    ch = channel()
    argv = [sys.executable, str(LATE_NODE), node, repr(delay_s), "--out", str(out), "--quiet", "-c", ch,
            "--clock", "wall", "--no-plots", *args]
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=300)
    p = out / "summary.json"
    return proc, (json.loads(p.read_text()) if p.exists() else {}), ch


@pytest.mark.slow
def test_a_late_ecu_holds_the_wall_clock_run_until_it_sends(tmp_path):
    """MCU_R joins 3 s after the others (its process sleeps before it imports): the plant, built
    long before, starts its time 0 only once MCU_R's frames are on the bus, so the vehicle never
    drives with an ECU missing; the run passes and stores no DTC. Before the gate the bench
    waited for the ECUs on hilsim only (server statistics), not on socketcan or hardware."""
    proc, s, _ = _late_bench(tmp_path / "late", "mcu-rear", 3.0, "--scenario", "launch-high-mu", "--duration", "2")
    assert proc.returncode in (0, 1), proc.stderr[-800:]          # the bench ran (1: a criterion failed)
    rec = read_recording(s["recording"])
    gates = [e for e in rec.events if e.get("kind") == "start_gate"]
    assert len(gates) == 1, gates
    up = gates[0]["up_s"]
    assert set(up) == {"VCU", "MCU_F", "MCU_R", "PLANT"}
    assert up["MCU_R"] >= 3.0 and gates[0]["go_s"] >= max(up.values())
    first = {n: float(rec.message(n).t_s[0]) for n in ("VCU_AxleReq_R", "MCU_F_InvCmd", "MCU_R_InvCmd")}
    t_vehicle = min(float(rec.truth.t_s[0]), float(rec.message("ESC_WheelSpeeds_R").t_s[0]))
    assert t_vehicle > max(first.values()), (t_vehicle, first)
    dtcs = [e for e in rec.events if e.get("kind") == "dtc" and e.get("node") in ("VCU", "MCU_F", "MCU_R")]
    stalled = _stall_ms(s, rec)
    if (dtcs or proc.returncode) and stalled > TIMEOUT_MS:
        # (seen at load 11: a 154 ms stall, lost-communication DTCs and the Fx tracking RMSE over its limit)
        pytest.skip(f"the machine held an ECU off the bus for {stalled:.0f} ms: its DTCs and criteria cannot tell")
    assert proc.returncode == 0, [c for c in s["criteria"] if not c["ok"]]
    assert dtcs == []


@pytest.mark.slow
def test_a_node_that_never_comes_up_stops_the_wall_clock_bench_with_one_line(tmp_path):
    """The VCU never sends (its process sleeps for a minute): with ``--start-timeout 3`` the bench
    ends with exit 3 and one line naming the node; the plant never started its manoeuvre and no
    process is left."""
    proc, s, ch = _late_bench(tmp_path / "never", "vcu", 60.0, "--scenario", "launch-high-mu",
                              "--duration", "2", "--start-timeout", "3")
    assert proc.returncode == 3, proc.stderr[-800:]
    last = proc.stderr.strip().splitlines()[-1]
    # the plant may not be built within 3 s either on a loaded machine: it is named too then
    assert last.startswith("hil-sim bench: start: VCU") and "not up within 3 s of the launch" in last, last
    # ... and so may the MCUs (seen at load 9: "no frame from VCU, MCU_F (a message the DBC has each send)")
    assert re.search(r"no frame from VCU(, MCU_[FR])* \(a message the DBC has (it|each) send\) on the bus", last), last
    assert ("PLANT" in last) == ("the plant did not say ready at its start gate" in last), last
    assert not s.get("completed") and not s.get("sim_time_s") and s["failure"].startswith("start: VCU"), s
    assert no_processes_left(ch)


@pytest.mark.slow
def test_a_plant_that_never_says_ready_is_named_with_its_rule(tmp_path):
    """The plant never gets to its start gate (its process sleeps for a minute): the one line names
    it with the rule it failed (ready at the gate), not the ECUs' (a frame on the bus)."""
    proc, s, ch = _late_bench(tmp_path / "noplant", "plant", 60.0, "--scenario", "launch-high-mu",
                              "--duration", "2", "--start-timeout", "3")
    assert proc.returncode == 3, proc.stderr[-800:]
    last = proc.stderr.strip().splitlines()[-1]
    # (an ECU not sending within 3 s on a loaded machine is named too, before the plant)
    assert re.match(r"hil-sim bench: start: (VCU, |MCU_F, |MCU_R, )*PLANT not up within 3 s of the launch: ", last), last
    assert last.endswith("the plant did not say ready at its start gate (built and on the bus)"), last
    assert not s.get("completed") and not s.get("sim_time_s"), s
    assert no_processes_left(ch)


def test_start_timeout_needs_the_wall_clock(tmp_path):
    proc, _ = bench(tmp_path / "x", "--scenario", "launch-high-mu", "--start-timeout", "3")
    assert proc.returncode == 2 and "--start-timeout 3: expected a limit > 0 s, with --clock wall only" in proc.stderr


def _gate_launch(tmp_path, **cfg):
    from types import SimpleNamespace

    from hil_sim.bench.launch import Launch

    return Launch(SimpleNamespace(out_dir=tmp_path, clock="wall", **cfg))


def test_the_start_timeout_line_names_each_late_node_with_the_rule_it_failed(tmp_path):
    launch = _gate_launch(tmp_path, start_timeout_s=3.0)
    launch.nodes_seen = {"MCU_F": 1.0}
    assert launch.start_late(3.0) == (
        "start: VCU, MCU_R, PLANT not up within 3 s of the launch: no frame from VCU, MCU_R (a message the "
        "DBC has each send) on the bus; the plant did not say ready at its start gate (built and on the bus)")
    launch.nodes_seen = {"MCU_F": 1.0, "MCU_R": 1.0, "VCU": 2.0}
    assert launch.start_late(120.0) == ("start: PLANT not up within 120 s of the launch: the plant did not "
                                        "say ready at its start gate (built and on the bus)")
    launch.nodes_seen, launch.plant_ready = {"MCU_F": 1.0, "MCU_R": 1.0}, True
    assert launch.start_late(3.0) == ("start: VCU not up within 3 s of the launch: no frame from VCU (a message "
                                      "the DBC has it send) on the bus")


class _Clock:
    """``time`` for `hil_sim.bench.launch` on a clock of its own: ``sleep`` moves it on."""

    def __init__(self, now: float):
        self.now = now

    def monotonic(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += dt


@pytest.mark.parametrize("timeout_s,default", [(5.0, False), (None, True)])
def test_the_start_timeout_counts_from_the_launch(tmp_path, monkeypatch, timeout_s, default):
    """The start timeout has the nodes' up times' origin, the launch: a wait that begins 4 s after
    it (the processes slow to start) gives up 5 s after the launch, not 5 s after the wait began;
    without ``--start-timeout`` the limit is `START_TIMEOUT_S` (120 s: a VCU took 40.4 s to come up
    beside a pytest run)."""
    import os

    from hil_sim.bench import launch as L

    assert L.START_TIMEOUT_S == 120.0
    clock = _Clock(100.0)
    monkeypatch.setattr(L, "time", clock)
    launch = _gate_launch(tmp_path, start_timeout_s=timeout_s)
    launch.t_launch = 100.0
    clock.now = 104.0                        # the participants took 4 s to start
    r_ready, w_ready = os.pipe()             # a plant that never says ready
    try:
        with pytest.raises(L.BenchFailure, match="not up within"):
            launch._wait_until_up(r_ready)
    finally:
        os.close(r_ready)
        os.close(w_ready)
    limit = L.START_TIMEOUT_S if default else timeout_s
    assert 100.0 + limit < clock.now <= 100.0 + limit + 0.05, clock.now


def test_a_plant_that_exits_after_saying_ready_fails_the_start_with_its_name(tmp_path):
    """The plant exits between its ready and the GO (its end of the gate closed): the bench stops
    with the line of a process that exits at start (exit 3), not an uncaught BrokenPipeError."""
    import os

    from hil_sim.bench import launch as L

    launch = _gate_launch(tmp_path, start_timeout_s=None)
    (tmp_path / "plant.log").write_text("plant: killed\n")
    plant = L.Child("plant", [sys.executable, "-c", "pass"], tmp_path / "plant.log")
    plant.proc = subprocess.Popen(plant.argv)
    plant.proc.wait()                        # exited (the bench waits for that up to 1 s)
    launch.children = {"plant": plant}
    r_go, w_go = os.pipe()
    os.close(r_go)                           # the plant's end, closed as it exited
    try:
        with pytest.raises(L.BenchFailure, match=r"process 'plant' exited at start \(code 0\) before the run "
                                                 r"began; last log lines:\n    plant: killed"):
            launch._let_plant_go(w_go)
    finally:
        os.close(w_go)
    assert launch.t_start_gate is None
