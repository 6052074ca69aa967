"""Per-wheel slip control through the TV motor: an active limited-slip differential (issue 15).

The axle's slip limiter (`ecu.control.longitudinal.SlipLimiter`, 4.8.2) acts on the axle's
drive force; an open differential splits that force equally, so on split friction the axle
carries at most twice what the low-friction wheel can. The TV motor shifts force between the
two wheels of its axle, F_TV = F_xL - F_xR (5.33), up to 2 * 600 N m / r_w: it can move drive
force from the wheel that slips to the wheel that grips, which is what a limited-slip
differential does.

Structure (the slip limiter's, 4.8.2, Figs 4.29-4.30): the input is the relative slip
difference error

    e = (|d| - s*) / s*,   d = s_L - s_R + T r / max(Vx, v_floor),

d the slip difference of the axle's wheels, corrected for the kinematic speed difference of a
turn (at yaw rate r the inner wheel rolls T r / Vx slower: left is +y, so in a left turn, r > 0,
the left wheel reads the lower slip), predicted over the loop delay like the axle limiter's slip
(d_p = d + T_p dd/dt), s* the axle's slip target (friction-based, from the axle limiter). The
fuzzy rule set ``[tv_lsd] table`` (the slip regulator's: relative slip error -> rate per
capacity, dead band around 0) gives the rate of the shift: over the target width the shift
grows towards the wheel with less slip at -rate * ``rate_scale_n`` [N/s], inside the dead band
it holds, under it (the difference gone: uniform friction again) it returns towards 0; P action
``proportional_n`` per unit of the error over the dead band adds to it (integral action alone
limit-cycles through the TV loop delay). It holds the low wheel about one target width above
the gripping one, and the axle limiter (fed the gripping wheel's slip while the shift has
authority, `axle_slip`) uses the high-friction wheel. The force adds to the lateral chain's
F_TV target (the yaw-moment controller sees the shift's yaw moment as a disturbance and the
driver steers against it); both together stay within the TV capacity. The VCU runs it only
while the axle is slip-limited and the car drives straight (ecu.vcu.control).

Walking pace (|Vx| < ``low_speed_m_s``): the slip difference is then a wheel-speed difference of a
few cm/s (the slip's floor speed: s* max(Vx, v_floor) m/s), and the relative error swings to its
clamp on every wheel oscillation. Wheel dynamics (4.19)-(4.20) with the shift (5.33): the slipping
wheel's shaft force is (F_axle - |F_TV|) / 2, so a shift above the axle force brakes that wheel
backwards; the slip difference then reads the other way, the P action reversed the shift and the
other wheel spun up: a 4-5 Hz limit cycle of reversing sign that timing decided (on the wall clock
4 of 11 split-friction launches stayed in it, ~1 kN). So below that speed (a) the shift is bounded
by ``axle_force_share`` of the axle force (the slipping wheel keeps a positive shaft force, its
tyre holds it near the car's speed), the integral with it (no wind-up), (b) it never reverses
on a slip difference against it: that is the shift's own braking, not another road, so the shift
holds (no growth, no P action that way); unless for ``wrong_way_time_s`` on end the favoured
wheel spins past the other by more than s* with that one rolling (slip at least
-``braked_slip_share`` s*): then the shift started the wrong way (the first transient of a launch
could: a split-mu-ice-left launch under task jitter held +270 N on the front, favouring its ice
wheel, on the open differential's ~550 N to 3 m/s: 2976 N mean traction) and turns, on the fuzzy
rate alone (the wheel/TV oscillation at 10-15 Hz swings single readings through it), and (c) inside the dead band it holds instead of
returning to 0 (uniform friction at walking pace gives no shift to start with; at speed the
return to 0 is as before).
"""
from __future__ import annotations

import math

from .calibration import Calibration
from .fuzzy import load_table
from .sensor_noise import difference_std, predicted_noise_gain


