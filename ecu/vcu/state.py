"""What crosses the VCU's three parts: input side -> control step -> output side.

`VcuInputs` is built by the input side (`ecu/vcu/io.py`) from validated,
decoded frames; `VcuController.step` (`ecu/vcu/control.py`) turns it into
`VcuOutputs`, which the output side packs into the VCU's frames. SI units.
"""
from __future__ import annotations

from dataclasses import dataclass, field

AXLES = ("F", "R")      # the default factories below spell the two out (one per task: no comprehension)


@dataclass
class AxleFeedback:
    """What the VCU hears about one axle (inverter feedback and MCU status)."""

    trac_torque_act_nm: float = 0.0
    tv_torque_act_nm: float = 0.0
    trac_speed_rad_s: float = 0.0
    inv_state: int = 0            # DBC InvState
    inv_valid: bool = False       # INV_x_Fb passes RX supervision
    mcu_mode: int = 0             # DBC McuMode
    mcu_valid: bool = False       # MCU_x_Status passes RX supervision
    avail_trac_torque_nm: float = 0.0
    wheel_speed_l_rad_s: float = 0.0
    wheel_speed_r_rad_s: float = 0.0
    esc_valid: bool = False       # ESC_WheelSpeeds_x passes RX supervision
    esc_fresh: bool = True        # a new ESC_WheelSpeeds_x frame since the last task (False: the sample is held)


@dataclass
class VcuInputs:
    t_s: float = 0.0
    pedal_pct: float = 0.0
    pedal_valid: bool = False
    steering_wheel_angle_rad: float = 0.0
    steering_wheel_rate_rad_s: float = 0.0
    sas_valid: bool = False
    ax_m_s2: float = 0.0
    ay_m_s2: float = 0.0
    yaw_rate_rad_s: float = 0.0
    imu_valid: bool = False
    axle: dict[str, AxleFeedback] = field(default_factory=lambda: {"F": AxleFeedback(), "R": AxleFeedback()})


@dataclass
class AxleRequest:
    """One VCU_AxleReq_x frame."""

    req_mode: int = 0             # 0 Standby 1 Normal 2 Degraded 3 Safe
    trac_force_target_n: float = 0.0
    tv_force_target_n: float = 0.0   # F_TV = F_xL - F_xR (5.33)
    trac_torque_limit_nm: float = 0.0
    tv_enable: bool = False
    speed_hold: bool = False


@dataclass
class VcuOutputs:
    axle: dict[str, AxleRequest] = field(default_factory=lambda: {"F": AxleRequest(), "R": AxleRequest()})
    # VCU_Status
    vcu_mode: int = 0             # 0 Init 1 Normal 2 Degraded 3 Safe
    lat_ctrl_state: int = 0       # 0 Off 1 Active 2 Inhibited
    lat_controller: int = 0       # 0 off 1 wosa 2 nlmpc 3 flc 4 smc
    slip_ctrl_active: bool = False
    fx_adj_active: bool = False
    yaw_ref_limited: bool = False
    axle_avail_f: bool = True
    axle_avail_r: bool = True
    vx_est_m_s: float = 0.0
    vy_est_m_s: float = 0.0
    fx_est_n: float = 0.0
    # VCU_Lateral
    yaw_rate_ref_rad_s: float = 0.0
    mz_cmd_nm: float = 0.0
    steer_angle_front_rad: float = 0.0
    solve_iterations: int = 0     # solver iterations of the lateral controller (0: closed form)
    solve_status: int = 0         # 0 None 1 Ok 2 Late 3 Failed 4 Fallback
    # VCU_Long
    fx_target_n: float = 0.0
    front_share: float = 0.5
    fx_adj_factor: dict[str, float] = field(default_factory=lambda: {"F": 1.0, "R": 1.0})
    slip_adj_factor: dict[str, float] = field(default_factory=lambda: {"F": 1.0, "R": 1.0})
    slip_est_max: float = 0.0
