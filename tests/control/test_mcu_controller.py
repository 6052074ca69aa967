"""McuController: modes, ramp to zero on a lost request, inverter fault, speed hold."""
import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.mcu.control import (INV_RAMPDOWN, INV_SAFE, INV_TORQUE, MCU_DEGRADED, MCU_INIT, MCU_NORMAL, MCU_SAFE,
                             McuController)
from ecu.mcu.state import McuInputs


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def _inputs(**kw):
    base = dict(req_valid=True, req_mode=1, trac_force_target_n=5000.0, trac_torque_limit_nm=250.0,
                tv_enable=True, tv_force_target_n=1000.0, wheel_speed_l_rad_s=20.0, wheel_speed_r_rad_s=20.0,
                esc_valid=True, trac_speed_rad_s=160.0, tv_speed_rad_s=0.0, inv_state=1, inv_valid=True,
                vx_est_m_s=6.0, vx_valid=True)
    base.update(kw)
    return McuInputs(**base)


def _run(mcu, inp, n):
    return [mcu.step(inp) for _ in range(n)]


def test_init_until_first_valid_request(cal):
    mcu = McuController(cal, "F")
    out = mcu.step(_inputs(req_valid=False))
    assert out.mcu_mode == MCU_INIT and out.trac_torque_cmd_nm == 0.0 and out.tv_torque_cmd_nm == 0.0


@pytest.mark.parametrize("lost", [dict(req_valid=False), dict(req_mode=3)])
def test_lost_request_ramps_both_torques_to_zero(cal, lost):
    mcu = McuController(cal, "R")
    outs = _run(mcu, _inputs(), 100)
    tq0, tv0 = outs[-1].trac_torque_cmd_nm, outs[-1].tv_torque_cmd_nm
    assert tq0 > 100.0 and abs(tv0) > 2.0          # (static inputs: the TV loop sits at a limit)
    outs = _run(mcu, _inputs(**lost), 200)
    trac = np.array([tq0] + [o.trac_torque_cmd_nm for o in outs])
    tv = np.array([tv0] + [o.tv_torque_cmd_nm for o in outs])
    ts = cal.tasks.mcu_period_s
    assert np.abs(np.diff(trac)).max() <= cal.mcu.trac_ramp_down_nm_s * ts + 1e-9   # slope bounded: no step
    assert np.abs(np.diff(tv)).max() <= cal.mcu.tv_ramp_down_nm_s * ts + 1e-9
    assert np.all(np.diff(trac) <= 1e-12)                                           # monotone towards 0
    assert trac[-1] == 0.0 and tv[-1] == 0.0
    assert outs[0].ramp_active and outs[0].inv_mode == INV_RAMPDOWN and outs[0].mcu_mode == MCU_SAFE
    assert not outs[-1].ramp_active and outs[-1].inv_mode == INV_SAFE
    assert outs[-1].avail_trac_torque_nm == 0.0
    # request back: torque resumes through the rate limit
    back = _run(mcu, _inputs(), 3)
    assert back[-1].mcu_mode == MCU_NORMAL and back[-1].inv_mode == INV_TORQUE
    assert 0.0 < back[0].trac_torque_cmd_nm <= cal.motor_limits.trac_rate_limit_nm_s * cal.tasks.mcu_period_s + 1e-9


def test_inverter_feedback_invalid_is_fault_and_ramps(cal):
    mcu = McuController(cal, "F")
    _run(mcu, _inputs(), 50)
    outs = _run(mcu, _inputs(inv_valid=False), 100)
    assert all(o.inv_fault for o in outs) and outs[0].mcu_mode == MCU_DEGRADED
    assert outs[0].ramp_active and outs[-1].trac_torque_cmd_nm == 0.0
    tripped = mcu.step(_inputs(inv_state=4))
    assert tripped.inv_fault and tripped.trac_torque_cmd_nm == 0.0


