"""VCU input and output sides (the I/O around the pure `VcuController.step`).

`VcuInputSide` declares the messages the VCU supervises (openpilot's
``get_can_parser`` idea: RX supervision follows from the declaration) and
turns their validated physical values into `VcuInputs` in SI units: steering
wheel degrees -> rad, deg/s -> rad/s, motor rpm -> rad/s. A signal group is
valid when its message passes RX supervision and the sender reports its
status OK. Lost or corrupt messages become DTCs and mode requests
(`ecu.common.diagnostics`).

`VcuOutputSide` packs `VcuOutputs` into ``VCU_AxleReq_F/R`` (10 ms) and
``VCU_Status``, ``VCU_Lateral``, ``VCU_Long`` (20 ms); counters and CRCs are
filled in by the TX layer. The ``*_signals`` functions are the pure packing
(tested by round trip).
"""
from __future__ import annotations

import math

from ecu.common.diagnostics import RxDiagnostics, rx_diag
from ecu.vcu.state import AXLES, AxleRequest, VcuInputs, VcuOutputs

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
SENSOR_OK = 0

RX_MESSAGES = ("APP_Pedal", "SAS_Data", "IMU_Data", "ESC_WheelSpeeds_F", "ESC_WheelSpeeds_R",
               "INV_F_Fb", "INV_R_Fb", "MCU_F_Status", "MCU_R_Status")
AXLE_REQ = {a: f"VCU_AxleReq_{a}" for a in AXLES}
STATUS_MESSAGES = ("VCU_Status", "VCU_Lateral", "VCU_Long")
TX_MESSAGES = tuple(AXLE_REQ.values()) + STATUS_MESSAGES

RX_DIAGNOSTICS = [rx_diag(m, "VCU") for m in RX_MESSAGES]   # codes: dbc/eawd_dtc.toml

# both axles silent (no MCU status or no inverter feedback from either): safe
RX_GROUPS = {
    "both_mcus_lost": (("MCU_F_Status", "MCU_R_Status"), "safe"),
    "both_inverters_lost": (("INV_F_Fb", "INV_R_Fb"), "safe"),
}


# sensor -> (its plausibility DTC in dbc/eawd_dtc.toml, what the VCU stops using)
PLAUSIBILITY_DTCS = {"yaw_rate": "C0196", "ay": "C0186", "steering_wheel_angle": "C0455", "pedal": "P2138",
                     "wheel_speed_fl": "C0035", "wheel_speed_fr": "C0040", "wheel_speed_rl": "C0045",
                     "wheel_speed_rr": "C0050"}
# (sensor, axle) of the wheel-speed faults, and each sensor's mode reason, built once
_WHEEL_FAULTS = (("wheel_speed_fl", "F"), ("wheel_speed_fr", "F"), ("wheel_speed_rl", "R"), ("wheel_speed_rr", "R"))
_PLAUSIBILITY_REASON = {sensor: f"plausibility_{sensor}" for sensor in PLAUSIBILITY_DTCS}


