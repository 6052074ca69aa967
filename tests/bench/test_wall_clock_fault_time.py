"""Fault times on the wall clock are the vehicle's, as on the virtual clock: a process or medium
fault at ``@T`` acts T seconds after the plant's time 0 (the start gate's opening), not T seconds
after the bus server started (before: during the processes' start-up, seconds before the gate).

Times here are read on the vehicle's time line (`hil_sim.recording.vehicle_origin_s`: the bus
server's ``fault_origin``, else the ``/plant/truth`` records' recording time less their
``plant_t_s``), with a tolerance of tens of ms; no bound on how fast the machine is."""
from __future__ import annotations

import numpy as np
import pytest
from benchrun import bench_many

from hil_sim.bus.medium_faults import FaultSet, MediumFault
from hil_sim.recording import read_recording, vehicle_origin_s

TOL_S = 0.05                    # scheduling on 2 loaded cores; the bus's 1 ms loop, the watch loop
ARGS = ("--scenario", "launch-high-mu", "--duration", "3", "--clock", "wall", "--no-plots")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("wallfault")
    drop, restart = bench_many([
        (out / "drop", ARGS + ("--fault", "drop:VCU_AxleReq_F@1.0-1.5")),
        (out / "restart", ARGS + ("--fault", "restart:vcu@1.5")),
    ], parallel=1)                  # one at a time: two wall-clock benches on 2 cores jitter each other
    recs = {}
    for name, (proc, s) in (("drop", drop), ("restart", restart)):
        assert s and s["clock"] == "wall" and s["completed"], proc.stderr[-800:]
        recs[name] = read_recording(s["recording"])
    return recs


def _origin(rec) -> float:
    """The plant's time 0 on the recording's (bus) time line (the recording side's one rule)."""
    return vehicle_origin_s(rec)


@pytest.mark.slow
def test_a_wall_clock_drop_leaves_its_gap_at_the_vehicle_time_it_names(runs):
    rec = runs["drop"]
    t = np.asarray(rec.message("VCU_AxleReq_F").t_s) - _origin(rec)       # vehicle time
    assert not np.any((t > 1.0 + TOL_S) & (t < 1.5 - TOL_S)), t[(t > 1.0) & (t < 1.5)]
    assert np.any((t > 0.5) & (t < 1.0 + TOL_S)) and np.any((t > 1.5 - TOL_S) & (t < 2.5))
    acts = {e["kind"]: e for e in rec.events if e.get("source") == "bus"
            and e.get("kind") in ("fault_activated", "fault_deactivated")}
    assert set(acts) == {"fault_activated", "fault_deactivated"}, acts
    for kind, t_fault in (("fault_activated", 1.0), ("fault_deactivated", 1.5)):
        e = acts[kind]
        assert abs(e["vehicle_t_s"] - t_fault) <= TOL_S, e               # when it acted, as recorded
        assert abs(e["t_s"] - _origin(rec) - t_fault) <= TOL_S, e        # ... on the plant's time line


@pytest.mark.slow
def test_a_wall_clock_drop_is_detected_within_its_window_by_assert_dtc(runs):
    # the MCU's dtc event is on its own process clock, the fault on the vehicle's: assert_dtc
    # takes both onto one line (before: the MCU's clock read as vehicle time, over a second off)
    from hil_sim.campaign.expect import assert_dtc, expectation_for, fault_start_s
    from hil_sim.campaign.runs import BenchRun
    from hil_sim.core.faults import FaultSpec

    rec = runs["drop"]
    run = BenchRun(rec.path.parent, recording=rec)
    fault = FaultSpec.parse("drop:VCU_AxleReq_F@1.0-1.5")
    exp = expectation_for(fault)
    assert (exp.dtc, exp.dtc_node) == ("U0100", "MCU_F")
    start = fault_start_s(run, fault)
    assert abs(start - 1.0) <= TOL_S                       # when it acted, from its event
    t = assert_dtc(run, exp.dtc, exp.dtc_node, exp.detect_within_ms + TOL_S * 1e3, after_s=start)
    assert t > start


@pytest.mark.slow
def test_a_wall_clock_restart_acts_at_the_vehicle_time_it_names(runs):
    rec = runs["restart"]
    origin = _origin(rec)
    # the new VCU connected after the vehicle's 1.5 s (before: as the gate opened, at its time 0)
    connects = [x["t_s"] - origin for x in rec.events if x.get("source") == "bus"
                and x.get("kind") == "client_connected" and x.get("node") == "VCU"]
    assert len(connects) == 2 and connects[1] >= 1.5 - TOL_S, connects
    # on the plant's time line the first VCU's frames run up to 1.5 s and stop there
    t = np.asarray(rec.message("VCU_AxleReq_F").t_s) - origin
    last_old = float(t[t < connects[1]].max())
    assert abs(last_old - 1.5) <= TOL_S, last_old
    (e,) = [e for e in rec.events if e.get("kind") == "fault" and e["fault"]["kind"] == "restart"]
    assert abs(e["vehicle_t_s"] - 1.5) <= TOL_S, e                  # when it acted, as recorded
    assert rec.truth["plant_t_s"][-1] >= 2.9                   # the vehicle drove on to its end


def test_medium_fault_times_count_from_the_origin_and_follow_a_better_estimate():
    fs = FaultSet([MediumFault("drop", 0x100, 1.0, 1.5)], origin_ns=10_000_000_000)
    assert fs.transitions(10_999_000_000) == []
    assert [w for _f, w in fs.transitions(11_000_000_000)] == ["activated"]
    assert str(fs.faults[0]) == str(MediumFault("drop", 0x100, 1.0, 1.5))     # the times as given
    fs.set_origin(9_990_000_000)
    assert [w for _f, w in fs.transitions(11_490_000_000)] == ["deactivated"]
