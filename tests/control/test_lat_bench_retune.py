"""Bench retune of the lateral controllers (docs/lateral-results.md): NLMPC actuator lag,
tyre-force limit of FLC/SMC, and the compare table's actuator columns."""
import math

import numpy as np
import pytest

from ecu.control.lateral.base import LateralState
from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.flc import FlcLateralController
from ecu.control.lateral.model import BicycleModel
from ecu.control.lateral.nlmpc import NlmpcLateralController, actuator_step_gain, numpy_cost
from ecu.control.lateral.smc import SmcLateralController

CAL = load_lateral_calibration()
TS = CAL.ts_s
M = BicycleModel(CAL.vehicle)


def st(vy, wz, vx, ref, ref_dot=0.0, delta=0.0, ay=None):
    return LateralState(vx, vy, wz, ref, ref + TS * ref_dot, ref_dot, delta, TS, ay)


def test_actuator_gain():
    assert actuator_step_gain(TS, 0.0) == 1.0
    assert actuator_step_gain(TS, 0.06) == pytest.approx(0.01 / 0.07)


def test_nlmpc_cost_with_actuator_lag_matches_python():
    ctrl = NlmpcLateralController(CAL)
    assert ctrl.actuator_tau_s == pytest.approx(float(CAL.nlmpc.actuator_tau_s))
    x = st(0.3, 0.1, 30.0, 0.2, 0.5, 0.02)
    u = np.array([500.0, 1000.0, -200.0, 0.0, 300.0])[: ctrl.n]
    p = ctrl.parameters(x, 100.0)
    j_np = numpy_cost(M, TS, ctrl.m, ctrl.n, ctrl.q, ctrl.r, ctrl.r_abs, u, p, ctrl.actuator_tau_s)
    assert ctrl.cost(u, x, 100.0) == pytest.approx(j_np, rel=1e-9)


def test_nlmpc_internal_actuator_state_follows_commands():
    ctrl = NlmpcLateralController(CAL)
    ctrl.reset()
    g = actuator_step_gain(TS, ctrl.actuator_tau_s)
    act = 0.0
    for _ in range(5):
        u = ctrl.step(st(0.0, 0.0, 30.0, 0.1))
        act += g * (u - act)
    assert ctrl._mz_act_nm == pytest.approx(act)


def test_nlmpc_with_lag_tracks_lagged_plant():
    """Closed loop on the model with a real 60 ms first-order actuator: settles, no limit cycle."""
    ctrl = NlmpcLateralController(CAL)
    ctrl.reset()
    x = (0.0, 0.0, 30.0)
    act, g = 0.0, actuator_step_gain(TS, 0.06)
    ws = []
    for _ in range(300):
        u = ctrl.step(st(x[0], x[1], x[2], 0.1))
        act += g * (u - act)
        x = M.step_rk4(*x, act, 0.0, TS)
        ws.append(x[1])
    tail = np.array(ws[-100:])
    assert np.ptp(tail) < 2e-3
    # r_abs (like the WOSA's R) leaves a steady-state error where Mz alone must hold the
    # yaw rate (no steering here); in a DLC the steering carries the steady part
    assert 0.03 < tail[-1] <= 0.1


def test_ay_limited_tyre_forces_clip_to_share():
    vy, wz, vx, d = 0.0, 0.05, 33.3, math.radians(8.0)      # far beyond the linear range
    fyf, fyr = M.tyre_forces(vy, wz, vx, d)
    lf, lr = M.tyre_forces_ay_limited(vy, wz, vx, d, ay_m_s2=4.0, gain=1.5, offset_m_s2=1.0)
    f_tot = M.m_kg * (1.5 * 4.0 + 1.0)
    wb = M.a_m + M.b_m
    assert abs(lf) == pytest.approx(min(abs(fyf), f_tot * M.b_m / wb))
    assert abs(lr) <= f_tot * M.a_m / wb + 1e-9
    assert M.tyre_forces_ay_limited(vy, wz, vx, d, None) == (fyf, fyr)   # unknown Ay: linear


