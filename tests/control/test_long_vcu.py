"""VcuController: composition, axle-loss reallocation, pedal loss, speed hold, modes."""
import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.vcu.control import VCU_DEGRADED, VCU_INIT, VCU_NORMAL, VCU_SAFE, VcuController, VcuOptions
from ecu.vcu.state import AxleFeedback, VcuInputs

R_W = 0.33


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def _inputs(pedal=50.0, v=10.0, **axle_kw):
    inp = VcuInputs(pedal_pct=pedal, pedal_valid=True, ax_m_s2=0.0, imu_valid=True, sas_valid=True)
    for a in "FR":
        kw = dict(inv_valid=True, inv_state=1, mcu_valid=True, mcu_mode=1, avail_trac_torque_nm=250.0,
                  wheel_speed_l_rad_s=v / R_W, wheel_speed_r_rad_s=v / R_W, esc_valid=True,
                  trac_speed_rad_s=8 * v / R_W, trac_torque_act_nm=0.0)
        kw.update(axle_kw.get(a, {}))
        inp.axle[a] = AxleFeedback(**kw)
    return inp


def _vcu(cal, **opts):
    return VcuController(cal, VcuOptions(fx_adjust=False, **opts), lateral=None)


def test_normal_chain_outputs(cal):
    vcu = _vcu(cal)
    assert vcu.step(VcuInputs()).vcu_mode == VCU_INIT         # nothing heard yet
    for _ in range(50):
        out = vcu.step(_inputs())
    total = out.axle["F"].trac_force_target_n + out.axle["R"].trac_force_target_n
    assert out.fx_target_n == pytest.approx(0.5 * cal.pedal.max_force_n)
    assert total == pytest.approx(out.fx_target_n)                    # (4.14), no slip, factors 1
    assert out.axle["F"].trac_force_target_n == pytest.approx(out.front_share * total)
    assert out.vcu_mode == VCU_NORMAL and out.axle_avail_f and out.axle_avail_r
    assert out.vx_est_m_s == pytest.approx(10.0, abs=0.05) and out.slip_est_max < 0.01
    assert out.axle["F"].req_mode == 1 and out.axle["F"].trac_torque_limit_nm == 250.0
    assert out.axle["F"].tv_force_target_n == 0.0 and out.lat_controller == 1   # no lateral chain


@pytest.mark.parametrize("fault", [dict(inv_valid=False), dict(mcu_valid=False), dict(inv_state=4),
                                   dict(mcu_mode=3)])
def test_axle_loss_moves_demand_to_other_axle_without_step(cal, fault):
    vcu = _vcu(cal)
    for _ in range(50):
        out = vcu.step(_inputs(pedal=40.0))
    total = out.fx_target_n
    f_hist, r_hist = [out.axle["F"].trac_force_target_n], [out.axle["R"].trac_force_target_n]
    for _ in range(60):
        out = vcu.step(_inputs(pedal=40.0, F=fault))
        f_hist.append(out.axle["F"].trac_force_target_n)
        r_hist.append(out.axle["R"].trac_force_target_n)
    assert not out.axle_avail_f and out.axle_avail_r and out.vcu_mode == VCU_DEGRADED
    assert f_hist[-1] == pytest.approx(0.0, abs=1e-6)
    assert r_hist[-1] == pytest.approx(total)                     # 4849 N: within the rear's 6061 N
    max_step = total * cal.tasks.vcu_period_s / cal.vcu.axle_handover_time_s
    assert np.abs(np.diff(f_hist)).max() <= max_step + 1.0        # ramped, never a step
    assert np.abs(np.diff(r_hist)).max() <= max_step + 1.0
    assert out.axle["F"].req_mode == 2 and out.axle["F"].trac_torque_limit_nm == 0.0


def test_reallocation_is_capped_by_the_remaining_axle(cal):
    vcu = _vcu(cal)
    for _ in range(80):
        out = vcu.step(_inputs(pedal=100.0, F=dict(inv_valid=False), R=dict(avail_trac_torque_nm=150.0)))
    cap = 150.0 / (cal.drivetrain.sun_to_carrier * R_W)
    assert out.axle["R"].trac_force_target_n == pytest.approx(cap)
    assert out.axle["R"].trac_torque_limit_nm == 150.0


def test_both_axles_lost_is_safe(cal):
    vcu = _vcu(cal)
    vcu.step(_inputs())
    out = vcu.step(_inputs(F=dict(mcu_valid=False), R=dict(mcu_valid=False)))
    assert out.vcu_mode == VCU_SAFE


def test_pedal_invalid_ramps_demand_to_zero(cal):
    vcu = _vcu(cal)
    for _ in range(50):
        vcu.step(_inputs(pedal=60.0))
    inp = _inputs(pedal=60.0)
    inp.pedal_valid = False
    prev, steps = None, []
    for _ in range(100):
        out = vcu.step(inp)
        if prev is not None:
            steps.append(prev - out.fx_target_n)
        prev = out.fx_target_n
    assert out.fx_target_n == 0.0 and out.vcu_mode == VCU_DEGRADED
    assert max(steps) <= cal.pedal.invalid_ramp_n_s * cal.tasks.vcu_period_s + 1e-9


def test_speed_hold_option_reaches_the_axle_requests(cal):
    vcu = _vcu(cal, speed_hold=True)
    out = vcu.step(_inputs())
    assert out.axle["F"].speed_hold and out.axle["R"].speed_hold


