"""MCU I/O sides: McuOutputs -> frames -> decode; request/feedback frames -> McuInputs."""
from __future__ import annotations

import functools
import math

import pytest

from hil_sim.core.tx import TxLayer
from ecu.common.runtime import Runtime
from ecu.mcu.io import McuInputSide, McuOutputSide, axle_letter, rx_messages
from ecu.mcu.state import McuOutputs

from .conftest import drain


@pytest.mark.parametrize("axle", ["front", "rear"])
def test_outputs_round_trip(db, bus_pair, clock, axle):
    a, b = bus_pair
    x = axle_letter(axle)
    rt = Runtime(f"MCU_{x}", a, clock, db, handle_signals=False)
    side = McuOutputSide(rt, axle)
    out = McuOutputs(inv_mode=2, trac_torque_cmd_nm=-123.45, tv_torque_cmd_nm=12.345, mcu_mode=3,
                     req_valid=False, ramp_active=True, torque_limited=True, inv_fault=False,
                     fb_valid=True, trac_force_est_n=-2345.0, tv_force_est_n=678.0,
                     avail_trac_torque_nm=199.0)
    side.send_inverter_command(out)
    side.send_status(out)
    side.send_status(out)
    frames = []
    while (m := b.recv(timeout=0)) is not None:
        frames.append((db.get_message_by_frame_id(m.arbitration_id).name,
                       db.decode_message(m.arbitration_id, m.data, decode_choices=False)))
    assert [n for n, _ in frames] == [f"MCU_{x}_InvCmd", f"MCU_{x}_Status", f"MCU_{x}_Status"]
    cmd, st = frames[0][1], frames[1][1]
    assert cmd["InvMode"] == 2
    assert cmd["TracTorqueCmd"] == pytest.approx(-123.45, abs=0.005)
    assert cmd["TvTorqueCmd"] == pytest.approx(12.345, abs=0.0005)
    assert (st["McuMode"], st["ReqValid"], st["RampActive"], st["TorqueLimited"], st["InvFault"],
            st["FbValid"]) == (3, 0, 1, 1, 0, 1)
    assert st["TracForceEst"] == -2345 and st["TvForceEst"] == 678 and st["AvailTracTorque"] == 199
    assert (frames[2][1]["StatusCounter"] - st["StatusCounter"]) % 16 == 1


