"""Motor-level WOSA: traction (4.15)-(4.24) and TV (5.24)-(5.42) controllers.

The plant in these tests is the dissertation's linearised axle model
(`tyre="linearised"`: traction at 100 km/h, TV at 120 km/h / 0.6 g),
integrated with a fine zero-order-hold step plus the first-order motor lag,
in deviation coordinates around the operating point.
"""
import numpy as np
import pytest
from scipy.linalg import expm

from ecu.control.axle_model import traction_model, tv_model
from ecu.control.calibration import load_calibration
from ecu.control.motor_trac import TractionMotorController
from ecu.control.motor_tv import TvMotorController
from ecu.control.wosa import LinearWosa, WosaConditionError


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def _plant(model, tau_motor_s, h):
    n = model.A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = model.A
    M[:n, n] = model.B[:, 0]
    M[n, n] = -1.0 / tau_motor_s
    M[n, n + 1] = 1.0 / tau_motor_s
    Md = expm(M * h)
    return Md[:n + 1, :n + 1], Md[:n + 1, n + 1]


def run_traction(cal, target, t_end_s=0.6, ctl=None, meas_period_steps=1):
    """Closed loop; measurements refreshed every `meas_period_steps` tasks (1 = the
    10 ms CAN period of ESC_WheelSpeeds_x and INV_x_Fb at the 10 ms MCU task;
    2 = a measurement every other task, as at a 5 ms task)."""
    model = traction_model(cal, "linearised")
    ctl = ctl or TractionMotorController(cal)
    ts, h = ctl.ts_s, 0.0005
    Ad, Bd = _plant(model, cal.motor_limits.trac_time_constant_s, h)
    z = np.zeros(7)
    rows = []
    held = None
    for k in range(int(t_end_s / ts)):
        t = k * ts
        fresh = k % meas_period_steps == 0
        if fresh:
            held = (z[1], z[4], z[5], z[0])
        u = ctl.step(target(t), *held, fresh_motor=fresh, fresh_wheel=fresh)
        for _ in range(int(round(ts / h))):
            z = Ad @ z + Bd * u
        rows.append((t + ts, float((model.C @ z[:6])[0]), u, ctl.last_request_nm, ctl.tyre_force_est_n))
    return np.array(rows)


def test_4_24_holds_for_the_half_shaft_output(cal):
    m = traction_model(cal)
    ts = cal.tasks.mcu_period_s
    d, v = cal.drivetrain, cal.vehicle
    w = LinearWosa(m.A, m.B, m.C, ts, cal.mcu_trac.q, cal.mcu_trac.r, E=m.E)
    g = ts * 2 * d.sun_to_carrier * d.half_shaft_damping_nm_s_rad / (v.wheel_radius_m * d.trac_motor_inertia_kg_m2)
    assert w.G[0, 0] == pytest.approx(g)                          # the damping path
    assert (w.G.T @ w.Q @ w.G + w.R)[0, 0] != 0.0                  # (4.24)
    # the tyre force, or the shaft stiffness term alone, has no one-step path: (4.24) fails with R = 0
    lin = traction_model(cal, "linearised")
    kx = v.tyre_long_stiffness_n / (cal.mcu_trac.linearisation_speed_kph / 3.6)
    c_tyre = kx * np.array([[-2.0, 0, 0, 0, v.wheel_radius_m, v.wheel_radius_m]])
    with pytest.raises(WosaConditionError):
        LinearWosa(lin.A, lin.B, c_tyre, ts, 1.0, 0.0)
    c_spring = d.half_shaft_stiffness_nm_rad / v.wheel_radius_m * np.array([[0, 0, 1.0, 1.0, 0, 0]])
    with pytest.raises(WosaConditionError):
        LinearWosa(lin.A, lin.B, c_spring, ts, 1.0, 0.0)


@pytest.mark.parametrize("meas_period_steps, overshoot, err_100ms", [
    (1, 1.20, 0.05),           # measured: 17 % overshoot (the observer's force estimate lags), 2.5 % at 0.1 s
    (2, 1.30, 0.10),           # measurements every other task: 25 %, 7 %
])
def test_traction_force_step_settles_without_oscillation(cal, meas_period_steps, overshoot, err_100ms):
    step_n = 2000.0
    log = run_traction(cal, lambda t: step_n if t >= 0.05 else 0.0, meas_period_steps=meas_period_steps)
    t, y = log[:, 0], log[:, 1]
    after = t >= 0.05
    assert y.max() <= overshoot * step_n
    err = np.abs(y - step_n) / step_n
    assert np.all(err[t >= 0.15] < err_100ms)                       # 0.1 s after the step
    assert np.all(err[t >= 0.35] < 0.02)                            # within 2 % 0.3 s after the step
    tail = y[t >= 0.4]
    assert tail.max() - tail.min() < 0.01 * step_n                  # no sustained oscillation
    assert log[after, 4][-1] == pytest.approx(step_n, rel=0.03)     # observer's tyre force estimate


