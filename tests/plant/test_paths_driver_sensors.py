"""Paths, driver model, sensors, and the plant simulation loop without ECUs."""
import math

import numpy as np
import pytest

from hil_sim.scenario import load_scenario, scenario_from_dict
from plant.driver import interp_profile
from plant.paths import (Cone, cone_hits, dlc120_path, iso3888_gates, iso3888_path, iso3888_sections, make_path,
                         path_curvature_max)
from plant.sensors import Sensors
from plant.sim import PlantSim


def test_dlc120_geometry():
    p = dlc120_path()
    v = 120 / 3.6
    assert path_curvature_max(p) * v * v / 9.81 == pytest.approx(0.60, abs=0.02)   # docs/vehicle.md 0.6 g
    assert p.y_at_x(100.0) == pytest.approx(0.0) and p.y_at_x(157.0) == pytest.approx(3.5)
    assert p.y_at_x(197.0) == pytest.approx(3.5) and p.y_at_x(254.0) == pytest.approx(0.0, abs=1e-9)
    assert p.length_m >= 12.0 * v


def test_iso3888_lanes_and_cones():
    w = 1.85
    p = iso3888_path(w)
    secs = iso3888_sections(w)
    assert [round(s[3], 3) for s in secs] == [round(1.1 * w + 0.25, 3), round(1.2 * w + 0.25, 3),
                                              round(1.3 * w + 0.25, 3), round(1.3 * w + 0.25, 3)]
    assert [s[1] - s[0] for s in secs] == [15.0, 25.0, 15.0, 15.0]
    assert secs[1][0] - secs[0][1] == 30.0 and secs[2][0] - secs[1][1] == 25.0
    assert secs[1][2] - secs[0][2] == 3.5
    gates = iso3888_gates(w)
    assert len(gates) == 7 and len(p.cones) == 14
    # the line passes every gate with the whole body (w, 2.25 m ahead / 2.53 m behind the CG,
    # along the path tangent) inside, with the clearance it reports
    assert p.clearance_m > 0.15
    for xg, yc, lw in gates:
        for xc in range(int(xg - 2), int(xg + 3)):          # CG positions on the LP grid
            slope = (p.y_at_x(xc + 1.0) - p.y_at_x(xc - 1.0)) / 2.0
            y_gate = p.y_at_x(xc) + (xg - xc) * slope
            assert abs(y_gate - yc) + 0.5 * w <= 0.5 * lw - p.clearance_m + 1e-6
    # and its curvature stays within the 0.6 g design value at 80 km/h
    assert path_curvature_max(p) * (80 / 3.6) ** 2 <= 0.6 * 9.81 * 1.02


def test_cone_hit_detection():
    cones = (Cone(10.0, 1.0), Cone(10.0, -0.8), Cone(30.0, 0.0))
    # car at x = 10 heading along x: half width 0.925 -> the cone at y = -0.8 is inside
    assert cone_hits(cones, 10.0, 0.0, 0.0, 2.25, 2.5, 0.925) == [1]
    # yawed 90 deg: the car now spans y in [-2.5, 2.25] at x = 10 +- 0.925
    assert cone_hits(cones, 10.0, 0.0, math.pi / 2, 2.25, 2.5, 0.925) == [0, 1]


def test_projection_deviation_sign():
    p = make_path("straight")
    s, dev, _ = p.project(20.0, 0.7)
    assert s == pytest.approx(70.0) and dev == pytest.approx(0.7)     # left of the path positive


def test_interp_profile():
    pts = ((0.0, 0.0), (1.0, 10.0), (3.0, 10.0), (3.0, 50.0))
    assert interp_profile(pts, -1) == 0.0 and interp_profile(pts, 0.5) == 5.0
    assert interp_profile(pts, 2.0) == 10.0 and interp_profile(pts, 9.0) == 50.0


def test_sensor_quantisation_noise_reproducible_and_faults():
    a, b = Sensors(seed=5, noise=True), Sensors(seed=5, noise=True)
    va = [a.imu(1.0, 2.0, 0.1)["Ay"] for _ in range(50)]
    vb = [b.imu(1.0, 2.0, 0.1)["Ay"] for _ in range(50)]
    assert va == vb and np.std(va) == pytest.approx(0.05, rel=0.4)
    c = Sensors(seed=5)
    assert c.imu(1.23456, 0.0, 0.012345)["YawRate"] == pytest.approx(0.0123, abs=1e-12)
    c.set_fault("yaw_rate", "bias", 0.05)
    assert c.imu(0.0, 0.0, 0.1)["YawRate"] == pytest.approx(0.15)
    c.set_fault("ax", "stuck")
    first = c.imu(1.0, 0.0, 0.0)["Ax"]
    assert c.imu(5.0, 0.0, 0.0)["Ax"] == first
    c.clear_fault()
    assert c.imu(5.0, 0.0, 0.0)["Ax"] == 5.0
    with pytest.raises(ValueError):
        c.set_fault("nope", "bias", 1.0)


def test_plant_without_ecus_sits_at_rest_for_10_s():
    """No ECU: inverters in Standby, zero torque; with a pedal pressed the car does not move."""
    sc = scenario_from_dict({"name": "rest", "duration_s": 10.0,
                             "driver": {"longitudinal": {"mode": "pedal", "points": [[0.0, 50.0]]}}})
    sim = PlantSim(sc)
    sim.step(10000)
    tr = sim.truth(done=True)
    assert tr["x_m"] == 0.0 and tr["vx_m_s"] == 0.0 and tr["yaw_rate_rad_s"] == 0.0
    assert tr["inv_state_f"] == 0 and tr["done"] == 1 and tr["pedal_pct"] == 50.0


