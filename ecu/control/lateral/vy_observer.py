"""Controller-output observer (COO) of the lateral velocity Vy, (5.43)-(5.47).

Estimation model (5.43): Vy' = F_y/m - Vx wz, with wz measured (IMU), Vx from
the longitudinal estimator and the total lateral tyre force F_y the
"control input" of the observer. A WOSA controller (3.15) picks F_y_hat so
that the estimation model's *output*, the lateral acceleration
Ay_hat = F_y_hat/m, tracks the measured Ay (text of 5.5 and Fig. 5.13); the
model integrates Vy with that force (5.44).

Where the printed equations are inconsistent, and what is done instead:
- (5.45)/(5.46) give the output y = C x = Vy, so (5.47) would need a
  reference y*_{k+1} = Vy, which is what is being estimated (there is no Vy
  sensor). The text says the tracked output is Ay; an accelerometer on the
  body reads Ay = Vy' + Vx wz = F_y/m, so the output map has no state term:
  C = 0, D = 1/m. The WOSA one-step gain is then G = D (not C B_bar) and the
  existence condition D^2 Q + R != 0 holds for any Q > 0 (checked by the
  generic solver). With R = 0 (the calibration), F_y_hat = m Ay.
- (5.44) adds d_k = -wz Vx without the sample time; in the Euler model
  (3.3) the exogenous term is ts (-Vx wz). We use ts.
- The resulting Vy is a kinematic integral of Ay - Vx wz, which drifts with
  any Ay bias, road bank or roll. Drift protection (not in the dissertation):
  * leakage with time constant ``leak_tau_s`` toward the linear-tyre inversion
    of the measured Ay, Vy_m = Vx (Cf delta - m Ay)/(Cf + Cr) - (a Cf - b Cr)
    wz/(Cf + Cr) (from (5.3)-(5.6)): a complementary filter, kinematics at
    high frequency, the tyre model at low frequency (``leak_tau_s <= 0``
    disables it: the printed pure COO);
  * |Vy_hat| <= tan(beta_max) Vx;
  * Vy_hat = 0 below ``vx_min_m_s`` (standstill, no lateral slip to speak of).
  The leak is written into the WOSA model as A = [-1/tau], E w with
  w = [-Vx wz, Vy_m], so x[k+1] = A_bar x + B_bar u + E_bar w (5.44).
"""
from __future__ import annotations

import math


from ecu.control.lateral.calibration import LateralCalibration
from ecu.control.wosa import LinearWosa


class VyObserver:
    """``step(ay, wz, vx, delta, ts) -> Vy_hat [m/s]``; ``fy_est_n`` is F_y_hat."""

    def __init__(self, cal: LateralCalibration, leak_tau_s: float | None = None):
        v = cal.vehicle
        c = cal.vy_observer
        self.m_kg = v.mass_kg
        self.a_m, self.b_m = v.cg_to_front_axle_m, v.cg_to_rear_axle_m
        self.cf, self.cr = v.cornering_stiffness_front_n_rad, v.cornering_stiffness_rear_n_rad
        self.q = float(c.q)
        self.r = float(c.r)
        self.leak_tau_s = float(c.leak_tau_s if leak_tau_s is None else leak_tau_s)
        self.tan_beta_max = math.tan(float(c.beta_max_rad))
        self.vx_min_m_s = float(c.vx_min_m_s)
        self._ts_s = None
        self._wosa: LinearWosa | None = None
        self.reset()

    def reset(self, vy_m_s: float = 0.0) -> None:
        self.vy_m_s = float(vy_m_s)
        self.fy_est_n = 0.0
        self.ay_hat_m_s2 = 0.0

    def _build(self, ts_s: float) -> None:
        leak = 1.0 / self.leak_tau_s if self.leak_tau_s > 0.0 else 0.0
        self._wosa = LinearWosa(A=[[-leak]], B=[[1.0 / self.m_kg]], C=[[0.0]], ts_s=ts_s,
                                Q=[[self.q]], R=[[self.r]], D=[[1.0 / self.m_kg]],
                                E=[[1.0, leak]])
        self._ts_s = ts_s
        w = self._wosa
        # Scalar form of the 1-state solver (C = 0: y_free = 0), same numbers as
        # w.control()/w.predict_state() without numpy per-call overhead.
        self._k = float(w.K[0, 0])
        self._a = float(w.A_bar[0, 0])
        self._b = float(w.B_bar[0, 0])
        self._e0, self._e1 = float(w.E_bar[0, 0]), float(w.E_bar[0, 1])
        assert float(w.C[0, 0]) == 0.0

    def model_vy(self, ay_m_s2: float, yaw_rate_rad_s: float, vx_m_s: float, delta_rad: float) -> float:
        """Linear-tyre inversion of Ay = (F_yf + F_yr)/m for Vy (drift reference)."""
        cs = self.cf + self.cr
        return (vx_m_s * (self.cf * delta_rad - self.m_kg * ay_m_s2)
                - (self.a_m * self.cf - self.b_m * self.cr) * yaw_rate_rad_s) / cs

    def step(self, ay_m_s2: float, yaw_rate_rad_s: float, vx_m_s: float, delta_rad: float,
             ts_s: float) -> float:
        if vx_m_s < self.vx_min_m_s:
            self.reset()
            return 0.0
        if self._wosa is None or ts_s != self._ts_s:
            self._build(ts_s)
        w0 = -vx_m_s * yaw_rate_rad_s                                                # d_k (5.44)
        w1 = self.model_vy(ay_m_s2, yaw_rate_rad_s, vx_m_s, delta_rad)
        u = self._k * ay_m_s2                                                        # (5.47), C = 0
        self.fy_est_n = u
        self.ay_hat_m_s2 = self.fy_est_n / self.m_kg                                 # output Ay_hat
        vy = self._a * self.vy_m_s + self._b * u + self._e0 * w0 + self._e1 * w1     # (5.44)
        lim = self.tan_beta_max * vx_m_s
        self.vy_m_s = max(-lim, min(lim, vy))
        return self.vy_m_s
