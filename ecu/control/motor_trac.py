"""Traction-motor WOSA controller of one axle, (4.15)-(4.24).

Model: `ecu.control.axle_model.traction_model`, x = [Vx, w_trac, th_L, th_R,
w_wL, w_wR], u = tau_trac, y = half-shaft transmitted axle force
(tau_L + tau_R)/r. Control law (4.23) through the generic solver
(`ecu.control.wosa.LinearWosa`, (3.15)):

    tau[k] = (G^T Q G + R)^-1 G^T Q (y*[k+1] - C A_bar x[k] - C E_bar w[k])

with G = C B_bar (one Euler step: ts 2 n b / (r J_trac) = 13.9 N per N m at
10 ms; 12.7 with the four sub-steps of ``mcu_trac.substeps``), so (4.24) holds
for any Q > 0 even with R = 0.

Design decisions (measured in tests/control/test_mcu_wosa.py):

- Tyre forces enter as the exogenous input w = [F_xL, F_xR] from the
  observer rather than through the tyre linearised at 100 km/h. The gain G
  does not depend on A, so the law is the dissertation's; only the free
  response differs, and a 100 km/h tyre slope (Cx/V0) would mispredict the
  wheel acceleration badly at launch and on ice (about half of a tyre force
  error appears in the one-step shaft-force prediction through b). The
  linearised-at-100-km/h model is the test plant.
- R = 0 (the dissertation: R > 0 leaves a steady-state error, because holding a
  force needs a nonzero torque that R penalises). R = 0 is deadbeat: a
  4000 N step would ask 315 N m in one 10 ms step. A first-order reference
  filter (``mcu_trac.reference_time_constant_s``, 15 ms) on y* keeps the
  request within the motor's range for ordinary steps; the torque, power
  and rate limits clip the rest. Falling targets pass a faster filter
  (``reference_time_constant_decrease_s``, 5 ms): a slip-limiter cut reaches
  the wheel ~10 ms earlier, which on ice at walking pace is ~0.2 of slip.
- The twist th_L + th_R is not measured: a Kalman observer of the shaft sum
  mode (`ModeObserver`) driven by the measured motor speed (inverter) and
  wheel speeds (ESC), with the commanded torque through the motor lag as
  input, estimates it together with the axle tyre force. The difference
  twist does not enter y; with the TV motor idle the differential equalises
  the shaft torques, so th_L = th_R = th_sum / 2. The observer corrects
  only with fresh values (``fresh_*``; speeds arrive every 10 ms, as the task
  runs), else it predicts.
- Four Euler sub-steps per 10 ms task (``mcu_trac.substeps``) for the model
  and the observer: one Euler step maps the half-shaft mode (-54 +- 89j 1/s)
  to an undamped discrete mode, and the ice launch limit-cycles at 16 Hz
  below 1 m/s (`ecu.control.wosa.euler_discretise`).

Measured on the linearised 100 km/h axle (tests/control/test_mcu_wosa.py):
a 2000 N step is within 5 % after 50-70 ms with 17 % overshoot (the
observer's tyre-force estimate lags, ``mcu_observer.force_process_std_n_s``)
and no sustained oscillation; 4000 N asks 315 N m in the first step with
R = 0 and no filter, 172 N m with the 15 ms filter (then clipped by the rate
limit).
"""
from __future__ import annotations


from .axle_model import traction_mode, traction_model
from .calibration import Calibration
from .motor_common import MotorWosaController


class TractionMotorController(MotorWosaController):
    """Force target -> traction motor torque for one axle (one call per MCU control task)."""

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        c, lim = cal.mcu_trac, cal.motor_limits
        tau_dec = c.reference_time_constant_decrease_s
        super().__init__(cal, ts_s, traction_model(cal, "exogenous"), traction_mode(cal), c,   # (4.21)-(4.23)
                         (lim.trac_max_torque_nm, lim.trac_max_power_w, lim.trac_rate_limit_nm_s),
                         lim.trac_time_constant_s, reference_tau_decrease_s=None if tau_dec < 0.0 else tau_dec)
        self.last_x = (0.0,) * 6

    def reset(self) -> None:
        super().reset()
        self.last_x = (0.0,) * 6

    def observe(self, trac_speed_rad_s: float, wheel_l_rad_s: float, wheel_r_rad_s: float,
                vx_m_s: float, fresh_motor: bool = True, fresh_wheel: bool = True) -> tuple:
        """Correct the observer with this task's fresh measurements; return the WOSA state x."""
        z0, z1, z2, _ = self.observer.correct(trac_speed_rad_s, wheel_l_rad_s + wheel_r_rad_s, fresh_motor,
                                              fresh_wheel).tolist()
        diff = wheel_l_rad_s - wheel_r_rad_s
        th = z1 / 2.0
        self.last_x = (vx_m_s, z0, th, th, (z2 + diff) / 2.0, (z2 - diff) / 2.0)
        return self.last_x

    def step(self, force_target_n: float, trac_speed_rad_s: float, wheel_l_rad_s: float,
             wheel_r_rad_s: float, vx_m_s: float, torque_limit_nm: float | None = None,
             fresh_motor: bool = True, fresh_wheel: bool = True) -> float:
        """One task: observer, reference filter, (4.23), limits. Returns the torque command [N m].
        `fresh_*`: whether that measurement is new this task (CAN periods > task period)."""
        x = self.observe(trac_speed_rad_s, wheel_l_rad_s, wheel_r_rad_s, vx_m_s, fresh_motor, fresh_wheel)
        f = self.observer.tyre_force_n / 2.0
        y_ref = self.reference.step(force_target_n)
        u = self.wosa.control1(x, y_ref, (f, f))                             # (4.23)
        self.last_request_nm = u
        tau = self.limiter.limit(u, trac_speed_rad_s, torque_limit_nm)
        self.commit(tau)
        return tau

    @property
    def tyre_force_est_n(self) -> float:
        return self.observer.tyre_force_n

    @property
    def shaft_force_est_n(self) -> float:
        return self.observer.shaft_force_n
