"""Whole-vehicle validation against analytic results (plant without ECUs: motor torques set
directly). Each test states its tolerance and why."""
import math

import pytest

from plant.model.fast import make_stepper
from plant.model.vehicle import AXLE_F, AXLE_R, W_TV, W_WL, W_WR, initial_state, outputs
from plant.params import understeer_gradient_rad_s2_m


def _road_load_torque(params, v):
    bp = params.body
    f = 0.5 * bp.air_density_kg_m3 * bp.drag_area_m2 * v * v + bp.rolling_resistance * bp.mass_kg * bp.gravity_m_s2
    return f * params.tyre.radius_m / 16.0        # per traction motor (2 axles x 8)


def _hold_speed(params, v, delta, t_end=8.0):
    """Constant steer at constant speed (a PI on the traction torque), returns state, input."""
    adv = make_stepper(params)
    s = initial_state(params, v)
    integ = 0.0
    u = None
    for _ in range(int(t_end * 1000)):
        e = v - s[3]
        integ += e * 0.001
        tq = max(-250.0, min(250.0, 20.0 * e + 40.0 * integ + _road_load_torque(params, v)))
        u = (delta, tq, 0.0, tq, 0.0, 1.0, 1.0, 1.0, 1.0)
        s = adv(s, u, 1)
    return s, u


@pytest.mark.parametrize("v, delta", [(15.0, 0.010), (30.0, 0.003)])
def test_steady_state_yaw_rate_gain_matches_bicycle_model(params, v, delta):
    """(5.8) with K_us of (5.7) from the plant's own parameters, at ay < 0.1 g (linear tyre
    range, small load transfer): within 5 % (the brief); the differences left are the
    four-wheel geometry, load transfer and the drive force, each well below 1 %."""
    s, u = _hold_speed(params, v, delta)
    o = outputs(s, u, params)
    assert abs(o["ay_m_s2"]) < 0.1 * 9.81
    L = params.body.wheelbase_m
    r_ref = s[3] * math.tan(delta) / (L + understeer_gradient_rad_s2_m(params) * s[3] ** 2)
    assert s[5] == pytest.approx(r_ref, rel=0.05)
    assert s[5] == pytest.approx(r_ref, rel=0.01)      # what the plant actually achieves
    # open differential (Case 2): ring gears / TV motor turn with the wheel speed difference,
    # omega_TV = G/2 (omega_wL - omega_wR) (2.13)*/(2.14)*, and the wheels differ as the
    # kinematics of a left turn says (outer = right faster by r T / R)
    for base in (AXLE_F, AXLE_R):
        wl, wr = s[base + W_WL], s[base + W_WR]
        assert s[base + W_TV] == pytest.approx(0.5 * params.eawd.tv_ratio * (wl - wr), rel=1e-3)
    # rear wheels (unsteered): omega = vx_w (1 + kappa) / R exactly, and the pure-rolling part
    # r T / R within the slip difference between the sides
    t, rw = params.body.track_m, params.tyre.radius_m
    dw = s[AXLE_R + W_WR] - s[AXLE_R + W_WL]
    kin = (o["wheel_vx_rr_m_s"] * (1 + o["slip_ratio_rr"]) - o["wheel_vx_rl_m_s"] * (1 + o["slip_ratio_rl"])) / rw
    assert dw == pytest.approx(kin, rel=1e-3)
    slip_term = abs(o["slip_ratio_rr"] - o["slip_ratio_rl"]) * s[3] / rw
    assert abs(dw - s[5] * t / rw) <= 1.05 * slip_term + 1e-9
    assert dw == pytest.approx(s[5] * t / rw, rel=0.2)


