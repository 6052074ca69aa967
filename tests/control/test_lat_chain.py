"""The lateral chain: steering ratio, supervision (ramp out/in), closed-loop DLC TV on vs off."""
import math

import numpy as np
import pytest

from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.chain import (LAT_STATE_ACTIVE, LAT_STATE_INHIBITED, LAT_STATE_OFF,
                                       SOLVE_NONE, SOLVE_OK, LateralChain, LateralOptions)
from tools.lateral_sim import mismatched_vehicle, simulate_chain
from ecu.vcu.state import VcuInputs

CAL = load_lateral_calibration()
TS = CAL.ts_s
CONTROLLERS = ["wosa", "nlmpc", "flc", "smc"]
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def inputs(sw=math.radians(30.0), wz=0.0, ay=0.0, sas=True, imu=True):
    return VcuInputs(steering_wheel_angle_rad=sw, sas_valid=sas, ay_m_s2=ay, yaw_rate_rad_s=wz,
                     imu_valid=imu)


def test_steering_ratio_and_codes():
    ch = LateralChain(CAL, LateralOptions(controller="wosa"))
    r = ch.step(inputs(sw=math.radians(32.0)), 30.0)
    assert r.delta_front_rad == pytest.approx(math.radians(32.0) / 16.0)
    assert r.lat_controller == 1 and r.lat_ctrl_state == LAT_STATE_ACTIVE and r.solve_status == SOLVE_OK
    off = LateralChain(CAL, LateralOptions(controller="off"))
    r = off.step(inputs(), 30.0)
    assert r.lat_ctrl_state == LAT_STATE_OFF and r.mz_cmd_nm == 0.0 and r.lat_controller == 0
    assert r.tv_force_target_n == {"F": 0.0, "R": 0.0}
    with pytest.raises(ValueError):
        LateralChain(CAL, LateralOptions(controller="pid"))


@pytest.mark.parametrize("lost", ["sas", "imu"])
def test_inhibit_ramps_to_zero_and_recovers(lost):
    ch = LateralChain(CAL, LateralOptions(controller="wosa"))
    mz = []
    for _ in range(60):                            # active, car not yet yawing: Mz > 0
        r = ch.step(inputs(), 30.0)
        mz.append(r.mz_cmd_nm)
    assert r.lat_ctrl_state == LAT_STATE_ACTIVE and r.mz_cmd_nm > 100.0
    assert max(abs(np.diff(mz))) < abs(mz[-1]) * 0.5   # ramped in, no step
    before = r.mz_cmd_nm
    seen = []
    for _ in range(60):
        r = ch.step(inputs(sas=lost != "sas", imu=lost != "imu"), 30.0)
        seen.append(r.mz_cmd_nm)
        assert r.lat_ctrl_state == LAT_STATE_INHIBITED
    ramp_steps = CAL.lateral.mz_ramp_time_s / TS
    assert abs(seen[0]) == pytest.approx(abs(before) * (1 - 1 / ramp_steps), rel=1e-6)   # no step
    assert np.all(np.diff(np.abs(seen)) <= 1e-9) and seen[-1] == 0.0
    assert r.solve_status == SOLVE_NONE
    r = ch.step(inputs(), 30.0)
    assert r.lat_ctrl_state == LAT_STATE_ACTIVE and 0.0 < abs(r.mz_cmd_nm) < abs(before) * 0.1


def test_low_speed_inhibits_with_hysteresis():
    ch = LateralChain(CAL, LateralOptions(controller="flc"))
    lat = CAL.lateral
    assert ch.step(inputs(), lat.min_speed_on_m_s - 0.1).lat_ctrl_state == LAT_STATE_INHIBITED
    assert ch.step(inputs(), lat.min_speed_on_m_s + 0.1).lat_ctrl_state == LAT_STATE_ACTIVE
    mid = 0.5 * (lat.min_speed_on_m_s + lat.min_speed_off_m_s)
    assert ch.step(inputs(), mid).lat_ctrl_state == LAT_STATE_ACTIVE
    assert ch.step(inputs(), lat.min_speed_off_m_s - 0.1).lat_ctrl_state == LAT_STATE_INHIBITED


def test_tv_disable_and_lost_axle():
    ch = LateralChain(CAL, LateralOptions(controller="wosa", tv_enable=False))
    for _ in range(40):
        r = ch.step(inputs(), 30.0)
    assert r.mz_cmd_nm > 0 and r.tv_force_target_n == {"F": 0.0, "R": 0.0}
    ch = LateralChain(CAL, LateralOptions(controller="wosa"))
    for _ in range(40):
        r = ch.step(inputs(), 30.0, {"F": True, "R": False})
    assert r.tv_force_target_n["R"] == 0.0 and r.tv_force_target_n["F"] < 0.0


def test_limited_reference_flag():
    ch = LateralChain(CAL, LateralOptions(controller="wosa", yaw_ref_limit=True))
    r = ch.step(inputs(sw=math.radians(60.0), ay=1.0), 30.0)
    assert r.yaw_ref_limited
    lim = (1.0 * CAL.yaw_reference.ay_limit_gain + CAL.yaw_reference.ay_limit_offset_m_s2) / 30.0
    assert r.yaw_rate_ref_rad_s == pytest.approx(lim)