def test_normal_outputs_and_status(cal):
    mcu = McuController(cal, "F")
    out = _run(mcu, _inputs(trac_force_target_n=2000.0), 60)[-1]
    assert out.mcu_mode == MCU_NORMAL and out.inv_mode == INV_TORQUE and out.fb_valid and out.req_valid
    # static: torque = n r F at constant speeds
    assert out.trac_torque_cmd_nm == pytest.approx(cal.drivetrain.sun_to_carrier * 0.33 * 2000.0, rel=0.05)
    assert out.trac_force_est_n == pytest.approx(2000.0, rel=0.05)
    assert out.avail_trac_torque_nm == pytest.approx(250.0)
    capped = _run(mcu, _inputs(trac_force_target_n=20000.0, trac_torque_limit_nm=120.0), 60)[-1]
    assert capped.trac_torque_cmd_nm == pytest.approx(120.0) and capped.torque_limited
    no_tv = _run(mcu, _inputs(tv_enable=False), 200)[-1]
    assert no_tv.tv_torque_cmd_nm == 0.0


def test_esc_invalid_degraded_feedforward(cal):
    mcu = McuController(cal, "F")
    out = _run(mcu, _inputs(esc_valid=False, trac_force_target_n=3000.0), 50)[-1]
    assert out.mcu_mode == MCU_DEGRADED and not out.fb_valid
    assert out.trac_torque_cmd_nm == pytest.approx(cal.drivetrain.sun_to_carrier * 0.33 * 3000.0)
    # the TV too: tau_TV = r F_TV / g_TV, so the VCU's yaw control keeps its actuator
    r_w, g_tv = cal.vehicle.wheel_radius_m, cal.drivetrain.tv_gear_ratio
    assert out.tv_torque_cmd_nm == pytest.approx(r_w * 1000.0 / g_tv)
    tv = _run(mcu, _inputs(esc_valid=False, tv_force_target_n=-3000.0), 50)[-1].tv_torque_cmd_nm
    assert tv == pytest.approx(-r_w * 3000.0 / g_tv)
    # within the TV motor's torque limit, and ramped out when the VCU disables the TV
    big = _run(mcu, _inputs(esc_valid=False, tv_force_target_n=1e5), 50)[-1].tv_torque_cmd_nm
    assert big == pytest.approx(cal.motor_limits.tv_max_torque_nm)
    off = _run(mcu, _inputs(esc_valid=False, tv_enable=False), 200)[-1].tv_torque_cmd_nm
    assert off == 0.0


def test_speed_hold_pi_holds_latched_wheel_speed(cal):
    """One axle pushing a 700 kg share at constant drag: the PI returns the speed."""
    mcu = McuController(cal, "R")
    r, n = cal.vehicle.wheel_radius_m, cal.drivetrain.sun_to_carrier
    v = 30.0
    m_share, drag_n = 700.0, 300.0
    ts = cal.tasks.mcu_period_s
    for k in range(int(6.0 / ts)):
        w = v / r
        drag = drag_n + (800.0 if 1.0 <= k * ts < 2.0 else 0.0)      # a gust
        out = mcu.step(_inputs(speed_hold=True, trac_force_target_n=0.0, tv_enable=False,
                               wheel_speed_l_rad_s=w, wheel_speed_r_rad_s=w, trac_speed_rad_s=w / n,
                               vx_est_m_s=v))
        f = out.trac_torque_cmd_nm / (n * r)
        v += ts * (f - drag) / m_share
    assert v == pytest.approx(30.0, abs=0.1)
    assert out.trac_force_est_n == pytest.approx(drag_n, rel=0.2)


def test_freshness_detector_marks_held_values():
    from ecu.control.motor_common import FreshnessDetector
    f = FreshnessDetector(2)
    assert f.update(1.0)                 # first value
    assert not f.update(1.0)             # held (same frame)
    assert f.update(1.0)                 # a period passed: a new frame with the same value
    assert f.update(2.0)                 # changed: new
    assert not f.update(2.0)
