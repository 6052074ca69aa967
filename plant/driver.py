"""Driver model: accelerator pedal and steering wheel, from a scenario's [driver] tables.

Longitudinal:
- ``pedal``: a profile [[t_s, pedal_pct], ...], linear interpolation, held beyond the ends;
- ``speed``: PI on the (true) vehicle speed -> pedal, with a feed-forward of the road load at
  the target speed through the VCU's pedal map (pedal = Fx / F_max * 100), clamped 0..100 %
  (no brake pedal in this bench), anti-windup by clamping.
Lateral:
- ``path``: preview driver. With D = max(preview_min, preview_time * vx), the lateral error
  predicted D ahead from the current error e, heading error and relative yaw rate,
      e_p = e + D sin(psi - psi_path) + D^2 / 2 (k_r r / vx - kappa_path),
  is removed by a curvature correction -2 e_p / D^2 on top of the path curvature a little
  ahead (feed-forward), with the understeer gradient of the plant's parameters (5.7):
      delta = (L + K_us vx^2) (kappa_path(s + vx t_ff) - 2 g e_p / D^2)   (g: error_gain).
  (A pure pursuit, which this reduces to without the heading/yaw-rate terms, oscillates at
  120 km/h with any preview that keeps the path.)
- ``steer``: a profile [[t_s, steering_wheel_deg], ...];
- ``none``: steering wheel at 0.
The steering wheel angle passes a first-order lag (neuromuscular) and a rate limit, and is
clamped to the lock. Target computed every call of `update` (the plant calls it at 100 Hz),
the lag/rate filter every 1 ms step (`steer_filter`).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass


def interp_profile(points, t: float) -> float:
    """Linear interpolation in [[t, value], ...] (sorted by t), held at the ends."""
    ts = [pt[0] for pt in points]
    if t <= ts[0]:
        return float(points[0][1])
    if t >= ts[-1]:
        return float(points[-1][1])
    i = bisect.bisect_right(ts, t) - 1
    t0, v0 = points[i]
    t1, v1 = points[i + 1]
    if t1 == t0:
        return float(v1)
    return float(v0 + (v1 - v0) * (t - t0) / (t1 - t0))


@dataclass
class DriverOutput:
    pedal_pct: float = 0.0
    steering_wheel_target_deg: float = 0.0


class Driver:
    def __init__(self, long_mode: str, lat_mode: str, params, *, speed_kph: float | None = None,
                 pedal_points=None, steer_points=None, path=None, preview_time_s: float | None = None):
        self.p = params
        self.dp = params.driver
        self.long_mode = long_mode
        self.lat_mode = lat_mode
        self.speed_target_m_s = (speed_kph or 0.0) / 3.6
        self.pedal_points = pedal_points
        self.steer_points = steer_points
        self.path = path
        self.preview_time_s = preview_time_s if preview_time_s is not None else self.dp.preview_time_s
        from plant.params import understeer_gradient_rad_s2_m
        self.k_us = understeer_gradient_rad_s2_m(params)
        self.integral_pct = 0.0
        self.pedal_pct = 0.0
        self.target_deg = 0.0
        self.steering_wheel_deg = 0.0
        self.steering_wheel_rate_deg_s = 0.0
        # steer_filter's constants and the values they come from (dt, lag, rate limit)
        self._filter_key = None
        self._filter_gain = self._filter_max_step = None
        if long_mode == "speed":
            self.integral_pct = self.feedforward_pct(self.speed_target_m_s)

    def feedforward_pct(self, v: float) -> float:
        """Pedal for the road load (drag + rolling resistance) at speed v via the pedal map."""
        bp = self.p.body
        f = 0.5 * bp.air_density_kg_m3 * bp.drag_area_m2 * v * v + bp.rolling_resistance * bp.mass_kg * bp.gravity_m_s2
        return 100.0 * f / self.dp.pedal_full_force_n if v > 0 else 0.0

    def update(self, t_s: float, dt_s: float, x: float, y: float, yaw: float, vx: float,
               yaw_rate: float = 0.0) -> DriverOutput:
        """New pedal and steering-wheel target from the current truth (a human sees it)."""
        if self.long_mode == "pedal":
            self.pedal_pct = interp_profile(self.pedal_points, t_s)
        elif self.long_mode == "speed":
            e = self.speed_target_m_s - vx
            self.integral_pct += self.dp.speed_ki_pct_per_m * e * dt_s
            self.integral_pct = min(100.0, max(0.0, self.integral_pct))
            self.pedal_pct = min(100.0, max(0.0, self.integral_pct + self.dp.speed_kp_pct_per_m_s * e))
        else:
            self.pedal_pct = 0.0
        if self.lat_mode == "steer":
            self.target_deg = interp_profile(self.steer_points, t_s)
        elif self.lat_mode == "path" and self.path is not None:
            self.target_deg = self._pursuit_deg(x, y, yaw, vx, yaw_rate)
        else:
            self.target_deg = 0.0
        lock = self.dp.max_steering_wheel_deg
        self.target_deg = max(-lock, min(lock, self.target_deg))
        return DriverOutput(self.pedal_pct, self.target_deg)

    def _pursuit_deg(self, x, y, yaw, vx, yaw_rate=0.0) -> float:
        bp = self.p.body
        L = bp.wheelbase_m
        v = max(abs(vx), 1.0)
        s_m, e, _ = self.path.project(x, y)
        psi_p, kappa_p = self.path.heading_curvature_at(s_m)
        d = max(self.dp.preview_min_m, self.preview_time_s * v)
        he = math.atan2(math.sin(yaw - psi_p), math.cos(yaw - psi_p))
        e_p = e + d * math.sin(he) + 0.5 * d * d * (self.dp.yaw_rate_gain * yaw_rate / v - kappa_p)
        _, kappa_ff = self.path.heading_curvature_at(s_m + v * self.dp.feedforward_time_s)
        delta = (L + self.k_us * v * v) * (kappa_ff - 2.0 * self.dp.error_gain * e_p / (d * d))
        return math.degrees(delta) * bp.steering_ratio

    def steer_filter(self, dt_s: float) -> float:
        """Advance the steering-wheel lag and rate limit by dt; returns the angle [deg]."""
        dp = self.dp
        key = (dt_s, dp.steer_lag_s, dp.steer_rate_limit_deg_s)
        if key != self._filter_key:               # constants computed once per value of what they use
            _, lag, rate = self._filter_key = key
            self._filter_gain = None if lag <= 0 else min(1.0, dt_s / lag)
            self._filter_max_step = rate * dt_s
        sw = self.steering_wheel_deg
        gain = self._filter_gain
        want = self.target_deg if gain is None else sw + (self.target_deg - sw) * gain
        max_step = self._filter_max_step
        # max(-max_step, min(max_step, want - sw)) spelt out as min(a, b) and max(a, b) decide
        # (b if b < a else a; b if b > a else a): the same value, without two calls every 1 ms
        step = want - sw
        step = step if step < max_step else max_step
        step = step if step > -max_step else -max_step
        self.steering_wheel_deg = sw = sw + step
        self.steering_wheel_rate_deg_s = step / dt_s if dt_s > 0 else 0.0
        return sw
