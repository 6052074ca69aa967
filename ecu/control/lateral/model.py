"""The VCU's bicycle model for lateral control, (5.1)-(5.6), (5.11)-(5.19), (6.1)-(6.13).

Derived from the physical parameters in SI (cornering stiffness per radian and
axle), never from the printed matrices:

    F_yf = Cf (delta - (Vy + a wz)/Vx)                       (5.3), (5.5)
    F_yr = Cr (-(Vy - b wz)/Vx)                              (5.4), (5.6)
    Vy'  = (F_yf + F_yr)/m - Vx wz                            (5.1), (6.1)
    wz'  = (a F_yf - b F_yr + Mz)/Jz                          (5.2), (6.2)
    Vx'  = 0                                                  (6.3)

cast as x' = f(x) + B u + B_delta delta (5.11)/(6.4) with x = [Vy, wz, Vx]
(6.10), u = Mz (6.12), y = wz (6.9):

    f(x) = [ -(Cf+Cr)/(m Vx) Vy + ((b Cr - a Cf)/(m Vx) - Vx) wz,
             (b Cr - a Cf)/(Jz Vx) Vy - (a^2 Cf + b^2 Cr)/(Jz Vx) wz,
             0 ]
    B       = [0, 1/Jz, 0]^T
    B_delta = [Cf/m, a Cf/Jz, 0]^T

Against the printed numbers: (5.13)-(5.15) are these ratios with the
stiffness per *degree* ((Cf+Cr)/m = 2.569, (b Cr - a Cf)/m = 0.2263,
(b Cr - a Cf)/Jz = 0.0826, (a^2 Cf + b^2 Cr)/Jz = 1.814, Cf/m = 1.284,
a Cf/Jz = 0.6094), and (5.14)/(6.7) print B = [0 1]^T where the physics gives
[0 1/Jz]^T (docs/vehicle.md). (6.6) prints the Vx-dependence as an extra "column";
here f is simply evaluated with the current Vx state. The off-diagonal term
(b Cr - a Cf) comes out 0.2275 (0.0830) from a, b, Cf/m = 1.284, Cr/m = 1.285;
the printed 0.2263 (0.0826) is 0.5 % lower (rounding of the printed inputs).

All functions use only + - * /, so they accept floats, numpy arrays or casadi
symbols alike (the NLMPC builds its solver from the same code).
"""
from __future__ import annotations

import math

import numpy as np

from ecu.control.calibration import VehicleCal