class VcuInputSide:
    """Supervised VCU inputs -> `VcuInputs`; with a ``cal`` (`Calibration` with a
    ``[plausibility]`` section) also the sensor plausibility (`ecu.vcu.plausibility`):
    an implausible sensor is a DTC, a degraded mode and an input the VCU no longer uses
    (IMU -> lateral control inhibited, steering -> inhibited, a wheel -> its axle's wheel
    speeds, the pedal -> demand ramps to 0). ``vx_ref_m_s``: the VCU's latest speed
    estimate, set by the process after each step."""

    def __init__(self, rt, grace_s: float = 0.3, cal=None) -> None:
        self.rt = rt
        self._m = dict(zip(RX_MESSAGES, rt.rx.supervise(RX_MESSAGES)))
        m = self._m
        # per axle: (axle, its inverter feedback, its MCU status, its wheel speeds), looked up once
        self._axles = tuple((a, m[f"INV_{a}_Fb"], m[f"MCU_{a}_Status"], m[f"ESC_WheelSpeeds_{a}"])
                            for a in AXLES)
        self.diagnostics = RxDiagnostics(rt, RX_DIAGNOSTICS, grace_s=grace_s, groups=RX_GROUPS)
        self.vx_ref_m_s = 0.0
        self._esc_rx = {a: 0 for a in AXLES}   # ESC_WheelSpeeds_x frames used at the last read (esc_fresh)
        self.plausibility = None
        if cal is not None and cal.plausibility is not None:
            from ecu.vcu.plausibility import Plausibility, PlausibilityInputs

            self._inputs_cls = PlausibilityInputs
            from hil_sim.core.dtc_table import dtc_description

            db = rt.db
            scale = lambda msg, sig: db.get_message_by_name(msg).get_signal_by_name(sig).scale  # noqa: E731
            res = {"yaw_rate": scale("IMU_Data", "YawRate"), "ay": scale("IMU_Data", "Ay"),
                   "steering_wheel_angle": math.radians(scale("SAS_Data", "SteeringWheelAngle")),
                   "pedal": scale("APP_Pedal", "PedalPosition"),
                   "wheel": scale("ESC_WheelSpeeds_F", "WheelSpeedL")}
            self.plausibility = Plausibility(cal.plausibility, cal.vehicle.wheel_radius_m, cal.vehicle.track_m,
                                             res, cal.tasks.vcu_period_s, vehicle=cal.vehicle)
            for code in PLAUSIBILITY_DTCS.values():
                rt.dtc.define(code, dtc_description(code))
        self._tested_codes: tuple = ()     # the DTCs of the sensors checked so far (a new tuple when more)

    def read(self, now_s: float) -> VcuInputs:
        """The inputs of one control step at ``now_s`` (also updates DTCs and modes)."""
        self.diagnostics.update(now_s)
        m = self._m
        inp = VcuInputs(t_s=now_s)

        app = m["APP_Pedal"]
        s = app.signals
        inp.pedal_pct = float(s["PedalPosition"])
        inp.pedal_valid = app.valid and int(s["AppStatus"]) == SENSOR_OK

        sas = m["SAS_Data"]
        s = sas.signals
        inp.steering_wheel_angle_rad = math.radians(s["SteeringWheelAngle"])
        inp.steering_wheel_rate_rad_s = math.radians(s["SteeringWheelRate"])
        inp.sas_valid = sas.valid and int(s["SasStatus"]) == SENSOR_OK

        imu = m["IMU_Data"]
        s = imu.signals
        inp.ax_m_s2 = float(s["Ax"])
        inp.ay_m_s2 = float(s["Ay"])
        inp.yaw_rate_rad_s = float(s["YawRate"])
        inp.imu_valid = imu.valid and int(s["ImuStatus"]) == SENSOR_OK

        axle = inp.axle
        for a, inv, mcu, esc in self._axles:
            fb = axle[a]
            s = inv.signals
            fb.trac_torque_act_nm = float(s["TracTorqueAct"])
            fb.tv_torque_act_nm = float(s["TvTorqueAct"])
            fb.trac_speed_rad_s = float(s["TracSpeed"]) * RPM_TO_RAD_S
            fb.inv_state = int(s["InvState"])
            fb.inv_valid = inv.valid
            s = mcu.signals
            fb.mcu_mode = int(s["McuMode"])
            fb.avail_trac_torque_nm = float(s["AvailTracTorque"])
            fb.mcu_valid = mcu.valid
            s = esc.signals
            fb.wheel_speed_l_rad_s = float(s["WheelSpeedL"])
            fb.wheel_speed_r_rad_s = float(s["WheelSpeedR"])
            fb.esc_valid = esc.valid and int(s["EscStatus"]) == SENSOR_OK
            fb.esc_fresh = esc.rx_count != self._esc_rx[a]
            self._esc_rx[a] = esc.rx_count
        if self.plausibility is not None:
            self._plausibility(inp, now_s)
        return inp

    def _plausibility(self, inp: VcuInputs, now_s: float) -> None:
        fb = inp.axle
        p = self._inputs_cls(
            t_s=now_s, vx_m_s=self.vx_ref_m_s, yaw_rate_rad_s=inp.yaw_rate_rad_s, ay_m_s2=inp.ay_m_s2,
            steering_wheel_angle_rad=inp.steering_wheel_angle_rad, pedal_pct=inp.pedal_pct,
            wheel_rad_s={"fl": fb["F"].wheel_speed_l_rad_s, "fr": fb["F"].wheel_speed_r_rad_s,
                         "rl": fb["R"].wheel_speed_l_rad_s, "rr": fb["R"].wheel_speed_r_rad_s},
            axle_torque_nm={a: fb[a].trac_torque_act_nm for a in AXLES},
            axle_tv_torque_nm={a: fb[a].tv_torque_act_nm for a in AXLES},
            imu_valid=inp.imu_valid, sas_valid=inp.sas_valid, pedal_valid=inp.pedal_valid,
            esc_valid={a: fb[a].esc_valid for a in AXLES})
        faults = self.plausibility.step(p)
        dtc, mode = self.rt.dtc, self.rt.mode
        tested = self.plausibility.tested
        if len(tested) != len(self._tested_codes):
            self._tested_codes = tuple(PLAUSIBILITY_DTCS[s] for s in sorted(tested))
        if self._tested_codes and dtc.untested:     # their test results this cycle (ISO 14229 TNC bits)
            dtc.tests_completed(self._tested_codes, now_s)
        for sensor in faults:
            code = PLAUSIBILITY_DTCS[sensor]
            if not dtc.is_active(code):
                dtc.set(code, True, now_s)
                mode.request(_PLAUSIBILITY_REASON[sensor], "degraded", True, now_s)
        if "yaw_rate" in faults or "ay" in faults:
            inp.imu_valid = False
        if "steering_wheel_angle" in faults:
            inp.sas_valid = False
        if "pedal" in faults:
            inp.pedal_valid = False
        for sensor, a in _WHEEL_FAULTS:
            if sensor in faults:
                fb[a].esc_valid = False