def test_inputs_in_si(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("MCU_R", b, clock, db, handle_signals=False)
    side = McuInputSide(rt, "rear")
    assert [m.name for m in rt.rx.messages()] == list(rx_messages("R"))
    vcu = TxLayer(db, a, "VCU")
    plant = TxLayer(db, a, "plant")
    vcu.send("VCU_AxleReq_R", {"ReqMode": 1, "TracForceTarget": 2000.0, "TvForceTarget": -300.0,
                               "TracTorqueLimit": 150, "TvEnable": True, "SpeedHold": False})
    vcu.send("VCU_AxleReq_F", {"ReqMode": 3})          # the other axle's request: not ours
    vcu.send("VCU_Status", {"VcuMode": 1, "VxEst": 27.78})
    plant.send("ESC_WheelSpeeds_R", {"WheelSpeedL": 50.0, "WheelSpeedR": 51.0})
    plant.send("INV_R_Fb", {"InvState": 1, "TracTorqueAct": 80.0, "TvTorqueAct": 2.0,
                            "TracSpeed": 1200})
    plant.send("INV_R_Fb2", {"TvSpeed": -600})
    drain(b, rt.rx, 0.0)
    inp = side.read(0.0)
    assert inp.req_valid and inp.req_mode == 1 and inp.tv_enable and not inp.speed_hold
    assert inp.trac_force_target_n == pytest.approx(2000.0)
    assert inp.tv_force_target_n == pytest.approx(-300.0)
    assert inp.trac_torque_limit_nm == 150
    assert inp.wheel_speed_l_rad_s == pytest.approx(50.0) and inp.esc_valid
    assert inp.trac_speed_rad_s == pytest.approx(1200 * 2 * math.pi / 60)
    assert inp.tv_speed_rad_s == pytest.approx(-600 * 2 * math.pi / 60)
    assert inp.inv_valid and inp.inv_state == 1
    assert inp.vx_est_m_s == pytest.approx(27.78, abs=0.005) and inp.vx_valid
    assert rt.rx.unknown_frames == 1


def test_lost_request_asks_for_safe(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("MCU_F", b, clock, db, handle_signals=False)
    side = McuInputSide(rt, "front", grace_s=0.05)
    vcu = TxLayer(db, a, "VCU")
    for k in range(3):
        vcu.send("VCU_AxleReq_F", {"ReqMode": 1})
        drain(b, rt.rx, k * 0.01)
        side.read(k * 0.01)
    for t in (0.03, 0.04, 0.05, 0.06):
        rt.rx.update(t)
        inp = side.read(t)
    assert not inp.req_valid
    assert rt.dtc.is_active("U0100")
    assert rt.mode.mode == "safe"
    d = rt.dtc.get("U0100")
    assert d.first_s == pytest.approx(0.06) and d.count == 1


def _window_tick(vcu, plant, b, rt, side, t, vehicle=True, vcu_on=True):
    """One 10 ms step of the run-window tests: the VCU's and (``vehicle``) the vehicle's frames
    sent, received and read by the rear MCU's input side at ``t``."""
    if vcu_on:
        vcu.send("VCU_AxleReq_R", {"ReqMode": 1})
        vcu.send("VCU_Status", {"VcuMode": 1})
    if vehicle:
        plant.send("ESC_WheelSpeeds_R", {"WheelSpeedL": 50.0, "WheelSpeedR": 50.0})
        plant.send("INV_R_Fb", {"InvState": 1})
    drain(b, rt.rx, t)
    rt.rx.update(t)
    side.read(t)


def test_a_run_window_monitors_only_from_the_vehicles_first_frame_to_its_end(db, bus_pair, clock):
    """Wall clock (ecu.common.diagnostics.RunWindow): an MCU that hears its VCU long before
    the vehicle stores nothing for the vehicle's silence; the start-up grace of a message
    never received counts from the vehicle's first frame; at the run's end the DTC setting
    and the mode freeze, so the vehicle (and the VCU) leaving is no lost communication."""
    from ecu.common.diagnostics import RunWindow

    a, b = bus_pair
    rt = Runtime("MCU_R", b, clock, db, handle_signals=False)
    window = RunWindow(None, 1.0, guard_s=0.1).attach(rt)
    side = McuInputSide(rt, "rear", grace_s=0.05)
    vcu, plant = TxLayer(db, a, "VCU"), TxLayer(db, a, "plant")
    tick = functools.partial(_window_tick, vcu, plant, b, rt, side)

    for k in range(100):                      # 1 s of the VCU alone: the vehicle is not there yet
        tick(k * 0.01, vehicle=False)
    assert rt.dtc.active() == [] and window.start_s is None
    for k in range(100, 150):                 # the vehicle's run starts at 1.0 s (INV_R_Fb2 never comes)
        tick(k * 0.01)
    assert window.start_s == pytest.approx(1.0)
    assert rt.dtc.active() == ["U0163"]       # never received: after the grace from the run's start
    assert rt.dtc.get("U0163").first_s == pytest.approx(1.06, abs=0.011)
    for k in range(150, 190):
        tick(k * 0.01)
    for k in range(190, 260):                 # the run ended at 1.9 s: the vehicle, then the VCU leave
        tick(k * 0.01, vehicle=False, vcu_on=k < 220)
    assert rt.dtc.active() == ["U0163"] and window.closed
    assert rt.mode.frozen and rt.dtc.cycle_closed and not rt.dtc.recording


def test_a_restarted_ecus_run_window_ends_where_the_run_does(db, bus_pair, clock):
    """An ECU the bench restarts during a wall-clock run is a new process: the vehicle's first
    frame it sees is the one after its restart. Given the run's start (``origin_s``, here 0.6 s
    before the new process's clock 0), its window ends where the run's does (origin + 1.0 s - the
    guard = 0.3 s), not 1.0 s after its own first frame, so the vehicle leaving at 0.4 s is no
    lost communication (before: 7 U01xx codes and safe mode at the VCU after the plant stopped).
    Its monitoring and the start-up grace still count from its own first vehicle frame."""
    from ecu.common.diagnostics import RunWindow

    a, b = bus_pair
    rt = Runtime("MCU_R", b, clock, db, handle_signals=False)
    window = RunWindow(None, 1.0, guard_s=0.1, origin_s=-0.6).attach(rt)
    assert window.end_s == pytest.approx(0.3)
    side = McuInputSide(rt, "rear", grace_s=0.05)
    vcu, plant = TxLayer(db, a, "VCU"), TxLayer(db, a, "plant")
    tick = functools.partial(_window_tick, vcu, plant, b, rt, side)

    for k in range(40):                       # the new process hears the vehicle from 0 s to its end at 0.4 s
        tick(k * 0.01)
    assert window.start_s == pytest.approx(0.0) and window.closed
    assert rt.dtc.get("U0163").first_s == pytest.approx(0.06, abs=0.011)    # grace from its first frame
    for k in range(40, 120):                  # the vehicle, then the VCU leave
        tick(k * 0.01, vehicle=False, vcu_on=k < 60)
    assert rt.dtc.active() == ["U0163"]
    assert rt.mode.frozen and rt.dtc.cycle_closed
    starts = [e for e in rt.events if e["kind"] == "run_start"]
    assert [(e["start_s"], e["end_s"], e["origin_s"]) for e in starts] == [
        (pytest.approx(0.0), pytest.approx(0.3), -0.6)]
    assert [e["end_s"] for e in rt.events if e["kind"] == "run_end"] == [pytest.approx(0.3)]


def test_a_window_restarted_after_the_runs_end_closes_without_the_vehicle(db, bus_pair, clock):
    """A restart after the run's end (its window's end already past, no vehicle frame coming):
    the window closes at once, nothing is monitored."""
    from ecu.common.diagnostics import RunWindow

    a, b = bus_pair
    rt = Runtime("MCU_R", b, clock, db, handle_signals=False)
    window = RunWindow(None, 1.0, guard_s=0.1, origin_s=-2.0).attach(rt)
    side = McuInputSide(rt, "rear", grace_s=0.05)
    vcu = TxLayer(db, a, "VCU")
    for k in range(50):
        vcu.send("VCU_AxleReq_R", {"ReqMode": 1})
        drain(b, rt.rx, k * 0.01)
        rt.rx.update(k * 0.01)
        side.read(k * 0.01)
    assert window.closed and window.start_s is None
    assert rt.dtc.active() == [] and rt.dtc.cycle_closed


def test_a_tester_reopens_no_closed_run_and_its_dtc_setting_off_still_freezes(db, bus_pair, clock):
    """The run's end closes the fault memory's operation cycle (`FaultMemory.cycle_closed`), a
    flag apart from the UDS DTC setting: after it, a tester's default session (ISO 14229-1: DTC
    setting back on) and ControlDTCSetting(on) leave the memory frozen, so an inverter trip seen
    then stores nothing. Within the run the tester's ControlDTCSetting(off) freezes it, (on)
    releases it."""
    from ecu.common.diagnostics import RunWindow
    from ecu.common.uds.server import UdsServer
    from ecu.common.uds.tables import load_uds_tables

    a, b = bus_pair
    rt = Runtime("MCU_R", b, clock, db, handle_signals=False)
    window = RunWindow(None, 0.5, guard_s=0.1).attach(rt)
    side = McuInputSide(rt, "rear", grace_s=0.05)
    srv = UdsServer("MCU_R", load_uds_tables(), rt.dtc, read_did=lambda spec: 0, write_did=lambda spec, v: None,
                    vehicle_speed=lambda: 0.0, on_reset=lambda: None, comm_control=lambda rx, tx: None)
    vcu, plant = TxLayer(db, a, "VCU"), TxLayer(db, a, "plant")
    inv = side.inverter_dtc

    def ticks(k0, k1, inv_state=1):
        for k in range(k0, k1):
            t = k * 0.01
            vcu.send("VCU_AxleReq_R", {"ReqMode": 1})
            vcu.send("VCU_Status", {"VcuMode": 1})
            plant.send("ESC_WheelSpeeds_R", {"WheelSpeedL": 50.0, "WheelSpeedR": 50.0})
            plant.send("INV_R_Fb", {"InvState": inv_state})
            drain(b, rt.rx, t)
            rt.rx.update(t)
            side.read(t)

    def ask(hexstr, t):
        return srv.handle(bytes.fromhex(hexstr), t).hex().upper()

    ticks(0, 10)                                  # the run: from 0 s to 0.4 s (0.5 s less the guard)
    assert ask("1003", 0.1).startswith("5003") and ask("8502", 0.1) == "C502"
    ticks(10, 15, inv_state=4)                    # tripped while the tester has the DTC setting off
    assert not rt.dtc.is_active(inv) and rt.dtc.get(inv).count == 0
    assert ask("8501", 0.15) == "C501"
    ticks(15, 20, inv_state=4)                    # the DTC setting on again: the trip stores
    assert rt.dtc.is_active(inv) and rt.dtc.get(inv).count == 1
    ticks(20, 45)                                 # it recovers; the run ends at 0.4 s
    assert window.closed and rt.dtc.cycle_closed and not rt.dtc.is_active(inv)
    assert ask("1001", 0.45).startswith("5001") and rt.dtc.setting_enabled    # the tester's flag: on
    assert ask("1003", 0.46).startswith("5003") and ask("8501", 0.46) == "C501"
    ticks(46, 60, inv_state=4)                    # a trip after the run: the memory stays frozen
    assert not rt.dtc.is_active(inv) and rt.dtc.get(inv).count == 1
    assert rt.dtc.cycle_closed and not rt.dtc.recording