@pytest.fixture(scope="module")
def tv_off_mse():
    return simulate_chain(CAL, LateralOptions(controller="wosa", tv_enable=False)).yaw_rate_mse


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_closed_loop_dlc_tv_reduces_yaw_rate_mse(controller, tv_off_mse):
    res = simulate_chain(CAL, LateralOptions(controller=controller, tv_enable=True))
    # 0.7, not 0.5: with the bench retune (0.1 s reference filter, k = 12 1/s, lambda = 0.12,
    # docs/lateral-results.md) the passive car's error to the filtered reference is smaller and
    # the loops are slower. The issue-5 criterion (dlc-high-mu with TV at most 1/2 of the TV-off
    # yaw-rate MSE) is checked on the real bench: tests/bench/test_scenarios.py
    # test_torque_vectoring_halves_the_yaw_rate_error_on_the_bench.
    assert res.yaw_rate_mse < 0.7 * tv_off_mse
    assert np.max(np.abs(res.mz_tv_nm)) <= CAL.lateral.mz_max_nm * 1.001
    assert np.max(np.abs(res.vy_est_m_s - res.vy_m_s)) < 0.1


def test_closed_loop_with_model_mismatch():
    plant = mismatched_vehicle(CAL.vehicle)
    off = simulate_chain(CAL, LateralOptions(controller="wosa", tv_enable=False), plant_vehicle=plant)
    on = simulate_chain(CAL, LateralOptions(controller="wosa"), plant_vehicle=plant)
    assert on.yaw_rate_mse < 0.5 * off.yaw_rate_mse


def test_fill_outputs():
    from ecu.vcu.state import VcuOutputs
    ch = LateralChain(CAL, LateralOptions(controller="smc"))
    for _ in range(20):
        r = ch.step(inputs(), 30.0)
    out = r.fill_outputs(VcuOutputs())
    assert out.lat_controller == 4 and out.lat_ctrl_state == LAT_STATE_ACTIVE
    assert out.mz_cmd_nm == r.mz_cmd_nm and out.yaw_rate_ref_rad_s == r.yaw_rate_ref_rad_s
    assert out.axle["F"].tv_force_target_n == r.tv_force_target_n["F"] and out.axle["R"].tv_enable


def test_nlmpc_in_chain_reports_solve():
    ch = LateralChain(CAL, LateralOptions(controller="nlmpc"))
    r = ch.step(inputs(), 30.0)
    assert r.lat_controller == 2 and r.solve_status == SOLVE_OK and r.solve_iterations == 1


def test_limited_reference_keeps_side_slip_low_on_low_mu():
    # 5.6.2 / 5.6.4 qualitatively: on mu = 0.5 (saturating tyres in the test plant) TV with the
    # unlimited reference (5.8) drives the car to large side slip; with (5.9) it stays small.
    import functools
    from tools.lateral_sim import dlc_steering_wheel_rad
    steer = functools.partial(dlc_steering_wheel_rad, amplitude_rad=math.radians(35.0))
    kw = dict(tyre="saturating", mu=0.5, duration_s=8.0, steering=steer)
    unlimited = simulate_chain(CAL, LateralOptions(controller="wosa", yaw_ref_limit=False), **kw)
    limited = simulate_chain(CAL, LateralOptions(controller="wosa", yaw_ref_limit=True), **kw)
    b_un = np.max(np.abs(unlimited.beta_rad))
    b_lim = np.max(np.abs(limited.beta_rad))
    assert b_lim < 0.5 * b_un
    assert math.degrees(b_lim) < 3.0


def test_steering_lost_the_side_slip_damper_takes_over_and_hands_back_without_a_step():
    """SAS lost, IMU valid: Mz = K (Ay/Vx - r) (the kinematic side-slip rate needs no driver
    intent), faded in from the controller's moment and out to it again over mz_ramp_time_s."""
    k = CAL.lateral.sideslip_damping_nm_s
    assert k > 0.0
    ch = LateralChain(CAL, LateralOptions(controller="wosa"))
    for _ in range(60):
        r = ch.step(inputs(), 30.0)
    mz = [r.mz_cmd_nm]
    vx, wz, ay = 30.0, 0.2, 30.0 * 0.2 - 3.0        # Ay/Vx - r = -0.1 rad/s: the car over-rotates
    for _ in range(60):
        r = ch.step(inputs(sas=False, wz=wz, ay=ay), vx)
        mz.append(r.mz_cmd_nm)
        assert r.lat_ctrl_state == LAT_STATE_INHIBITED
    assert r.mz_cmd_nm == pytest.approx(k * (ay / vx - wz))        # counter-yaw, within |Mz| max
    step_max = 2.0 * CAL.lateral.mz_max_nm * TS / CAL.lateral.mz_ramp_time_s
    assert max(abs(np.diff(mz))) <= step_max                        # faded, never a step
    back = [r.mz_cmd_nm]
    for _ in range(60):
        r = ch.step(inputs(), 30.0)
        back.append(r.mz_cmd_nm)
    assert r.lat_ctrl_state == LAT_STATE_ACTIVE and max(abs(np.diff(back))) <= step_max
    # the IMU lost as well: nothing to damp with, the moment ramps out
    for _ in range(60):
        r = ch.step(inputs(sas=False, imu=False, wz=wz, ay=ay), vx)
    assert r.mz_cmd_nm == 0.0
