"""Benchmark of the lateral controllers: NLMPC solve time vs SciPy SLSQP, chain step times.

    python -m tools.bench_nlmpc [--duration 7.0] [--slsqp-every 5]

1. NLMPC in closed loop on the bicycle model through the DLC-like steering
   trace (`tools.lateral_sim`): every solve's state, previous moment,
   cost and wall time is recorded (p50/p99/max).
2. The *same* problem (6.15)-(6.17) at every `slsqp_every`-th recorded state
   solved by ``scipy.optimize.minimize(method="SLSQP")`` on the plain-Python
   objective (`nlmpc.numpy_cost`, same scaling, same bounds, cold start at the
   NLMPC's warm start): its time, the speed ratio and the cost gap
   (J_slsqp - J_nlmpc)/J_nlmpc (negative would mean SLSQP found a better point).
3. The whole lateral chain's step time (p50/p99) for every controller, and
   the closed-loop yaw-rate MSE (7.1) / chattering of Mz.
4. WOSA with R = 0 (deadbeat) against the calibrated R with IMU yaw-rate noise:
   MSE, total variation, saturation share (why lateral.toml's R is not 0).

`run_benchmarks() -> dict` returns everything printed. Times are wall-clock
on a shared machine: indicative, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy.optimize import minimize

from ecu.control.lateral.base import LateralState
from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.chain import LateralChain, LateralOptions
from ecu.control.lateral.model import BicycleModel
from ecu.control.lateral.nlmpc import NlmpcLateralController, numpy_cost
from tools.lateral_sim import dlc_steering_wheel_rad, simulate_chain
from ecu.control.yaw_reference import YawReference
from ecu.vcu.options import CONTROLLERS



def _pct(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {"p50_ms": float(np.percentile(a, 50) * 1e3), "p99_ms": float(np.percentile(a, 99) * 1e3),
            "max_ms": float(np.max(a) * 1e3), "n": int(a.size)}


def record_nlmpc(cal, duration_s: float = 7.0, vx_m_s: float = 33.3) -> dict:
    """Closed-loop NLMPC on the bicycle model; returns the recorded problems and timings."""
    ctrl = NlmpcLateralController(cal)
    ref = YawReference(cal)
    plant = BicycleModel(cal.vehicle)
    ts = cal.ts_s
    x = (0.0, 0.0, vx_m_s)
    problems, times, statuses = [], [], []
    for k in range(int(round(duration_s / ts))):
        delta = dlc_steering_wheel_rad(k * ts) / cal.vehicle.steering_ratio
        ay = plant.lateral_acceleration(x[0], x[1], x[2], delta)
        r = ref.step(delta, x[2], ay, ts, limit=False)
        st = LateralState(x[2], x[0], x[1], r.yaw_rate_ref_rad_s, r.yaw_rate_ref_next_rad_s,
                          r.yaw_rate_ref_dot_rad_s2, delta, ts)
        u_prev = ctrl._u_prev_nm
        z_warm = (np.concatenate([ctrl._z_prev[1:], ctrl._z_prev[-1:]]) if ctrl._z_prev is not None
                  else np.zeros(ctrl.n))
        p_before = ctrl.parameters(st, u_prev)      # the step advances the actuator-lag state
        t0 = time.perf_counter()                    # the controller reads no clock: timed here
        u = ctrl.step(st)
        times.append(time.perf_counter() - t0)
        statuses.append(ctrl.last_status)
        problems.append((st, u_prev, ctrl.last_cost, z_warm, p_before))
        x = plant.step_rk4(*x, u, delta, ts)
    return {"controller": ctrl, "problems": problems, "times": times, "statuses": statuses}


def slsqp_compare(cal, rec: dict, every: int = 5) -> dict:
    ctrl = rec["controller"]
    model = BicycleModel(cal.vehicle)
    ts = cal.ts_s
    mz_max = ctrl.mz_max_nm
    scale = ctrl._j_scale
    times, gaps, j_n, j_s = [], [], [], []
    for st, u_prev, j_nlmpc, z_warm, p in rec["problems"][::every]:

        def fun(z):
            return numpy_cost(model, ts, ctrl.m, ctrl.n, ctrl.q, ctrl.r, ctrl.r_abs, z * mz_max, p,
                              ctrl.actuator_tau_s) * scale
        t0 = time.perf_counter()
        res = minimize(fun, z_warm, method="SLSQP", bounds=[(-1.0, 1.0)] * ctrl.n,
                       options={"ftol": 1e-10, "maxiter": 200})
        times.append(time.perf_counter() - t0)
        js = float(res.fun) / scale
        j_n.append(j_nlmpc)
        j_s.append(js)
        gaps.append((js - j_nlmpc) / max(abs(j_nlmpc), 1e-12))
    gaps = np.array(gaps)
    return {"slsqp_time": _pct(times), "cost_gap_rel_mean": float(np.mean(gaps)),
            "cost_gap_rel_min": float(np.min(gaps)), "cost_gap_rel_max": float(np.max(gaps)),
            "cost_nlmpc_sum": float(np.sum(j_n)), "cost_slsqp_sum": float(np.sum(j_s))}


def chain_step_times(cal, duration_s: float = 7.0) -> dict:
    out = {}
    for c in CONTROLLERS:
        res = simulate_chain(cal, LateralOptions(controller=c), duration_s=duration_s)
        out[c] = {**_pct(res.step_time_s), "yaw_rate_mse": res.yaw_rate_mse,
                  **res.chattering(float(cal.lateral.mz_max_nm))}
    return out


def deadbeat_comparison(cal, duration_s: float = 7.0, noise_rad_s: float = 0.0017) -> dict:
    """WOSA R = 0 vs the calibrated R, with 0.1 deg/s yaw-rate noise."""
    out = {}
    for label, r in (("r_0_deadbeat", 0.0), ("r_calibrated", float(cal.wosa.r))):
        ch = LateralChain(cal, LateralOptions(controller="wosa"))
        ch.controller.r = r
        ch.controller._build(cal.ts_s)
        for noise in (0.0, noise_rad_s):
            res = simulate_chain(cal, LateralOptions(controller="wosa"), duration_s=duration_s,
                                 yaw_rate_noise_rad_s=noise, chain=ch)
            ch.reset()
            out[f"{label}_noise_{noise:g}"] = {"yaw_rate_mse": res.yaw_rate_mse,
                                               **res.chattering(float(cal.lateral.mz_max_nm))}
    return out


def run_benchmarks(duration_s: float = 7.0, slsqp_every: int = 5) -> dict:
    cal = load_lateral_calibration()
    rec = record_nlmpc(cal, duration_s)
    nl = _pct(rec["times"])
    sl = slsqp_compare(cal, rec, slsqp_every)
    statuses = {s: rec["statuses"].count(s) for s in set(rec["statuses"])}
    return {
        "nlmpc": {**nl, "prediction_horizon": rec["controller"].m,
                  "control_horizon": rec["controller"].n, "statuses": statuses},
        "slsqp": sl,
        "speed_ratio_p50": sl["slsqp_time"]["p50_ms"] / nl["p50_ms"],
        "speed_ratio_p99": sl["slsqp_time"]["p99_ms"] / nl["p99_ms"],
        "chain": chain_step_times(cal, duration_s),
        "wosa_r": deadbeat_comparison(cal, duration_s),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=7.0)
    ap.add_argument("--slsqp-every", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print the result dict as JSON")
    a = ap.parse_args(argv)
    res = run_benchmarks(a.duration, a.slsqp_every)
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    n, s = res["nlmpc"], res["slsqp"]
    print(f"NLMPC (m={n['prediction_horizon']}, n={n['control_horizon']}) solve: "
          f"p50 {n['p50_ms']:.3f} ms  p99 {n['p99_ms']:.3f} ms  max {n['max_ms']:.3f} ms  "
          f"({n['n']} solves, {n['statuses']})")
    print(f"SLSQP same problem:       p50 {s['slsqp_time']['p50_ms']:.3f} ms  "
          f"p99 {s['slsqp_time']['p99_ms']:.3f} ms  ({s['slsqp_time']['n']} solves)")
    print(f"speed ratio SLSQP/NLMPC: p50 {res['speed_ratio_p50']:.1f}x  p99 {res['speed_ratio_p99']:.1f}x;"
          f"  cost gap (J_slsqp-J_nlmpc)/J_nlmpc mean {s['cost_gap_rel_mean']:+.2e} "
          f"[{s['cost_gap_rel_min']:+.2e}, {s['cost_gap_rel_max']:+.2e}]")
    print("lateral chain step (DLC-like, bicycle model):")
    for c, d in res["chain"].items():
        print(f"  {c:6s} p50 {d['p50_ms']:.3f} ms  p99 {d['p99_ms']:.3f} ms  "
              f"MSE {d['yaw_rate_mse']:.2e} (rad/s)^2  TV(Mz) {d['total_variation_per_s']:.0f} N m/s  "
              f"dMz reversals {d['sign_changes_per_s']:.1f}/s  peak {d['peak_abs']:.0f} N m")
    print("WOSA R = 0 (deadbeat) vs calibrated R:")
    for k, d in res["wosa_r"].items():
        print(f"  {k:28s} MSE {d['yaw_rate_mse']:.2e}  TV(Mz) {d['total_variation_per_s']:.0f} N m/s  "
              f"reversals {d['sign_changes_per_s']:.1f}/s  saturated {100 * d['saturated_share']:.1f} %  "
              f"peak {d['peak_abs']:.0f} N m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
