"""Longitudinal control of the VCU, chapter 4.

Each piece is a small class with ``reset()`` and ``step(...)``; all run in the
10 ms VCU task, calibrations from `ecu.control.calibration`:

- `PedalMap`: pedal -> total traction force target, 4.3.2 (pedal read as a
  force target, F = pedal/100 * F_max), slew-limited; invalid pedal ramps to 0.
- `VehicleWosa`: vehicle-level WOSA (4.6)-(4.14) through the generic solver:
  x = Vx, A = 0, B = 1/m, C = 0, D = 1/m, so y = Ax = D u and G = D. With the
  reference y* = F_x,tar / m (the target acceleration; (4.14) writes
  y* = F_x,tar, which only holds in force units) (4.13) gives
  u = (Q + R/G^2)^-1 Q m y*, and Q = 1, R = 0 gives u = F_x,tar (4.14).
- `FrontRearSplit`: fuzzy front share on the measured Ax, (4.4), Figs 4.12-4.13.
- `FxAdjustFactor`: fuzzy Fx-tracking adjustment, (4.5), Figs 4.14-4.15, 4.24.
  Rate form: d(factor)/dt = table(relative shortfall against a reference
  model of the axle response), factor held in [0.7, 1.5].
  The dissertation's factor moves slowly and keeps its value (Fig 4.24), which
  a static map of the error cannot do (it would fall back to 1 as soon as the
  error closes). Integrating a fuzzy RATE makes it an integral controller on
  the force error with a fuzzy gain and a dead band; it freezes upwards while
  the slip limiter acts (anti-windup) and holds below a minimum target.
- `SlipLimiter`: fuzzy wheel-slip limiting towards the target slip, 4.8.2,
  Figs 4.29-4.30: the fuzzy table gives the rate of the allowed force on
  the predicted slip error (loop-delay compensation), with a feed-forward
  of the force the road carries (COO), a capacity memory that keeps the axle
  from being starved after a spin, and a fast recovery up to that capacity.
  Without demand/road force it is the dissertation's pure factor form.
- `slip_ratio`: (4.2) accelerating, (4.3) decelerating, with a floor speed.
- `CooFx`: COO of the axle tyre forces (4.25)-(4.28), model (4.15)-(4.20)
  with the inverter-reported motor torque as exogenous input, wheel speeds
  as outputs and the two tyre forces as the COO's control input.
- `CooVx`: COO of Vx (4.29)-(4.30): F_hat = m Ax, Vx integrates F_hat/m; at
  standstill with the pedal released it holds 0; started while moving it
  starts from the slowest wheel; a gentle correction towards the slowest
  wheel when it rolls freely (coasting, or its slip small) or when the
  estimate exceeds it under drive bounds accelerometer drift. After a stall
  (a measured step gap over ``stall_gap_s``, wall clock only) a bounded
  recovery pulls it up to the slowest wheel (`CooVx._stall_recovery`).
"""
from __future__ import annotations

import math

import numpy as np

from .axle_model import traction_model
from .calibration import Calibration
from .friction import peak_slip_of_capacity
from .fuzzy import load_table
from .wosa import LinearWosa


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def slip_ratio(wheel_speed_rad_s: float, vx_m_s: float, wheel_radius_m: float, floor_speed_m_s: float,
               definition: str = "dissertation") -> float:
    """Longitudinal slip of one wheel, positive when driving.

    "dissertation": (4.2) (R w - Vx)/(R w) when R w >= Vx, else (4.3)
    (Vx - R w)/Vx, returned negative; each denominator at least the floor speed.
    "sae": (R w - Vx) / max(|Vx|, floor).
    """
    v_w = wheel_radius_m * wheel_speed_rad_s
    if definition == "sae":
        return (v_w - vx_m_s) / max(abs(vx_m_s), floor_speed_m_s)
    if v_w >= vx_m_s:
        return (v_w - vx_m_s) / max(v_w, floor_speed_m_s)                  # (4.2)
    return -(vx_m_s - v_w) / max(vx_m_s, floor_speed_m_s)                   # (4.3)


class PedalMap:
    """Pedal [%] -> total traction force target [N], 4.3.2."""

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        self.c = cal.pedal
        self.ts_s = cal.tasks.vcu_period_s if ts_s is None else ts_s
        self.target_n = 0.0

    def reset(self) -> None:
        self.target_n = 0.0

    def step(self, pedal_pct: float, pedal_valid: bool) -> float:
        c = self.c
        if pedal_valid:
            p = _clamp(pedal_pct, 0.0, 100.0)
            raw = c.zero_pedal_force_n + p / 100.0 * (c.max_force_n - c.zero_pedal_force_n)
            step = c.target_rate_limit_n_s * self.ts_s
        else:
            raw, step = 0.0, c.invalid_ramp_n_s * self.ts_s
        self.target_n += _clamp(raw - self.target_n, -step, step)
        return self.target_n


class VehicleWosa:
    """Vehicle-level WOSA (4.6)-(4.14): F_x,tar -> total traction force command."""

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        ts = cal.tasks.vcu_period_s if ts_s is None else ts_s
        m = cal.vehicle.mass_kg
        self.mass_kg = m
        self.wosa = LinearWosa([[0.0]], [[1.0 / m]], [[0.0]], ts, cal.long_wosa.q, cal.long_wosa.r,
                               D=[[1.0 / m]])                                # (4.7)-(4.12)
        self.vx_m_s = 0.0

    def reset(self) -> None:
        self.vx_m_s = 0.0

    def step(self, fx_target_n: float, vx_m_s: float | None = None) -> float:
        if vx_m_s is not None:
            self.vx_m_s = vx_m_s
        u = self.wosa.control1((self.vx_m_s,), fx_target_n / self.mass_kg)   # (4.13)
        return u