def test_dlc_high_mu_driver_completes_without_control():
    """Driver + plant with a plain open differential (torque from the pedal map, no TV): the
    120 km/h DLC on mu 1.0 is completed within 1 m of the path at ~0.6 g."""
    sim = PlantSim(load_scenario("dlc-high-mu"))
    max_dev = max_beta = max_ay = 0.0
    for _ in range(1200):
        tq = sim.driver.pedal_pct / 100 * sim.p.driver.pedal_full_force_n * sim.p.tyre.radius_m / 16
        sim.set_torque_override(tq, 0.0, tq, 0.0)
        sim.step(10)
        tr = sim.truth()
        max_dev = max(max_dev, abs(tr["lateral_deviation_m"]))
        max_beta = max(max_beta, abs(tr["beta_rad"]))
        max_ay = max(max_ay, abs(tr["ay_m_s2"]))
    assert tr["path_end_reached"] == 1
    assert max_dev < 1.0 and math.degrees(max_beta) < 3.0
    assert max_ay / 9.81 == pytest.approx(0.6, abs=0.08)


def test_dlc_low_mu_without_tv_loses_control():
    """The same driver on mu 0.5 with the open differential only: the car spins (|beta| > 10
    deg), as the dissertation's car without torque vectoring (docs/vehicle.md)."""
    sim = PlantSim(load_scenario("dlc-low-mu-tv-off"))
    max_beta = 0.0
    for _ in range(800):
        tq = sim.driver.pedal_pct / 100 * sim.p.driver.pedal_full_force_n * sim.p.tyre.radius_m / 16
        sim.set_torque_override(tq, 0.0, tq, 0.0)
        sim.step(10)
        max_beta = max(max_beta, abs(sim.truth()["beta_rad"]))
    assert math.degrees(max_beta) > 10.0


def test_plant_fault_hooks():
    from hil_sim.core.faults import FaultSpec
    from plant.process import PlantFaults, parse_faults

    sim = PlantSim(load_scenario("dlc-high-mu"))
    faults = PlantFaults(parse_faults(["bias:yaw_rate@0.1-0.2,value=0.5", "derate:INV_R@0.1,factor=0.5",
                                       "trip:INV_F@0.15"]))
    faults.apply(sim, 0.05)
    assert sim.inverters["R"].derate_pct == 0.0
    faults.apply(sim, 0.1)
    assert sim.sensors.ch["yaw_rate"].fault_bias == 0.5 and sim.inverters["R"].derate_pct == pytest.approx(50.0)
    faults.apply(sim, 0.15)
    assert sim.inverters["F"].tripped
    faults.apply(sim, 0.25)
    assert sim.sensors.ch["yaw_rate"].fault_bias == 0.0 and sim.inverters["R"].derate_pct == pytest.approx(50.0)
    with pytest.raises(ValueError, match="not a plant fault"):
        parse_faults(["drop:IMU_Data@1.0"])
    assert FaultSpec.parse("stuck:ax@1.0").domain == "plant"


def test_truth_has_every_field_finite():
    from plant.truth import TRUTH_FIELDS

    sim = PlantSim(load_scenario("iso3888-1"))
    sim.step(50)
    tr = sim.truth()
    assert tuple(tr) == TRUTH_FIELDS
    assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in tr.values())
    for required in ("t_s", "x_m", "beta_rad", "slip_ratio_fl", "slip_angle_front_rad", "fx_total_n",
                     "trac_torque_f_nm", "tv_speed_r_rad_s", "half_shaft_torque_rr_nm", "mu_fl",
                     "lateral_deviation_m", "path_y_ref_m", "cones_hit", "done"):
        assert required in tr


def test_steer_filter_lag_and_rate_limit_follow_their_parameters():
    """The steering wheel's first-order lag x += (target - x) min(1, dt / T_lag), then the rate
    limit |dx| <= rate dt; the constants follow the parameters in force and dt at every call."""
    from hil_sim.core.config import replace
    from plant.driver import Driver
    from plant.params import load_params

    p = load_params()
    d = Driver("none", "steer", p, steer_points=[[0.0, 90.0]])
    d.target_deg, dt = 90.0, 0.001
    lag, rate = p.driver.steer_lag_s, p.driver.steer_rate_limit_deg_s
    assert d.steer_filter(dt) == pytest.approx(min(90.0 * dt / lag, rate * dt))     # lag-limited
    d.dp = replace(p.driver, steer_rate_limit_deg_s=100.0)     # a slower driver: rate-limited now
    before = d.steering_wheel_deg
    assert d.steer_filter(dt) - before == pytest.approx(100.0 * dt)
    assert d.steering_wheel_rate_deg_s == pytest.approx(100.0)
    d.dp = replace(p.driver, steer_lag_s=0.0, steer_rate_limit_deg_s=1e6)   # no lag: at the target
    assert d.steer_filter(0.01) == 90.0
    d.target_deg = 0.0
    d.dp = replace(p.driver, steer_lag_s=0.1, steer_rate_limit_deg_s=1e6)
    assert d.steer_filter(0.02) == pytest.approx(90.0 * (1.0 - 0.2))     # another dt: its gain
