"""Vy controller-output observer (5.43)-(5.47) on a simulated bicycle model."""
import math

import numpy as np
import pytest

from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.model import BicycleModel
from ecu.control.lateral.vy_observer import VyObserver

CAL = load_lateral_calibration()
TS = CAL.ts_s
M = BicycleModel(CAL.vehicle)


def simulate(obs, T=8.0, vx=30.0, ay_bias=0.0, vy0_hat=0.5):
    obs.reset(vy0_hat)
    x = (0.0, 0.0, vx)
    err = []
    vys = []
    for k in range(int(T / TS)):
        t = k * TS
        delta = math.radians(1.5) * math.sin(2 * math.pi * 0.4 * t)
        x = M.step_rk4(*x, 0.0, delta, TS)
        ay = M.lateral_acceleration(x[0], x[1], x[2], delta) + ay_bias
        vy_hat = obs.step(ay, x[1], x[2], delta, TS)
        err.append(vy_hat - x[0])
        vys.append(x[0])
    return np.array(err), np.array(vys)


def test_coo_force_is_m_ay():
    obs = VyObserver(CAL)
    obs.step(2.0, 0.1, 30.0, 0.01, TS)
    assert obs.fy_est_n == pytest.approx(CAL.vehicle.mass_kg * 2.0)      # (5.47), R = 0
    assert obs.ay_hat_m_s2 == pytest.approx(2.0)                         # output tracks Ay


def test_kinematic_integration_without_leak():
    obs = VyObserver(CAL, leak_tau_s=0.0)
    obs.reset(0.0)
    vy = obs.step(2.0, 0.05, 30.0, 0.0, TS)
    assert vy == pytest.approx(TS * (2.0 - 30.0 * 0.05))                  # (5.44) with ts d_k


def test_converges_on_bicycle_model():
    err, vys = simulate(VyObserver(CAL))
    assert np.max(np.abs(vys)) > 0.1                                      # a real lateral motion
    assert abs(err[0]) > 0.4
    tail = err[int(4.0 / TS):]
    assert np.max(np.abs(tail)) < 0.03


def test_pure_coo_keeps_initial_error_leak_removes_it():
    err_pure, _ = simulate(VyObserver(CAL, leak_tau_s=0.0))
    assert abs(err_pure[-1]) > 0.4                                        # integration never forgets
    err_leak, _ = simulate(VyObserver(CAL))
    assert abs(err_leak[-1]) < 0.03


def test_ay_bias_drift_is_bounded():
    err_pure, _ = simulate(VyObserver(CAL, leak_tau_s=0.0), vy0_hat=0.0, ay_bias=0.2)
    err_leak, _ = simulate(VyObserver(CAL), vy0_hat=0.0, ay_bias=0.2)
    assert abs(err_pure[-1]) > 1.0                                        # 0.2 m/s^2 * 8 s
    assert np.max(np.abs(err_leak)) < 0.3


def test_plausibility_and_low_speed():
    obs = VyObserver(CAL, leak_tau_s=0.0)
    for _ in range(500):
        vy = obs.step(9.0, 0.0, 20.0, 0.0, TS)
    assert abs(vy) <= math.tan(CAL.vy_observer.beta_max_rad) * 20.0 + 1e-9
    assert obs.step(1.0, 0.1, 1.0, 0.0, TS) == 0.0
