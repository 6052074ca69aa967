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
from .calibration import TV_LSD_ENGAGE_N, Calibration
from .motor_common import MotorWosaController
from .sensor_noise import SeenNoise, difference_std


class TvMotorController(MotorWosaController):
    """F_TV target -> TV motor torque for one axle (one call per MCU control task)."""

    def __init__(self, cal: Calibration, axle: str, ts_s: float | None = None):
        lim = cal.motor_limits
        super().__init__(cal, ts_s, tv_model(cal, axle, "exogenous"), tv_mode(cal), cal.mcu_tv,  # (5.34)-(5.39)
                         (lim.tv_max_torque_nm, lim.tv_max_power_w, lim.tv_rate_limit_nm_s), lim.tv_time_constant_s)
        self.axle = axle
        c, sensor = cal.mcu_tv, cal.wheel_speed_sensor
        self.idle_share = c.idle_share if sensor is not None else 0.0
        # the fade: the shift at which the VCU's axle limiter hands the slipping wheel to the TV limited
        # slip (TvLimitedSlip.weight); without a limited slip the F_TV reference is the yaw controller's
        self.idle_fade_n = cal.tv_lsd.engage_n if cal.tv_lsd is not None else TV_LSD_ENGAGE_N
        self.diff_std_rad_s = difference_std(sensor)
        # the noise of the wheel-speed difference the observer reads (the axle's common motion, its
        # launch and 15-25 Hz shaft oscillation included, is not in it)
        self.noise = SeenNoise.from_cal(c, self.ts_s, self.diff_std_rad_s)
        self.idle_now = 0.0

    def reset(self) -> None:
        super().reset()
        self.noise.reset()
        self.idle_now = 0.0

    def _idle_share(self, y_ref_n: float, wheel_l_rad_s: float, wheel_r_rad_s: float, fresh_wheel: bool) -> float:
        """How much of the (5.39) command is not given while no F_TV is asked (``[mcu_tv] idle_share``).

        With no F_TV asked the open differential is what the axle wants, and (5.39) then regulates
        the shaft difference force to 0 on the observer's estimate of it, which the wheel-speed noise
        drives (ESC 0.02 rad/s per wheel): on the noisy ice launch (launch-low-mu, noise on) the TV
        motor torque swung 0.43-0.54 N m std (~90 N of F_TV; 0 without noise). On ice at walking pace
        both tyres of an axle are near their limit and the difference mode has no restoring force but
        the TV motor's inertia (18 kg m^2 at the wheels), which the regulation to 0 takes away: the
        torque drove the wheels apart (seed 14: one to slip 0.33, the other braked to -0.21), and the TV
        limited slip took that for a split and shifted on it (971 N). With the TV motor idle the two
        wheels stayed within 0.002 rad/s std. The share is the noise seen (`SeenNoise` on the wheel-speed
        difference: a noise-free sensor gives 0 and the command is the plain (5.39), bit for bit)
        times ``idle_share``, fading out as |y_ref| reaches ``[tv_lsd] engage_n``."""
        if self.idle_share <= 0.0:
            return 0.0
        if fresh_wheel:
            self.noise.update(wheel_l_rad_s - wheel_r_rad_s)
        seen = self.noise.share()
        return seen * max(0.0, 1.0 - abs(y_ref_n) / self.idle_fade_n) * self.idle_share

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
        idle = self.idle_now = self._idle_share(y_ref, wheel_l_rad_s, wheel_r_rad_s, fresh_wheel)
        if idle > 0.0:               # continuous in the noise seen and in the reference
            u *= 1.0 - idle
        self.last_request_nm = u
        tau = self.limiter.limit(u, tv_speed_rad_s)
        self.commit(tau)
        return tau

    def observe(self, tv_speed_rad_s: float, wheel_l_rad_s: float, wheel_r_rad_s: float,
                fresh_motor: bool = True, fresh_wheel: bool = True) -> None:
        """Correct the observer only (TV disabled or ramping); the seen noise goes on."""
        self.observer.correct(tv_speed_rad_s, wheel_l_rad_s - wheel_r_rad_s, fresh_motor, fresh_wheel)
        if self.idle_share > 0.0 and fresh_wheel:
            self.noise.update(wheel_l_rad_s - wheel_r_rad_s)

    @property
    def tv_force_est_n(self) -> float:
        """Estimated F_TV at the tyres (difference-mode tyre force)."""
        return self.observer.tyre_force_n
