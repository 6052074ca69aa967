"""The checks of hil_sim.campaign.expect compare times on one time line per run (the vehicle's).

A synthetic wall-clock run written through the real Recorder: the bus server started 0.8 s before
the plant (the vehicle's time 0 is bus 0.8 s), the front MCU's process 0.3 s after the server (its
event clock reads bus time - 0.3 s). The drop acts at bus 1.802 s (vehicle 1.002 s), U0100 is
stored at ECU time 1.525 s (bus 1.8255 s, vehicle 1.0255 s: 23.5 ms after the act), the front MCU
goes safe at vehicle 1.04 s. Only with the times reconciled is the detection within its 40 ms.
A process fault (the supervisor's event) acts on the same zero: its act on the bus line less the
server's ``fault_origin``, not its time from the start gate's opening (GO, before the plant's time 0).
"""
from __future__ import annotations

import json

import can
import pytest

from hil_sim.campaign.expect import (assert_dtc, assert_reaction, evaluate, expectation_for, fault_start_s,
                                     time_base)
from hil_sim.campaign.runs import BenchRun
from hil_sim.core.dbc import load_dbc
from hil_sim.core.faults import FaultSpec
from hil_sim.recording import Recorder

ORIGIN = 0.8            # vehicle time 0 on the bus line
ECU0 = 0.3              # the MCU_F process's clock 0 on the bus line
TRANSIT = 0.0005        # ECU event -> bus stamp
FAULT = "drop:VCU_AxleReq_F@1.0-1.5"
DETECT = 0.0235         # the fault's act -> the MCU's U0100 (the drop: vehicle 1.002 -> 1.0255 s)
GO_WAKE = 0.02          # process faults: the start gate opened (GO) this long before the plant's time 0


def _write_run(out, clock: str = "wall", origin_event: bool = True, restart_at: float | None = None,
               fault: str = FAULT):
    db = load_dbc()
    st = db.get_message_by_name("MCU_F_Status")
    out.mkdir(parents=True, exist_ok=True)
    spec = FaultSpec.parse(fault)
    with Recorder(out / "recording.mcap", db, "eawd0") as rec:
        rec.write_meta({"clock": clock, "faults": [spec.to_dict()]}, t_s=0.0)
        for k in range(301):                           # 3 s of 100 Hz truth, stamped by the bus
            pt = round(k * 0.01, 10)
            rec.write_side("/plant/truth", ORIGIN + pt + 0.0002, {"t_s": None, "plant_t_s": pt,
                                                                   "beta_rad": 0.01, "vx_m_s": 10.0})
        for k in range(300):                           # MCU_F_Status every 10 ms on the bus line
            vt = k * 0.01
            sig = {s.name: 0 for s in st.signals}
            sig["McuMode"] = 3 if vt >= 1.04 - 1e-9 else 1
            rec.write_frame(can.Message(timestamp=ORIGIN + vt, arbitration_id=st.frame_id,
                                        data=st.encode(sig), is_extended_id=False), "MCU_F")
        events = []
        if origin_event:
            events.append((ORIGIN + 0.0002, {"source": "bus", "kind": "fault_origin", "t_s": ORIGIN + 0.0002,
                                             "origin_s": ORIGIN, "final": True}))
        for ecu_t in (0.2, 0.5):                       # the MCU's own events: its clock on the bus line
            events.append((ecu_t + ECU0 + TRANSIT, {"t_s": ecu_t, "node": "MCU_F", "kind": "rx_status",
                                                    "message": "VCU_AxleReq_F", "status": "ok"}))
        if spec.domain == "process":                   # the supervisor's: timed from the start gate's opening
            act = ORIGIN - GO_WAKE + spec.start_s       # (GO_WAKE before the plant's time 0), its act on the
            events.append((act, {"kind": "fault", "fault": spec.to_dict(), "phase": "start", "t_s": act,   # bus line
                                 "vehicle_t_s": spec.start_s, "bus_t_s": act}))
        else:
            act = ORIGIN + 1.002
            events.append((act, {"source": "bus", "kind": "fault_activated", "t_s": act,
                                 "fault": "drop:VCU_AxleReq_F@1-1.5",
                                 "spec": {"kind": "drop", "target": "VCU_AxleReq_F", "start_s": 1.0, "end_s": 1.5,
                                          "params": {}}, "vehicle_t_s": 1.002}))
        det_ecu = act + DETECT - ECU0 - TRANSIT         # DETECT after the act, on the MCU's clock
        if restart_at is not None:                     # MCU_F restarted at bus restart_at: a new clock 0
            events.append((restart_at + 0.05 + TRANSIT, {"t_s": 0.05, "node": "MCU_F", "kind": "rx_status",
                                                         "message": "VCU_AxleReq_F", "status": "never"}))
            det_ecu = act + DETECT - restart_at - TRANSIT
        clock0 = ECU0 if restart_at is None else restart_at
        events.append((det_ecu + clock0 + 0.003, {"t_s": det_ecu, "node": "MCU_F", "kind": "dtc", "code": "U0100",
                                                "active": True, "count": 1, "first_s": det_ecu, "last_s": det_ecu}))
        for lt, e in sorted(events, key=lambda x: x[0]):
            rec.write_side("/events", lt, e)
    (out / "summary.json").write_text(json.dumps({"clock": clock, "completed": True, "passed": True,
                                                  "max_abs_beta_deg": 0.6, "faults": [fault]}))
    return BenchRun(out), spec


