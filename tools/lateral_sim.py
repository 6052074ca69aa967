"""Closed-loop harness: the lateral chain on the linear bicycle model (tests, tools/bench_nlmpc.py).

Not used by the ECU. The "plant" here is `model.BicycleModel` integrated with
RK4 (optionally with its own, mismatched, parameters and IMU noise); the TV
forces act on it through Mz = -(T/2) sum F_TV (the TV sign), one task period
at a time, so everything the chain does (reference, observer, controller,
fuzzy surface, bounds) is in the loop. The steering input is a DLC-like
open-loop steering-wheel trace (a closed-loop path driver lives in the plant).

``tyre="saturating"`` replaces the linear tyres of the plant (not of the
controllers) by Fy = mu Fz tanh(C alpha / (mu Fz)) per axle with static axle
loads: same cornering stiffness at zero slip, friction-limited peak, a crude
stand-in for the plant's Magic Formula to try the limited reference (5.9).
"""
from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass

import numpy as np

from ecu.control.calibration import VehicleCal
from ecu.control.lateral.calibration import LateralCalibration
from ecu.control.lateral.chain import LateralChain, LateralOptions
from ecu.control.lateral.metrics import chattering_metrics, yaw_rate_mse
from ecu.control.lateral.model import BicycleModel
from ecu.control.tv_allocation import tv_yaw_moment_nm
from ecu.vcu.state import VcuInputs
from hil_sim.core.config import replace


def dlc_steering_wheel_rad(t_s: float, amplitude_rad: float = math.radians(20.0),
                           start_s: float = 1.0, period_s: float = 2.0) -> float:
    """DLC-like steering: one full sine (lane change), a pause, the sine mirrored (back).
    20 deg at the wheel (1.25 deg road wheel) asks for about 0.65 g steady state at 120 km/h."""
    t = t_s - start_s
    if 0.0 <= t < period_s:
        return amplitude_rad * math.sin(2 * math.pi * t / period_s)
    t -= period_s + 0.5
    if 0.0 <= t < period_s:
        return -amplitude_rad * math.sin(2 * math.pi * t / period_s)
    return 0.0


class SaturatingBicycle(BicycleModel):
    """Bicycle model whose tyres saturate at mu Fz (tanh law); only for the test plant."""

    def __init__(self, vehicle: VehicleCal, mu: float, g_m_s2: float = 9.81):
        super().__init__(vehicle)
        wb = vehicle.wheelbase_m
        self.fz_front_n = vehicle.mass_kg * g_m_s2 * vehicle.cg_to_rear_axle_m / wb
        self.fz_rear_n = vehicle.mass_kg * g_m_s2 * vehicle.cg_to_front_axle_m / wb
        self.mu = mu

    def tyre_forces(self, vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad):
        alpha_f = delta_rad - (vy_m_s + self.a_m * yaw_rate_rad_s) / vx_m_s
        alpha_r = -(vy_m_s - self.b_m * yaw_rate_rad_s) / vx_m_s
        ff = self.mu * self.fz_front_n
        fr = self.mu * self.fz_rear_n
        return (ff * math.tanh(self.cf_n_per_rad * alpha_f / ff),
                fr * math.tanh(self.cr_n_per_rad * alpha_r / fr))

    def derivative(self, vy_m_s, yaw_rate_rad_s, vx_m_s, mz_nm, delta_rad):
        fyf, fyr = self.tyre_forces(vy_m_s, yaw_rate_rad_s, vx_m_s, delta_rad)
        return ((fyf + fyr) / self.m_kg - vx_m_s * yaw_rate_rad_s,
                (self.a_m * fyf - self.b_m * fyr + mz_nm) / self.jz_kg_m2,
                0.0)


@dataclass
class ClosedLoopResult:
    t_s: np.ndarray
    yaw_rate_ref_rad_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    vy_m_s: np.ndarray
    vy_est_m_s: np.ndarray
    mz_cmd_nm: np.ndarray
    mz_tv_nm: np.ndarray                  # what the TV forces deliver
    step_time_s: np.ndarray               # wall time of each chain step
    solve_iterations: np.ndarray
    solve_status: np.ndarray
    ts_s: float
    beta_rad: np.ndarray | None = None    # body side slip (5.10)

    @property
    def yaw_rate_mse(self) -> float:
        return yaw_rate_mse(self.yaw_rate_ref_rad_s, self.yaw_rate_rad_s)

    def chattering(self, bound: float) -> dict:
        return chattering_metrics(self.mz_tv_nm, self.ts_s, bound)


