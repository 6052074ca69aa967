"""Sensor plausibility of the VCU: each sensor against the car's motion seen by the others.

Pure (no I/O): `Plausibility.step(PlausibilityInputs)` once per 10 ms control task returns
the sensors found implausible (latched for the run, as a sensor fault is for a driving
cycle). The checks use only what a real VCU receives (IMU, steering, pedal, wheel speeds,
inverter torque, its own Vx estimate) and tell sensor faults from physics:

* kinematic side-slip rate (single-track kinematics, small beta):
  ``beta_dot = Ay / Vx - r`` (the lateral force balance ``Ay = Vx (beta_dot + r)``).
  ``beta_kin`` integrates it through a leak of time constant ``beta_leak_time_s``:
  for a real car it stays within the car's side-slip swing, however hard it corners;
  an offset ``e`` on Ay/Vx or r drives it to ``e * tau``. Beyond ``beta_kin_limit_rad``
  one of the two is off; the wheel-speed yaw rate ``r_ws = (w_R - w_L) r_w / b``
  (mean of both axles) says which.
* stuck: a signal that stays within ``stuck_band_steps`` DBC resolution steps over
  ``stuck_window_s`` while its physical counterpart moves (Ay/Vx for r, Vx r for Ay,
  each while the driver also steers; both r and Ay/Vx for the steering wheel, over
  ``steering_stuck_window_s``). A wheel is stuck when it repeats its value (within
  ``wheel_stuck_band_steps``) for ``wheel_stuck_window_s`` while at least two of the other
  three wheels each move by more than ``wheel_stuck_motion_rad_s``, one of them the other
  wheel of its axle: a rolling wheel never holds its speed to the last bit while its
  neighbours change, in a corner (left and right wheels part) or a speed change; two
  witnesses, so that one spinning wheel is not one, and its axle partner, so that an axle
  whose torque holds while the other axle's changes is not one either.
* noise: at least ``rough_count`` of the last ``rough_samples`` second differences
  ``x[k] - 2 x[k-1] + x[k-2]`` beyond what the vehicle's dynamics make (per sensor
  thresholds), each at a reversal of the signal's direction: motion is smooth at 10 ms,
  sensor noise zigzags (a jittered ramp is rough but monotonic).
* a wheel slower than all three others by more than ``wheel_low_margin_rad_s`` plus the
  cornering kinematics ``|r| b / r_w`` while its axle drives: under traction a wheel
  spins faster, never slower (wheel spin and split friction are physics, not faults).

* Ay beyond the linear tyres: the single-track model (5.1), (5.3)-(5.6) driven by the
  measured r, the steering angle and Vx gives the lateral acceleration linear tyres make,
  ``Ay_lin = (F_yf + F_yr) / m``, and its own lateral velocity ``Vy' = Ay_lin - Vx r``.
  Real tyres give about that in their linear range and less at the limit, so a measured
  ``|Ay|`` above ``|Ay_lin|`` by more than ``ay_excess_m_s2`` all through
  ``ay_excess_window_s`` is not physics: Ay is off (an offset mid-manoeuvre, which the
  side-slip bound sees only once the car is straight again). Needs the vehicle model
  (``vehicle``: `ecu.control.calibration.VehicleCal`).

* a yaw-rate step: the car's yaw inertia bounds its yaw acceleration (clean shipped
  manoeuvres change r by at most 0.04 rad/s per 10 ms task), so r changing by more than
  ``yaw_step_rad_s`` from one task to the next, and staying shifted by half of that for
  ``yaw_step_hold_s``, is the sensor (an offset appearing), not the car. The kinematic
  side-slip bound sees the same offset later, and later still in closed loop: the yaw
  controller acts on the false r and yaws the car, so Ay/Vx follows part of the offset.

* driving straight (r and the steering wheel near zero for
  ``straight_window_s``) Ay must be near zero too: beyond ``straight_ay_limit_m_s2`` the
  car would slide sideways without yawing, so Ay is off.

Checks that need motion run only above ``min_speed_m_s``. Once a sensor of a group
(IMU: r and Ay; the four wheel speeds) is found implausible, the group's other checks
stop: they would compare against the faulty signal.

``tested``: the sensors checked since `reset` (the ISO 14229 "test completed" of their DTCs):
a sensor counts once its noise check, which runs at any speed, has judged a full window
(``rough_samples``) while the sensor's current value is valid; a sensor found implausible
counts too. The fault memory's testNotCompleted bits follow it (`ecu.vcu.io`).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from itertools import islice

WHEELS = ("fl", "fr", "rl", "rr")
SENSORS = ("yaw_rate", "ay", "steering_wheel_angle", "pedal") + tuple(f"wheel_speed_{w}" for w in WHEELS)
# per wheel, built once (not per task): its sensor name, its axle, its axle partner, the other three
_WHEEL_SENSOR = {w: f"wheel_speed_{w}" for w in WHEELS}
_WHEEL_AXLE = {w: "F" if w[0] == "f" else "R" for w in WHEELS}
_PARTNER = {"fl": "fr", "fr": "fl", "rl": "rr", "rr": "rl"}
_OTHERS = {w: tuple(o for o in WHEELS if o != w) for w in WHEELS}
_ROUGH_KEYS = ("r", "ay", "sw", "pedal", *WHEELS)   # the histories the noise check judges


def _tail(d: deque, n: int):
    """The last ``n`` items of ``d`` in order (``list(d)[-n:]`` without copying the rest)."""
    k = len(d) - n
    return islice(d, k, None) if k > 0 else iter(d)


@dataclass
class PlausibilityInputs:
    t_s: float
    vx_m_s: float                       # the VCU's speed estimate (previous task)
    yaw_rate_rad_s: float
    ay_m_s2: float
    steering_wheel_angle_rad: float
    pedal_pct: float
    wheel_rad_s: dict = field(default_factory=dict)       # fl, fr, rl, rr
    axle_torque_nm: dict = field(default_factory=dict)    # F, R: traction torque reported
    axle_tv_torque_nm: dict = field(default_factory=dict)  # F, R: TV-motor torque reported
    imu_valid: bool = True
    sas_valid: bool = True
    pedal_valid: bool = True
    esc_valid: dict = field(default_factory=lambda: {"F": True, "R": True})


def rough_term(x0: float, x1: float, x2: float, threshold: float) -> bool:
    """Whether the second difference ``x2 - 2 x1 + x0`` is beyond ``threshold`` at a reversal
    (the first differences either side change sign): one term of the noise check, which counts
    them over its window. A monotonic signal sampled with jitter (a held or a skipped sample of
    a fast pedal ramp on the wall clock) has large second differences but no reversal; noise
    zigzags."""
    d_prev, d_next = x1 - x0, x2 - x1
    return d_prev * d_next < 0.0 and abs(d_next - d_prev) > threshold


def span(x) -> float:
    x = list(x)
    return max(x) - min(x) if x else 0.0


def wheel_speed_yaw_rate(w: dict, wheel_radius_m: float, track_m: float) -> float:
    """Yaw rate from the left/right wheel speed difference, mean of both axles [rad/s]."""
    return ((w["fr"] - w["fl"]) + (w["rr"] - w["rl"])) * 0.5 * wheel_radius_m / track_m


class Plausibility:
    """``cal``: `ecu.control.calibration.PlausibilityCal`; ``resolution``: DBC resolution of
    each sensor signal in SI units (yaw_rate, ay, steering_wheel_angle, pedal, wheel)."""

    def __init__(self, cal, wheel_radius_m: float, track_m: float, resolution: dict, ts_s: float,
                 vehicle=None) -> None:
        self.cal = cal
        self.model = None
        if vehicle is not None:
            from ecu.control.lateral.model import BicycleModel

            self.model = BicycleModel(vehicle)
            self.steering_ratio = vehicle.steering_ratio
        self.n_excess = max(1, int(round(cal.ay_excess_window_s / ts_s)))
        self.r_w = wheel_radius_m
        self.track = track_m
        self.res = dict(resolution)
        self.ts = ts_s
        self.n_stuck = max(3, int(round(cal.stuck_window_s / ts_s)) + 1)
        self.n_steer = max(3, int(round(cal.steering_stuck_window_s / ts_s)) + 1)
        self.n_rough = max(3, cal.rough_samples + 2)
        self.n_straight = max(3, int(round(cal.straight_window_s / ts_s)) + 1)
        n = max(self.n_stuck, self.n_steer, self.n_rough, self.n_straight)
        self.hist = {k: deque(maxlen=n) for k in ("r", "ay", "r_ay", "vx_r", "sw", "pedal", "r_ws", *WHEELS)}
        # the noise check's terms, one per sample as it comes (`_append`): `rough_term` of that
        # sample and the two before; the window is rough when at least rough_count of its last
        # rough_samples terms are (each term computed once)
        self._rough_terms = {k: deque(maxlen=self.n_rough - 2) for k in _ROUGH_KEYS}
        self.reset()

    def reset(self) -> None:
        for h in self.hist.values():
            h.clear()
        for f in self._rough_terms.values():
            f.clear()
        self.beta_kin_rad = 0.0
        self.vy_lin_m_s = 0.0                     # the linear single-track model's Vy
        self.ay_lin_m_s2 = 0.0
        self._excess: deque = deque(maxlen=self.n_excess)
        self.faults: dict[str, float] = {}       # sensor -> detection time [s]
        self.tested: set[str] = set()             # sensors checked on valid input (see the module)
        self.reasons: dict[str, str] = {}
        self._low_since: dict[str, float] = {}
        self._hold: dict[str, list] = {}          # wheel -> its hold [value, t0, lo, hi] (stuck check)
        self._r_prev: float | None = None         # r of the previous task (yaw-rate step)
        self._r_step: tuple | None = None         # (r before the step, its sign, time) while it holds

    def _flag(self, sensor: str, t_s: float, why: str) -> None:
        if sensor not in self.faults:
            self.faults[sensor] = t_s
            self.reasons[sensor] = why
            self.tested.add(sensor)

    def step(self, p: PlausibilityInputs) -> dict[str, float]:
        """One task; returns every sensor found implausible so far -> its detection time."""
        c, h, t = self.cal, self.hist, p.t_s
        moving = p.vx_m_s > c.min_speed_m_s
        esc_ok = p.esc_valid.get("F", False) and p.esc_valid.get("R", False)
        imu_ok = p.imu_valid and "yaw_rate" not in self.faults and "ay" not in self.faults
        faults = self.faults
        esc_ok = esc_ok and not (faults and any(_WHEEL_SENSOR[w] in faults for w in WHEELS))
        append = self._append
        if p.imu_valid:
            append("r", p.yaw_rate_rad_s, c.rough_yaw_rate_rad_s)
            append("ay", p.ay_m_s2, c.rough_ay_m_s2)
        if p.sas_valid:
            append("sw", p.steering_wheel_angle_rad, c.rough_steering_rad)
        if p.pedal_valid:
            append("pedal", p.pedal_pct, c.rough_pedal_pct)
        if esc_ok:
            ws, thr = p.wheel_rad_s, c.rough_wheel_rad_s
            for w in WHEELS:
                append(w, ws[w], thr)
        if imu_ok:
            self._yaw_rate_step(p.yaw_rate_rad_s, t)
        else:
            self._r_prev = self._r_step = None
        # -- noise: second differences --------------------------------------------------------
        tested, terms, n_rough, count = self.tested, self._rough_terms, self.n_rough, c.rough_count
        for key, sensor, valid in (("r", "yaw_rate", imu_ok), ("ay", "ay", imu_ok),
                                   ("sw", "steering_wheel_angle", p.sas_valid), ("pedal", "pedal", p.pedal_valid)):
            if key in ("r", "ay") and not imu_ok:
                continue
            if len(h[key]) >= n_rough:
                if sum(terms[key]) >= count:          # rough_count of the window's rough_term
                    self._flag(sensor, t, "noise")
                elif valid:
                    tested.add(sensor)        # a full window judged, its current value valid
        if esc_ok:
            for w in WHEELS:
                if len(h[w]) >= n_rough:
                    if sum(terms[w]) >= count:
                        self._flag(_WHEEL_SENSOR[w], t, "noise")
                    else:
                        tested.add(_WHEEL_SENSOR[w])
        # -- motion-based checks ---------------------------------------------------------------
        if not moving or not imu_ok:
            self.beta_kin_rad = 0.0
            self.vy_lin_m_s = 0.0
            self._excess.clear()
            for k in ("r_ay", "vx_r", "r_ws"):
                h[k].clear()
        else:
            r_ay = p.ay_m_s2 / p.vx_m_s
            h["r_ay"].append(r_ay)
            h["vx_r"].append(p.vx_m_s * p.yaw_rate_rad_s)
            if esc_ok:
                h["r_ws"].append(wheel_speed_yaw_rate(p.wheel_rad_s, self.r_w, self.track))
            # kinematic side-slip: beta_dot = Ay/Vx - r, through a leak (tau)
            tau = c.beta_leak_time_s
            self.beta_kin_rad += self.ts * ((r_ay - p.yaw_rate_rad_s) - self.beta_kin_rad / tau)
            if abs(self.beta_kin_rad) > c.beta_kin_limit_rad:
                self._flag(self._yaw_or_ay(), t, "kinematic side-slip rate")
            n = self.n_stuck
            # stuck: the partner signal moves, and the driver steers (an independent witness
            # that the car's yaw motion changes, not a fault of the partner)
            if len(h["r_ay"]) >= n and p.sas_valid and len(h["sw"]) >= n \
                    and span(_tail(h["sw"], n)) > c.stuck_steering_motion_rad:
                band_r = c.stuck_band_steps * self.res["yaw_rate"]
                band_a = c.stuck_band_steps * self.res["ay"]
                if span(_tail(h["r"], n)) <= band_r and span(_tail(h["r_ay"], n)) > c.stuck_yaw_motion_rad_s:
                    self._flag("yaw_rate", t, "stuck")
                if span(_tail(h["ay"], n)) <= band_a and span(_tail(h["vx_r"], n)) > c.stuck_ay_motion_m_s2:
                    self._flag("ay", t, "stuck")
            self._ay_beyond_linear_tyres(p, t)
            ns = self.n_straight      # longer than a lane change's r zero crossing (Ay lags r there)
            if (p.sas_valid and len(h["sw"]) >= ns and len(h["r_ay"]) >= ns
                    and max(map(abs, _tail(h["r"], ns))) < c.straight_yaw_rate_rad_s
                    and max(map(abs, _tail(h["sw"], ns))) < c.straight_steering_rad
                    and min(map(abs, _tail(h["ay"], ns))) > c.straight_ay_limit_m_s2):
                self._flag("ay", t, "lateral acceleration driving straight")
            m = self.n_steer
            if p.sas_valid and len(h["sw"]) >= m and len(h["r_ay"]) >= m:
                band = c.stuck_band_steps * self.res["steering_wheel_angle"]
                if (span(_tail(h["sw"], m)) <= band and span(_tail(h["r"], m)) > c.steering_stuck_motion_rad_s
                        and span(_tail(h["r_ay"], m)) > c.steering_stuck_motion_rad_s):
                    self._flag("steering_wheel_angle", t, "stuck")
            if esc_ok:
                self._wheels(p, t)
        if not (moving and imu_ok and esc_ok):
            self._hold.clear()                  # a hold counts only while the checks run
        return dict(self.faults)

    def _append(self, key: str, value: float, threshold: float) -> None:
        """A sample of a noise-checked signal, and its `rough_term` (see `__init__`)."""
        h = self.hist[key]
        h.append(value)
        if len(h) >= 3:
            self._rough_terms[key].append(rough_term(h[-3], h[-2], value, threshold))

    def _yaw_rate_step(self, r: float, t: float) -> None:
        """r jumped beyond the yaw inertia between two tasks and holds the shift (see the module)."""
        c = self.cal
        prev, self._r_prev = self._r_prev, r
        if prev is None:
            return
        if self._r_step is None and abs(r - prev) > c.yaw_step_rad_s:
            self._r_step = (prev, 1.0 if r > prev else -1.0, t)
        if self._r_step is None:
            return
        base, sign, t0 = self._r_step
        if sign * (r - base) <= c.yaw_step_hold_share * c.yaw_step_rad_s:
            self._r_step = None                    # back: a spike, not an offset
        elif t - t0 >= c.yaw_step_hold_s - 1e-9:
            self._flag("yaw_rate", t, "step beyond the yaw inertia")

    def _ay_beyond_linear_tyres(self, p: PlausibilityInputs, t: float) -> None:
        """|Ay| above what linear tyres make for the measured r, steering and Vx (see the module)."""
        if self.model is None:
            return
        if not p.sas_valid or "steering_wheel_angle" in self.faults:
            self.vy_lin_m_s = 0.0
            self._excess.clear()
            return
        delta = p.steering_wheel_angle_rad / self.steering_ratio
        fyf, fyr = self.model.tyre_forces(self.vy_lin_m_s, p.yaw_rate_rad_s, p.vx_m_s, delta)   # (5.3)-(5.6)
        self.ay_lin_m_s2 = (fyf + fyr) / self.model.m_kg
        self.vy_lin_m_s += self.ts * (self.ay_lin_m_s2 - p.vx_m_s * p.yaw_rate_rad_s)           # (5.1)
        self._excess.append(abs(p.ay_m_s2) - abs(self.ay_lin_m_s2))
        if len(self._excess) == self.n_excess and min(self._excess) > self.cal.ay_excess_m_s2:
            self._flag("ay", t, "lateral acceleration beyond the linear tyres")

    def _yaw_or_ay(self) -> str:
        """Which IMU signal disagrees with the wheel-speed yaw rate (window means)."""
        h = self.hist
        n = min(len(h["r_ws"]), len(h["r"]), len(h["r_ay"]))
        if n == 0:
            return "yaw_rate"
        mean = lambda k: sum(list(h[k])[-n:]) / n       # noqa: E731
        r_ws = mean("r_ws")
        return "yaw_rate" if abs(mean("r") - r_ws) >= abs(mean("r_ay") - r_ws) else "ay"

    def _stuck_wheel(self, w: str, ws: dict, t: float, band: float) -> None:
        """Wheel ``w`` holds its value (within ``band``) for ``wheel_stuck_window_s`` while two
        other wheels, its axle partner one of them, each move by more than
        ``wheel_stuck_motion_rad_s`` since the hold began."""
        c = self.cal
        hold = self._hold.get(w)
        x = ws[w]
        others = _OTHERS[w]
        if hold is None or abs(x - hold[0]) > band:
            # a new hold: its value, its start, and the range (lo, hi) of every other wheel since
            seen = [ws[o] for o in others]
            self._hold[w] = [x, t, seen, list(seen)]
            return
        _, t0, lo, hi = hold
        for i, o in enumerate(others):          # lo = min(lo, value), hi = max(hi, value)
            v = ws[o]
            if v < lo[i]:
                lo[i] = v
            if v > hi[i]:
                hi[i] = v
        # one witness the other wheel of its own axle: both share the axle's torque, so an axle
        # whose torque holds keeps both its wheels to the bit while the other axle's change (the
        # front MCU safe on dlc-low-mu: its wheels slow by 0.3 rad/s, the rear ones hold)
        if t - t0 >= c.wheel_stuck_window_s - 1e-9 and abs(x) > c.wheel_min_rad_s:
            motion = c.wheel_stuck_motion_rad_s
            moved = {o for o, a, b in zip(others, lo, hi) if b - a > motion}
            if len(moved) >= 2 and _PARTNER[w] in moved:
                self._flag(_WHEEL_SENSOR[w], t, "stuck")

    def _wheels(self, p: PlausibilityInputs, t: float) -> None:
        c = self.cal
        band = c.wheel_stuck_band_steps * self.res["wheel"]
        kin = abs(p.yaw_rate_rad_s) * self.track / self.r_w if p.imu_valid else 0.0
        ws = p.wheel_rad_s
        for w in WHEELS:
            self._stuck_wheel(w, ws, t, band)
            o1, o2, o3 = _OTHERS[w]
            low = ws[w] < min(ws[o1], ws[o2], ws[o3]) - (c.wheel_low_margin_rad_s + kin)
            axle = _WHEEL_AXLE[w]
            # a TV motor at work drives one wheel of its axle and brakes the other: slower is physics
            if low and (p.axle_torque_nm.get(axle, 0.0) >= 0.0
                        and abs(p.axle_tv_torque_nm.get(axle, 0.0)) <= c.wheel_low_tv_max_nm):
                since = self._low_since.setdefault(w, t)
                if t - since >= c.wheel_low_time_s - 1e-9:
                    self._flag(_WHEEL_SENSOR[w], t, "slower than the other wheels")
            else:
                self._low_since.pop(w, None)