def test_wall_run_detection_is_within_the_limit_on_one_time_line(tmp_path):
    run, fault = _write_run(tmp_path / "wall")
    tb = time_base(run)
    assert not tb.identity and tb.origin_s == pytest.approx(ORIGIN)
    assert fault_start_s(run, fault) == pytest.approx(1.002)        # when it acted, from its event
    t = assert_dtc(run, "U0100", "MCU_F", within_ms=40, after_s=1.0)
    assert t == pytest.approx(1.0255, abs=1e-6)                     # the ECU's clock, offset by its events
    exp = expectation_for(fault)
    assert (exp.dtc, exp.dtc_node, exp.detect_within_ms) == ("U0100", "MCU_F", 40)
    assert_reaction(run, fault, exp)
    row = evaluate(run, fault, exp)
    assert (row["detected"], row["detection_ms"], row["within_limit"], row["reaction_ok"], row["passed"]) \
        == (True, 23.5, True, True, True), row["why"]


def test_wall_run_without_origin_event_takes_the_plants_truth_stamps(tmp_path):
    run, fault = _write_run(tmp_path / "wall", origin_event=False)
    assert time_base(run).origin_s == pytest.approx(ORIGIN + 0.0002)
    row = evaluate(run, fault, expectation_for(fault))
    assert row["within_limit"] is True and row["reaction_ok"] is True, row["why"]


def test_a_restarted_ecus_new_clock_is_taken_onto_the_bus_line_on_its_own(tmp_path):
    # MCU_F restarted at bus 1.2 s (vehicle 0.4 s): its DTC at its new clock's 0.6250 s is the vehicle's 1.0255 s
    run, fault = _write_run(tmp_path / "wall", restart_at=1.2)
    (e,) = [e for e in time_base(run).dtcs if e["code"] == "U0100"]
    assert e["t_ecu_s"] == pytest.approx(0.625) and e["t_s"] == pytest.approx(1.0255, abs=1e-6)
    assert evaluate(run, fault, expectation_for(fault))["detection_ms"] == 23.5


def test_a_process_fault_counts_from_the_same_zero_as_the_dtcs(tmp_path):
    # the supervisor timed kill:vcu@1.0 from the start gate's opening, 20 ms before the plant's time 0:
    # it acted at bus 1.78 s, vehicle 0.98 s, and U0100 came 23.5 ms later (before: the fault's
    # vehicle_t_s, 1.0 s on the bench's zero, was taken as the start: 3.5 ms read)
    run, fault = _write_run(tmp_path / "wall", fault="kill:vcu@1.0")
    assert fault_start_s(run, fault) == pytest.approx(1.0 - GO_WAKE)
    exp = expectation_for(fault)
    assert (exp.dtc, exp.dtc_node, exp.detect_within_ms) == ("U0100", "MCU_F", 40)
    row = evaluate(run, fault, exp)
    assert (row["detection_ms"], row["within_limit"], row["passed"]) == (23.5, True, True), row["why"]


def test_virtual_clock_takes_every_time_as_it_is(tmp_path):
    # the same records read as a virtual-clock run: no conversion, so the ECU's 1.525 s counts
    run, fault = _write_run(tmp_path / "virtual", clock="virtual")
    assert time_base(run).identity and fault_start_s(run, fault) == 1.0
    row = evaluate(run, fault, expectation_for(fault))
    assert row["within_limit"] is False and row["detection_ms"] == pytest.approx(525.0)
    with pytest.raises(AssertionError, match=r"expected U0100 at MCU_F within 40 ms of 1\.000 s; first seen at 1\.525 s"):
        assert_dtc(run, "U0100", "MCU_F", within_ms=40, after_s=1.0)