class BicycleModel:
    """Linear-tyre bicycle model with Vx as a (constant) state; SI."""

    def __init__(self, vehicle: VehicleCal):
        self.vehicle = vehicle
        self.m_kg = vehicle.mass_kg
        self.a_m = vehicle.cg_to_front_axle_m
        self.b_m = vehicle.cg_to_rear_axle_m
        self.cf_n_per_rad = vehicle.cornering_stiffness_front_n_rad
        self.cr_n_per_rad = vehicle.cornering_stiffness_rear_n_rad
        self.jz_kg_m2 = vehicle.yaw_inertia_kg_m2
        m, a, b, cf, cr, jz = self.m_kg, self.a_m, self.b_m, self.cf_n_per_rad, self.cr_n_per_rad, self.jz_kg_m2
        # Coefficients of f(x) (5.13)/(6.6), each still to be divided by Vx.
        self.c_vy_vy = -(cf + cr) / m                 # "-2.569" (per degree)
        self.c_vy_wz = (b * cr - a * cf) / m          # "0.2263"
        self.c_wz_vy = (b * cr - a * cf) / jz         # "0.0826"
        self.c_wz_wz = -(a * a * cf + b * b * cr) / jz  # "-1.814"
        self.b_wz = 1.0 / jz                          # B (5.14)/(6.7), physical
        self.bd_vy = cf / m                           # B_delta (5.15)/(6.8): "1.284"
        self.bd_wz = a * cf / jz                      # "0.6094"
        self.B = np.array([0.0, self.b_wz, 0.0])
        self.B_delta = np.array([self.bd_vy, self.bd_wz, 0.0])
        self.C = np.array([[0.0, 1.0, 0.0]])         # (6.9)

    # ---- tyre forces (5.3)-(5.6) -------------------------------------------
    def tyre_forces(self, vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad):
        """(F_yf, F_yr) [N] from the linear tyres (5.3)-(5.6)."""
        alpha_f = delta_rad - (vy_m_s + self.a_m * yaw_rate_rad_s) / vx_m_s   # (5.5)
        alpha_r = -(vy_m_s - self.b_m * yaw_rate_rad_s) / vx_m_s               # (5.6)
        return self.cf_n_per_rad * alpha_f, self.cr_n_per_rad * alpha_r

    def tyre_forces_ay_limited(self, vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad, ay_m_s2,
                               gain: float = 1.5, offset_m_s2: float = 1.0):
        """(5.3)-(5.6) with each axle's force clipped to what the road is delivering:
        |F_y,axle| <= share m (gain |Ay| + offset), share = b/L front, a/L rear (the
        steady-state split of m Ay). Plain floats only (not for casadi)."""
        fyf, fyr = self.tyre_forces(vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad)
        if ay_m_s2 is None:
            return fyf, fyr
        f_tot = self.m_kg * (gain * abs(ay_m_s2) + offset_m_s2)
        wb = self.a_m + self.b_m
        lim_f, lim_r = f_tot * self.b_m / wb, f_tot * self.a_m / wb
        return max(-lim_f, min(lim_f, fyf)), max(-lim_r, min(lim_r, fyr))

    # ---- state equations ----------------------------------------------------
    def f(self, vy_m_s, yaw_rate_rad_s, vx_m_s):
        """f(x) of (5.13)/(6.6) as a tuple (Vy', wz', Vx') with Mz = delta = 0."""
        inv_vx = 1.0 / vx_m_s
        dvy = (self.c_vy_vy * vy_m_s + self.c_vy_wz * yaw_rate_rad_s) * inv_vx - vx_m_s * yaw_rate_rad_s
        dwz = (self.c_wz_vy * vy_m_s + self.c_wz_wz * yaw_rate_rad_s) * inv_vx
        return dvy, dwz, 0.0 * vx_m_s

    def f_vec(self, x) -> np.ndarray:
        """f(x) for x = [Vy, wz, Vx] as a numpy vector."""
        return np.array(self.f(float(x[0]), float(x[1]), float(x[2])))

    def derivative(self, vy_m_s, yaw_rate_rad_s, vx_m_s, mz_nm, delta_rad):
        """x' = f(x) + B Mz + B_delta delta (5.11)/(6.4)."""
        dvy, dwz, dvx = self.f(vy_m_s, yaw_rate_rad_s, vx_m_s)
        return (dvy + self.bd_vy * delta_rad,
                dwz + self.b_wz * mz_nm + self.bd_wz * delta_rad,
                dvx)

    def step_euler(self, vy_m_s, yaw_rate_rad_s, vx_m_s, mz_nm, delta_rad, ts_s):
        """x[k+1] = x[k] + ts (f(x) + B u + B_delta delta) (5.19)/(6.13)."""
        dvy, dwz, dvx = self.derivative(vy_m_s, yaw_rate_rad_s, vx_m_s, mz_nm, delta_rad)
        return vy_m_s + ts_s * dvy, yaw_rate_rad_s + ts_s * dwz, vx_m_s + ts_s * dvx

    def step_rk4(self, vy_m_s, yaw_rate_rad_s, vx_m_s, mz_nm, delta_rad, ts_s):
        """One RK4 step with Mz and delta held: a 'true' plant for closed-loop tests."""
        def d(x):
            return self.derivative(x[0], x[1], x[2], mz_nm, delta_rad)
        x0 = (vy_m_s, yaw_rate_rad_s, vx_m_s)
        k1 = d(x0)
        k2 = d(tuple(x0[i] + 0.5 * ts_s * k1[i] for i in range(3)))
        k3 = d(tuple(x0[i] + 0.5 * ts_s * k2[i] for i in range(3)))
        k4 = d(tuple(x0[i] + ts_s * k3[i] for i in range(3)))
        return tuple(x0[i] + ts_s / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(3))

    def lateral_acceleration(self, vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad):
        """What a body-fixed accelerometer reads: Ay = (F_yf + F_yr)/m = Vy' + Vx wz."""
        fyf, fyr = self.tyre_forces(vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad)
        return (fyf + fyr) / self.m_kg

    # ---- printed-form matrices (checks only) ---------------------------------
    def printed_form_per_degree(self) -> dict:
        """The coefficients of (5.13)-(5.15) with stiffness per degree (for ratio checks)."""
        per_deg = math.pi / 180.0
        return {
            "f11_times_vx": self.c_vy_vy * per_deg,       # -2.569
            "f12_times_vx": self.c_vy_wz * per_deg,       # 0.2263 (then - Vx)
            "f21_times_vx": self.c_wz_vy * per_deg,       # 0.0826
            "f22_times_vx": self.c_wz_wz * per_deg,       # -1.814
            "bdelta_1": self.bd_vy * per_deg,             # 1.284
            "bdelta_2": self.bd_wz * per_deg,             # 0.6094
        }

    def steady_state(self, vx_m_s: float, delta_rad: float, mz_nm: float = 0.0) -> tuple[float, float]:
        """(Vy, wz) with x' = 0 at constant Vx, steering and Mz (linear model)."""
        inv = 1.0 / vx_m_s
        A = np.array([[self.c_vy_vy * inv, self.c_vy_wz * inv - vx_m_s],
                      [self.c_wz_vy * inv, self.c_wz_wz * inv]])
        rhs = -np.array([self.bd_vy * delta_rad, self.bd_wz * delta_rad + self.b_wz * mz_nm])
        vy, wz = np.linalg.solve(A, rhs)
        return float(vy), float(wz)
