"""Feedback-linearisation yaw-moment controller, (6.18)-(6.24).

(6.19)/(6.21): wz' = P = (a F_yf - b F_yr + u)/Jz with u = Mz, solved for u
(6.22):

    Mz = Jz P - a F_yf + b F_yr

with the tyre forces from the VCU's linear model (5.3)-(5.6) evaluated at the
estimated Vy, measured wz, Vx and delta, and the new input (6.23)

    P = k (w_ref - wz)            [+ dw_ref/dt with ref_dot_feedforward]

Substituting back (6.24) cancels the tyre terms: on the model the closed loop
is wz' = k (w_ref - wz), a first-order lag of time constant 1/k (printed form),
or with the feedforward the error dynamics e' = -k e exactly. On the Euler
model with step ts the error obeys e[k+1] = (1 - k ts) e[k] (constant ref).

Tyre-force limit (not in the dissertation; ``[flc] tyre_force_limit = "ay"``,
"none" = printed): (6.22) cancels the *linear* tyre forces. On mu = 0.5 the
driver asks for front slip angles of 10-14 deg, where the linear model gives
three to four times the force the road can carry; the cancellation term
-a F_yf then demands the full counter-moment (Mz at -5636 N m half the
manoeuvre), the car runs wide and leaves the path by 2.7 m (measured,
docs/lateral-results.md). With "ay" each axle's model force is clipped to
its steady-state share of m (gain |Ay| + offset), the force the accelerometer
says the road is delivering, with margin for transients.
"""
from __future__ import annotations

from ecu.control.lateral.base import STATUS_OK, LateralController, LateralState
from ecu.control.lateral.calibration import LateralCalibration
from ecu.control.lateral.model import BicycleModel


class FlcLateralController(LateralController):
    name = "flc"

    def __init__(self, cal: LateralCalibration, k_per_s: float | None = None,
                 ref_dot_feedforward: bool | None = None):
        super().__init__()
        self.model = BicycleModel(cal.vehicle)
        self.k_per_s = float(cal.flc.k_per_s if k_per_s is None else k_per_s)
        self.ref_dot_feedforward = bool(cal.flc.ref_dot_feedforward if ref_dot_feedforward is None
                                        else ref_dot_feedforward)
        self.vx_floor_m_s = float(cal.yaw_reference.vx_floor_m_s)
        self.tyre_force_limit = str(cal.flc.tyre_force_limit)
        self.limit_gain = float(cal.flc.tyre_force_limit_gain)
        self.limit_offset_m_s2 = float(cal.flc.tyre_force_limit_offset_m_s2)

    def tyre_forces(self, x: LateralState, vx: float):
        m = self.model
        if self.tyre_force_limit == "ay":
            return m.tyre_forces_ay_limited(x.vy_m_s, x.yaw_rate_rad_s, vx, x.delta_rad, x.ay_m_s2,
                                            self.limit_gain, self.limit_offset_m_s2)
        return m.tyre_forces(x.vy_m_s, x.yaw_rate_rad_s, vx, x.delta_rad)

    def step(self, x: LateralState) -> float:
        m = self.model
        vx = max(x.vx_m_s, self.vx_floor_m_s)
        fyf, fyr = self.tyre_forces(x, vx)                                     # (5.3)-(5.6)
        p = self.k_per_s * (x.yaw_rate_ref_rad_s - x.yaw_rate_rad_s)           # (6.23)
        if self.ref_dot_feedforward:
            p += x.yaw_rate_ref_dot_rad_s2
        self.last_status = STATUS_OK
        return m.jz_kg_m2 * p - m.a_m * fyf + m.b_m * fyr                     # (6.22)
