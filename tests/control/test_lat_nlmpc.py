"""NLMPC (6.1)-(6.17): objective, bounds, tracking, warm start, fallback."""
from hil_sim.core.config import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from ecu.control.lateral.base import LateralState
from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.model import BicycleModel
from ecu.control.lateral.nlmpc import NlmpcLateralController, numpy_cost
from ecu.control.lateral.wosa import WosaLateralController

CAL = load_lateral_calibration()
TS = CAL.ts_s
M = BicycleModel(CAL.vehicle)
MZ_MAX = CAL.lateral.mz_max_nm


def st(vy, wz, vx, ref, ref_dot=0.0, delta=0.0):
    return LateralState(vx, vy, wz, ref, ref + TS * ref_dot, ref_dot, delta, TS)


@pytest.fixture(scope="module")
def ctrl():
    return NlmpcLateralController(CAL)


def test_horizons_from_calibration(ctrl):
    assert ctrl.m == 20 and 1 <= ctrl.n <= ctrl.m


def test_cost_matches_plain_python(ctrl):
    x = st(0.3, 0.1, 30.0, 0.2, 0.5, 0.02)
    u = np.array([500.0, 1000.0, -200.0, 0.0, 300.0])[: ctrl.n]
    p = ctrl.parameters(x, 100.0)
    j_np = numpy_cost(M, TS, ctrl.m, ctrl.n, ctrl.q, ctrl.r, ctrl.r_abs, u, p, ctrl.actuator_tau_s)
    assert ctrl.cost(u, x, 100.0) == pytest.approx(j_np, rel=1e-9)


def test_solution_is_optimal_against_slsqp(ctrl):
    ctrl.reset()
    x = st(0.2, 0.05, 30.0, 0.15, 0.3, 0.01)
    p = ctrl.parameters(x, 0.0)          # before the step (it advances the actuator-lag state)
    u0 = ctrl.step(x)
    assert ctrl.last_status == "ok"
    fun = lambda z: numpy_cost(M, TS, ctrl.m, ctrl.n, ctrl.q, ctrl.r, ctrl.r_abs, z * MZ_MAX, p,
                               ctrl.actuator_tau_s) * 1e4
    res = minimize(fun, np.zeros(ctrl.n), method="SLSQP", bounds=[(-1, 1)] * ctrl.n,
                   options={"ftol": 1e-12, "maxiter": 200})
    j_slsqp = res.fun / 1e4
    assert ctrl.last_cost <= j_slsqp * (1 + 1e-6) + 1e-12
    assert u0 == pytest.approx(ctrl.last_plan_nm[0])


def test_tracks_step_reference_on_model():
    # the printed problem (no actuator lag, R_abs a mere regulariser): the bench
    # calibration's R_abs = 1e-9 leaves a steady-state error where Mz alone holds the yaw rate
    ctrl = NlmpcLateralController(replace(CAL, nlmpc=replace(CAL.nlmpc, r_abs=1e-12, actuator_tau_s=0.0)))
    ctrl.reset()
    x = (0.0, 0.0, 30.0)
    ws = []
    for k in range(200):
        u = ctrl.step(st(x[0], x[1], x[2], 0.2))
        assert -MZ_MAX - 1e-6 <= u <= MZ_MAX + 1e-6
        x = M.step_rk4(*x, u, 0.0, TS)
        ws.append(x[1])
    assert abs(ws[-1] - 0.2) < 0.005
    assert max(ws) < 0.2 * 1.15


def test_respects_bounds_617(ctrl):
    for sign in (1.0, -1.0):
        ctrl.reset()
        for _ in range(5):                                  # needs far more than the bound
            u = ctrl.step(st(0.0, 0.0, 30.0, sign * 1.0))
            assert np.all(np.abs(ctrl.last_plan_nm) <= MZ_MAX * (1 + 1e-9))
        assert u == pytest.approx(sign * MZ_MAX, rel=1e-6)
        assert np.max(sign * ctrl.last_plan_nm) == pytest.approx(MZ_MAX, rel=1e-6)


def test_warm_start_and_iterations(ctrl):
    ctrl.reset()
    x = (0.0, 0.0, 30.0)
    iters = []
    for _ in range(20):
        u = ctrl.step(st(x[0], x[1], x[2], 0.1))
        x = M.step_rk4(*x, u, 0.0, TS)
        assert ctrl.last_status == "ok"
        iters.append(ctrl.last_iterations)
    # a QP in Mz: one SQP iteration solves it (0 once the warm start is already optimal)
    assert max(iters) == 1 and all(0 <= i <= ctrl.max_iter for i in iters)


def test_the_step_reads_no_clock_and_repeats_exactly():
    """Two controllers fed the same states give the same moments, iterations and statuses."""
    import time as _time
    runs = []
    for _ in range(2):
        c = NlmpcLateralController(CAL)
        x = (0.0, 0.0, 30.0)
        trace = []
        for k in range(30):
            u = c.step(st(x[0], x[1], x[2], 0.1 if k < 15 else -0.1))
            trace.append((u, c.last_iterations, c.last_status))
            x = M.step_rk4(*x, u, 0.0, TS)
        runs.append(trace)
        _time.sleep(0.01)
    assert runs[0] == runs[1]
    import ecu.control.lateral.nlmpc as mod
    assert not hasattr(mod, "time")                          # no clock module in the controller


def test_fallback_on_solver_failure():
    c = NlmpcLateralController(CAL)
    x = (0.0, 0.0, 30.0)
    for _ in range(10):
        u = c.step(st(x[0], x[1], x[2], 0.1))
        x = M.step_rk4(*x, u, 0.0, TS)
    plan = c.last_plan_nm.copy()

    def broken(**kw):
        raise RuntimeError("solver crashed")
    c._solver = broken
    u1 = c.step(st(x[0], x[1], x[2], 0.1))
    assert c.last_status == "fallback"
    assert u1 == pytest.approx(plan[1])                     # previous plan shifted
    for _ in range(c.n):
        u = c.step(st(x[0], x[1], x[2], 0.1))
        assert c.last_status == "fallback"
        assert np.isfinite(u) and abs(u) <= MZ_MAX


def test_late_flag_and_policy():
    """"late" = the iteration budget was used up (max_iter = 0 leaves no iteration)."""
    nl = replace(CAL.nlmpc, max_iter=0)
    c = NlmpcLateralController(replace(CAL, nlmpc=nl))
    c.step(st(0.0, 0.0, 30.0, 0.1))
    assert c.last_status == "late" and c.last_iterations == 0      # flagged, iterate used
    nl = replace(CAL.nlmpc, max_iter=0, late_policy="fallback")
    c = NlmpcLateralController(replace(CAL, nlmpc=nl))
    u = c.step(st(0.0, 0.0, 30.0, 0.1))
    assert c.last_status == "fallback" and np.isfinite(u)   # no plan yet -> WOSA law
    assert u == pytest.approx(WosaLateralController(CAL).step(st(0.0, 0.0, 30.0, 0.1)))