class FrontRearSplit:
    """Front share of the traction force from the measured Ax, (4.4)."""

    def __init__(self, cal: Calibration):
        self.c = cal.split
        self.table = load_table(cal.split.table)
        self.share = cal.split.fallback_front_share

    def reset(self) -> None:
        self.share = self.c.fallback_front_share

    def step(self, ax_m_s2: float, ax_valid: bool = True) -> float:
        self.share = float(self.table(ax_m_s2)) if ax_valid else self.c.fallback_front_share
        return self.share


class FxAdjustFactor:
    """Per-axle Fx tracking adjustment factor, (4.5): integral of a fuzzy rate.

    The fuzzy input is the relative shortfall (F_ref - F_est) / |F_target| with
    F_ref the target through a first-order reference model of the axle's
    response (``reference_time_constant_s``; 0: the target itself), see
    ecu/data/fuzzy/fx_adjust.toml."""

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        self.c = cal.fx_adjust
        self.ts_s = cal.tasks.vcu_period_s if ts_s is None else ts_s
        self.table = load_table(cal.fx_adjust.table)
        tau = self.c.reference_time_constant_s
        self._a = 1.0 if tau <= 0.0 else 1.0 - math.exp(-self.ts_s / tau)
        self.factor = 1.0
        self.rate_1_s = 0.0
        self.reference_n = 0.0

    def reset(self) -> None:
        self.factor = 1.0
        self.rate_1_s = 0.0
        self.reference_n = 0.0

    def step(self, target_n: float, estimate_n: float, freeze_increase: bool = False) -> float:
        c = self.c
        self.reference_n += self._a * (target_n - self.reference_n)
        if abs(target_n) < c.min_target_n:
            self.rate_1_s = 0.0
            return self.factor
        shortfall = math.copysign(1.0, target_n) * (self.reference_n - estimate_n) / abs(target_n)
        rate = float(self.table(shortfall))
        if freeze_increase and c.freeze_when_slip_limited:
            rate = min(rate, 0.0)
        self.rate_1_s = rate
        self.factor = _clamp(self.factor + rate * self.ts_s, c.factor_min, c.factor_max)
        return self.factor


