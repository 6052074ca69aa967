"""Sliding-mode yaw-moment controller, (6.25)-(6.33).

Error and surface (6.27)-(6.30): s = e = w_ref - wz,
s' = dw_ref/dt - C (f(x) + B u + B_delta delta). Imposing the reaching law
(6.31) s' = -(epsilon sign(s) + K s) and solving for u gives

    Mz = (C B)^-1 (dw_ref/dt - C f(x) - C B_delta delta + epsilon sign(s) + K s),
    (C B)^-1 = Jz.

Differences from the printed equations, derived from (6.30)-(6.31):
- (6.33) prints y_ref where the derivative dy_ref/dt belongs (as in (6.32));
  y_ref there would add a yaw *rate* to yaw *accelerations*.
- (6.32) says "setting s' = 0"; it is the reaching law (6.31) that is
  substituted for s' (s' = 0 only holds on the surface).
- With the printed B = [0 1]^T, (C B)^-1 = 1; physically C B = 1/Jz, so the
  bracket (a yaw acceleration) is multiplied by Jz.

Sign: s > 0 (car yawing less than the reference) gives a positive
(counter-clockwise) contribution Jz (epsilon + K s). ``boundary_layer_rad_s``
> 0 replaces sign(s) by sat(s/phi) against chattering (0 = printed sign).
"""
from __future__ import annotations

from ecu.control.lateral.base import STATUS_OK, LateralController, LateralState
from ecu.control.lateral.calibration import LateralCalibration
from ecu.control.lateral.model import BicycleModel


def _sign(s: float) -> float:
    return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)


class SmcLateralController(LateralController):
    name = "smc"

    def __init__(self, cal: LateralCalibration, epsilon_rad_s2: float | None = None,
                 k_per_s: float | None = None, boundary_layer_rad_s: float | None = None):
        super().__init__()
        self.model = BicycleModel(cal.vehicle)
        c = cal.smc
        self.epsilon_rad_s2 = float(c.epsilon_rad_s2 if epsilon_rad_s2 is None else epsilon_rad_s2)
        self.k_per_s = float(c.k_per_s if k_per_s is None else k_per_s)
        self.boundary_layer_rad_s = float(c.boundary_layer_rad_s if boundary_layer_rad_s is None
                                          else boundary_layer_rad_s)
        self.vx_floor_m_s = float(cal.yaw_reference.vx_floor_m_s)
        self.tyre_force_limit = str(c.tyre_force_limit)     # as flc.py
        self.limit_gain = float(c.tyre_force_limit_gain)
        self.limit_offset_m_s2 = float(c.tyre_force_limit_offset_m_s2)
        self.last_surface = 0.0

    def switching(self, s: float) -> float:
        phi = self.boundary_layer_rad_s
        if phi > 0.0:
            return max(-1.0, min(1.0, s / phi))
        return _sign(s)

    def step(self, x: LateralState) -> float:
        m = self.model
        vx = max(x.vx_m_s, self.vx_floor_m_s)
        s = x.yaw_rate_ref_rad_s - x.yaw_rate_rad_s                     # (6.27), (6.29)
        self.last_surface = s
        if self.tyre_force_limit == "ay":
            # C f(x) + C B_delta delta = (a F_yf - b F_yr)/Jz with clipped forces (see flc.py)
            fyf, fyr = m.tyre_forces_ay_limited(x.vy_m_s, x.yaw_rate_rad_s, vx, x.delta_rad,
                                                x.ay_m_s2, self.limit_gain, self.limit_offset_m_s2)
            cf, cbd = (m.a_m * fyf - m.b_m * fyr) / m.jz_kg_m2, 0.0
        else:
            cf = m.f(x.vy_m_s, x.yaw_rate_rad_s, vx)[1]                  # C f(x)
            cbd = m.bd_wz * x.delta_rad                                  # C B_delta delta
        bracket = (x.yaw_rate_ref_dot_rad_s2 - cf - cbd
                   + self.epsilon_rad_s2 * self.switching(s) + self.k_per_s * s)   # (6.31)-(6.33)
        self.last_status = STATUS_OK
        return m.jz_kg_m2 * bracket                                      # (C B)^-1 = Jz
