"""MCU control step of one axle: `McuController(cal, axle).step(McuInputs) -> McuOutputs`.

Pure (no I/O, no clock); one call per 10 ms MCU task. Motor-level control as
chapters 4-5: traction-motor WOSA (4.15)-(4.24) (`ecu.control.motor_trac`) on
the VCU's TracForceTarget, TV-motor WOSA (5.24)-(5.42) (`ecu.control.motor_tv`)
on TvForceTarget when TvEnable, both with torque, power/speed and rate limits.

Mode logic (docs/design.md §5 "ECU runtime": an MCU that loses its commands ramps
torque to zero, never steps):

- request invalid (timeout, CRC, counter: ``req_valid`` False) or ReqMode
  Safe: both torques ramp to zero at ``[mcu] trac_ramp_down_nm_s`` /
  ``tv_ramp_down_nm_s``; RampActive while ramping; InvMode RampDown, then
  Safe; McuMode Safe. ReqMode Standby ramps the same way to InvMode Standby.
  Before the first valid request: McuMode Init, zero torque.
- inverter feedback invalid or inverter Tripped: InvFault, McuMode Degraded,
  torques ramp to zero (the motor speed needed by the observer and the power
  limit is unknown).
- wheel speeds (ESC) invalid: McuMode Degraded; the traction torque is the
  static feed-forward tau = n r F (no dynamic compensation), the TV torque the
  static feed-forward tau_TV = r F_TV / g_TV (the TV gear, 20 N m -> 3636 N), so
  the VCU's yaw control, which needs no wheel speeds, keeps its actuator (with the
  TV ramped out instead the car was TV-less: |beta| 9.6 deg on dlc-low-mu with
  busoff:ESC, against 2.0 deg clean).
- measurements arrive every 10 ms (ESC, INV_x_Fb) or 100 ms (TvSpeed), the
  task runs every 10 ms: a `FreshnessDetector` per channel tells the
  observers which values are new; held values are not corrected on again.
- SpeedHold: the traction loop holds the mean wheel speed latched when
  SpeedHold rose, with a PI on the wheel ground-speed error giving the force
  target for the WOSA (lateral tests, section 5.6); TV as usual.
"""
from __future__ import annotations

from ecu.control.calibration import Calibration
from ecu.control.motor_common import FreshnessDetector, period_steps
from ecu.control.motor_trac import TractionMotorController
from ecu.control.motor_tv import TvMotorController
from ecu.mcu.state import McuInputs, McuOutputs

REQ_STANDBY, REQ_NORMAL, REQ_DEGRADED, REQ_SAFE = 0, 1, 2, 3
INV_STANDBY, INV_TORQUE, INV_RAMPDOWN, INV_SAFE = 0, 1, 2, 3
MCU_INIT, MCU_NORMAL, MCU_DEGRADED, MCU_SAFE = 0, 1, 2, 3
INVSTATE_TRIPPED = 4


def _towards_zero(x: float, step: float) -> float:
    if x > step:
        return x - step
    if x < -step:
        return x + step
    return 0.0