def test_deadbeat_request_and_saturation(cal):
    """R = 0 without the reference filter asks beyond the motor's 250 N m for a 4000 N step;
    the 15 ms reference filter about halves it; the limiter holds 250 N m and the rate limit."""
    from hil_sim.core.config import replace
    raw = replace(cal, mcu_trac=replace(cal.mcu_trac, reference_time_constant_s=0.0))
    log_raw = run_traction(raw, lambda t: 4000.0, t_end_s=0.2)
    log_flt = run_traction(cal, lambda t: 4000.0, t_end_s=0.2)
    assert log_raw[:, 3].max() > cal.motor_limits.trac_max_torque_nm    # deadbeat: 315 N m in one step
    assert log_flt[:, 3].max() < 0.6 * log_raw[:, 3].max()          # measured: 172 vs 315 N m
    big = run_traction(cal, lambda t: 20000.0, t_end_s=0.2)
    assert big[:, 2].max() == pytest.approx(cal.motor_limits.trac_max_torque_nm)
    assert np.all(np.abs(big[:, 2]) <= cal.motor_limits.trac_max_torque_nm + 1e-9)
    steps = np.abs(np.diff(np.concatenate([[0.0], big[:, 2]])))
    assert steps.max() <= cal.motor_limits.trac_rate_limit_nm_s * cal.tasks.mcu_period_s + 1e-9


def test_power_limit_and_external_limit(cal):
    ctl = TractionMotorController(cal)
    w_motor = 100.0 / 3.6 / cal.vehicle.wheel_radius_m / cal.drivetrain.sun_to_carrier   # 100 km/h
    p_lim = cal.motor_limits.trac_max_power_w / w_motor
    assert ctl.limiter.available_nm(w_motor) == pytest.approx(p_lim)          # 96.6 N m
    for _ in range(200):
        tau = ctl.step(20000.0, w_motor, w_motor * 0.125, w_motor * 0.125, 27.8)
    assert tau == pytest.approx(p_lim) and ctl.torque_limited
    ctl2 = TractionMotorController(cal)
    for _ in range(200):
        tau = ctl2.step(20000.0, 50.0, 6.25, 6.25, 2.0, torque_limit_nm=80.0)
    assert tau == pytest.approx(80.0)


def test_tv_5_40_and_sign(cal):
    for axle in ("F", "R"):
        ctl = TvMotorController(cal, axle)
        d, v = cal.drivetrain, cal.vehicle
        g = cal.tasks.mcu_period_s * 2 * d.half_shaft_damping_nm_s_rad / (
            d.tv_gear_ratio * v.wheel_radius_m * d.tv_motor_inertia_kg_m2)
        assert ctl.wosa.G[0, 0] == pytest.approx(g)                  # (5.40): nonzero, positive
        # positive tau_TV drives the left wheel harder: F_TV = F_xL - F_xR grows
        m = tv_model(cal, axle, "linearised")
        x = np.zeros(7)
        for _ in range(200):
            x = x + 1e-4 * (m.A @ x + m.B[:, 0] * 5.0)
        assert float((m.C @ x)[0]) > 0.0


def _run_tv(cal, target, t_end_s=0.8, motor_period_steps=1, wheel_period_steps=1):
    model = tv_model(cal, "F", "linearised")
    A = model.A.copy()
    A[0:2, :] = 0.0                      # hold the lateral states: test the shaft difference mode alone
    A[:, 0:2] = 0.0
    plant = type(model)(A, model.B, model.E, model.C, model.states)
    ctl = TvMotorController(cal, "F")
    ts, h = ctl.ts_s, 0.0005
    Ad, Bd = _plant(plant, cal.motor_limits.tv_time_constant_s, h)
    z = np.zeros(8)
    ys, us = [], []
    w_tv, w_l, w_r = 0.0, 0.0, 0.0
    for k in range(int(t_end_s / ts)):
        fm, fw = k % motor_period_steps == 0, k % wheel_period_steps == 0
        if fm:
            w_tv = z[2]
        if fw:
            w_l, w_r = z[5], z[6]
        u = ctl.step(target, w_tv, w_l, w_r, fresh_motor=fm, fresh_wheel=fw)
        for _ in range(int(round(ts / h))):
            z = Ad @ z + Bd * u
        ys.append(float((model.C @ z[:7])[0]))
        us.append(u)
    t = (np.arange(len(ys)) + 1) * ts
    return t, np.array(ys), np.array(us), ctl