class SlipLimiter:
    """Per-axle wheel-slip limiter towards the target slip, 4.8.2, Figs 4.29-4.30.

    Output: the slip reduction factor f = allowed / demanded axle force, in
    [factor_min, 1]. One call per 10 ms VCU task:

    1. slip rate from the last two samples, low-passed (``slip_rate_filter_s``),
       and the predicted slip s_p = s + T_p ds/dt with T_p the loop delay
       from a wheel-speed sample to the torque at the wheel
       (``prediction_time_s``: ESC sample -> VCU task -> VCU_AxleReq -> MCU
       task -> reference filter -> motor, about 40 ms on the bench). Without
       it the limiter acts on a slip one loop delay old; on ice at walking
       pace the wheel spins up by 1.0 in that time;
    2. e = s_p - target; the fuzzy table gives d(state)/dt (the
       dissertation's rule set, integral action with a fuzzy gain);
    3. feed-forward of the force the road carries (``feedforward_margin``):
       while e > 0 the allowed force is at most margin * F_road, F_road the
       axle's COO tyre-force estimate, low-passed: the excess of the request
       over F_road is exactly what spins the wheel up, so the limiter jumps
       there in one task instead of integrating down to it, and never starves
       the axle far below what the road carries (the old P-only law fell to
       factor_min and then needed seconds to recover);
    4. P action past the tyre's peak (the wheel is statically unstable there
       under a force command): the feed-forward level is (margin - kp e) F_road.

    Force form (`step(slip, demand, road_force)`, what the VCU runs): the state
    is the allowed axle force A, factor = A / demand. A engages at the demand
    when e > 0; the fuzzy rate moves it by rate * capacity [N/s]; over target
    A <= (margin - kp e) F_road; A >= capacity_floor * capacity (never starve:
    the first version fell to factor_min = 0.1 after the launch spin and took
    seconds to recover, mean traction 2936 N on the bench); below
    fast_recovery_share * capacity it recovers at fast_recovery_1_s * capacity.
    Capacity = the largest F_road carried, decaying towards F_road while the
    wheel slips (a lower mu is learnt in ~capacity_decay_s). It disengages
    when A reaches the demand under target.

    `step(slip)` without demand/road force (unit tests): the dissertation's
    factor form, state += rate ts, factor = state - kp max(e, 0).
    """

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        self.c = cal.slip
        self.ts_s = cal.tasks.vcu_period_s if ts_s is None else ts_s
        self.table = load_table(cal.slip.table)
        self.c_x = cal.vehicle.tyre_long_stiffness_n
        d = cal.drivetrain
        self.r_w = cal.vehicle.wheel_radius_m
        # axle inertia at the wheels: two wheels + the traction motor through carrier/sun (4.16)
        self.j_axle = 2.0 * d.wheel_inertia_kg_m2 + d.trac_motor_inertia_kg_m2 / d.sun_to_carrier ** 2
        self.m_wheels_kg = 2.0 * d.wheel_inertia_kg_m2 / self.r_w ** 2   # both wheels at the contact patch
        self.vx_m_s = 0.0                                     # set by the VCU each task
        self.ax_m_s2 = 0.0                                    # measured Ax, set by the VCU each task
        self.wheels_alike = True                              # both wheels of the axle slip alike (VCU)
        self.noise_share = 0.0                                # wheel-speed noise seen, 0..1 (VCU, SeenNoise)
        tau = self.c.slip_rate_filter_s
        self._a_rate = 1.0 if tau <= 0.0 else 1.0 - math.exp(-self.ts_s / tau)
        tau = self.c.road_force_filter_s
        self._a_road = 1.0 if tau <= 0.0 else 1.0 - math.exp(-self.ts_s / tau)
        tau = self.c.launch_regulation_filter_s
        self._a_reg = 1.0 if tau <= 0.0 else 1.0 - math.exp(-self.ts_s / tau)
        c = self.c                                            # the grip ramp's exit (hysteresis, _grip_phase)
        self._grip_exit_error = c.grip_error if c.grip_exit_error is None else max(c.grip_exit_error, c.grip_error)
        self.reset()

    def reset(self) -> None:
        self.state = 1.0
        self.factor = 1.0
        self.slip_prev = None
        self.slip_rate_1_s = 0.0
        self.slip_pred = 0.0
        self.road_force_n = 0.0
        self.capacity_n = 0.0
        self.allowed_n = math.inf
        self.target = self.c.target
        self.engaged_once = False
        self.sliding = False                                  # over target past the feed-forward error
        self.reset_grip()
        self.err_now = 0.0                                    # this task's error of the measured slip
        self._regulated = False                               # the last task's allowed force was the walking-pace regulation's
        self.regulation_n = 0.0                               # the walking-pace regulation's allowed force, filtered

    def reset_grip(self) -> None:
        """Start the grip search (``_grip_phase``) afresh: its whole state, at every place it
        must restart (an engagement, the walking-pace hand-over, the end of a grip phase). Before,
        a grip phase survived a disengagement (grip_s 0.13 s seen at a re-engagement: ``gripping``
        at once, without the ``grip_time_s`` search, and the rear's rise preview queued from a start
        long past), and the hand-over kept the rise preview's hold and the last task's over flag."""
        self.grip_s = 0.0                                     # time far under target while engaged
        self.grip_hold_s = 0.0                                # grip ramp held on after a rise preview
        self.grip_pause_s = 0.0                               # grip ramp paused (error near the exit)
        self._grip_over = False                               # the last grip-phase task was over target

    @property
    def active(self) -> bool:
        return self.factor < 0.999

    def step(self, slip_max: float, demand_n: float | None = None, road_force_n: float | None = None,
             target: float | None = None, capacity_n: float | None = None) -> float:
        """``target``: the slip target of this task (default ``[slip] target``), e.g. from the
        friction estimate; ``capacity_n``: the axle's force capacity mu Fz from the friction
        estimate (default: the memory of the largest carried force)."""
        c = self.c
        if self.slip_prev is not None:
            ds = (slip_max - self.slip_prev) / self.ts_s
            self.slip_rate_1_s += self._a_rate * (ds - self.slip_rate_1_s)
        self.slip_prev = slip_max
        self.slip_pred = slip_max + c.prediction_time_s * self.slip_rate_1_s
        if target is None:
            target = c.target
            if c.target_peak_share > 0.0 and self.capacity_n > 0.0 and self.engaged_once:
                # friction-based target: the capacity is mu Fz of the axle, so the brush-model
                # peak slip 3 mu Fz_wheel / C_x is 1.5 capacity / C_x (ecu.control.friction)
                target = min(max(c.target_peak_share * peak_slip_of_capacity(self.capacity_n, self.c_x),
                                 c.target_min), c.target_max)
        self.target = target
        err = self.slip_pred - self.target
        err_now = slip_max - self.target                      # the measured slip's (the grip search's)
        if c.relative_error:
            err /= max(self.target, 1e-3)
            err_now /= max(self.target, 1e-3)
        self.err_now = err_now
        rate = float(self.table(err))
        if c.feedforward_margin > 0.0 and demand_n is not None and road_force_n is not None:
            return self._step_force(err, rate, abs(demand_n), road_force_n, capacity_n)
        self.state = _clamp(self.state + rate * self.ts_s, c.factor_min, 1.0)
        self.factor = _clamp(self.state - c.proportional_gain * max(err, 0.0), c.factor_min, 1.0)
        return self.factor

    def _step_force(self, err: float, rate: float, demand: float, road_force_n: float,
                    capacity_n: float | None = None) -> float:
        """Force form with the feed-forward of the road's capacity (see the class docstring)."""
        c = self.c
        self.road_force_n += self._a_road * (max(road_force_n, 0.0) - self.road_force_n)
        road = self.road_force_n
        # the cut's reference: what the road carries, filtered against the wheel oscillation,
        # or the latest estimate when that is larger (a rising force: the filter lags it)
        raw_road = max(road_force_n, 0.0) if c.feedforward_raw else 0.0
        if capacity_n is not None:                          # from the friction estimate
            self.capacity_n = capacity_n
        # capacity: the largest force carried recently; while the wheel slips over target the
        # tyre is saturated and carries its limit, so the memory decays towards that (a lower mu)
        elif road >= self.capacity_n:
            self.capacity_n = road
        elif err > c.feedforward_error:
            self.capacity_n += (road - self.capacity_n) * min(self.ts_s / c.capacity_decay_s, 1.0)
        self.sliding = err > c.feedforward_error and self.engaged
        cap = max(self.capacity_n, c.min_demand_n)
        if demand <= c.min_demand_n:                         # (almost) nothing asked: nothing to limit
            self.allowed_n = math.inf
            self.factor = self.state = 1.0
            return 1.0
        if not self.engaged:
            # engage over target; at walking pace (under ``launch_regulation_speed_m_s``) only once
            # the tyres carry ``engage_min_road_n``: under it no tyre on a road the VCU drives on is
            # saturated and a slip over target is the sensors' noise (the slip (4.2) is the wheel's
            # speed error over the 1 m/s floor there: the noise of the predicted slip is 0.015
            # against the first target 0.05). A noisy sample engaged the limiter at the press (71 N
            # carried on ice), the friction estimate of that gave the lowest target, and the
            # walking-pace regulation held the launch at ~440 N to 3 m/s (launch-low-mu with sensor
            # noise, seed 6: 2148 N mean). At speed the noise is a small part of the slip and an axle
            # at cruise carries a few hundred N (the lane changes' speed hold): no such bound there.
            # With the sensors' noise seen (``noise_share``, ecu.vcu.control) the bound grows by
            # ``engage_noise_road_n``: one noisy sample engaged the limiter at 700-910 N carried
            # (seeds 2 and 15, tyres still linear), the capacity learnt there gave a target of 0.017
            # and the walking-pace regulation held ~1250 N to 1.5 s (0.914-0.925 mu m g)
            # (noise_share 0: + 0.0, the bound itself)
            walking = self.vx_m_s < c.launch_regulation_speed_m_s
            min_road = c.engage_min_road_n + self.noise_share * c.engage_noise_road_n
            if err <= 0.0 or (walking and road < min_road):
                self.factor = self.state = 1.0
                return 1.0
            self.allowed_n = demand                          # engage
            self.engaged_once = True
            self.reset_grip()                                # a new engagement: a new grip search
        spin_down = self._spin_down_n()
        if err > 0.0:
            self.allowed_n += rate * cap * self.ts_s
            if err > c.feedforward_error:
                self.allowed_n = min(self.allowed_n, (c.feedforward_margin - c.proportional_gain
                                                      * (err - c.feedforward_error))
                                     * max(road, raw_road, c.capacity_floor * cap) - spin_down)
        elif self.allowed_n < c.fast_recovery_share * cap:
            self.allowed_n += max(rate, c.fast_recovery_1_s) * cap * self.ts_s
        else:
            self.allowed_n += rate * cap * self.ts_s
        self.allowed_n = max(self.allowed_n, c.capacity_floor * cap - spin_down, c.factor_min * demand)
        regulating = self.vx_m_s < c.launch_regulation_speed_m_s and self.wheels_alike
        if regulating:
            self.allowed_n = self._launch_regulation_n(road_force_n, demand)
        elif self._regulated:
            # the regulation handed the axle over (at ``launch_regulation_speed_m_s``, or the wheels
            # no longer alike): a grip phase found under it (its ramp an offset on the carried force
            # there) would go on as a ramp of the allowed force, on the predicted slip's search alone:
            # a new search from here (wall clock: slip 0.19-0.20 at 3.4-4.1 m/s after the hand-over)
            self.reset_grip()
        self._regulated = regulating
        # far under target for ``grip_time_s`` at the force it is allowed: the road has more grip
        # than the capacity says (a rise in friction): raise the allowed force at grip_rate_1_s
        # of the capacity per second while that lasts (the capacity follows the carried force,
        # so the rise is exponential: ice -> asphalt in ~0.3 s). Not a hand-back of the whole
        # demand: a slip read low for a while (Vx estimate drift under sensor bias) would then
        # spin the wheels up; at this rate the slip is back over the grip error within a loop
        # delay before the excess force is large.
        # once found, the grip ramp goes on while the slip stays under grip_exit_error (hysteresis:
        # the target rises with the capacity, so the error hovers near grip_error during a rise)
        # after a rise preview (the front found the grip of the road the rear meets now, preview_grip)
        # the ramp goes on for preview_rise_hold_s unless the wheels slide past the feed-forward
        # error: the rear's slip swings through the grip band while its force rises (tyre
        # relaxation), which would stop the ramp and start the grip_time_s search again
        exit_err = self._grip_exit_error
        if self.grip_hold_s > 0.0:
            self.grip_hold_s -= self.ts_s
            exit_err = max(exit_err, c.feedforward_error)
        # ``grip_walking_measured`` (off in the shipped calibration): at walking pace, both wheels alike, the
        # search and the ramp on the measured slip. The prediction's slip-rate term there carries the 15-25 Hz
        # wheel oscillation and the wall clock's held and doubled ESC samples (+-0.02 against a grip threshold
        # 0.7 s* of 0.011-0.02), so the 80 ms search seldom completes. Only while alike: on split friction it
        # ramped against the ice wheel (split-mu-ice-left 3947 -> 3791 N). docs/traction-log.md (20)
        walking_grip = c.grip_walking_measured and regulating
        if self._grip_phase(self.err_now if walking_grip else err, exit_err, regulating and self.noise_share > 0.0):
            if c.grip_rate_1_s > 0.0:
                self.allowed_n += c.grip_rate_1_s * cap * self.ts_s
            else:                                            # 0: hand the demand back at once
                self.grip_s = 0.0
                self.allowed_n = demand
        if self.allowed_n >= demand and err < 0.0:          # recovered: disengage
            self.allowed_n = math.inf
            self.factor = self.state = 1.0
            return 1.0
        self.factor = self.state = _clamp(self.allowed_n / demand, c.factor_min, 1.0)
        return self.factor

    def _grip_phase(self, err: float, exit_err: float, noisy_regulation: bool = False) -> bool:
        """Advance the grip phase (more grip than the capacity says) by one task; True: ramp now.

        Found after ``grip_time_s`` under ``grip_error``; at speed (from ``launch_regulation_speed_m_s``)
        a task of the search counts only with the measured slip's error (``err_now``) under it too,
        not the predicted one's alone. The prediction s + T_p ds/dt leads the slip: in the ice
        regulation's dip after a cut (a fast fall, a slower recovery) it goes under grip_error a task
        or two before the slip and, on the wall clock, the phase drift and held ESC samples made that
        dip the 8 tasks of the search where the slip itself stayed under it for 7 at most: the ramp
        then put 8 capacity/s over the ice's capacity (160-170 N a task; the virtual clock's largest
        step 65.5 N) and the slip overshot (launch-low-mu band 0.06-0.16 in the wall runs). With both
        the dip counts from the slip's crossing to the prediction's way back (the prediction leads on
        the recovery too), while a friction rise, the slip staying low, counts as before (friction-rise
        0.39 -> 0.38 s). At walking pace the search is the predicted slip's as before (the regulation's
        starved axle recovers through it). The ramp then runs while the error stays
        under ``exit_err``. Over it it pauses (over the target for one task only, a slip-rate
        spike; two tasks over the target or one past the feed-forward error end the phase, as a
        friction drop does), for at most ``grip_pause_s``, while the limiter's own regulation acts, and goes on
        once the error is back under ``grip_error`` (no new ``grip_time_s`` search): the ramp's own
        slip (the slip rate in the prediction and the tyre's relaxation, about +0.25 on the
        relative error at 8 capacity/s; on the wall clock the phase drift adds slip-rate spikes)
        puts the error near or over ``exit_err`` during a rise, and each new 80 ms search stalled
        the torque for ~0.1 s with a timing-dependent count of stalls (or never came: near the
        asphalt limit with the capacity under-learnt the error sits in the dead band). Only while
        both wheels slip alike: on split friction (TV limited slip) the pause let the ramp go on
        against the ice wheel (split-mu-ice-left 4317 -> 3868-4124 N).

        ``noisy_regulation``: no grip phase (the search starts afresh when it ends). With the wheel-speed
        noise seen the walking-pace regulation holds on through the walking-pace cycle
        (ecu.vcu.control._wheels_alike), whose backwards part (the tread unloading after a cut) is far
        under target: not more grip. The grip ramp on top of the regulation's P action spun a noisy
        launch's wheels from -0.15 to +0.28 (tests/control/test_long_plant_loop.py, noise and bias,
        seed 3)."""
        if noisy_regulation:
            self.reset_grip()
            return False
        c = self.c
        if c.grip_time_s <= 0.0:
            return False
        ts, eps = self.ts_s, 1e-9
        was_over, self._grip_over = self._grip_over, False
        if self.grip_s < c.grip_time_s - eps:                # searching
            e = max(err, self.err_now) if self.vx_m_s >= c.launch_regulation_speed_m_s else err
            self.grip_s = self.grip_s + ts if e < c.grip_error else 0.0
            return self.grip_s >= c.grip_time_s - eps
        if err < (c.grip_error if self.grip_pause_s > 0.0 else exit_err):
            self.grip_s += ts
            self.grip_pause_s = 0.0
            return True
        over = self._grip_over = err >= 0.0
        if ((err < 0.0 or (over and not was_over and err < c.feedforward_error)) and self.wheels_alike
                and self.grip_pause_s + ts <= c.grip_pause_s + eps):
            self.grip_s += ts
            self.grip_pause_s += ts
            return False
        self.reset_grip()
        return False

    @property
    def engaged(self) -> bool:
        """Limiting: an allowed force is set (``allowed_n`` finite; ``math.inf`` while disengaged)."""
        return self.allowed_n != math.inf

    @property
    def gripping(self) -> bool:
        """Engaged and far under target for ``grip_time_s``: more grip than the capacity says."""
        c = self.c
        return (self.engaged and c.grip_time_s > 0.0
                and self.grip_s >= c.grip_time_s - 1e-9)

    def preview_grip(self, capacity_n: float) -> None:
        """The road ahead carries at least ``capacity_n`` (a friction rise the front axle found,
        ecu.vcu.control): raise the capacity memory to it and the allowed force to the
        feed-forward level of it (the fuzzy regulation goes on from there)."""
        if not self.engaged or not capacity_n > self.capacity_n:
            return
        c = self.c
        self.capacity_n = capacity_n
        self.allowed_n = max(self.allowed_n, c.feedforward_margin * capacity_n)
        if c.preview_rise_hold_s > 0.0 and c.grip_time_s > 0.0 and self.wheels_alike:
            # the front has confirmed the grip: the rear's grip ramp starts now, held on for
            # ``preview_rise_hold_s`` (see _step_force) instead of searching for it for grip_time_s.
            # Only while both wheels slip alike (no TV limited-slip shift): on split friction the
            # front's estimate is the gripping side's, and a held ramp spun the rear's ice wheel
            # (split-mu-ice-left 4317 -> 4151 N)
            self.grip_s = max(self.grip_s, c.grip_time_s)
            self.grip_pause_s = 0.0
            self.grip_hold_s = c.preview_rise_hold_s

    def preview_capacity(self, capacity_n: float) -> None:
        """The road ahead carries at most ``capacity_n`` (friction preview from the front axle,
        ecu.vcu.control): lower the capacity memory to it and, when the axle asks more than
        that, engage at the feed-forward level now instead of after the wheels spin up."""
        c = self.c
        if not 0.0 < capacity_n < self.capacity_n:
            return
        self.capacity_n = capacity_n
        self.road_force_n = min(self.road_force_n, capacity_n)   # the memory grows back only with the road
        self.engaged_once = True
        limit = c.feedforward_margin * capacity_n
        if self.allowed_n > limit:
            if not self.engaged:                             # engages here: a new grip search
                self.reset_grip()
            self.allowed_n = limit

    def _launch_regulation_n(self, road_force_n: float, demand_n: float) -> float:
        """Allowed axle force at walking pace (below ``launch_regulation_speed_m_s``): the force the
        tyres carry now fed forward, plus what the wheels need to follow the car, less P action on
        the wheels' speed error. Wheel dynamics (4.19)-(4.20) of both wheels at the contact patch,
        with the MCU regulating the half-shaft force (4.24):

            m_w d(dv)/dt = F_shaft - F_x - m_w a_x,   m_w = 2 J_w / r^2,   dv = r w - V_x,

        so F_shaft = F_x + m_w a_x - m_w (dv - dv*) / T gives d(dv - dv*)/dt = -(dv - dv*) / T, with
        dv - dv* = (s_p - s*) max(V_x, v_floor) (the slip (4.2) with its floor speed) and T =
        ``launch_regulation_time_s``. Near the tyre's peak the tyre force does not restore the wheel
        (its slope is ~0): a force a few tens of N under what the tyre carries drives the wheel
        backwards relative to the car until the tread unloads (slip -0.12 after the first cut of
        the rate/feed-forward limiter, whose carried-force reference lags the launch ramp by
        ~300 N); this law holds the wheel's speed instead of its force."""
        c = self.c
        dv = (self.slip_pred - self.target) * max(self.vx_m_s, c.floor_speed_m_s)
        f = max(road_force_n, 0.0) + self.m_wheels_kg * (self.ax_m_s2 - dv / c.launch_regulation_time_s)
        f = min(max(f, 0.0), demand_n)
        if self._regulated and self._a_reg < 1.0 and not self.gripping:
            # first-order lag (``launch_regulation_filter_s``) from the second regulated task on, but
            # not in a grip phase (its ramp, added after this, reaches the law through the carried
            # force: lagged, it left a starved axle starved, walking-pace traction -6 % at 40 ms): the
            # law passes the unfiltered COO force through, which holds the shaft force the MCU applied
            # one loop delay ago (F_hat = F_shaft - m_w dv/dt, (4.25)-(4.28)), so the law is an
            # integrator repeating itself every loop delay, and on the wall clock that delay and
            # the ESC samples (held one task, two in one task) jitter: a held sample read +266 N at
            # an engagement and the wheels swung from +0.28 to -0.33 (task-timing loop, timing seed
            # 52). docs/traction-log.md (18).
            f = min(self.regulation_n + self._a_reg * (f - self.regulation_n), demand_n)
        self.regulation_n = f
        return f

    def _spin_down_n(self) -> float:
        """Force below the carried one that brings a wheel spinning past the sliding limit back to
        the target in ``spin_down_time_s`` (wheel dynamics J dw/dt = T - R F, slip (4.2)):
        J_axle Vx (s_p - s_ff) / (R^2 T), s_ff = target (1 + ``feedforward_error``) in the
        relative form. Proportional to the speed: at walking pace a wheel needs almost no force
        to spin down (a deep cut there sends it backwards through the tyre's relaxation), at
        68 km/h a slip of 0.4 needs ~1.5 kN for 0.1 s. 0 when ``spin_down_time_s`` is 0."""
        c = self.c
        if c.spin_down_time_s <= 0.0:
            return 0.0
        s_ff = self.target * (1.0 + c.feedforward_error) if c.relative_error else self.target + c.feedforward_error
        excess = self.slip_pred - s_ff
        if excess <= 0.0:
            return 0.0
        return self.j_axle * max(self.vx_m_s, 0.0) * excess / (self.r_w ** 2 * c.spin_down_time_s)