class TvLimitedSlip:
    """``step(s_L, s_R, target, vx, yaw_rate, active) -> F_TV shift [N]`` for one axle."""

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        self.c = cal.tv_lsd
        self.ts_s = cal.tasks.vcu_period_s if ts_s is None else ts_s
        self.table = load_table(self.c.table)
        self.track_m = cal.vehicle.track_m
        self.floor_speed_m_s = cal.slip.floor_speed_m_s
        # the rate filter's gain per task (low-pass of dd/dt over rate_filter_s)
        self._a_rate = 1.0 - math.exp(-self.ts_s / self.c.rate_filter_s) if self.c.rate_filter_s > 0.0 else 1.0
        # F_TV capacity: 600 N m of vectoring torque at each wheel (docs/vehicle.md)
        self.f_tv_max_n = 2.0 * cal.vehicle.tv_wheel_torque_max_nm / cal.vehicle.wheel_radius_m
        # noise floor of the slip-difference width [m/s]: noise_sigmas x the standard deviation of
        # the predicted wheel-speed difference r (w_L - w_R) + T_p d/dt(...) from the sensor model
        sensor = cal.wheel_speed_sensor
        self.noise_width_m_s = 0.0
        if sensor is not None and self.c.noise_sigmas > 0.0:
            diff_std = difference_std(sensor)
            gain = predicted_noise_gain(self.ts_s, self.c.rate_filter_s, self.c.prediction_time_s)
            self.noise_width_m_s = self.c.noise_sigmas * gain * cal.vehicle.wheel_radius_m * diff_std
        self.reset()

    def reset(self) -> None:
        self.integral_n = 0.0                     # the fuzzy-rate (integral) part of the shift
        self.shift_n = 0.0
        self.error = -1.0
        self.width = 0.0                          # the slip-difference width of the last task
        self.d_prev = None
        self.d_rate_1_s = 0.0
        self.wrong_way_s = 0.0                    # walking pace: the favoured wheel spinning this long
        self.request_prev_n = None                # the axle request of the last task (feed-forward)

    @property
    def authority(self) -> float:
        """1 while the shift is within ``authority_share`` of the capacity, falling to 0 at the capacity."""
        x = abs(self.shift_n) / self.f_tv_max_n
        a = self.c.authority_share
        return 1.0 if x <= a else max(0.0, (1.0 - x) / max(1.0 - a, 1e-6))

    @property
    def weight(self) -> float:
        """How much the axle limiter may leave the slipping wheel to the shift: the authority,
        fading to 0 while that wheel is far over the target width (``spin_error`` .. 2x: the shift
        has not caught it yet, the axle limiter cuts as with an open differential), and growing
        with the shift up to ``engage_n`` (without a shift the axle limiter is what it was)."""
        e1 = self.c.spin_error
        engaged = min(abs(self.shift_n) / self.c.engage_n, 1.0)    # no shift: the open differential's slip
        return engaged * self.authority * min(max(1.0 - (self.error - e1) / max(e1, 1e-6), 0.0), 1.0)

    def axle_slip(self, s_l: float, s_r: float) -> float:
        """The slip the axle limiter regulates: the gripping wheel's while the shift has authority
        (the other is the shift's), the larger one as the shift saturates (open differential), and
        the larger one while the wheel the shift favours spins past the other by more than the
        width with that one rolling (slip at least -``braked_slip_share`` x the width, as the
        walking-pace wrong-way turn): the shift then does not hold that wheel, it drives it
        (started the wrong way, e.g. by sensor noise on uniform ice: the favoured wheel spun to
        slip 2.5 at walking pace while the axle limiter regulated the other one). A braked other
        wheel is the shift's own doing (split friction: the ice wheel under the car's speed), and
        the gripping wheel's regulation stays (regulating the favoured one there cost
        split-mu-ice-left 180 N)."""
        lo, hi = min(s_l, s_r), max(s_l, s_r)
        fav, other = (s_l, s_r) if self.shift_n > 0.0 else (s_r, s_l)
        if (self.shift_n != 0.0 and fav - other > self.width
                and other >= -self.c.braked_slip_share * self.width):
            return hi
        return hi - self.weight * (hi - lo)

    def gripping_capacity_n(self, capacity_n: float) -> float:
        """Two-wheel capacity of the gripping wheel: it carries (F_axle + |F_TV|) / 2, so twice
        that is the axle's carried force plus the shift (for the axle limiter's slip target)."""
        return capacity_n + self.weight * abs(self.shift_n)

    def step(self, s_l: float, s_r: float, target: float, vx_m_s: float, yaw_rate_rad_s: float,
             active: bool, axle_force_n: float = math.inf, axle_request_n: float | None = None) -> float:
        """``axle_force_n``: the axle's drive force this task (the request, at most what the tyres
        carry), for the walking-pace bound of the shift; ``axle_request_n``: the axle's force
        request this task (the feed-forward of its changes at speed)."""
        c = self.c
        if not (c.enable and active):                     # ramp out, never a step
            step = self.f_tv_max_n * self.ts_s / max(c.release_time_s, 1e-6)
            self.integral_n = self.shift_n - math.copysign(min(abs(self.shift_n), step), self.shift_n)
            self.shift_n = self.integral_n              # the P part too: from where the shift is
            self.error, self.d_prev, self.d_rate_1_s = -1.0, None, 0.0
            self.request_prev_n = None
            return self.shift_n
        d = s_l - s_r + self.track_m * yaw_rate_rad_s / max(abs(vx_m_s), self.floor_speed_m_s)
        # loop-delay compensation as in the axle limiter: d_p = d + T_p dd/dt (filtered rate)
        if self.d_prev is not None:
            self.d_rate_1_s += self._a_rate * ((d - self.d_prev) / self.ts_s - self.d_rate_1_s)
        self.d_prev = d
        d_p = d + c.prediction_time_s * self.d_rate_1_s
        # the target width, at least the noise floor: at walking pace (V_x under the floor speed) an
        # absolute slip speed above the sensor noise, at speed the axle's slip target
        s_star = max(target, self.noise_width_m_s / max(abs(vx_m_s), self.floor_speed_m_s), 1e-3)
        self.width = s_star
        self.error = (abs(d_p) - s_star) / s_star
        rate = float(self.table(self.error))                 # per capacity [1/s]
        sign = -math.copysign(1.0, d_p)     # d > 0 (left slips more) -> F_xL - F_xR down
        walking = abs(vx_m_s) < c.low_speed_m_s
        lim = self.f_tv_max_n
        if walking:
            # the slipping wheel's shaft force (F_axle - |F_TV|) / 2 stays positive, (4.19)-(4.20)
            lim = min(lim, c.axle_force_share * max(axle_force_n, 0.0))
            # a difference against the shift is its own braking (hold, never reverse) unless, for
            # ``wrong_way_time_s`` on end, the favoured wheel spins past the other by over s* with
            # that one rolling (slip >= -braked_slip_share s*): the shift started the wrong way.
            # Measured slips, not the prediction (the wheel/TV oscillation swings d_p through s*)
            fav, braked = (s_l, s_r) if self.integral_n > 0.0 else (s_r, s_l)   # F_TV > 0 favours the left
            wrong = (self.integral_n != 0.0 and fav - braked > s_star
                     and braked >= -c.braked_slip_share * s_star)
            self.wrong_way_s = self.wrong_way_s + self.ts_s if wrong else 0.0
            reversing = self.integral_n * sign < 0.0
            against = reversing and self.wrong_way_s < c.wrong_way_time_s - 1e-9
        else:
            against = reversing = False
            self.wrong_way_s = 0.0
        over = self.error > 0.0
        if over and not against:        # grow towards the wheel with less slip
            self.integral_n += sign * (-rate) * c.rate_scale_n * self.ts_s
        elif not walking:                   # the difference is gone: back towards 0
            step = max(rate, 0.0) * c.rate_scale_n * self.ts_s
            self.integral_n -= math.copysign(min(abs(self.integral_n), step), self.integral_n)
        # feed-forward of the axle request's rises at speed: with the low wheel at its limit F_low
        # the balance is |F_TV| = F_axle - 2 F_low ((4.19)-(4.20) with (5.33)), so a rise of the axle
        # request goes to the gripping wheel in the same task (on the fuzzy rate alone every rise
        # spun the ice wheel up). A cut is not taken back here: it is the axle limiter's answer to
        # slip, while the shift spins the slipping wheel down (the TV motor's 18 kg m2 in the
        # difference mode); the regulator returns the shift once that wheel is under target
        prev, self.request_prev_n = self.request_prev_n, axle_request_n
        if (not walking and c.request_feedforward > 0.0 and axle_request_n is not None and prev is not None
                and abs(self.integral_n) >= c.engage_n and self.error > -c.feedforward_release_error):
            self.integral_n += math.copysign(c.request_feedforward * max(axle_request_n - prev, 0.0),
                                             self.integral_n)
        self.integral_n = max(-lim, min(lim, self.integral_n))
        # P action on the part of the error over the dead band (the wheel's speed integrates the
        # force excess: integral action alone through the TV loop delay limit-cycles)
        # (at walking pace a shift turning the wrong way round turns on the fuzzy rate alone)
        # the P action's error over a width of at least s* x proportional_speed_m_s / V_x: per m/s of
        # wheel-speed difference its gain is proportional_n / (s* V_x), which the TV loop's delay
        # limits; just over walking pace it limit-cycled at ~12 Hz (shift -1700 <-> +800 N at 3.5 m/s)
        p_width = max(s_star, target * c.proportional_speed_m_s / max(abs(vx_m_s), self.floor_speed_m_s))
        p_err = (abs(d_p) - p_width) / p_width
        p = 0.0 if reversing else sign * c.proportional_n * min(max(p_err, 0.0), c.error_max)
        self.shift_n = max(-lim, min(lim, self.integral_n + p))
        return self.shift_n
