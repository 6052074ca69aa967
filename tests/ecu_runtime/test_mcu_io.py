"""MCU I/O sides: McuOutputs -> frames -> decode; request/feedback frames -> McuInputs."""
from __future__ import annotations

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

    def tick(t, vehicle=True, vcu_on=True):
        if vcu_on:
            vcu.send("VCU_AxleReq_R", {"ReqMode": 1})
            vcu.send("VCU_Status", {"VcuMode": 1})
        if vehicle:
            plant.send("ESC_WheelSpeeds_R", {"WheelSpeedL": 50.0, "WheelSpeedR": 50.0})
            plant.send("INV_R_Fb", {"InvState": 1})
        drain(b, rt.rx, t)
        rt.rx.update(t)
        side.read(t)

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
    assert rt.mode.frozen and rt.dtc.setting_enabled is False