class CooFx:
    """COO of one axle's tyre forces, (4.25)-(4.28).

    Estimation model (4.15)-(4.20) (`traction_model`, exogenous tyre forces):
    the COO "controls" it with u = [F_xL, F_xR] so that its wheel speeds
    y = [w_wL, w_wR] follow the measured ones, with the reported motor torque
    as exogenous input. The latest measurement is the reference y*[k+1], so
    the estimate lags one task.
    """

    def __init__(self, cal: Calibration, ts_s: float | None = None, compiled: bool | None = None):
        ts = cal.tasks.vcu_period_s if ts_s is None else ts_s
        self.n = cal.drivetrain.sun_to_carrier
        mdl = traction_model(cal, "exogenous")
        C = np.zeros((2, 6))
        C[0, 4] = C[1, 5] = 1.0                                              # (4.27)
        c = cal.coo_fx
        self.wosa = LinearWosa(mdl.A, mdl.E, C, ts, c.q * np.eye(2), c.r * np.eye(2), E=mdl.B,
                               substeps=c.substeps)                          # (4.25)-(4.28)
        # the same step compiled (ecu.control.coo_fx_compiled: checked bit for bit against this
        # numpy form at start, else None); ``compiled``: True / False, None its default
        from .coo_fx_compiled import compiled_coo_fx

        self._kernel = compiled_coo_fx(self.wosa, compiled)
        if compiled and self._kernel is None:
            raise RuntimeError("CooFx: the compiled step is not available (numba, or its check failed)")
        self.reset()

    @property
    def compiled(self) -> bool:
        return self._kernel is not None

    def reset(self) -> None:
        self.x = np.zeros(6)
        self._x_next = np.empty(6)          # the compiled step's output buffer (swapped with x)
        self._u = (0.0, 0.0)
        self._init = False

    @property
    def force_n(self) -> np.ndarray:
        """The last step's [F_xL, F_xR]."""
        return np.array(self._u)

    def step(self, trac_torque_nm: float, wheel_l_rad_s: float, wheel_r_rad_s: float,
             vx_m_s: float = 0.0) -> tuple[float, float]:
        if not self._init:
            w_m = (wheel_l_rad_s + wheel_r_rad_s) / (2.0 * self.n)
            self.x = np.array([vx_m_s, w_m, 0.0, 0.0, wheel_l_rad_s, wheel_r_rad_s])
            self._init = True
        if self._kernel is not None:
            kernel, p = self._kernel
            x, nxt = self.x, self._x_next
            u = kernel(p, x, nxt, float(wheel_l_rad_s), float(wheel_r_rad_s), float(trac_torque_nm))
            self.x, self._x_next = nxt, x
            self._u = u
            return u
        y = np.array([wheel_l_rad_s, wheel_r_rad_s])
        w = np.array([trac_torque_nm])
        u = self.wosa.control(self.x, y, w)                                  # (4.28)
        self.x = self.wosa.predict_state(self.x, u, w)
        self._u = u = tuple(u.tolist())
        return u

    @property
    def axle_force_n(self) -> float:
        """F_xL + F_xR of `force_n`: numpy's sum of the two, as a Python float."""
        f_l, f_r = self._u
        return 0.0 + f_l + f_r


