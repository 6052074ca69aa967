"""Yaw-rate reference for lateral control, (5.7)-(5.9).

Understeer gradient (5.7), SI (stiffness per radian), in rad/(m/s^2):

    K_us = m/(a+b) (b/Cf - a/Cr)

Reference (5.8), the steady-state yaw rate of the linear bicycle model (for
small delta; tan(delta) as printed):

    w_ref = Vx tan(delta) / (a + b + K_us Vx^2)

Limited reference (5.9) for low friction, |w_ref| <= w_lim. Two modes
(``[yaw_reference] limit_mode``):

- ``"ay"`` (default): the dissertation's w_lim = A_y g / V_x with A_y in g,
  i.e. ``|Ay| / Vx`` with Ay in m/s^2. Here ``w_lim = gain |Ay_f| / Vx +
  offset / Vx`` with Ay_f the low-pass filtered measured Ay; gain 1, offset 0
  is exactly (5.9).
- ``"friction"``: ``w_lim = margin mu_assumed g / Vx``.

Why "ay" is the default: the VCU has no friction estimator, so a
friction-based limit needs a fixed ``mu_assumed`` that is either too
conservative on dry roads or no limit at all on wet ones; the measured Ay
carries the friction the tyres are actually delivering (at steady state Ay =
Vx wz exactly, so (5.9) is the yaw rate the road is currently supporting) and
it is the dissertation's choice, which keeps the comparison of chapters 5-7.
Its weakness is at turn-in, where Ay lags the steering: with offset 0 the
limited reference can never lead the car, so a small offset (0.5 m/s^2,
calibrated) lets it lead by a little. ``"friction"`` stays selectable.

The reference can be smoothed by a first-order filter (``ref_filter_tau_s``,
0 = off); its derivative (needed by SMC (6.30) and for y*_{k+1} of WOSA
(5.21)) is the low-pass filtered finite difference, and
``y*_{k+1} = w_ref + ts dw_ref/dt``. Divisions by Vx use a floor speed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.control.calibration import VehicleCal
from ecu.control.lateral.calibration import LateralCalibration

LIMIT_MODES = ("ay", "friction")


def understeer_gradient(vehicle: VehicleCal) -> float:
    """K_us (5.7) [rad/(m/s^2)]."""
    return vehicle.understeer_gradient_rad_s2_m


def yaw_rate_reference(vx_m_s: float, delta_rad: float, wheelbase_m: float,
                       k_us_rad_s2_m: float) -> float:
    """(5.8) [rad/s]. The denominator is kept >= 10 % of the wheelbase, which only
    matters for an oversteering calibration (K_us < 0) beyond its critical speed."""
    den = wheelbase_m + k_us_rad_s2_m * vx_m_s * vx_m_s
    den = max(den, 0.1 * wheelbase_m)
    return vx_m_s * math.tan(delta_rad) / den


def limited_yaw_rate_ay(ay_m_s2: float, vx_m_s: float, vx_floor_m_s: float,
                        gain: float = 1.0, offset_m_s2: float = 0.0) -> float:
    """(5.9): w_lim = A_y[g] g / Vx = |Ay| / Vx (SI), optionally gain/offset; >= 0."""
    return (gain * abs(ay_m_s2) + offset_m_s2) / max(abs(vx_m_s), vx_floor_m_s)


def limited_yaw_rate_friction(mu: float, vx_m_s: float, vx_floor_m_s: float,
                              margin: float = 1.0, g_m_s2: float = 9.81) -> float:
    """Friction-based alternative: w_lim = margin mu g / Vx; >= 0."""
    return margin * mu * g_m_s2 / max(abs(vx_m_s), vx_floor_m_s)


@dataclass
class YawReferenceOutput:
    yaw_rate_ref_rad_s: float           # after limiting and smoothing
    yaw_rate_ref_next_rad_s: float      # y*_{k+1}
    yaw_rate_ref_dot_rad_s2: float
    yaw_rate_ref_unlimited_rad_s: float  # (5.8)
    yaw_rate_limit_rad_s: float         # (5.9) or friction limit (inf when not limiting)
    limited: bool                       # the limit cut the reference this step


class YawReference:
    """Stateful reference generator: (5.8), the limit (5.9), smoothing, derivative."""

    def __init__(self, cal: LateralCalibration, limit_mode: str | None = None):
        c = cal.yaw_reference
        self.vehicle = cal.vehicle
        self.k_us = understeer_gradient(cal.vehicle)
        self.wheelbase_m = cal.vehicle.wheelbase_m
        self.vx_floor_m_s = float(c.vx_floor_m_s)
        self.limit_mode = str(limit_mode or c.limit_mode)
        if self.limit_mode not in LIMIT_MODES:
            raise ValueError(f"yaw_ref_limit_mode = {self.limit_mode!r}, expected one of {LIMIT_MODES}")
        self.ay_filter_tau_s = float(c.ay_filter_tau_s)
        self.ay_gain = float(c.ay_limit_gain)
        self.ay_offset_m_s2 = float(c.ay_limit_offset_m_s2)
        self.mu_assumed = float(c.mu_assumed)
        self.friction_margin = float(c.friction_margin)
        self.g_m_s2 = float(c.gravity_m_s2)
        self.ref_filter_tau_s = float(c.ref_filter_tau_s)
        self.ref_dot_filter_tau_s = float(c.ref_dot_filter_tau_s)
        self.reset()

    def reset(self) -> None:
        self._ay_f = None
        self._ref = None
        self._ref_dot = 0.0

    @staticmethod
    def _lp(prev: float, new: float, tau_s: float, ts_s: float) -> float:
        if tau_s <= 0.0:
            return new
        return prev + ts_s / (tau_s + ts_s) * (new - prev)

    def step(self, delta_rad: float, vx_m_s: float, ay_m_s2: float, ts_s: float,
             limit: bool) -> YawReferenceOutput:
        w_un = yaw_rate_reference(vx_m_s, delta_rad, self.wheelbase_m, self.k_us)   # (5.8)
        self._ay_f = ay_m_s2 if self._ay_f is None else self._lp(self._ay_f, ay_m_s2,
                                                                 self.ay_filter_tau_s, ts_s)
        w_lim = math.inf
        if limit:
            if self.limit_mode == "ay":                                            # (5.9)
                w_lim = limited_yaw_rate_ay(self._ay_f, vx_m_s, self.vx_floor_m_s,
                                            self.ay_gain, self.ay_offset_m_s2)
            else:
                w_lim = limited_yaw_rate_friction(self.mu_assumed, vx_m_s, self.vx_floor_m_s,
                                                  self.friction_margin, self.g_m_s2)
        limited = abs(w_un) > w_lim
        w = math.copysign(w_lim, w_un) if limited else w_un
        if self._ref is None:
            ref, ref_dot = w, 0.0
        else:
            ref = self._lp(self._ref, w, self.ref_filter_tau_s, ts_s)
            ref_dot = self._lp(self._ref_dot, (ref - self._ref) / ts_s, self.ref_dot_filter_tau_s, ts_s)
        self._ref, self._ref_dot = ref, ref_dot
        return YawReferenceOutput(ref, ref + ts_s * ref_dot, ref_dot, w_un, w_lim, limited)