def test_full_throttle_on_mu_03_saturates_at_mu_times_axle_load(params):
    """Both axles at full torque (12,000 N asked, ~4,000 N available): each axle's force
    reaches mu x its instantaneous axle load at the tyre peak and never exceeds it; 5 % covers
    the load sensitivity of the peak (+-0.5 %) and the wheel inertia; after the peak the
    spinning tyre slides at sin(Cx pi/2) = 0.81 of it."""
    adv = make_stepper(params)
    mu = 0.3
    s = initial_state(params, 0.0)
    u = (0.0, 250.0, 0.0, 250.0, 0.0, mu, mu, mu, mu)
    ratios = {"f": [], "r": []}
    for _ in range(3000):
        s = adv(s, u, 1)
        o = outputs(s, u, params)
        for ax, (a, b) in (("f", ("fl", "fr")), ("r", ("rl", "rr"))):
            fz = o[f"fz_{a}_n"] + o[f"fz_{b}_n"]
            ratios[ax].append((o[f"fx_{a}_n"] + o[f"fx_{b}_n"]) / (mu * fz))
    for ax in ("f", "r"):
        assert max(ratios[ax]) == pytest.approx(1.0, abs=0.05)
        assert max(ratios[ax]) <= 1.05
        assert ratios[ax][-1] == pytest.approx(math.sin(params.tyre.long_shape_c * math.pi / 2), abs=0.05)
    o = outputs(s, u, params)
    assert o["slip_ratio_fl"] > 1.0          # the wheels spin (no slip control here)


def test_coast_down_matches_analytic_solution(params):
    """m_eq dv/dt = -(k v^2 + c) with k = rho CdA / 2, c = f_rr m g and the rotating inertias
    in m_eq (wheels, traction motors; the TV motors stand still going straight):
    v(t) = sqrt(c/k) tan(atan(v0 sqrt(k/c)) - sqrt(k c) t / m_eq). 1 % over 20 s: the tyre
    slip needed to decelerate the wheels is ~1e-4, the load-transfer shift of rolling
    resistance is zero (f_rr is the same on all wheels)."""
    bp, ep, tm = params.body, params.eawd, params.traction_motor
    rw = params.tyre.radius_m
    v0 = 100.0 / 3.6
    k = 0.5 * bp.air_density_kg_m3 * bp.drag_area_m2
    c = bp.rolling_resistance * bp.mass_kg * bp.gravity_m_s2
    k_s = ep.sun_to_carrier
    m_eq = bp.mass_kg + 4 * ep.wheel_inertia_kg_m2 / rw ** 2 + 2 * tm.inertia_kg_m2 / (k_s * rw) ** 2
    adv = make_stepper(params)
    s = initial_state(params, v0)
    u = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0)
    for t_check in (5.0, 10.0, 20.0):
        s = adv(s, u, int(round((t_check - (0 if t_check == 5.0 else (5.0 if t_check == 10.0 else 10.0))) * 1000)))
        v_ref = math.sqrt(c / k) * math.tan(math.atan(v0 * math.sqrt(k / c)) - math.sqrt(k * c) * t_check / m_eq)
        assert s[3] == pytest.approx(v_ref, rel=0.01)
    assert s[3] < 0.85 * v0                    # it really slowed down


def test_car_at_rest_with_zero_torque_stays_at_rest(params):
    """10 s at rest: rolling resistance vanishes smoothly at v = 0, so the derivative is
    exactly zero: no creep, no chatter (bit-exact)."""
    adv = make_stepper(params)
    s0 = initial_state(params, 0.0)
    u = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0)
    s = s0
    peak = 0.0
    for _ in range(100):
        s = adv(s, u, 100)
        peak = max(peak, max(abs(v) for v in s))
    assert peak == 0.0


def test_launch_from_standstill_is_smooth(params):
    """Launch 0 km/h at moderate torque: slip stays finite, no chatter: one damped driveline
    wind-up swing (~16 Hz shaft mode) in the first 60 ms, then the wheel speed rises
    monotonically."""
    adv = make_stepper(params)
    s = initial_state(params, 0.0)
    u = (0.0, 100.0, 0.0, 100.0, 0.0, 1.0, 1.0, 1.0, 1.0)
    ws = []
    for _ in range(2000):
        s = adv(s, u, 1)
        assert all(math.isfinite(v) for v in s)
        ws.append(s[AXLE_F + W_WL])
    assert all(b >= a - 1e-9 for a, b in zip(ws[60:], ws[61:]))
    dws = [b - a for a, b in zip(ws, ws[1:])]
    sign_changes = sum(1 for a, b in zip(dws, dws[1:]) if (a > 0) != (b > 0))
    assert sign_changes <= 2
    o = outputs(s, u, params)
    assert 0.0 < o["slip_ratio_fl"] < 0.05


