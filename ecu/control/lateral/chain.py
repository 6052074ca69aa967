"""The VCU's lateral chain: VCU inputs -> yaw reference, Vy, Mz, F_TV targets (Fig. 5.8).

One `LateralChain.step` per VCU task period (``[lateral] task_period_s``):

1. front wheel angle delta = steering-wheel angle / steering ratio;
2. yaw-rate reference (5.8), limited by (5.9) when ``options.yaw_ref_limit``
   (`ecu.control.yaw_reference`);
3. Vy from the controller-output observer (5.43)-(5.47) (`vy_observer`);
4. the selected yaw-moment controller (WOSA (5.21), NLMPC (6.15), FLC (6.22),
   SMC (6.33)), |Mz| <= ``mz_max_nm`` (6.17);
5. Mz -> F_TV targets per axle with the fuzzy surface (Fig. 5.12,
   `ecu.control.tv_allocation`), zero when ``options.tv_enable`` is False.

Supervision: lateral control is Active only with a valid steering angle
(``inputs.sas_valid``), a valid IMU (``inputs.imu_valid``) and Vx above
``min_speed_on_m_s`` (off again below ``min_speed_off_m_s``). Otherwise it is
Inhibited: the last moment is ramped to zero over ``mz_ramp_time_s`` (never a
step), the controller is reset, and on re-activation the moment is ramped in
over the same time. With the steering lost but the IMU valid, a side-slip
damper takes over instead of the ramp to zero (``sideslip_damping_nm_s`` > 0):
Mz = K (Ay/Vx - r), the kinematic side-slip rate of the lateral force balance
Ay = Vx (beta' + r), which needs no driver intent; faded in and out over
``mz_ramp_time_s``. ``controller = "off"`` gives state Off and Mz = 0.
Pure: no I/O, no clock (the runtime times the task; the NLMPC reports iterations).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ecu.control.lateral.base import (STATUS_FAILED, STATUS_FALLBACK, STATUS_LATE, STATUS_OK,
                                      LateralController, LateralState)
from ecu.control.lateral.calibration import LateralCalibration, load_lateral_calibration
from ecu.control.lateral.dead_band import StraightDeadBand
from ecu.control.lateral.flc import FlcLateralController
from ecu.control.lateral.smc import SmcLateralController
from ecu.control.lateral.vy_observer import VyObserver
from ecu.control.lateral.wosa import WosaLateralController
from ecu.control.tv_allocation import TvAllocator
from ecu.control.yaw_reference import YawReference
from ecu.vcu.state import VcuInputs, VcuOutputs

# VCU_Status.LatCtrlState / LatController and VCU_Lateral.SolveStatus (DBC value tables).
LAT_STATE_OFF, LAT_STATE_ACTIVE, LAT_STATE_INHIBITED = 0, 1, 2
CONTROLLER_CODES = {"off": 0, "wosa": 1, "nlmpc": 2, "flc": 3, "smc": 4}
SOLVE_NONE, SOLVE_OK, SOLVE_LATE, SOLVE_FAILED, SOLVE_FALLBACK = 0, 1, 2, 3, 4
_STATUS_CODES = {STATUS_OK: SOLVE_OK, STATUS_LATE: SOLVE_LATE, STATUS_FAILED: SOLVE_FAILED,
                 STATUS_FALLBACK: SOLVE_FALLBACK}


@dataclass
class LateralOptions:
    controller: str = "wosa"            # wosa | nlmpc | flc | smc | off
    yaw_ref_limit: bool = False         # (5.9)
    tv_enable: bool = True
    mz_ftv_surface: str = "linear"      # "linear" or a nonlinear surface name ("nonlinear", "deadband")
    yaw_ref_limit_mode: str | None = None   # "ay" | "friction"; None -> calibration


@dataclass
class LateralResult:
    yaw_rate_ref_rad_s: float = 0.0
    mz_cmd_nm: float = 0.0
    tv_force_target_n: dict = field(default_factory=lambda: {"F": 0.0, "R": 0.0})
    vy_est_m_s: float = 0.0
    lat_ctrl_state: int = LAT_STATE_OFF
    yaw_ref_limited: bool = False
    solve_iterations: int = 0
    solve_status: int = SOLVE_NONE
    lat_controller: int = 0
    delta_front_rad: float = 0.0
    fy_est_n: float = 0.0
    tv_enable: bool = False

    def fill_outputs(self, out: VcuOutputs) -> VcuOutputs:
        """Copy the lateral fields into the VCU's outputs (VCU_Status, VCU_Lateral, VCU_AxleReq_x)."""
        out.lat_ctrl_state = self.lat_ctrl_state
        out.lat_controller = self.lat_controller
        out.yaw_ref_limited = self.yaw_ref_limited
        out.vy_est_m_s = self.vy_est_m_s
        out.yaw_rate_ref_rad_s = self.yaw_rate_ref_rad_s
        out.mz_cmd_nm = self.mz_cmd_nm
        out.steer_angle_front_rad = self.delta_front_rad
        out.solve_iterations = self.solve_iterations
        out.solve_status = self.solve_status
        for axle, req in out.axle.items():
            req.tv_force_target_n = float(self.tv_force_target_n.get(axle, 0.0))
            req.tv_enable = self.tv_enable
        return out