def simulate_chain(cal: LateralCalibration, options: LateralOptions, duration_s: float = 7.0,
                   vx_m_s: float = 33.3, steering=dlc_steering_wheel_rad,
                   plant_vehicle: VehicleCal | None = None, yaw_rate_noise_rad_s: float = 0.0,
                   seed: int = 1, chain: LateralChain | None = None,
                   actuator_tau_s: float = 0.0, tyre: str = "linear", mu: float = 1.0
                   ) -> ClosedLoopResult:
    """Run the chain against an RK4 bicycle plant for `duration_s`; ``actuator_tau_s`` > 0
    puts a first-order lag (TV motor, half shafts) between the F_TV targets and the car."""
    chain = chain if chain is not None else LateralChain(cal, options)
    if tyre == "linear":
        plant = BicycleModel(plant_vehicle or cal.vehicle)
    elif tyre == "saturating":
        plant = SaturatingBicycle(plant_vehicle or cal.vehicle, mu)
    else:
        raise ValueError(f"tyre {tyre!r}, expected 'linear' or 'saturating'")
    ratio = cal.vehicle.steering_ratio
    track = (plant_vehicle or cal.vehicle).track_m
    ts = cal.ts_s
    rng = random.Random(seed)
    n = int(round(duration_s / ts))
    out = {k: np.zeros(n) for k in ("t", "ref", "wz", "vy", "vyh", "mz", "mztv", "st", "solve", "status",
                                     "beta")}
    x = (0.0, 0.0, vx_m_s)
    mz_act = 0.0
    for k in range(n):
        t = k * ts
        sw = steering(t)
        delta = sw / ratio
        ay = plant.lateral_acceleration(x[0], x[1], x[2], delta)
        wz_meas = x[1] + (rng.gauss(0.0, yaw_rate_noise_rad_s) if yaw_rate_noise_rad_s > 0 else 0.0)
        inp = VcuInputs(t_s=t, steering_wheel_angle_rad=sw, sas_valid=True, ay_m_s2=ay,
                        yaw_rate_rad_s=wz_meas, imu_valid=True)
        t0 = time.perf_counter()
        r = chain.step(inp, x[2])
        out["st"][k] = time.perf_counter() - t0
        mz_tv = sum(tv_yaw_moment_nm(f, track) for f in r.tv_force_target_n.values())
        out["t"][k], out["ref"][k], out["wz"][k], out["vy"][k] = t, r.yaw_rate_ref_rad_s, x[1], x[0]
        out["vyh"][k], out["mz"][k], out["mztv"][k] = r.vy_est_m_s, r.mz_cmd_nm, mz_tv
        out["solve"][k], out["status"][k] = r.solve_iterations, r.solve_status
        out["beta"][k] = math.atan2(x[0], x[2])                                  # (5.10)
        if actuator_tau_s > 0.0:
            mz_act += ts / (actuator_tau_s + ts) * (mz_tv - mz_act)
        else:
            mz_act = mz_tv
        x = plant.step_rk4(*x, mz_act, delta, ts)
    return ClosedLoopResult(out["t"], out["ref"], out["wz"], out["vy"], out["vyh"], out["mz"],
                            out["mztv"], out["st"], out["solve"], out["status"], ts, out["beta"])


def mismatched_vehicle(v: VehicleCal, inertia_factor: float = 1.1,
                       rear_stiffness_factor: float = 0.85) -> VehicleCal:
    """A plant that is not the controller's model (more inertia, softer rear tyres)."""
    return replace(v, yaw_inertia_kg_m2=v.yaw_inertia_kg_m2 * inertia_factor,
                   cornering_stiffness_rear_n_rad=v.cornering_stiffness_rear_n_rad * rear_stiffness_factor)