@pytest.mark.parametrize("motor_period_s, wheel_period_s, settle_s, overshoot", [
    (None, None, 0.30, 1.20),      # every measurement every task: 8 % band from 0.26 s, 17 % overshoot
    (0.100, 0.010, 0.35, 1.10),    # CAN rates: TvSpeed 100 ms, wheel speeds 10 ms: 0.33 s, 5 %
])
def test_tv_force_step_on_difference_mode(cal, motor_period_s, wheel_period_s, settle_s, overshoot):
    """R = G^2 Q: settles into an 8 % band (its steady-state error (1 - k)/k G u_ss is ~5 %,
    measured 4.6-4.9 %), without sustained oscillation."""
    ts = cal.tasks.mcu_period_s
    motor_steps = 1 if motor_period_s is None else round(motor_period_s / ts)
    wheel_steps = 1 if wheel_period_s is None else round(wheel_period_s / ts)
    target = 1500.0
    t, ys, us, ctl = _run_tv(cal, target, motor_period_steps=motor_steps, wheel_period_steps=wheel_steps)
    assert np.all(np.abs(ys[t >= settle_s] - target) < 0.08 * target)
    assert 0.0 < 1.0 - ys[-1] / target < 0.06                          # the price of R > 0
    assert ys.max() < overshoot * target
    tail = ys[t >= 0.5]
    assert tail.max() - tail.min() < 0.03 * target                    # no sustained oscillation
    assert np.abs(us).max() <= cal.motor_limits.tv_max_torque_nm + 1e-9
    assert ctl.tv_force_est_n == pytest.approx(ys[-1], rel=0.05)


@pytest.mark.parametrize("task_period_s, limit_cycles", [(0.005, True), (0.010, False)])
def test_tv_deadbeat_r0_under_saturation_depends_on_the_task_period(cal, task_period_s, limit_cycles):
    """The saturated deadbeat law (R = 0) on a free step: at 5 ms (one-step gain 1/G twice
    as large) it does not settle; at 10 ms it does. ([mcu_tv] r = G^2 Q all the same: with
    one side's tyres saturated, split-mu-launch, R = 0 limit-cycles at 10 ms too.)"""
    from hil_sim.core.config import replace
    r0 = replace(cal, mcu_tv=replace(cal.mcu_tv, r=0.0, reference_time_constant_s=0.015),
                             tasks=replace(cal.tasks, mcu_period_s=task_period_s))
    t, ys, _, _ = _run_tv(r0, 1500.0)
    tail = ys[t >= 0.5]
    if limit_cycles:
        assert tail.max() - tail.min() > 0.3 * 1500.0
    else:
        assert tail.max() - tail.min() < 0.03 * 1500.0


def _tv_commands(cal, target_n, wheel_noise_std, n=200, seed=3):
    """The TV controller on wheels that roll together at 10 rad/s, the ESC's noise model on each
    (quantised to the DBC's 0.01 rad/s), the TV motor at rest."""
    ctl = TvMotorController(cal, "F")
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w = np.round((10.0 + rng.normal(0.0, wheel_noise_std, 2)) / 0.01) * 0.01 if wheel_noise_std else (10.0, 10.0)
        out.append(ctl.step(target_n, 0.0, float(w[0]), float(w[1])))
    return np.array(out), ctl


def test_tv_motor_idles_on_sensor_noise_when_no_force_is_asked(cal):
    """No F_TV asked and the ESC's noise seen on the wheel-speed difference ([mcu_tv] idle_share):
    the TV motor leaves the open differential alone instead of regulating the noisy shaft-force
    estimate to 0 (0.4-0.5 N m std of TV torque on the noisy ice launch). Without the idle the same
    wheels give the plain (5.39) command; a real F_TV request is served as before."""
    sensor = cal.wheel_speed_sensor
    plain_cal = replace_cal(cal, idle_share=0.0)
    noisy, ctl = _tv_commands(cal, 0.0, sensor.noise_std_rad_s)
    plain, _ = _tv_commands(plain_cal, 0.0, sensor.noise_std_rad_s)
    assert plain[50:].std() > 0.2, plain[50:].std()
    assert noisy[50:].std() < 0.1 * plain[50:].std(), (noisy[50:].std(), plain[50:].std())
    assert np.mean(noisy[50:] == 0.0) > 0.9                            # idle: the seen share at 1
    asked, _ = _tv_commands(cal, 500.0, sensor.noise_std_rad_s)          # past [tv_lsd] engage_n: no idle
    asked_plain, _ = _tv_commands(plain_cal, 500.0, sensor.noise_std_rad_s)
    assert np.array_equal(asked, asked_plain)


def test_tv_motor_without_sensor_noise_is_the_plain_wosa(cal):
    """A noise-free wheel (the shipped scenarios) shows no noise: the command is the plain (5.39)."""
    _, _, us, ctl = _run_tv(cal, 1500.0)
    _, _, us_plain, _ = _run_tv(replace_cal(cal, idle_share=0.0), 1500.0)
    assert np.array_equal(us, us_plain) and ctl.noise.sigma == 0.0
    clean, ctl = _tv_commands(cal, 0.0, 0.0)
    assert ctl.idle_now == 0.0 and np.array_equal(clean, _tv_commands(replace_cal(cal, idle_share=0.0), 0.0, 0.0)[0])


def replace_cal(cal, **mcu_tv):
    from hil_sim.core.config import replace
    return replace(cal, mcu_tv=replace(cal.mcu_tv, **mcu_tv))
