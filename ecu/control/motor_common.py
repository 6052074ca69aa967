"""Pieces shared by the traction- and TV-motor controllers of the MCU.

- `TorqueLimiter`: |tau| <= min(T_max, P_max / |omega|, external limit), then a
  rate limit |d tau / dt| <= rate (docs/vehicle.md: torque limited by the
  power/speed curve; docs/design.md §6 "Control": motor torque and power limits,
  rate limits).
- `ModeObserver`: steady-state Kalman filter on one shaft mode
  (`ecu.control.axle_model.ModeModel`, Euler-discretised like (3.3)) that
  estimates the half-shaft twist and the mode's tyre force from the measured
  motor speed and wheel speeds, which the WOSA prediction (3.8) needs: the
  twist is not measured. The tyre force is a random-walk state.
- `FirstOrderLag`: discrete first-order filter (reference filter, motor lag).
- `FreshnessDetector`: whether a held CAN value is new this task.
- `MotorWosaController`: what the two motor controllers share: the WOSA law on
  the axle model, the shaft-mode observer, the reference filter, the motor lag
  and the limiter, and `commit` (the observer advances with the torque commanded).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from .axle_model import ModeModel
from .calibration import Calibration, McuObserverCal
from .wosa import LinearWosa, row_dot, euler_discretise


class FirstOrderLag:
    """y[k+1] = y[k] + a (x - y[k]), a = 1 - exp(-ts / tau); tau = 0 passes x through.

    ``tau_decrease_s`` (optional): a different time constant while |x| < |y| (the
    magnitude falls), e.g. a faster reference filter for torque reductions."""

    def __init__(self, tau_s: float, ts_s: float, y0: float = 0.0, tau_decrease_s: float | None = None):
        self.a = 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-ts_s / tau_s)
        if tau_decrease_s is None:
            self.a_dec = self.a
        else:
            self.a_dec = 1.0 if tau_decrease_s <= 0.0 else 1.0 - math.exp(-ts_s / tau_decrease_s)
        self.y0 = y0
        self.y = y0

    def reset(self, y0: float | None = None) -> None:
        self.y = self.y0 if y0 is None else y0

    def step(self, x: float) -> float:
        a = self.a_dec if abs(x) < abs(self.y) and x * self.y >= 0.0 else self.a
        self.y += a * (x - self.y)
        return self.y


class FreshnessDetector:
    """Is a held CAN value new this task? New if it changed, or if a full
    message period passed (a new frame with an unchanged value)."""

    def __init__(self, period_steps: int):
        self.period_steps = max(1, int(period_steps))
        self.last = None
        self.age = 0

    def reset(self) -> None:
        self.last = None
        self.age = 0

    def update(self, value) -> bool:
        self.age += 1
        if value != self.last or self.age >= self.period_steps:
            self.last = value
            self.age = 0
            return True
        return False


def period_steps(period_s: float, ts_s: float) -> int:
    return max(1, int(round(period_s / ts_s)))


class TorqueLimiter:
    """Torque, power/speed and rate limits of one motor."""

    def __init__(self, max_torque_nm: float, max_power_w: float, rate_limit_nm_s: float, ts_s: float):
        self.max_torque_nm = max_torque_nm
        self.max_power_w = max_power_w
        self.max_step_nm = rate_limit_nm_s * ts_s
        self.last_nm = 0.0
        self.limited = False

    def reset(self) -> None:
        self.last_nm = 0.0
        self.limited = False

    def available_nm(self, speed_rad_s: float, external_limit_nm: float | None = None) -> float:
        """Largest |torque| at this motor speed: min(T_max, P_max/|omega|, external)."""
        lim = self.max_torque_nm
        w = abs(speed_rad_s)
        if w > 1e-6:
            lim = min(lim, self.max_power_w / w)
        if external_limit_nm is not None:
            lim = min(lim, max(external_limit_nm, 0.0))
        return lim

    def limit(self, request_nm: float, speed_rad_s: float, external_limit_nm: float | None = None) -> float:
        lim = self.available_nm(speed_rad_s, external_limit_nm)
        tau = min(max(request_nm, -lim), lim)
        lo, hi = self.last_nm - self.max_step_nm, self.last_nm + self.max_step_nm
        tau_r = min(max(tau, lo), hi)
        self.limited = (tau != request_nm) or (tau_r != tau)
        self.last_nm = tau_r
        return tau_r


class ModeObserver:
    """Kalman filter for z = [w_motor, th, w_wheel, F] of a `ModeModel`.

    Each task: `correct(w_motor_meas, w_wheel_meas, fresh_motor, fresh_wheel)`
    gives z[k|k]; the controller uses it; `predict(tau_applied)` gives
    z[k+1|k]. The measurements may arrive on CAN slower than the task
    (wheel speeds and motor speed every 10 ms, the TV motor speed every
    100 ms). Correcting with a held (stale) value every task makes filter and
    deadbeat law chatter at the task rate, so only fresh channels correct.
    The gains are the steady-state Kalman gains for a measurement every task
    (DARE), applied only when a channel is fresh: with slower measurements the
    filter is slower but stays stable whatever the pattern. (Gains optimal for
    the 10/100 ms pattern were tried: larger, they destabilise the loop as soon
    as values do arrive every task, e.g. on a faster bus.)
    """

    def __init__(self, mode: ModeModel, ts_s: float, noise: McuObserverCal, wheel_meas_scale: float = 2.0,
                 substeps: int = 1):
        A, B, C, Cf = mode.matrices()
        self.Ad, S = euler_discretise(A, ts_s, substeps)    # (3.5) Euler, as the WOSA model
        self.Bd = S @ B
        self.C = C
        self.C_shaft_force = Cf
        Qn = np.diag(np.array([noise.speed_process_std_rad_s2, noise.twist_process_std_rad_s,
                               noise.speed_process_std_rad_s2, noise.force_process_std_n_s]) ** 2 * ts_s)
        # the mode's wheel speed is the sum/difference of two sensors
        Rn = np.diag(np.array([noise.speed_meas_std_rad_s,
                               noise.speed_meas_std_rad_s * math.sqrt(wheel_meas_scale)]) ** 2)
        P = solve_discrete_are(self.Ad.T, C.T, Qn, Rn)       # prior covariance
        self.L_both = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rn)
        self.L_motor = (P @ C[0]) / (C[0] @ P @ C[0] + Rn[0, 0])
        self.L_wheel = (P @ C[1]) / (C[1] @ P @ C[1] + Rn[1, 1])
        # the mode's C picks two states (`ModeModel.matrices`: entries 0 and 1 only): C z on
        # Python floats is then exact in any order, numpy's included (its products with several
        # rows fuse multiply-adds, exact here too); summed from +0.0 as numpy does (signed zeros
        # alike)
        self._c_rows = tuple(tuple(row) for row in np.asarray(C, dtype=float).tolist())
        self._bd0 = np.ascontiguousarray(self.Bd[:, 0])
        self.z = np.zeros(4)
        self._initialised = False

    def reset(self) -> None:
        self.z = np.zeros(4)
        self._initialised = False

    def correct(self, w_motor_meas: float, w_wheel_meas: float, fresh_motor: bool = True,
                fresh_wheel: bool = True) -> np.ndarray:
        if not self._initialised:
            self.z = np.array([w_motor_meas, 0.0, w_wheel_meas, 0.0])
            self._initialised = True
        z = self.z.tolist()
        c_m, c_w = self._c_rows
        i_motor = w_motor_meas - row_dot(c_m, z)            # innovation = y - C z
        i_wheel = w_wheel_meas - row_dot(c_w, z)
        if fresh_motor and fresh_wheel:
            self.z = self.z + self.L_both @ np.array([i_motor, i_wheel])
        elif fresh_motor:
            self.z = self.z + self.L_motor * i_motor
        elif fresh_wheel:
            self.z = self.z + self.L_wheel * i_wheel
        return self.z

    def predict(self, tau_applied_nm: float) -> None:
        self.z = self.Ad @ self.z + self._bd0 * tau_applied_nm

    @property
    def tyre_force_n(self) -> float:
        return float(self.z[3])

    @property
    def shaft_force_n(self) -> float:
        return float((self.C_shaft_force @ self.z)[0])


class MotorWosaController:
    """Base of `TractionMotorController` and `TvMotorController` (one call per MCU task).

    ``model``: the axle model of the WOSA law (exogenous tyre forces); ``mode``: the shaft
    mode the observer estimates; ``wosa_cal``: the ``[mcu_trac]`` / ``[mcu_tv]`` section
    (q, r, substeps, reference filter); ``limits``: (max torque [N m], max power [W], rate
    limit [N m/s]) of the motor; ``motor_tau_s``: its first-order torque lag."""

    def __init__(self, cal: Calibration, ts_s: float | None, model, mode: ModeModel, wosa_cal,
                 limits: tuple[float, float, float], motor_tau_s: float,
                 reference_tau_decrease_s: float | None = None):
        self.cal = cal
        self.ts_s = cal.tasks.mcu_period_s if ts_s is None else ts_s
        c = wosa_cal
        self.model = model
        self.wosa = LinearWosa(model.A, model.B, model.C, self.ts_s, c.q, c.r, E=model.E,
                               substeps=c.substeps)                              # (3.15)
        self.observer = ModeObserver(mode, self.ts_s, cal.mcu_observer, substeps=c.substeps)
        self.limiter = TorqueLimiter(*limits, self.ts_s)
        self.reference = FirstOrderLag(c.reference_time_constant_s, self.ts_s,
                                       tau_decrease_s=reference_tau_decrease_s)
        self.motor_lag = FirstOrderLag(motor_tau_s, self.ts_s)
        self.last_request_nm = 0.0

    def reset(self) -> None:
        self.observer.reset()
        self.limiter.reset()
        self.reference.reset()
        self.motor_lag.reset()
        self.last_request_nm = 0.0

    def commit(self, tau_cmd_nm: float) -> None:
        """Advance the observer with the torque actually commanded this task."""
        self.limiter.last_nm = tau_cmd_nm
        self.observer.predict(self.motor_lag.step(tau_cmd_nm))

    @property
    def torque_limited(self) -> bool:
        return self.limiter.limited
