"""Nonlinear WOSA yaw-moment controller, (5.11)-(5.23) on (3.16)-(3.27).

Plant (5.19): x[k+1] = x + ts (f(x) + B u + B_delta delta), x = [Vy, wz, Vx]
with Vx varying (taken from the state every step, f from `model.BicycleModel`),
y = C x = wz, u = Mz. The control law (5.21) is

    Mz = (ts^2 B^T C^T Q C B + R)^-1 ts B^T C^T Q (y*[k+1] - C x - ts C (f(x) + B_delta delta))

computed by the generic `ecu.control.wosa.NonlinearWosa` with the steering term
folded into its f (delta is exogenous, the controller has no authority over it).
With the physical B = [0, 1/Jz, 0]^T, G = ts C B = ts/Jz, and the existence
condition (5.23) G^T Q G + R != 0 holds for every Q > 0; the constructor
raises `WosaConditionError` otherwise (Q = R = 0).

R: R = 0 is deadbeat (the whole predicted error removed in one 10 ms step,
3.8e5 N m per rad/s). The calibration uses a small R (see lateral.toml
[wosa]); ``deadbeat_fraction`` is the share of the predicted error one step
removes, G^2 Q / (G^2 Q + R).
"""
from __future__ import annotations

import numpy as np

from ecu.control.lateral.base import STATUS_OK, LateralController, LateralState
from ecu.control.lateral.calibration import LateralCalibration
from ecu.control.lateral.model import BicycleModel
from ecu.control.wosa import NonlinearWosa


class WosaLateralController(LateralController):
    name = "wosa"

    def __init__(self, cal: LateralCalibration, q: float | None = None, r: float | None = None,
                 vx_floor_m_s: float | None = None):
        super().__init__()
        self.model = BicycleModel(cal.vehicle)
        self.ts_s = cal.ts_s
        self.q = float(cal.wosa.q if q is None else q)
        self.r = float(cal.wosa.r if r is None else r)
        self.vx_floor_m_s = float(cal.yaw_reference.vx_floor_m_s if vx_floor_m_s is None
                                  else vx_floor_m_s)
        self._delta_rad = 0.0
        self._build(self.ts_s)

    def _build(self, ts_s: float) -> None:
        self.ts_s = ts_s
        # (5.21)-(5.23): the generic solver checks G^T Q G + R != 0 (raises otherwise).
        self._wosa = NonlinearWosa(self._f_with_steering, self.model.B.reshape(3, 1),
                                   self.model.C, ts_s, [[self.q]], [[self.r]])
        g = float(self._wosa.G[0, 0])
        self.condition_value = g * self.q * g + self.r          # (5.23), must be != 0
        self.deadbeat_fraction = g * g * self.q / self.condition_value
        self._k = float(self._wosa.K[0, 0])                     # scalar gain of (5.21)

    def _f_with_steering(self, x: np.ndarray) -> np.ndarray:
        return self.model.f_vec(x) + self.model.B_delta * self._delta_rad

    def step(self, x: LateralState) -> float:
        if x.ts_s != self.ts_s:
            self._build(x.ts_s)
        self._delta_rad = x.delta_rad
        vx = max(x.vx_m_s, self.vx_floor_m_s)
        # (5.21) in scalar form (the 10 ms task budget; numpy costs ~20 us per call):
        # y_free = wz + ts (f_wz(x) + B_delta,wz delta), Mz = K (y*_{k+1} - y_free),
        # identical to self._wosa.control() (tests/control/test_lat_bench_retune.py).
        m = self.model
        f_wz = m.f(x.vy_m_s, x.yaw_rate_rad_s, vx)[1]
        y_free = x.yaw_rate_rad_s + self.ts_s * (f_wz + m.bd_wz * x.delta_rad)
        self.last_status = STATUS_OK
        return self._k * (x.yaw_rate_ref_next_rad_s - y_free)

    def step_matrix(self, x: LateralState) -> float:
        """(5.21) through the generic solver (reference for the scalar `step`)."""
        self._delta_rad = x.delta_rad
        vx = max(x.vx_m_s, self.vx_floor_m_s)
        u = self._wosa.control(np.array([x.vy_m_s, x.yaw_rate_rad_s, vx]),
                               [x.yaw_rate_ref_next_rad_s])
        return float(u[0])
