"""TV-motor WOSA controller of one axle, (5.24)-(5.42).

Model: `ecu.control.axle_model.tv_model` (front (5.24)-(5.32), rear with
(5.41)-(5.42)), linearised at 0.6 g lateral, 120 km/h (``[mcu_tv]``),
x = [Vy, w_y, w_TV, th_L, th_R, w_wL, w_wR] (5.36), u = tau_TV (5.37),
y = F_TV = F_xL - F_xR (5.33), (5.38), taken through the half shafts:
y = (tau_L - tau_R) / r, so that (5.40) holds: G = C B_bar = ts 2 |c| b /
(r J_TV) = 9.29 N per N m at the 10 ms task (c = 1/60). Control law (5.39) with the
generic solver, as the traction controller (`motor_trac`): exogenous tyre
forces from a Kalman observer of the shaft difference mode (measured TV motor
speed and wheel-speed difference), a first-order reference filter (30 ms),
TV motor limits 20 N m / 6 kW and a rate limit.

R: unlike traction, R = 0 does not do here. The TV motor's reflected inertia
(J_TV 60^2 = 18 kg m^2, twenty times a wheel) dominates the shaft difference
mode; the deadbeat law, clipped at 20 N m and rate limited, brakes the motor
too late. At a 5 ms task it limit-cycles on a free step; at the 10 ms task it
settles a free step but limit-cycles when one side's tyres saturate (split-mu
launch: 945 N m/s of TV torque chattering, the low-mu wheels spin up to slip 2.4).
R = G^2 Q halves the one-step gain: 100 N m/s there, and on the linearised axle
an 8 % band in 0.26 s with 17 % overshoot (tests/control/test_mcu_wosa.py). Its
price is a steady-state error G u_ss (1 - k)/k (k = 1/2), about 5 % at 1500 N,
which the vehicle-level yaw loop removes. One Euler step per task: sub-stepped
models settle worse here.

The lateral states Vy, w_y do not reach y within one step once the tyre
forces are exogenous (their effect on y runs through the tyre forces), so
the controller takes them as given (0 when not supplied).

Sign: positive tau_TV increases F_TV (more drive on the left wheel), see
`ecu.control.axle_model` and calibration ``drivetrain.tv_kinematic_sign``.
"""
from __future__ import annotations


from .axle_model import tv_mode, tv_model
from .calibration import Calibration
from .motor_common import MotorWosaController


class TvMotorController(MotorWosaController):
    """F_TV target -> TV motor torque for one axle (one call per MCU control task)."""

    def __init__(self, cal: Calibration, axle: str, ts_s: float | None = None):
        lim = cal.motor_limits
        super().__init__(cal, ts_s, tv_model(cal, axle, "exogenous"), tv_mode(cal), cal.mcu_tv,  # (5.34)-(5.39)
                         (lim.tv_max_torque_nm, lim.tv_max_power_w, lim.tv_rate_limit_nm_s), lim.tv_time_constant_s)
        self.axle = axle

    def step(self, f_tv_target_n: float, tv_speed_rad_s: float, wheel_l_rad_s: float, wheel_r_rad_s: float,
             vy_m_s: float = 0.0, yaw_rate_rad_s: float = 0.0, fresh_motor: bool = True,
             fresh_wheel: bool = True) -> float:
        """One task: observer, reference filter, (5.39), limits. Returns the TV torque command [N m].
        `fresh_*`: whether that measurement is new this task (CAN periods > task period)."""
        z0, z1, z2, _ = self.observer.correct(tv_speed_rad_s, wheel_l_rad_s - wheel_r_rad_s, fresh_motor,
                                              fresh_wheel).tolist()
        s = wheel_l_rad_s + wheel_r_rad_s
        th = z1 / 2.0
        x = (vy_m_s, yaw_rate_rad_s, z0, th, -th, (s + z2) / 2.0, (s - z2) / 2.0)
        f = self.observer.tyre_force_n / 2.0                  # F_xL - F_xR split as +f, -f
        y_ref = self.reference.step(f_tv_target_n)
        u = self.wosa.control1(x, y_ref, (f, -f))                            # (5.39)
        self.last_request_nm = u
        tau = self.limiter.limit(u, tv_speed_rad_s)
        self.commit(tau)
        return tau

    def observe(self, tv_speed_rad_s: float, wheel_l_rad_s: float, wheel_r_rad_s: float,
                fresh_motor: bool = True, fresh_wheel: bool = True) -> None:
        """Correct the observer only (TV disabled or ramping)."""
        self.observer.correct(tv_speed_rad_s, wheel_l_rad_s - wheel_r_rad_s, fresh_motor, fresh_wheel)

    @property
    def tv_force_est_n(self) -> float:
        """Estimated F_TV at the tyres (difference-mode tyre force)."""
        return self.observer.tyre_force_n
