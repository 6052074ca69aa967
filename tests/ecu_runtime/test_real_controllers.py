"""The MCU process with the real `McuController` on a fake clock (the VCU's takes seconds to
build, so the VCU process is covered with a stand-in in test_processes.py)."""
from __future__ import annotations

from hil_sim.core.tx import TxLayer
from ecu.common.runtime import Runtime
from ecu.control import calibration
from ecu.mcu import control


def test_mcu_runs_and_ramps_to_zero_when_request_lost(db, bus_pair, clock):
    from ecu.mcu.process import McuProcess

    a, b = bus_pair
    rt = Runtime("MCU_F", b, clock, db, handle_signals=False)
    ctl = control.McuController(calibration.load_calibration(), "F")
    proc = McuProcess(rt, ctl, "front", grace_s=0.05)
    vcu, plant = TxLayer(db, a, "VCU"), TxLayer(db, a, "plant")
    sending = {"req": True}

    def world(t):
        if sending["req"]:
            vcu.send("VCU_AxleReq_F", {"ReqMode": 1, "TracForceTarget": 1500.0,
                                       "TracTorqueLimit": 200, "TvEnable": True})
        vcu.send("VCU_Status", {"VcuMode": 1, "VxEst": 10.0})
        plant.send("ESC_WheelSpeeds_F", {"WheelSpeedL": 30.0, "WheelSpeedR": 30.0})
        plant.send("INV_F_Fb", {"InvState": 1, "TracSpeed": 3000})
        plant.send("INV_F_Fb2", {"TvSpeed": 0})

    rt.every(0.010, world, name="world")
    rt.run(until_s=0.5)
    assert proc.last_inputs.req_valid and proc.last_out.mcu_mode == 1
    torque = abs(proc.last_out.trac_torque_cmd_nm)     # a static world: any direction
    assert torque > 1.0
    sending["req"] = False
    cmds = []
    rt.every(0.005, lambda t: cmds.append(proc.last_out.trac_torque_cmd_nm), offset_s=0.505,
             name="probe")
    rt.run(until_s=1.5)
    assert rt.mode.mode == "safe" and rt.dtc.is_active("U0100")
    assert proc.last_out.mcu_mode == 3 and abs(proc.last_out.trac_torque_cmd_nm) < 1e-6
    steps = [abs(x - y) for x, y in zip(cmds, cmds[1:])]
    assert max(steps) < 0.5 * torque          # ramped, never stepped to zero
