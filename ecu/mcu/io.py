"""MCU input and output sides for one axle (around the pure `McuController.step`).

`McuInputSide` supervises ``VCU_AxleReq_x``, ``ESC_WheelSpeeds_x``,
``INV_x_Fb``, ``INV_x_Fb2`` and ``VCU_Status`` and builds `McuInputs` in SI
units (motor rpm -> rad/s). Loss of the axle request asks for the safe mode
(the controller ramps torque to zero); loss of anything else for degraded.

`McuOutputSide` packs `McuOutputs` into ``MCU_x_InvCmd`` (10 ms) and
``MCU_x_Status`` (20 ms).
"""
from __future__ import annotations

import math

from ecu.common.diagnostics import RxDiag, RxDiagnostics, rx_diag
from ecu.common.fault_reactions import dtc_for_source
from hil_sim.core.dtc_table import dtc_description
from ecu.mcu.state import McuInputs, McuOutputs

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
SENSOR_OK = 0
INVSTATE_DERATED, INVSTATE_TRIPPED = 2, 4     # DBC INV_x_Fb.InvState
AXLE_NAMES = {"front": "F", "rear": "R", "F": "F", "R": "R", "f": "F", "r": "R"}


def axle_letter(axle: str) -> str:
    """``"front"``/``"F"`` -> ``"F"``; ``"rear"``/``"R"`` -> ``"R"``."""
    try:
        return AXLE_NAMES[axle]
    except KeyError:
        raise ValueError(f"axle {axle!r}: expected front or rear") from None


def rx_messages(axle: str) -> tuple[str, ...]:
    a = axle_letter(axle)
    return (f"VCU_AxleReq_{a}", f"ESC_WheelSpeeds_{a}", f"INV_{a}_Fb", f"INV_{a}_Fb2", "VCU_Status")


def tx_messages(axle: str) -> tuple[str, ...]:
    a = axle_letter(axle)
    return (f"MCU_{a}_InvCmd", f"MCU_{a}_Status")


def rx_diagnostics(axle: str) -> list[RxDiag]:
    """The MCU's supervised messages with their DTCs (dbc/eawd_dtc.toml); a lost axle
    request asks for the safe mode, anything else for degraded."""
    a = axle_letter(axle)
    node = f"MCU_{a}"
    return [rx_diag(m, node, "safe" if m.startswith("VCU_AxleReq") else "degraded") for m in rx_messages(a)]


class McuInputSide:
    """Supervised inputs of one MCU -> `McuInputs`."""

    def __init__(self, rt, axle: str, grace_s: float = 0.3) -> None:
        self.rt = rt
        self.axle = axle_letter(axle)
        names = rx_messages(self.axle)
        self._req, self._esc, self._fb, self._fb2, self._vcu = rt.rx.supervise(names)
        self.diagnostics = RxDiagnostics(rt, rx_diagnostics(self.axle), grace_s=grace_s)
        # the inverter reports a derate or a trip in INV_x_Fb.InvState: a DTC and degraded
        self.inverter_dtc = dtc_for_source(f"INV_{self.axle}_Fb.InvState", f"MCU_{self.axle}")
        rt.dtc.define(self.inverter_dtc, dtc_description(self.inverter_dtc))

    def read(self, now_s: float) -> McuInputs:
        """The inputs of one control step at ``now_s`` (also updates DTCs and modes)."""
        self.diagnostics.update(now_s)
        inp = McuInputs(t_s=now_s)

        s = self._req.signals
        inp.req_valid = self._req.valid
        inp.req_mode = int(s["ReqMode"])
        inp.trac_force_target_n = float(s["TracForceTarget"])
        inp.tv_force_target_n = float(s["TvForceTarget"])
        inp.trac_torque_limit_nm = float(s["TracTorqueLimit"])
        inp.tv_enable = bool(s["TvEnable"])
        inp.speed_hold = bool(s["SpeedHold"])

        s = self._esc.signals
        inp.wheel_speed_l_rad_s = float(s["WheelSpeedL"])
        inp.wheel_speed_r_rad_s = float(s["WheelSpeedR"])
        inp.esc_valid = self._esc.valid and int(s["EscStatus"]) == SENSOR_OK

        s = self._fb.signals
        inp.trac_torque_act_nm = float(s["TracTorqueAct"])
        inp.tv_torque_act_nm = float(s["TvTorqueAct"])
        inp.trac_speed_rad_s = float(s["TracSpeed"]) * RPM_TO_RAD_S
        inp.inv_state = int(s["InvState"])
        inp.tv_speed_rad_s = float(self._fb2.signals["TvSpeed"]) * RPM_TO_RAD_S
        inp.inv_valid = self._fb.valid and self._fb2.valid
        inv_fault = self._fb.valid and inp.inv_state in (INVSTATE_DERATED, INVSTATE_TRIPPED)
        if self.rt.dtc.is_active(self.inverter_dtc) != inv_fault:
            self.rt.dtc.set(self.inverter_dtc, inv_fault, now_s)
            self.rt.mode.request("inverter_fault", "degraded", inv_fault, now_s)

        s = self._vcu.signals
        inp.vx_est_m_s = float(s["VxEst"])
        inp.vx_valid = self._vcu.valid
        return inp


def inv_cmd_signals(out: McuOutputs) -> dict:
    """``MCU_x_InvCmd`` signals."""
    return {
        "InvMode": int(out.inv_mode),
        "TracTorqueCmd": out.trac_torque_cmd_nm,
        "TvTorqueCmd": out.tv_torque_cmd_nm,
    }


def status_signals(out: McuOutputs, dtc_count: int = 0) -> dict:
    """``MCU_x_Status`` signals (StatusCounter is filled by the TX layer)."""
    return {
        "McuMode": int(out.mcu_mode),
        "ReqValid": bool(out.req_valid),
        "RampActive": bool(out.ramp_active),
        "TorqueLimited": bool(out.torque_limited),
        "InvFault": bool(out.inv_fault),
        "FbValid": bool(out.fb_valid),
        "DtcCount": min(int(dtc_count), 15),
        "TracForceEst": out.trac_force_est_n,
        "TvForceEst": out.tv_force_est_n,
        "AvailTracTorque": out.avail_trac_torque_nm,
    }


class McuOutputSide:
    """`McuOutputs` -> the MCU's frames."""

    def __init__(self, rt, axle: str) -> None:
        self.rt = rt
        self.axle = axle_letter(axle)
        self.inv_cmd, self.status = tx_messages(self.axle)
        rt.tx.declare((self.inv_cmd, self.status))

    def send_inverter_command(self, out: McuOutputs) -> None:
        self.rt.tx.send(self.inv_cmd, inv_cmd_signals(out))

    def send_status(self, out: McuOutputs) -> None:
        self.rt.tx.send(self.status, status_signals(out, self.rt.dtc.count_active()))