class McuController:
    def __init__(self, cal: Calibration, axle: str):
        if axle not in ("F", "R"):
            raise ValueError(f"axle must be 'F' or 'R', got {axle!r}")
        self.cal = cal
        self.axle = axle
        self.ts_s = cal.tasks.mcu_period_s
        self.n = cal.drivetrain.sun_to_carrier
        self.r_w = cal.vehicle.wheel_radius_m
        self.trac = TractionMotorController(cal, self.ts_s)
        self.tv = TvMotorController(cal, axle, self.ts_s)
        c = cal.mcu
        self.fresh_wheel = FreshnessDetector(period_steps(c.wheel_speed_period_s, self.ts_s))
        self.fresh_trac = FreshnessDetector(period_steps(c.trac_speed_period_s, self.ts_s))
        self.fresh_tv = FreshnessDetector(period_steps(c.tv_speed_period_s, self.ts_s))
        self.reset()

    def reset(self) -> None:
        self.trac.reset()
        self.tv.reset()
        for f in (self.fresh_wheel, self.fresh_trac, self.fresh_tv):
            f.reset()
        self._fresh = (True, True, True)
        self.trac_cmd_nm = 0.0
        self.tv_cmd_nm = 0.0
        self.seen_valid_request = False
        self.hold_active = False
        self.hold_speed_rad_s = 0.0
        self.hold_integral_m = 0.0

    # -- pieces ----------------------------------------------------------
    def _speed_hold_force(self, inp: McuInputs) -> float:
        c = self.cal.mcu
        w_mean = 0.5 * (inp.wheel_speed_l_rad_s + inp.wheel_speed_r_rad_s)
        if not self.hold_active:
            self.hold_active = True
            self.hold_speed_rad_s = w_mean
            self.hold_integral_m = 0.0
        err_m_s = self.r_w * (self.hold_speed_rad_s - w_mean)
        f = c.speed_hold_kp_n_s_m * err_m_s + c.speed_hold_ki_n_m * self.hold_integral_m
        lim = c.speed_hold_force_limit_n
        if abs(f) < lim or (f > 0) != (err_m_s > 0):          # anti-windup: integrate only off the limit
            self.hold_integral_m += err_m_s * self.ts_s
        return max(-lim, min(lim, f))

    def _ramp(self, inp: McuInputs, track_observers: bool) -> None:
        c = self.cal.mcu
        self.trac_cmd_nm = _towards_zero(self.trac_cmd_nm, c.trac_ramp_down_nm_s * self.ts_s)
        self.tv_cmd_nm = _towards_zero(self.tv_cmd_nm, c.tv_ramp_down_nm_s * self.ts_s)
        if track_observers:
            fw, ft, fv = self._fresh
            self.trac.observe(inp.trac_speed_rad_s, inp.wheel_speed_l_rad_s, inp.wheel_speed_r_rad_s,
                              self._vx(inp), ft, fw)
            self.tv.observe(inp.tv_speed_rad_s, inp.wheel_speed_l_rad_s, inp.wheel_speed_r_rad_s, fv, fw)
        self.trac.commit(self.trac_cmd_nm)
        self.tv.commit(self.tv_cmd_nm)
        self.trac.reference.reset(self.trac.shaft_force_est_n)
        self.tv.reference.reset(self.tv.tv_force_est_n)

    def _vx(self, inp: McuInputs) -> float:
        if inp.vx_valid:
            return inp.vx_est_m_s
        return self.r_w * 0.5 * (inp.wheel_speed_l_rad_s + inp.wheel_speed_r_rad_s)

    # -- the task ----------------------------------------------------------
    def step(self, inp: McuInputs) -> McuOutputs:
        out = McuOutputs(req_valid=inp.req_valid)
        fw = self.fresh_wheel.update((inp.wheel_speed_l_rad_s, inp.wheel_speed_r_rad_s))
        ft = self.fresh_trac.update(inp.trac_speed_rad_s)
        fv = self.fresh_tv.update(inp.tv_speed_rad_s)
        self._fresh = (fw, ft, fv)
        inv_ok = inp.inv_valid and inp.inv_state != INVSTATE_TRIPPED
        out.fb_valid = inp.inv_valid and inp.esc_valid
        out.inv_fault = not inv_ok
        req_ok = inp.req_valid and inp.req_mode in (REQ_NORMAL, REQ_DEGRADED)
        if inp.req_valid:
            self.seen_valid_request = True
        if not inp.speed_hold or not req_ok:
            self.hold_active = False

        if not req_ok or not inv_ok:
            self._ramp(inp, track_observers=inv_ok and inp.esc_valid)
            ramping = self.trac_cmd_nm != 0.0 or self.tv_cmd_nm != 0.0
            out.ramp_active = ramping
            if not self.seen_valid_request:
                out.mcu_mode, out.inv_mode = MCU_INIT, INV_STANDBY
            elif not inp.req_valid or inp.req_mode == REQ_SAFE:
                out.mcu_mode = MCU_SAFE
                out.inv_mode = INV_RAMPDOWN if ramping else INV_SAFE
            elif not inv_ok:
                out.mcu_mode = MCU_DEGRADED
                out.inv_mode = INV_RAMPDOWN if ramping else INV_SAFE
            else:                                              # valid Standby request
                out.mcu_mode = MCU_NORMAL
                out.inv_mode = INV_RAMPDOWN if ramping else INV_STANDBY
        elif not inp.esc_valid:
            # no wheel speeds: static feed-forward through the gears (traction and TV)
            lim = self.trac.limiter
            tau_ff = self.n * self.r_w * inp.trac_force_target_n
            self.trac_cmd_nm = lim.limit(tau_ff, inp.trac_speed_rad_s, inp.trac_torque_limit_nm)
            if inp.tv_enable:
                d = self.cal.drivetrain
                tau_tv = (self.r_w * inp.tv_force_target_n / d.tv_gear_ratio) * d.tv_kinematic_sign   # axle_model's c
                self.tv_cmd_nm = self.tv.limiter.limit(tau_tv, inp.tv_speed_rad_s)
            else:
                self.tv_cmd_nm = _towards_zero(self.tv_cmd_nm, self.cal.mcu.tv_ramp_down_nm_s * self.ts_s)
            self.trac.commit(self.trac_cmd_nm)
            self.tv.commit(self.tv_cmd_nm)
            out.mcu_mode, out.inv_mode = MCU_DEGRADED, INV_TORQUE
            out.torque_limited = lim.limited
            out.ramp_active = self.tv_cmd_nm != 0.0 and not inp.tv_enable
        else:
            force_target = self._speed_hold_force(inp) if inp.speed_hold else inp.trac_force_target_n
            self.trac_cmd_nm = self.trac.step(force_target, inp.trac_speed_rad_s, inp.wheel_speed_l_rad_s,
                                              inp.wheel_speed_r_rad_s, self._vx(inp), inp.trac_torque_limit_nm,
                                              fresh_motor=ft, fresh_wheel=fw)
            if inp.tv_enable:
                self.tv_cmd_nm = self.tv.step(inp.tv_force_target_n, inp.tv_speed_rad_s,
                                              inp.wheel_speed_l_rad_s, inp.wheel_speed_r_rad_s,
                                              fresh_motor=fv, fresh_wheel=fw)
            else:
                self.tv.observe(inp.tv_speed_rad_s, inp.wheel_speed_l_rad_s, inp.wheel_speed_r_rad_s, fv, fw)
                self.tv_cmd_nm = _towards_zero(self.tv_cmd_nm, self.cal.mcu.tv_ramp_down_nm_s * self.ts_s)
                self.tv.commit(self.tv_cmd_nm)
                self.tv.reference.reset(self.tv.tv_force_est_n)
            out.torque_limited = self.trac.torque_limited or (inp.tv_enable and self.tv.torque_limited)
            out.mcu_mode = MCU_NORMAL if inp.req_mode == REQ_NORMAL and inp.inv_state != 2 else MCU_DEGRADED
            out.inv_mode = INV_TORQUE

        out.trac_torque_cmd_nm = self.trac_cmd_nm
        out.tv_torque_cmd_nm = self.tv_cmd_nm
        out.trac_force_est_n = self.trac.tyre_force_est_n
        out.tv_force_est_n = self.tv.tv_force_est_n
        if inv_ok and out.mcu_mode != MCU_SAFE:
            avail = self.trac.limiter.available_nm(inp.trac_speed_rad_s)
            out.avail_trac_torque_nm = max(0.0, min(avail, 255.0))
        else:
            out.avail_trac_torque_nm = 0.0
        return out
