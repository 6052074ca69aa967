"""Nonlinear model predictive yaw-moment controller, (6.1)-(6.17).

Model (6.4)-(6.14): x = [Vy, wz, Vx] (6.10), x[k+1] = x + ts (f(x) + B u +
B_delta delta) (6.13) with f, B = [0, 1/Jz, 0]^T (physical; (6.7) prints
[0 1 0]^T) and B_delta from `model.BicycleModel` in SI, y = wz.

Problem solved every task period, single shooting over the prediction
horizon m with the control horizon n (moves u_0..u_{n-1}; u_j = u_{n-1} for
j >= n):

    min  Q sum_{k=1..m} (y_ref,k - y_k)^2 + R sum_{j=0..n-1} (u_j - u_{j-1})^2
         + R_abs sum_j u_j^2                                        (6.15)
    s.t. x_{k+1} = x_k + ts (f(x_k) + B u_k + B_delta delta_k)       (6.16)
         Mz_min <= u_j <= Mz_max                                    (6.17)

Actuator lag (not in the dissertation; ``actuator_tau_s``, 0 = printed (6.16)):
the moment reaches the car through CAN, the MCU's TV controller, the TV motor
and the half shafts, measured 50-70 ms late on the bench. The prediction
feeds each move through mz_act[k+1] = mz_act[k] + g (u_k - mz_act[k]),
g = ts/(tau + ts), and the model integrates with mz_act; the controller keeps
its own copy of mz_act from the moments it sent. Without it the optimiser
believes Mz acts at once and (any R tried) the loop limit-cycled at ~1.7 Hz
with Mz bang-bang (docs/lateral-results.md).

u_{-1} is the moment applied in the previous period (so Delta u penalises the
first move too). R_abs (default 1e-10, tiny) regularises the problem where
wz is insensitive to Mz; R_abs = 0 is the printed (6.15). Over the horizon the
steering is held at its current value (the controller cannot know the
driver's future input) and the reference is extrapolated linearly,
y_ref,k = w_ref + k ts dw_ref/dt (y_ref,1 = y*_{k+1}).

Solver: CasADi ``nlpsol`` with ``sqpmethod`` and CasADi's own active-set QP solver
``qrqp`` (qpOASES works too but prints a banner per instance), built once at
construction (decision variables scaled by Mz_max). Because (6.3) keeps Vx
constant over the horizon, f is linear in (Vy, wz) for the given Vx and the
problem is a convex QP in u: the SQP converges in one iteration, and
``max_iter`` bounds the work deterministically. Warm start: previous solution
shifted by one period, with its multipliers.

Failure (solver not successful, non-finite result) -> fallback: the previous
plan shifted by one period (``fallback = "shift"``) while one is left, else
the WOSA law (5.21); status "fallback" ("failed" if no fallback exists).
A solve that used up its iteration budget (``max_iter``, CasADi status
"Maximum_Iterations_Exceeded") is flagged "late"; with ``late_policy =
"fallback"`` its result is replaced, with "use" (default) the iterate is used.

No clock: the step reads no time (docs/design.md §3 "Time"). The runtime times the
whole VCU task; what the controller reports is the SQP iteration count
(``last_iterations``, on the bus as ``VCU_Lateral.SolveIterCount``) and the status,
both functions of the inputs alone, so a virtual-clock run repeats bit for bit.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ecu.control.lateral.base import (STATUS_FAILED, STATUS_FALLBACK, STATUS_LATE, STATUS_OK,
                                      LateralController, LateralState)
from ecu.control.lateral.calibration import LateralCalibration
from ecu.control.lateral.model import BicycleModel
from ecu.control.lateral.wosa import WosaLateralController

# Parameter vector layout of the NLP.
P_VY, P_WZ, P_VX, P_DELTA, P_REF, P_REFDOT, P_UPREV, P_MZACT = range(8)
N_PARAM = 8

QPSOL = "qrqp"
QPSOL_OPTIONS = {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}


def actuator_step_gain(ts_s: float, tau_s: float) -> float:
    """One step of the actuator lag model mz_act += g (u - mz_act): backward Euler of
    tau mz_act' = u - mz_act, g = ts/(tau + ts); tau = 0 gives g = 1 (no lag, printed (6.16))."""
    return ts_s / (tau_s + ts_s) if tau_s > 0.0 else 1.0