def test_flc_and_smc_unchanged_in_linear_range_and_limited_beyond():
    cal = CAL
    flc_lin = FlcLateralController(cal)
    flc_lin.tyre_force_limit = "none"
    flc_ay = FlcLateralController(cal)
    flc_ay.tyre_force_limit = "ay"
    small = st(0.05, 0.02, 30.0, 0.03, 0.0, math.radians(0.3), ay=0.6)
    assert flc_ay.step(small) == pytest.approx(flc_lin.step(small))
    big = st(-0.3, 0.08, 33.3, 0.09, 0.0, math.radians(8.0), ay=3.0)
    # the linear model's front force would demand a large clockwise moment; clipped: much less
    assert abs(flc_ay.step(big)) < abs(flc_lin.step(big))
    smc_lin = SmcLateralController(cal)
    smc_lin.tyre_force_limit = "none"
    smc_ay = SmcLateralController(cal)
    smc_ay.tyre_force_limit = "ay"
    assert smc_ay.step(small) == pytest.approx(smc_lin.step(small), rel=1e-9, abs=1e-6)
    assert abs(smc_ay.step(big)) < abs(smc_lin.step(big))


def test_compare_tables_rank_and_flag(tmp_path):
    from hil_sim.compare import write_tables
    res = {("dlc-high-mu", "wosa"): {"yaw_rate_mse": 2e-4, "max_abs_beta_deg": 2.4, "completed": True,
                                    "max_abs_ay_g": 0.6, "max_abs_vy_m_s": 1.4,
                                    "mz_total_variation_per_s": 5000.0,
                                    "tv_torque_total_variation_per_s": 30.0, "mz_saturation_share": 0.0},
           ("dlc-high-mu", "flc"): {"yaw_rate_mse": 1e-3, "max_abs_beta_deg": 2.7, "completed": False,
                                   "completed_reason": "2.70 m off the path > 2.5",
                                   "max_abs_ay_g": 0.62, "max_abs_vy_m_s": 1.6,
                                   "mz_total_variation_per_s": 4000.0}}
    write_tables(tmp_path, ["dlc-high-mu"], ["wosa", "flc"], res, 12.0)
    md = (tmp_path / "compare.md").read_text()
    assert "| yaw-rate MSE | **wosa < flc** | flc < wosa ~ smc < nlmpc" in md
    assert "| Mz chattering | **flc < wosa** |" in md
    assert "| max \\|beta\\| | **wosa < flc** |" in md
    assert "Not completed: flc (2.70 m off the path > 2.5)" in md
    assert "TV-motor torque chattering" in md and "SMC tracked the yaw target best" in md
    csv = (tmp_path / "compare.csv").read_text().splitlines()
    assert "tv_torque_total_variation_per_s" in csv[0]


def test_scalar_wosa_equals_generic_solver():
    from ecu.control.lateral.wosa import WosaLateralController
    c = WosaLateralController(CAL)
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = st(rng.normal(0, 0.5), rng.normal(0, 0.2), rng.uniform(5, 40), rng.normal(0, 0.2),
               rng.normal(0, 1), rng.normal(0, 0.03))
        assert c.step(x) == pytest.approx(c.step_matrix(x), rel=1e-9, abs=1e-6)


def test_scalar_vy_observer_equals_generic_solver():
    from ecu.control.lateral.vy_observer import VyObserver
    obs = VyObserver(CAL)
    rng = np.random.default_rng(2)
    vy = 0.0
    for _ in range(50):
        ay, wz, vx, d = rng.normal(0, 3), rng.normal(0, 0.2), rng.uniform(5, 40), rng.normal(0, 0.03)
        obs.vy_m_s = vy
        got = obs.step(ay, wz, vx, d, TS)
        w = np.array([-vx * wz, obs.model_vy(ay, wz, vx, d)])
        u = obs._wosa.control(np.array([vy]), [ay], w)
        ref = float(obs._wosa.predict_state(np.array([vy]), u, w)[0])
        lim = obs.tan_beta_max * vx
        assert got == pytest.approx(max(-lim, min(lim, ref)), rel=1e-9, abs=1e-12)
        assert obs.fy_est_n == pytest.approx(float(u[0]), rel=1e-12)
        vy = got