def make_controller(name: str, cal: LateralCalibration) -> LateralController | None:
    """The lateral controller called `name` (None for "off")."""
    if name == "off":
        return None
    if name == "wosa":
        return WosaLateralController(cal)
    if name == "nlmpc":
        from ecu.control.lateral.nlmpc import NlmpcLateralController   # casadi only when used
        return NlmpcLateralController(cal)
    if name == "flc":
        return FlcLateralController(cal)
    if name == "smc":
        return SmcLateralController(cal)
    raise ValueError(f"lateral controller {name!r}, expected one of {sorted(CONTROLLER_CODES)}")


class LateralChain:
    def __init__(self, cal: LateralCalibration | None = None, options: LateralOptions | None = None):
        self.cal = cal if cal is not None else load_lateral_calibration()
        self.options = options if options is not None else LateralOptions()
        o = self.options
        if o.controller not in CONTROLLER_CODES:
            raise ValueError(f"lateral controller {o.controller!r}, expected one of {sorted(CONTROLLER_CODES)}")
        lat = self.cal.lateral
        self.ts_s = self.cal.ts_s
        self.steering_ratio = self.cal.vehicle.steering_ratio
        self.mz_max_nm = float(lat.mz_max_nm)
        self.v_on_m_s = float(lat.min_speed_on_m_s)
        self.v_off_m_s = float(lat.min_speed_off_m_s)
        self.ramp_time_s = float(lat.mz_ramp_time_s)
        self.damping_nm_s = float(lat.sideslip_damping_nm_s)
        self.controller = make_controller(o.controller, self.cal)
        self.reference = YawReference(self.cal, o.yaw_ref_limit_mode)
        self.observer = VyObserver(self.cal)
        self.dead_band = StraightDeadBand.from_calibration(self.cal)
        self.allocator = TvAllocator(self.cal, surface=o.mz_ftv_surface)
        self.reset()

    def _ramp_up(self, x: float, ts: float) -> float:
        """A fade or blend factor one task further up its ramp (``ramp_time_s`` from 0 to 1)."""
        return min(1.0, x + ts / self.ramp_time_s) if self.ramp_time_s > 0 else 1.0

    def reset(self) -> None:
        self.reference.reset()
        self.observer.reset()
        if self.dead_band is not None:
            self.dead_band.reset()
        if self.controller is not None:
            self.controller.reset()
        self._speed_ok = False
        self._active = False
        self._blend = 0.0
        self._mz_hold_nm = 0.0
        self._delta_rad = 0.0
        self._damping = False           # the side-slip damper acts (steering lost)
        self._returning = False         # the controller takes over from the damper (fading)
        self._fade_from = self._fade = 0.0

    def step(self, inputs: VcuInputs, vx_est_m_s: float, axle_available: dict | None = None
             ) -> LateralResult:
        """One task period. `axle_available` ({"F": bool, "R": bool}, default both) lets
        the VCU take a lost axle out of the Mz sharing."""
        ts = self.ts_s
        o = self.options
        res = LateralResult(lat_controller=CONTROLLER_CODES[o.controller])
        if inputs.sas_valid:
            self._delta_rad = inputs.steering_wheel_angle_rad / self.steering_ratio
        delta = self._delta_rad
        res.delta_front_rad = delta
        vx = vx_est_m_s
        if self._speed_ok:
            self._speed_ok = vx >= self.v_off_m_s
        else:
            self._speed_ok = vx >= self.v_on_m_s
        sensors_ok = inputs.sas_valid and inputs.imu_valid

        ref = self.reference.step(delta, vx, inputs.ay_m_s2 if inputs.imu_valid else 0.0, ts,
                                  o.yaw_ref_limit)
        res.yaw_rate_ref_rad_s = ref.yaw_rate_ref_rad_s
        res.yaw_ref_limited = ref.limited
        # the yaw rate the controller acts on: the error within the IMU's noise ignored on a straight
        yaw_rate = inputs.yaw_rate_rad_s
        if self.dead_band is not None:
            yaw_rate = self.dead_band.step(yaw_rate, ref.yaw_rate_ref_rad_s, ref.yaw_rate_ref_unlimited_rad_s, ts)

        if sensors_ok:
            res.vy_est_m_s = self.observer.step(inputs.ay_m_s2, inputs.yaw_rate_rad_s, vx, delta, ts)
            res.fy_est_n = self.observer.fy_est_n
        else:
            self.observer.reset()

        enabled = self.controller is not None and sensors_ok and self._speed_ok
        damping = self._damping
        self._damping = False
        if enabled:
            if not self._active:
                self.controller.reset()
            state = LateralState(vx_m_s=vx, vy_m_s=res.vy_est_m_s,
                                 yaw_rate_rad_s=yaw_rate,
                                 yaw_rate_ref_rad_s=ref.yaw_rate_ref_rad_s,
                                 yaw_rate_ref_next_rad_s=ref.yaw_rate_ref_next_rad_s,
                                 yaw_rate_ref_dot_rad_s2=ref.yaw_rate_ref_dot_rad_s2,
                                 delta_rad=delta, ts_s=ts, ay_m_s2=inputs.ay_m_s2)
            mz = self.controller.step(state)
            mz = max(-self.mz_max_nm, min(self.mz_max_nm, mz))                 # (6.17)
            if damping:                            # back from the side-slip damper: fade over
                self._fade_from, self._fade, self._returning = self._blend * self._mz_hold_nm, 0.0, True
            if self._returning:
                self._fade = self._ramp_up(self._fade, ts)
                self._returning = self._fade < 1.0
                mz = (1.0 - self._fade) * self._fade_from + self._fade * mz
            self._mz_hold_nm = mz
            self._blend = self._ramp_up(self._blend, ts)
            res.lat_ctrl_state = LAT_STATE_ACTIVE
            res.solve_iterations = self.controller.last_iterations
            res.solve_status = _STATUS_CODES.get(self.controller.last_status, SOLVE_OK)
        elif (self.controller is not None and self.damping_nm_s > 0.0 and inputs.imu_valid
              and not inputs.sas_valid and self._speed_ok):
            # the steering lost, the IMU valid: no driver intent for a yaw reference, but the
            # kinematic side-slip rate Ay/Vx - r (the lateral force balance Ay = Vx (beta' + r))
            # needs none. The fallback damps it (Mz turns the car towards the way it moves),
            # faded in from the moment it takes over over mz_ramp_time_s: never a step.
            damper = self.damping_nm_s * (inputs.ay_m_s2 / max(vx, 1.0) - inputs.yaw_rate_rad_s)
            if not damping:
                self._fade_from, self._fade = self._blend * self._mz_hold_nm, 0.0
            self._damping, self._returning = True, False
            self._fade = self._ramp_up(self._fade, ts)
            mz = (1.0 - self._fade) * self._fade_from + self._fade * damper
            self._mz_hold_nm, self._blend = max(-self.mz_max_nm, min(self.mz_max_nm, mz)), 1.0
            res.lat_ctrl_state = LAT_STATE_INHIBITED
        else:
            self._blend = max(0.0, self._blend - ts / self.ramp_time_s) if self.ramp_time_s > 0 else 0.0
            if self._blend == 0.0:
                self._mz_hold_nm = 0.0
            res.lat_ctrl_state = LAT_STATE_OFF if self.controller is None else LAT_STATE_INHIBITED
        self._active = enabled
        res.mz_cmd_nm = self._blend * self._mz_hold_nm
        if o.tv_enable:
            res.tv_force_target_n = self.allocator.allocate(res.mz_cmd_nm, axle_available)
            res.tv_enable = res.lat_ctrl_state != LAT_STATE_OFF
        return res
