"""VCU I/O sides: VcuOutputs -> frames -> decode equals values within resolution;
sensor frames -> VcuInputs in SI units; supervision -> DTCs and modes."""
from __future__ import annotations

import math

import pytest

from ecu.common.runtime import Runtime
from ecu.vcu.io import RX_MESSAGES, VcuInputSide, VcuOutputSide
from ecu.vcu.state import VcuOutputs

from .conftest import drain


def _outputs() -> VcuOutputs:
    out = VcuOutputs()
    out.axle["F"].req_mode = 1
    out.axle["F"].trac_force_target_n = 1234.5
    out.axle["F"].tv_force_target_n = -456.25
    out.axle["F"].trac_torque_limit_nm = 180.0
    out.axle["F"].tv_enable = True
    out.axle["R"].req_mode = 2
    out.axle["R"].trac_force_target_n = -800.0
    out.axle["R"].tv_force_target_n = 77.75
    out.axle["R"].trac_torque_limit_nm = 90.0
    out.axle["R"].speed_hold = True
    out.vcu_mode, out.lat_ctrl_state, out.lat_controller = 2, 1, 3
    out.slip_ctrl_active, out.fx_adj_active, out.yaw_ref_limited = True, False, True
    out.axle_avail_f, out.axle_avail_r = True, False
    out.vx_est_m_s, out.vy_est_m_s, out.fx_est_n = 33.33, -0.456, 2500.0
    out.yaw_rate_ref_rad_s, out.mz_cmd_nm, out.steer_angle_front_rad = 0.1234, -1500.0, 0.0321
    out.solve_iterations, out.solve_status = 2, 1
    out.fx_target_n, out.front_share = 3000.0, 0.42
    out.fx_adj_factor = {"F": 1.12, "R": 0.95}
    out.slip_adj_factor = {"F": 0.8, "R": 1.0}
    out.slip_est_max = 0.12
    return out