def test_tv_torque_step_gives_yaw_moment_of_the_gearing(params):
    """At 20 m/s straight, a +5 N m front TV torque: F_TV = F_xL - F_xR -> 60 x 5 / R_w
    (2.12) once the TV-motor/shaft mode (3.6 Hz, lightly damped) has settled (1 s), yaw moment
    Mz = -(T/2) F_TV (docs/interfaces.md "TV sign"): clockwise, the car yaws right. 2 %: the
    wheels' angular acceleration is nil in steady state, what remains is the yaw-induced
    drive-force change (< 0.5 %)."""
    adv = make_stepper(params)
    v = 20.0
    s = initial_state(params, v)
    tq = _road_load_torque(params, v)
    u = (0.0, tq, 5.0, tq, 0.0, 1.0, 1.0, 1.0, 1.0)
    s = adv(s, u, 1000)
    o = outputs(s, u, params)
    f_tv_expected = 60.0 * 5.0 / params.tyre.radius_m
    assert o["ftv_front_n"] == pytest.approx(f_tv_expected, rel=0.02)
    t = params.body.track_m
    mz_tv = 0.5 * t * (o["fx_fr_n"] + o["fx_rr_n"] - o["fx_fl_n"] - o["fx_rl_n"])
    assert mz_tv == pytest.approx(-0.5 * t * f_tv_expected, rel=0.02)
    assert s[5] < 0.0                             # yaw rate clockwise


def test_split_mu_launch_yaws_towards_the_low_mu_side(params):
    """Left wheels on mu 0.3, right on 1.0, equal torque, no steering: the right wheels push
    harder while the left ones spin up (the TV motor's reflected inertia couples the sides),
    Mz = (T/2)(F_xR - F_xL) > 0, the car turns left (counter-clockwise)."""
    adv = make_stepper(params)
    s = initial_state(params, 0.0)
    u = (0.0, 200.0, 0.0, 200.0, 0.0, 0.3, 1.0, 0.3, 1.0)
    mz_int = 0.0
    for _ in range(2000):
        s = adv(s, u, 1)
        o = outputs(s, u, params)
        mz_int += 0.001 * 0.5 * params.body.track_m * (o["fx_fr_n"] + o["fx_rr_n"] - o["fx_fl_n"] - o["fx_rl_n"])
    assert mz_int > 0.0
    assert s[5] > 0.0 and s[2] > 0.0


def test_outputs_skip_the_derivative_only_terms(params, monkeypatch):
    """`outputs` (the truth and the IMU every 10 ms) evaluates the model without the motors'
    torque response, which only the derivative uses: the same outputs with that function gone,
    and the derivative still calls it."""
    import plant.model.vehicle as vehicle

    s = initial_state(params, 20.0)
    s[AXLE_F + 6], s[AXLE_R + 7] = 80.0, -5.0
    u = (0.02, 150.0, 10.0, 140.0, -8.0, 1.0, 1.0, 0.9, 0.9)
    want = outputs(s, u, params)
    d = vehicle.derivative(s, u, params)

    def gone(*_a):
        raise AssertionError("motor_torque_derivative called for the outputs")
    monkeypatch.setattr(vehicle, "motor_torque_derivative", gone)
    assert outputs(s, u, params) == want
    with pytest.raises(AssertionError):
        vehicle.derivative(s, u, params)
    assert d[AXLE_F + 6] != 0.0                      # the term is there in the derivative


def test_the_output_path_returns_no_derivative(params):
    """`_evaluate`'s output path (what `outputs` reads) gives the named outputs alone: nothing
    shaped like a state derivative, whose motor-torque and body entries it does not compute;
    the derivative path gives every entry."""
    import plant.model.vehicle as vehicle

    s = initial_state(params, 20.0)
    s[AXLE_F + 6], s[AXLE_R + 7] = 80.0, -5.0
    u = (0.02, 150.0, 10.0, 140.0, -8.0, 1.0, 1.0, 0.9, 0.9)
    res = vehicle._evaluate(s, u, params, True)
    assert isinstance(res, dict) and res == outputs(s, u, params)
    d = vehicle._evaluate(s, u, params, False)
    assert d == vehicle.derivative(s, u, params) and len(d) == vehicle.N_STATE
    assert all(d[i] != 0.0 for i in (AXLE_F + 6, AXLE_F + 7, AXLE_R + 6, AXLE_R + 7, 0, 3))