def test_slip_limit_reduces_the_spinning_axle_only(cal):
    # the spinning rear carries force (its motor drives it: a tyre sliding at 40 % carries its
    # sliding force); with no torque and no force the limiter does not engage ([slip] engage_min_road_n)
    spin = dict(wheel_speed_l_rad_s=14.0 / R_W, trac_torque_act_nm=60.0)             # rear left spins 40 %
    vcu = _vcu(cal)
    for _ in range(30):
        out = vcu.step(_inputs(pedal=60.0, R=spin))
    assert vcu.coo_fx["R"].axle_force_n > cal.slip.engage_min_road_n
    assert out.slip_adj_factor["R"] < 0.5 and out.slip_adj_factor["F"] == 1.0
    assert out.slip_ctrl_active and out.slip_est_max == pytest.approx(0.4, abs=0.02)
    off = _vcu(cal, slip_control=False)
    for _ in range(30):
        out = off.step(_inputs(pedal=60.0, R=spin))
    assert out.slip_adj_factor["R"] == 1.0 and not out.slip_ctrl_active


def test_with_the_lateral_chain(cal):
    """Steering left at 25 m/s with less yaw rate than the reference (5.8): lateral control is
    Active and asks for a counter-clockwise moment, i.e. F_TV < 0 on both axles (Mz = -(T/2) F_TV)."""
    from ecu.control.lateral.chain import LAT_STATE_ACTIVE
    vcu = VcuController(cal, VcuOptions())
    assert vcu.lateral is not None
    inp = _inputs(v=25.0)
    inp.steering_wheel_angle_rad = 0.5
    inp.ay_m_s2, inp.yaw_rate_rad_s = 3.0, 0.1
    for _ in range(20):
        out = vcu.step(inp)
    assert out.lat_ctrl_state == LAT_STATE_ACTIVE
    assert out.yaw_rate_ref_rad_s > inp.yaw_rate_rad_s and out.mz_cmd_nm > 0.0
    assert set(out.axle) == {"F", "R"}
    for a in "FR":
        assert out.axle[a].tv_enable and out.axle[a].tv_force_target_n < -100.0


def test_fx_factor_does_not_wind_up_at_the_torque_limit(cal):
    """Power-limited axle: the estimate stays below the target, the factor must not rise."""
    vcu = VcuController(cal, VcuOptions(), lateral=None)
    fb = dict(avail_trac_torque_nm=80.0, trac_torque_act_nm=80.0)        # at its limit
    for _ in range(300):
        out = vcu.step(_inputs(pedal=60.0, F=fb, R=fb))
    assert out.fx_adj_factor["F"] <= 1.0 + 1e-9 and out.fx_adj_factor["R"] <= 1.0 + 1e-9
    free = VcuController(cal, VcuOptions(), lateral=None)
    for _ in range(300):                                                   # not limited: it rises
        out = free.step(_inputs(pedal=60.0, F=dict(trac_torque_act_nm=60.0), R=dict(trac_torque_act_nm=60.0)))
    assert out.fx_adj_factor["F"] > 1.2


def test_driver_request_is_arbitrated_against_the_available_force(cal):
    """Full pedal asks 12,121 N; with the MCUs reporting 100 N m available per axle
    (power limit at speed) the traction force target is what the two axles can give,
    2 x 100 N m x 8 / 0.33 m, and no axle is asked for more than its share of it."""
    vcu = _vcu(cal)
    avail = {a: {"avail_trac_torque_nm": 100.0} for a in "FR"}
    for _ in range(60):                                    # past the pedal slew
        out = vcu.step(_inputs(pedal=100.0, v=30.0, **avail))
    cap = 2 * 100.0 * 8 / R_W
    assert out.fx_target_n == pytest.approx(cap, rel=1e-6)
    assert sum(out.axle[a].trac_force_target_n for a in "FR") <= cap * 1.001
    # with full capability the whole request is the target
    vcu = _vcu(cal)
    for _ in range(60):
        out = vcu.step(_inputs(pedal=100.0, v=30.0))
    assert out.fx_target_n == pytest.approx(cal.pedal.max_force_n, rel=1e-6)


def test_vx_estimate_integrates_over_a_skipped_task(cal):
    """The Vx estimate (4.30) integrates over the time measured since the last step: a task skipped on
    the wall clock (t_s 20 ms after the last one) counts twice, late starts (13 ms, then 7 ms) add up;
    on the virtual clock's 10 ms grid (float differences) the outputs are those of a caller whose
    t_s stays 0, bit for bit."""
    def run(times, ax=2.0):
        vcu = _vcu(cal)
        vcu.coo_vx.reset(5.0)                  # known start (else from the slowest wheel)
        for t in times:
            inp = _inputs(v=5.0)
            inp.ax_m_s2, inp.t_s = ax, t
            for a in "FR":                     # the wheels spin: no pull towards them, (4.30) alone
                inp.axle[a].wheel_speed_l_rad_s = inp.axle[a].wheel_speed_r_rad_s = 20.0 / R_W
            out = vcu.step(inp)
        return out
    grid = [k * 0.01 for k in range(1, 31)]
    ref, zero = run(grid), run([0.0] * 30)
    assert ref.vx_est_m_s == zero.vx_est_m_s and ref.axle["F"].trac_force_target_n == zero.axle["F"].trac_force_target_n
    skipped = run(grid[:20] + grid[21:])          # one release without a run (one period per step: 0.02 m/s low)
    assert skipped.vx_est_m_s == pytest.approx(ref.vx_est_m_s, abs=1e-9)
    late = run(grid[:20] + [grid[20] + 0.003] + grid[21:])
    assert late.vx_est_m_s == pytest.approx(ref.vx_est_m_s, abs=1e-9)
