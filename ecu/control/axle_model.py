"""Linear eAWD axle models (2.11)-(2.16) as the ECUs use them.

Traction model of one axle, (4.15)-(4.20), TV motor inactive:

    x = [Vx, w_trac, th_L, th_R, w_wL, w_wR],  u = tau_trac,  w = [F_xL, F_xR]
    Vx'     = (F_xL + F_xR) / m                                   (4.15)
    w_trac' = (tau_trac - n (tau_L + tau_R)) / J_trac             (4.16)
    th_i'   = n w_trac - w_wi                                     (4.17), (4.18)
    w_wi'   = (tau_i - r F_xi) / J_w                              (4.19), (4.20)
    tau_i   = K th_i + b th_i',   n = rho / (1 + rho)

TV model of one axle, (5.24)-(5.32) with (5.41)-(5.42) for the rear:

    x = [Vy, w_y, w_TV, th_L, th_R, w_wL, w_wR],  u = tau_TV,  w = [F_xL, F_xR]
    Vy'   = F_y / m - Vx w_y                                      (5.24)/(5.41)
    w_y'  = (l F_y - (T/2) F_TV) / Jz      (l = a front, -b rear)  (5.25)/(5.42)
    w_TV' = (tau_TV - c (tau_L - tau_R)) / J_TV                   (5.26)
    th_L' = + c w_TV - w_wL,  th_R' = - c w_TV - w_wR             (5.27), (5.28)
    F_TV  = F_xL - F_xR                                           (5.33)

with c = s / (g1 g2 (1 + rho)) and s = ``drivetrain.tv_kinematic_sign``. The
yaw term uses the bench's sign Mz = -(T/2) F_TV (docs/interfaces.md "TV sign")
where (5.25) prints +(T/2) F_TV. (5.27)-(5.28) print -/+ for L/R; with (2.12)
as printed that sign breaks the power balance (tau_TV w_TV must equal the
power into the shafts), so s = +1 flips them; see calibration.toml.

Output map (docs/vehicle.md, (4.24)): the motor reaches the tyre only through the
half shafts, so y is the force the shafts transmit,

    y_trac = (tau_L + tau_R) / r,   y_TV = (tau_L - tau_R) / r,

whose damping term b th_i' contains w_trac (w_TV), one integration away from
u: C B_bar = ts 2 n b / (r J_trac) = 6.97 N per N m, resp. ts 2 c b / (r J_TV)
= 9.29 N per N m at the 10 ms task, nonzero. The tyre forces, or the stiffness term
K th alone, are two integrations away (C B_bar = 0, (4.24) fails with R = 0).

Tyre forces are either exogenous inputs (`tyre="exogenous"`, what the ECUs
run: the forces are estimated) or linearised about the operating point
(`tyre="linearised"`: straight driving at V0 for traction, F_xi = Cx/V0
(r w_wi - Vx); for TV at V0 and 0.6 g the cornering stiffness is the tangent
value and the wheel ground speeds are V0 -/+ (T/2) w_y, in deviations),
which is the dissertation's linearised plant used for analysis and tests.

The two models decouple exactly into a sum mode (traction) and a difference
mode (TV) of the shafts; `ModeModel` is that 4-state mode with the tyre
force of the mode as a state, used by the MCU observer.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calibration import Calibration


@dataclass(frozen=True)
class LinearModel:
    A: np.ndarray
    B: np.ndarray        # motor torque input
    E: np.ndarray        # exogenous input (tyre forces), empty columns if linearised
    C: np.ndarray        # output: half-shaft transmitted force
    states: tuple[str, ...]


def traction_model(cal: Calibration, tyre: str = "exogenous", speed_m_s: float | None = None) -> LinearModel:
    """(4.15)-(4.20) of one axle; y = (tau_L + tau_R) / r."""
    v, d = cal.vehicle, cal.drivetrain
    m, r, Jw = v.mass_kg, v.wheel_radius_m, d.wheel_inertia_kg_m2
    Jt, K, b, n = d.trac_motor_inertia_kg_m2, d.half_shaft_stiffness_nm_rad, d.half_shaft_damping_nm_s_rad, d.sun_to_carrier
    # tau_i = K th_i + b (n w_t - w_wi): row vectors over x
    tau_L = np.array([0, b * n, K, 0, -b, 0.0])
    tau_R = np.array([0, b * n, 0, K, 0, -b])
    A = np.zeros((6, 6))
    A[1] = -n * (tau_L + tau_R) / Jt                        # (4.16)
    A[2] = [0, n, 0, 0, -1, 0]                              # (4.17)
    A[3] = [0, n, 0, 0, 0, -1]                              # (4.18)
    A[4] = tau_L / Jw                                       # (4.19)
    A[5] = tau_R / Jw                                       # (4.20)
    B = np.zeros((6, 1))
    B[1, 0] = 1.0 / Jt
    E = np.zeros((6, 2))                                    # w = [F_xL, F_xR]
    E[0] = [1.0 / m, 1.0 / m]                               # (4.15)
    E[4, 0] = -r / Jw
    E[5, 1] = -r / Jw
    if tyre == "linearised":
        v0 = speed_m_s if speed_m_s is not None else cal.mcu_trac.linearisation_speed_kph / 3.6
        kx = v.tyre_long_stiffness_n / v0                   # dF/d(r w - Vx) at zero slip
        F_L = kx * np.array([-1.0, 0, 0, 0, r, 0])
        F_R = kx * np.array([-1.0, 0, 0, 0, 0, r])
        A = A + E[:, [0]] * F_L + E[:, [1]] * F_R
        E = np.zeros((6, 0))
    elif tyre != "exogenous":
        raise ValueError(f"tyre must be 'exogenous' or 'linearised', got {tyre!r}")
    C = ((tau_L + tau_R) / r).reshape(1, 6)
    return LinearModel(A, B, E, C, ("vx_m_s", "trac_speed_rad_s", "twist_l_rad", "twist_r_rad",
                                    "wheel_speed_l_rad_s", "wheel_speed_r_rad_s"))


def tv_model(cal: Calibration, axle: str, tyre: str = "exogenous") -> LinearModel:
    """(5.24)-(5.32), rear (5.41)-(5.42), of one axle; y = F_TV = (tau_L - tau_R) / r."""
    v, d, t = cal.vehicle, cal.drivetrain, cal.mcu_tv
    m, r, Jw, Jz, T = v.mass_kg, v.wheel_radius_m, d.wheel_inertia_kg_m2, v.yaw_inertia_kg_m2, v.track_m
    Jtv, K, b = d.tv_motor_inertia_kg_m2, d.half_shaft_stiffness_nm_rad, d.half_shaft_damping_nm_s_rad
    c = d.tv_kinematic_sign / d.tv_gear_ratio
    v0 = t.linearisation_speed_kph / 3.6
    if axle == "F":
        l, C_alpha = v.cg_to_front_axle_m, v.cornering_stiffness_front_n_rad
    elif axle == "R":
        l, C_alpha = -v.cg_to_rear_axle_m, v.cornering_stiffness_rear_n_rad
    else:
        raise ValueError(f"axle must be 'F' or 'R', got {axle!r}")
    C_alpha *= t.cornering_stiffness_scale                  # tangent stiffness at 0.6 g
    # x = [Vy, w_y, w_TV, th_L, th_R, w_wL, w_wR]
    tau_L = np.array([0, 0, b * c, K, 0, -b, 0.0])
    tau_R = np.array([0, 0, -b * c, 0, K, 0, -b])
    # lateral force of this axle's tyres, linear in slip angle -(Vy + l w_y)/V0
    F_y = -C_alpha / v0 * np.array([1.0, l, 0, 0, 0, 0, 0])
    A = np.zeros((7, 7))
    A[0] = F_y / m + np.array([0, -v0, 0, 0, 0, 0, 0])       # (5.24)/(5.41)
    A[1] = l * F_y / Jz                                      # (5.25)/(5.42), F_TV part in E
    A[2] = -c * (tau_L - tau_R) / Jtv                        # (5.26)
    A[3] = [0, 0, c, 0, 0, -1, 0]                            # (5.27)
    A[4] = [0, 0, -c, 0, 0, 0, -1]                           # (5.28)
    A[5] = tau_L / Jw                                        # (5.29)
    A[6] = tau_R / Jw                                        # (5.30)
    B = np.zeros((7, 1))
    B[2, 0] = 1.0 / Jtv
    E = np.zeros((7, 2))                                     # w = [F_xL, F_xR]
    E[1] = [-(T / 2) / Jz, (T / 2) / Jz]                     # Mz = -(T/2) F_TV, (5.33)
    E[5, 0] = -r / Jw
    E[6, 1] = -r / Jw
    if tyre == "linearised":
        kx = v.tyre_long_stiffness_n / v0
        # deviations: wheel ground speed V0 - (T/2) w_y (left), V0 + (T/2) w_y (right)
        F_L = kx * np.array([0, T / 2, 0, 0, 0, r, 0])
        F_R = kx * np.array([0, -T / 2, 0, 0, 0, 0, r])
        A = A + E[:, [0]] * F_L + E[:, [1]] * F_R
        E = np.zeros((7, 0))
    elif tyre != "exogenous":
        raise ValueError(f"tyre must be 'exogenous' or 'linearised', got {tyre!r}")
    C = ((tau_L - tau_R) / r).reshape(1, 7)
    return LinearModel(A, B, E, C, ("vy_m_s", "yaw_rate_rad_s", "tv_speed_rad_s", "twist_l_rad",
                                    "twist_r_rad", "wheel_speed_l_rad_s", "wheel_speed_r_rad_s"))


@dataclass(frozen=True)
class ModeModel:
    """One shaft mode: z = [w_motor, th_mode, w_wheel_mode, F_mode].

    Sum mode (traction): k = n, th = th_L + th_R, w_w = w_wL + w_wR, F = F_xL + F_xR.
    Difference mode (TV): k = c, th = th_L - th_R, w_w = w_wL - w_wR, F = F_xL - F_xR.
        w_motor' = (tau - k tau_m) / J_motor,  th' = 2 k w_motor - w_w,
        w_w'     = (tau_m - r F) / J_w,        tau_m = K th + b th',  F' = 0
    """

    k: float
    J_motor: float
    J_w: float
    K: float
    b: float
    r: float

    def matrices(self):
        k, Jm, Jw, K, b, r = self.k, self.J_motor, self.J_w, self.K, self.b, self.r
        tau_m = np.array([2 * k * b, K, -b, 0.0])
        A = np.zeros((4, 4))
        A[0] = -k * tau_m / Jm
        A[1] = [2 * k, 0, -1, 0]
        A[2] = tau_m / Jw + np.array([0, 0, 0, -r / Jw])
        B = np.array([[1.0 / Jm], [0], [0], [0]])
        C_meas = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
        C_shaft_force = (tau_m / r).reshape(1, 4)
        return A, B, C_meas, C_shaft_force


def traction_mode(cal: Calibration) -> ModeModel:
    d = cal.drivetrain
    return ModeModel(d.sun_to_carrier, d.trac_motor_inertia_kg_m2, d.wheel_inertia_kg_m2,
                     d.half_shaft_stiffness_nm_rad, d.half_shaft_damping_nm_s_rad, cal.vehicle.wheel_radius_m)


def tv_mode(cal: Calibration) -> ModeModel:
    d = cal.drivetrain
    return ModeModel(d.tv_kinematic_sign / d.tv_gear_ratio, d.tv_motor_inertia_kg_m2, d.wheel_inertia_kg_m2,
                     d.half_shaft_stiffness_nm_rad, d.half_shaft_damping_nm_s_rad, cal.vehicle.wheel_radius_m)