def build_cost_function(model: BicycleModel, ts_s: float, m: int, n: int, q: float, r: float,
                        r_abs: float, u_scale_nm: float, actuator_tau_s: float = 0.0):
    """CasADi (z, p) -> J of (6.15)-(6.16), z = u / u_scale (length n), p see P_*."""
    z = ca.SX.sym("z", n)
    p = ca.SX.sym("p", N_PARAM)
    vy, wz, vx = p[P_VY], p[P_WZ], p[P_VX]
    delta, ref, ref_dot, u_prev = p[P_DELTA], p[P_REF], p[P_REFDOT], p[P_UPREV]
    mz_act = p[P_MZACT]
    g_act = actuator_step_gain(ts_s, actuator_tau_s)
    u = z * u_scale_nm
    j_track = 0
    for k in range(m):
        uk = u[min(k, n - 1)]
        mz_act = mz_act + g_act * (uk - mz_act)                            # actuator lag
        vy, wz, vx = model.step_euler(vy, wz, vx, mz_act, delta, ts_s)      # (6.16)
        e = ref + (k + 1) * ts_s * ref_dot - wz                             # y_ref,k - y_k
        j_track = j_track + e * e
    j_du = 0
    j_u = 0
    prev = u_prev
    for j in range(n):
        du = u[j] - prev
        j_du = j_du + du * du
        j_u = j_u + u[j] * u[j]
        prev = u[j]
    J = q * j_track + r * j_du + r_abs * j_u                                # (6.15)
    return z, p, J


def numpy_cost(model: BicycleModel, ts_s: float, m: int, n: int, q: float, r: float, r_abs: float,
               u_nm: np.ndarray, p: np.ndarray, actuator_tau_s: float = 0.0) -> float:
    """The same (6.15) objective evaluated in plain Python (reference for the bench/tests)."""
    vy, wz, vx = float(p[P_VY]), float(p[P_WZ]), float(p[P_VX])
    delta, ref, ref_dot, u_prev = float(p[P_DELTA]), float(p[P_REF]), float(p[P_REFDOT]), float(p[P_UPREV])
    mz_act = float(p[P_MZACT]) if len(p) > P_MZACT else 0.0
    g_act = actuator_step_gain(ts_s, actuator_tau_s)
    jt = 0.0
    for k in range(m):
        mz_act += g_act * (float(u_nm[min(k, n - 1)]) - mz_act)
        vy, wz, vx = model.step_euler(vy, wz, vx, mz_act, delta, ts_s)
        e = ref + (k + 1) * ts_s * ref_dot - wz
        jt += e * e
    du = np.diff(np.concatenate([[u_prev], np.asarray(u_nm, dtype=float)]))
    return q * jt + r * float(du @ du) + r_abs * float(np.dot(u_nm, u_nm))