def axle_request_signals(req: AxleRequest) -> dict:
    """``VCU_AxleReq_x`` signals of one axle request."""
    return {
        "ReqMode": int(req.req_mode),
        "TracForceTarget": req.trac_force_target_n,
        "TvForceTarget": req.tv_force_target_n,
        "TracTorqueLimit": req.trac_torque_limit_nm,
        "TvEnable": bool(req.tv_enable),
        "SpeedHold": bool(req.speed_hold),
    }


def status_signals(out: VcuOutputs) -> dict:
    """``VCU_Status`` signals (StatusCounter is filled by the TX layer)."""
    return {
        "VcuMode": int(out.vcu_mode),
        "LatCtrlState": int(out.lat_ctrl_state),
        "LatController": int(out.lat_controller),
        "SlipCtrlActive": bool(out.slip_ctrl_active),
        "FxAdjActive": bool(out.fx_adj_active),
        "YawRefLimited": bool(out.yaw_ref_limited),
        "AxleAvailF": bool(out.axle_avail_f),
        "AxleAvailR": bool(out.axle_avail_r),
        "VxEst": out.vx_est_m_s,
        "VyEst": out.vy_est_m_s,
        "FxEst": out.fx_est_n,
    }


def lateral_signals(out: VcuOutputs, dtc_count: int = 0) -> dict:
    """``VCU_Lateral`` signals; SolveIterCount is the solver's iteration count (no time: see the DBC)."""
    return {
        "YawRateRef": out.yaw_rate_ref_rad_s,
        "MzCmd": out.mz_cmd_nm,
        "SteerAngleFront": out.steer_angle_front_rad,
        "SolveIterCount": min(int(out.solve_iterations), 255),
        "SolveStatus": int(out.solve_status),
        "DtcCount": min(int(dtc_count), 31),
    }


def long_signals(out: VcuOutputs) -> dict:
    """``VCU_Long`` signals."""
    return {
        "FxTarget": out.fx_target_n,
        "FrontShare": out.front_share,
        "FxAdjFactorF": out.fx_adj_factor["F"],
        "FxAdjFactorR": out.fx_adj_factor["R"],
        "SlipAdjFactorF": out.slip_adj_factor["F"],
        "SlipAdjFactorR": out.slip_adj_factor["R"],
        "SlipEstMax": out.slip_est_max,
    }


class VcuOutputSide:
    """`VcuOutputs` -> the VCU's frames."""

    def __init__(self, rt) -> None:
        self.rt = rt
        rt.tx.declare(TX_MESSAGES)

    def send_axle_requests(self, out: VcuOutputs) -> None:
        """The 10 ms axle requests (front first)."""
        tx = self.rt.tx
        for a in AXLES:
            tx.send(AXLE_REQ[a], axle_request_signals(out.axle[a]))

    def send_status(self, out: VcuOutputs) -> None:
        """The 20 ms status, lateral and longitudinal messages."""
        tx = self.rt.tx
        tx.send("VCU_Status", status_signals(out))
        tx.send("VCU_Lateral", lateral_signals(out, self.rt.dtc.count_active()))
        tx.send("VCU_Long", long_signals(out))