def test_outputs_round_trip(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("VCU", a, clock, db, handle_signals=False)
    rt.dtc.set("U0125", True, 0.0)
    side = VcuOutputSide(rt)
    out = _outputs()
    side.send_axle_requests(out)
    side.send_status(out)
    frames = {}
    while (m := b.recv(timeout=0)) is not None:
        frames[db.get_message_by_frame_id(m.arbitration_id).name] = db.decode_message(
            m.arbitration_id, m.data, decode_choices=False)
    assert list(frames) == ["VCU_AxleReq_F", "VCU_AxleReq_R", "VCU_Status", "VCU_Lateral", "VCU_Long"]
    for a_, f in (("F", frames["VCU_AxleReq_F"]), ("R", frames["VCU_AxleReq_R"])):
        req = out.axle[a_]
        assert f["ReqMode"] == req.req_mode
        assert f["TracForceTarget"] == pytest.approx(req.trac_force_target_n, abs=0.25)
        assert f["TvForceTarget"] == pytest.approx(req.tv_force_target_n, abs=0.125)
        assert f["TracTorqueLimit"] == pytest.approx(req.trac_torque_limit_nm, abs=0.5)
        assert f["TvEnable"] == req.tv_enable and f["SpeedHold"] == req.speed_hold
    st = frames["VCU_Status"]
    assert (st["VcuMode"], st["LatCtrlState"], st["LatController"]) == (2, 1, 3)
    assert (st["SlipCtrlActive"], st["FxAdjActive"], st["YawRefLimited"]) == (1, 0, 1)
    assert (st["AxleAvailF"], st["AxleAvailR"]) == (1, 0)
    assert st["VxEst"] == pytest.approx(33.33, abs=0.005)
    assert st["VyEst"] == pytest.approx(-0.456, abs=0.0005)
    assert st["FxEst"] == pytest.approx(2500.0, abs=0.5)
    lat = frames["VCU_Lateral"]
    assert lat["YawRateRef"] == pytest.approx(0.1234, abs=0.00005)
    assert lat["MzCmd"] == pytest.approx(-1500.0, abs=0.5)
    assert lat["SteerAngleFront"] == pytest.approx(0.0321, abs=0.00005)
    assert lat["SolveIterCount"] == 2                                         # iterations, no time
    assert lat["SolveStatus"] == 1 and lat["DtcCount"] == 1
    lo = frames["VCU_Long"]
    assert lo["FxTarget"] == pytest.approx(3000.0, abs=0.5)
    assert lo["FrontShare"] == pytest.approx(0.42, abs=0.0025)
    assert lo["FxAdjFactorF"] == pytest.approx(1.12, abs=0.005)
    assert lo["FxAdjFactorR"] == pytest.approx(0.95, abs=0.005)
    assert lo["SlipAdjFactorF"] == pytest.approx(0.8, abs=0.0025)
    assert lo["SlipAdjFactorR"] == pytest.approx(1.0, abs=0.0025)
    assert lo["SlipEstMax"] == pytest.approx(0.12, abs=0.01)


def _send_sensors(tx, **over):
    values = {
        "APP_Pedal": {"PedalPosition": 42.3},
        "SAS_Data": {"SteeringWheelAngle": 90.0, "SteeringWheelRate": -180.0},
        "IMU_Data": {"Ax": 1.5, "Ay": -2.25, "YawRate": 0.2},
        "ESC_WheelSpeeds_F": {"WheelSpeedL": 80.12, "WheelSpeedR": 80.34},
        "ESC_WheelSpeeds_R": {"WheelSpeedL": 79.5, "WheelSpeedR": 79.75},
        "INV_F_Fb": {"InvState": 1, "TracTorqueAct": 55.5, "TvTorqueAct": -3.25, "TracSpeed": 6000},
        "INV_R_Fb": {"InvState": 2, "TracTorqueAct": 44.0, "TvTorqueAct": 1.5, "TracSpeed": -3000},
        "MCU_F_Status": {"McuMode": 1, "AvailTracTorque": 200},
        "MCU_R_Status": {"McuMode": 2, "AvailTracTorque": 150},
    }
    for name, sig in values.items():
        if name in over:
            if over[name] is None:
                continue
            sig = {**sig, **over[name]}
        tx.send(name, sig)


def test_inputs_in_si(db, bus_pair, clock):
    from hil_sim.core.tx import TxLayer

    a, b = bus_pair
    rt = Runtime("VCU", b, clock, db, handle_signals=False)
    side = VcuInputSide(rt)
    assert [m.name for m in rt.rx.messages()] == list(RX_MESSAGES)
    tx = TxLayer(db, a, "plant")
    _send_sensors(tx)
    drain(b, rt.rx, 0.0)
    inp = side.read(0.0)
    assert inp.pedal_pct == pytest.approx(42.3, abs=0.05) and inp.pedal_valid
    assert inp.steering_wheel_angle_rad == pytest.approx(math.pi / 2, abs=1e-3)
    assert inp.steering_wheel_rate_rad_s == pytest.approx(-math.pi, abs=1e-3)
    assert inp.sas_valid and inp.imu_valid
    assert (inp.ax_m_s2, inp.ay_m_s2, inp.yaw_rate_rad_s) == pytest.approx((1.5, -2.25, 0.2), abs=1e-3)
    f, r = inp.axle["F"], inp.axle["R"]
    assert f.trac_speed_rad_s == pytest.approx(6000 * 2 * math.pi / 60)
    assert r.trac_speed_rad_s == pytest.approx(-3000 * 2 * math.pi / 60)
    assert f.trac_torque_act_nm == pytest.approx(55.5) and f.tv_torque_act_nm == pytest.approx(-3.25)
    assert (r.inv_state, r.mcu_mode, r.avail_trac_torque_nm) == (2, 2, 150)
    assert f.wheel_speed_l_rad_s == pytest.approx(80.12, abs=0.005)
    assert all(x.inv_valid and x.mcu_valid and x.esc_valid for x in (f, r))
    assert rt.dtc.active() == [] and rt.mode.mode == "normal"


def _side_with_sensors(db, bus_pair, clock):
    """A VCU input side whose RX layer has taken one frame of every sensor at t = 0; the
    plant's TX layer and the VCU's bus end to send more."""
    from hil_sim.core.tx import TxLayer

    a, b = bus_pair
    rt = Runtime("VCU", b, clock, db, handle_signals=False)
    side = VcuInputSide(rt)                 # before the frames: it sets up the RX supervision
    tx = TxLayer(db, a, "plant")
    _send_sensors(tx)
    drain(b, rt.rx, 0.0)
    return side, tx, b, rt


def test_esc_fresh_marks_a_held_wheel_speed_sample(db, bus_pair, clock):
    """AxleFeedback.esc_fresh: a new ESC_WheelSpeeds_x frame since the last read (the VCU's seen
    noise takes fresh samples only); a read with no new frame of that axle holds the old sample."""
    side, tx, b, rt = _side_with_sensors(db, bus_pair, clock)
    inp = side.read(0.0)
    assert inp.axle["F"].esc_fresh and inp.axle["R"].esc_fresh
    inp = side.read(0.01)                                   # no frame since: both held
    assert not inp.axle["F"].esc_fresh and not inp.axle["R"].esc_fresh
    tx.send("ESC_WheelSpeeds_R", {"WheelSpeedL": 79.5, "WheelSpeedR": 79.75})   # same values, a new frame
    drain(b, rt.rx, 0.01)
    inp = side.read(0.01)
    assert not inp.axle["F"].esc_fresh and inp.axle["R"].esc_fresh


def test_esc_fresh_counts_usable_frames_only(db, bus_pair, clock):
    """esc_fresh follows the RX layer's usable frames: the same ESC_WheelSpeeds_R frame again (its
    AliveCounter repeated, E2E REPEATED) is no new sample, and every frame across the 4-bit
    counter's wrap (0..14) is one."""
    side, tx, b, rt = _side_with_sensors(db, bus_pair, clock)
    side.read(0.0)
    fresh = []
    for k in range(1, 21):                                  # 20 frames: the counter wraps once
        t = 0.01 * k
        tx.send("ESC_WheelSpeeds_R", {"WheelSpeedL": 79.5, "WheelSpeedR": 79.75})
        msg = b.recv(timeout=0)
        rt.rx.on_frame(msg, t)
        fresh.append(side.read(t).axle["R"].esc_fresh)
        if k == 5:                                          # the same frame once more
            rt.rx.on_frame(msg, t + 0.005)
            assert not side.read(t + 0.005).axle["R"].esc_fresh
    assert all(fresh)
    assert rt.rx.get("ESC_WheelSpeeds_R").errors["repeated"] == 1


def test_sensor_status_fault_and_lost_imu(db, bus_pair, clock):
    from hil_sim.core.tx import TxLayer

    a, b = bus_pair
    rt = Runtime("VCU", b, clock, db, handle_signals=False)
    side = VcuInputSide(rt, grace_s=0.1)
    tx = TxLayer(db, a, "plant")
    t = 0.0
    for k in range(10):                      # 100 ms, IMU silent from 50 ms on, SAS reports Fault
        t = k * 0.01
        _send_sensors(tx, SAS_Data={"SasStatus": 2}, IMU_Data=None if k >= 5 else {})
        drain(b, rt.rx, t)
        rt.rx.update(t)
        inp = side.read(t)
    assert not inp.sas_valid                 # message fine, sender says Fault
    assert not inp.imu_valid
    assert rt.rx.get("IMU_Data").status == "timeout"
    assert rt.dtc.active() == ["U0125"]
    assert rt.mode.mode == "degraded" and "IMU_Data" in rt.mode.reasons


def test_plausibility_dtcs_complete_their_tests_as_uds_reports_them(db, bus_pair, clock):
    """ISO 14229-1 status bits of the plausibility DTCs as ReadDTCInformation 0x19 0x02 reports
    them: testNotCompletedThisOperationCycle (0x40) and ...SinceLastClear (0x10) clear once the
    plausibility has checked the sensor on valid input (an IMU that reports a fault is not
    checked: its two codes stay untested); a ClearDiagnosticInformation starts them again (0x50),
    the next clean stretch completes them again."""
    from ecu.common.dtc import TNCSLC, TNCTOC, dtc_number
    from ecu.common.uds.server import UdsServer
    from ecu.common.uds.tables import load_uds_tables
    from ecu.control.calibration import load_calibration
    from ecu.vcu.io import PLAUSIBILITY_DTCS
    from hil_sim.core.tx import TxLayer

    a, b = bus_pair
    rt = Runtime("VCU", b, clock, db, handle_signals=False)
    side = VcuInputSide(rt, grace_s=0.1, cal=load_calibration())
    side.vx_ref_m_s = 20.0                                      # driving straight at 20 m/s
    srv = UdsServer("VCU", load_uds_tables(), rt.dtc, read_did=lambda spec: 0, write_did=lambda spec, v: None,
                    vehicle_speed=lambda: 20.0, on_reset=lambda: None, comm_control=lambda rx, tx: None)
    tx = TxLayer(db, a, "plant")
    w = 20.0 / load_calibration().vehicle.wheel_radius_m
    clean = {"APP_Pedal": {"PedalPosition": 20.0}, "SAS_Data": {"SteeringWheelAngle": 0.0, "SteeringWheelRate": 0.0},
             "IMU_Data": {"Ax": 0.0, "Ay": 0.0, "YawRate": 0.0},
             "ESC_WheelSpeeds_F": {"WheelSpeedL": w, "WheelSpeedR": w},
             "ESC_WheelSpeeds_R": {"WheelSpeedL": w, "WheelSpeedR": w}}

    def drive(k0, k1, **over):
        for k in range(k0, k1):
            t = k * 0.01
            _send_sensors(tx, **{**clean, **over})
            drain(b, rt.rx, t)
            rt.rx.update(t)
            side.read(t)

    def statuses(t):
        rsp = srv.handle(bytes.fromhex("1902FF"), t)
        assert rsp[:2] == b"\x59\x02"
        by_number = {int.from_bytes(rsp[i:i + 3], "big"): rsp[i + 3] for i in range(3, len(rsp), 4)}
        return {sensor: by_number.get(dtc_number(code), 0) for sensor, code in PLAUSIBILITY_DTCS.items()}

    not_completed = TNCSLC | TNCTOC
    assert set(statuses(0.0).values()) == {not_completed}      # 0x50: nothing checked yet
    drive(0, 50, IMU_Data={"ImuStatus": 2})                     # 0.5 s, the IMU reports a fault
    st = statuses(0.5)
    assert st["yaw_rate"] == st["ay"] == not_completed
    assert all(st[s] == 0 for s in PLAUSIBILITY_DTCS if s not in ("yaw_rate", "ay")), st
    drive(50, 100)                                              # the IMU is fine again
    assert set(statuses(1.0).values()) == {0}, statuses(1.0)
    assert rt.dtc.active() == []
    assert srv.handle(bytes.fromhex("14FFFFFF"), 1.0) == bytes.fromhex("7F1478")
    assert srv.poll(1.0 + srv.erase_s) == [b"\x54"]
    assert set(statuses(1.0 + srv.erase_s).values()) == {not_completed}    # cleared: untested again
    drive(101, 120)
    assert set(statuses(1.2).values()) == {0}