class CooVx:
    """COO of Vx from Ax, (4.29)-(4.30)."""

    def __init__(self, cal: Calibration, ts_s: float | None = None):
        self.ts_s = cal.tasks.vcu_period_s if ts_s is None else ts_s
        m = cal.vehicle.mass_kg
        self.c = cal.coo_vx
        self.r_w = cal.vehicle.wheel_radius_m
        self.floor = cal.slip.floor_speed_m_s
        self.wosa = LinearWosa([[0.0]], [[1.0 / m]], [[0.0]], self.ts_s, self.c.q, self.c.r,
                               D=[[1.0 / m]])                                # (4.11), (4.29)
        self.vx_m_s = 0.0
        self.fx_hat_n = 0.0
        self._init = False
        self.ax_prev_m_s2 = 0.0
        self.recovery_left_s = 0.0          # time left of the recovery after a stall
        self.recovery_budget_m_s = 0.0      # upward correction it may still make

    def reset(self, vx_m_s: float | None = None) -> None:
        """Forget the estimate; with `vx_m_s` start from it, else from the wheels at the next step."""
        self.vx_m_s = 0.0 if vx_m_s is None else vx_m_s
        self._init = vx_m_s is not None
        self.fx_hat_n = 0.0
        self.ax_prev_m_s2 = 0.0
        self.recovery_left_s = 0.0
        self.recovery_budget_m_s = 0.0

    def step(self, ax_m_s2: float, wheel_speeds_rad_s, pedal_pct: float = 0.0, ax_valid: bool = True,
             braking: bool = False, coasting: bool = False, dt_s: float | None = None,
             gap_s: float | None = None, reference_wheels_rad_s=None) -> float:
        """`braking`: drive force < 0 (wheels may be slower than the car);
        `coasting`: drive force about 0 (all wheels roll freely); `dt_s`: the time since the last
        step (default the task period): a task skipped or late on the wall clock is integrated
        over, (4.30) with F_hat / m over dt instead of one period; `gap_s`: the measured time
        since the last step before any cap (default `dt_s`): over ``stall_gap_s`` it starts the
        recovery after a stall; `reference_wheels_rad_s`: the wheels the pull towards the slowest
        wheel (and the stall recovery) may use (default all): under drive a wheel is slower than
        the car only while something brakes it, e.g. the wheel a TV limited-slip shift takes drive
        force from (ecu.vcu.control leaves it out)."""
        c = self.c
        n = 1.0 if dt_s is None or dt_s == self.ts_s else dt_s / self.ts_s
        gap = dt_s if gap_s is None else gap_s
        stall = gap is not None and c.stall_gap_s > 0.0 and gap > c.stall_gap_s
        ax_before_m_s2 = self.ax_prev_m_s2
        if ax_valid:
            self.ax_prev_m_s2 = ax_m_s2
        w = [abs(x) for x in wheel_speeds_rad_s]
        if not w:                          # no valid wheel speed: (4.30) alone
            if ax_valid:
                self.fx_hat_n = self.wosa.control1((self.vx_m_s,), ax_m_s2)
                self.vx_m_s = max(self._integrate(self.fx_hat_n, n), 0.0)
            return self.vx_m_s
        if max(w) < c.standstill_wheel_speed_rad_s and pedal_pct < c.standstill_pedal_pct:
            self.vx_m_s = 0.0
            self.fx_hat_n = 0.0
            self._init = True
            return 0.0
        if not self._init:                 # first run while moving (e.g. an ECU restart)
            self.vx_m_s = self.r_w * min(wheel_speeds_rad_s)
            self._init = True
        if ax_valid:
            u = self.wosa.control1((self.vx_m_s,), ax_m_s2)                             # (4.30)
            self.fx_hat_n = u
            self.vx_m_s = self._integrate(u, n)
        ref = wheel_speeds_rad_s if not reference_wheels_rad_s else reference_wheels_rad_s
        v_slow = self.r_w * min(ref)
        if stall:
            self._start_recovery(gap, self.ts_s * n, ax_before_m_s2, ax_m_s2 if ax_valid else None)
        recovering = self.recovery_left_s > 0.0
        if recovering:
            self._stall_recovery(v_slow, self.ts_s * n if gap is None else max(gap, self.ts_s), braking)
            recovering = self.recovery_left_s > 0.0
        if c.wheel_correction_gain_1_s > 0.0:
            slip_slow = (v_slow - self.vx_m_s) / max(abs(self.vx_m_s), self.floor)
            # the pull down under drive bounds accelerometer drift (slow): held while recovering,
            # when the slowest wheel may be one the TV motor brakes below the car's speed
            if ((self.vx_m_s > v_slow and not braking and not recovering)
                    or abs(slip_slow) < c.wheel_correction_max_slip or coasting or not ax_valid):
                gain = c.wheel_correction_gain_1_s if ax_valid else 1.0 / max(self.ts_s * 20, 1e-3)
                self.vx_m_s += _clamp(gain * self.ts_s * n, 0.0, 1.0) * (v_slow - self.vx_m_s)
        self.vx_m_s = max(self.vx_m_s, 0.0)
        return self.vx_m_s

    def _start_recovery(self, gap_s: float, integrated_s: float, ax_before_m_s2: float,
                        ax_after_m_s2: float | None) -> None:
        """A stall (VCU step gap ``gap_s`` over ``stall_gap_s``): (4.30) integrated
        ``integrated_s`` of it (at most ``[vcu] max_step_gap_s``) with the sample after it; the
        rest, up to ``stall_integrate_max_s``, is integrated here with the mean of the IMU samples
        either side (the trapezoid of (4.30)). During the gap the axle forces were held or cut
        (commands held, or lost and ramped down by the MCUs), so the acceleration stayed between
        the two samples plus what a change of road or torque adds (stall_accel_margin_m_s2): the
        car's speed is within gap x (margin + |Ax_after - Ax_before| / 2) of the estimate, the
        most the recovery may raise it by (`_stall_recovery`)."""
        c = self.c
        if ax_after_m_s2 is None:                   # no IMU now: (4.30) did not integrate
            ax_after_m_s2, integrated_s = ax_before_m_s2, 0.0
        rest_s = max(min(gap_s, c.stall_integrate_max_s) - integrated_s, 0.0)
        self.vx_m_s = max(self.vx_m_s + rest_s * 0.5 * (ax_before_m_s2 + ax_after_m_s2), 0.0)   # (4.30)
        budget = gap_s * (c.stall_accel_margin_m_s2 + 0.5 * abs(ax_after_m_s2 - ax_before_m_s2))
        self.recovery_budget_m_s = max(self.recovery_budget_m_s, budget)
        self.recovery_left_s = c.stall_recovery_s

    def _stall_recovery(self, v_slow_m_s: float, dt_s: float, braking: bool) -> None:
        """After a stall: pull the estimate up towards the slowest wheel (under drive the car is
        no faster than it, (4.2)) at ``stall_recovery_gain_1_s``, by at most the budget the gap
        leaves open (`_start_recovery`), so wheels spinning on ice lift it by no more than that.
        Ends after ``stall_recovery_s`` or once the slowest wheel is within
        ``wheel_correction_max_slip`` of the estimate (the gentle pull goes on from there)."""
        c = self.c
        if not braking and v_slow_m_s > self.vx_m_s:
            up = _clamp(c.stall_recovery_gain_1_s * dt_s, 0.0, 1.0) * (v_slow_m_s - self.vx_m_s)
            up = min(up, self.recovery_budget_m_s)
            self.vx_m_s += up
            self.recovery_budget_m_s -= up
        self.recovery_left_s = max(self.recovery_left_s - dt_s, 0.0)
        if abs(v_slow_m_s - self.vx_m_s) < c.wheel_correction_max_slip * max(self.vx_m_s, self.floor):
            self.recovery_left_s = 0.0
        if self.recovery_left_s <= 0.0:
            self.recovery_budget_m_s = 0.0

    def _integrate(self, fx_hat_n: float, periods: float) -> float:
        """Vx after ``periods`` task periods of F_hat (A = 0 in (4.29): the one-period step scaled)."""
        x1 = self.wosa.predict_state1(self.vx_m_s, (fx_hat_n,))
        return x1 if periods == 1.0 else self.vx_m_s + periods * (x1 - self.vx_m_s)