class NlmpcLateralController(LateralController):
    name = "nlmpc"

    def __init__(self, cal: LateralCalibration, prediction_horizon: int | None = None,
                 control_horizon: int | None = None):
        super().__init__()
        c = cal.nlmpc
        self.cal = cal
        self.model = BicycleModel(cal.vehicle)
        self.m = int(c.prediction_horizon if prediction_horizon is None else prediction_horizon)
        self.n = int(c.control_horizon if control_horizon is None else control_horizon)
        if not 1 <= self.n <= self.m:
            raise ValueError(f"nlmpc: control horizon {self.n} must be in 1..prediction horizon {self.m}")
        self.q = float(c.q)
        self.r = float(c.r)
        self.r_abs = float(c.r_abs)
        self.late_policy = str(c.late_policy)
        self.fallback_mode = str(c.fallback)
        self.max_iter = int(c.max_iter)
        self.actuator_tau_s = float(c.actuator_tau_s)
        self._g_act = actuator_step_gain(cal.ts_s, self.actuator_tau_s)
        self.mz_max_nm = float(cal.lateral.mz_max_nm)           # (6.17), symmetric
        self.mz_min_nm = -self.mz_max_nm
        self.vx_floor_m_s = float(cal.yaw_reference.vx_floor_m_s)
        self._wosa = WosaLateralController(cal)
        self._build(cal.ts_s)
        self.reset()

    # ---- construction -------------------------------------------------------
    def _build(self, ts_s: float) -> None:
        self.ts_s = ts_s
        self._g_act = actuator_step_gain(ts_s, self.actuator_tau_s)
        z, p, J = build_cost_function(self.model, ts_s, self.m, self.n, self.q, self.r,
                                      self.r_abs, self.mz_max_nm, self.actuator_tau_s)
        # Cost scaled to O(1) for the QP solver (does not change the minimiser).
        self._j_scale = 1.0 / max(self.q * 1e-4, 1e-12)
        nlp = {"x": z, "p": p, "f": J * self._j_scale}
        opts = {
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "max_iter": self.max_iter,
            "qpsol": QPSOL,
            "qpsol_options": QPSOL_OPTIONS,
            "error_on_fail": False,
            "hessian_approximation": "exact",
            "tol_pr": 1e-9,
            "tol_du": 1e-9,
        }
        self._solver = ca.nlpsol("lat_nlmpc", "sqpmethod", nlp, opts)
        self._lbx = np.full(self.n, self.mz_min_nm / self.mz_max_nm)
        self._ubx = np.full(self.n, 1.0)
        self._cost_fn = ca.Function("lat_nlmpc_cost", [z, p], [J])

    def reset(self) -> None:
        super().reset()
        self._z_prev = None                 # previous optimal plan (scaled)
        self._lam_prev = None
        self._plan_age = 0                  # periods since the plan was computed
        self._u_prev_nm = 0.0
        self._mz_act_nm = 0.0               # internal actuator-lag model state
        self.last_cost = math.nan
        self.last_plan_nm = np.zeros(self.n)
        self._wosa.reset()

    # ---- helpers --------------------------------------------------------------
    def parameters(self, x: LateralState, u_prev_nm: float) -> np.ndarray:
        return np.array([x.vy_m_s, x.yaw_rate_rad_s, max(x.vx_m_s, self.vx_floor_m_s),
                         x.delta_rad, x.yaw_rate_ref_rad_s, x.yaw_rate_ref_dot_rad_s2, u_prev_nm,
                         self._mz_act_nm if self.actuator_tau_s > 0.0 else u_prev_nm])

    def cost(self, u_nm, x: LateralState, u_prev_nm: float) -> float:
        """(6.15) for a plan u_nm (length n) from state x (diagnostics, benchmark)."""
        z = np.asarray(u_nm, dtype=float) / self.mz_max_nm
        return float(self._cost_fn(z, self.parameters(x, u_prev_nm)))

    def _fallback(self, x: LateralState) -> tuple[float, str]:
        """Previous plan shifted while one is left ("shift"), else the WOSA law (5.21);
        "failed" with Mz = 0 if even that is not finite."""
        if (self.fallback_mode == "shift" and self._z_prev is not None
                and self._plan_age + 1 < self.n):
            self._plan_age += 1
            return float(self._z_prev[self._plan_age]) * self.mz_max_nm, STATUS_FALLBACK
        self._z_prev = None
        u = self._wosa.step(x)
        if not math.isfinite(u):
            return 0.0, STATUS_FAILED
        return max(self.mz_min_nm, min(self.mz_max_nm, u)), STATUS_FALLBACK

    # ---- step -----------------------------------------------------------------------
    def step(self, x: LateralState) -> float:
        if x.ts_s != self.ts_s:
            self._build(x.ts_s)
            self._z_prev = None
        p = self.parameters(x, self._u_prev_nm)
        if self._z_prev is not None:
            z0 = np.concatenate([self._z_prev[1:], self._z_prev[-1:]])    # shifted warm start
            lam0 = np.concatenate([self._lam_prev[1:], self._lam_prev[-1:]])
        else:
            z0 = np.zeros(self.n)
            lam0 = np.zeros(self.n)
        ok = False
        late = False
        self.last_iterations = 0
        try:
            sol = self._solver(x0=z0, p=p, lbx=self._lbx, ubx=self._ubx, lam_x0=lam0)
            stats = self._solver.stats()
            z = np.asarray(sol["x"]).ravel()
            # The problem is a QP in u: the first SQP step is already the optimum, so a
            # "Maximum_Iterations_Exceeded" iterate (feasible: bounds are simple) is usable.
            late = stats.get("return_status") == "Maximum_Iterations_Exceeded"
            ok = bool(stats.get("success", False)) or late
            ok = ok and bool(np.all(np.isfinite(z)))
            self.last_iterations = int(stats.get("iter_count", 0))
        except RuntimeError:
            z = None
        if ok and not (late and self.late_policy == "fallback"):
            z = np.clip(z, self._lbx, self._ubx)
            self._z_prev = z
            self._lam_prev = np.asarray(sol["lam_x"]).ravel()
            self._plan_age = 0
            self.last_plan_nm = z * self.mz_max_nm
            self.last_cost = float(sol["f"]) / self._j_scale
            u = float(z[0]) * self.mz_max_nm
            self.last_status = STATUS_LATE if late else STATUS_OK
        else:
            u, status = self._fallback(x)
            self.last_status = status
        self._u_prev_nm = u
        self._mz_act_nm += self._g_act * (u - self._mz_act_nm)
        return u
