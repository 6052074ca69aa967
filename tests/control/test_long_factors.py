"""Fuzzy front/rear split (4.4), Fx adjustment factor (4.5), slip limiter (4.8.2), pedal map."""
import math

import pytest

from ecu.control.calibration import load_calibration
from ecu.control.longitudinal import FrontRearSplit, FxAdjustFactor, PedalMap, SlipLimiter


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def test_split_direction_and_range(cal):
    s = FrontRearSplit(cal)
    shares = [s.step(ax) for ax in (-8, -6, -3, -1, 0, 1, 3, 6, 8)]
    assert all(a >= b for a, b in zip(shares, shares[1:]))       # monotone: accelerate -> more rear
    assert s.step(3.0) < 0.5 < s.step(-3.0)                       # braking -> more front
    assert s.step(0.0) == pytest.approx(cal.vehicle.cg_to_rear_axle_m / cal.vehicle.wheelbase_m, abs=0.01)
    assert min(shares) >= 0.35 and max(shares) <= 0.7
    # follows the quasi-static load transfer b/L - h/L Ax/g at the set centres
    v = cal.vehicle
    for ax in (-6.0, -3.0, 3.0, 6.0):
        ideal = v.cg_to_rear_axle_m / v.wheelbase_m - v.cg_height_m / v.wheelbase_m * ax / v.gravity_m_s2
        assert s.step(ax) == pytest.approx(ideal, abs=0.01)
    assert s.step(5.0, ax_valid=False) == cal.split.fallback_front_share


def test_fx_factor_direction_bounds_and_hold(cal):
    f = FxAdjustFactor(cal)
    ts = cal.tasks.vcu_period_s
    for _ in range(int(5 / ts)):                          # feedback well below target: rises to 1.5
        f.step(4000.0, 2000.0)
    assert f.factor == pytest.approx(1.5)
    for _ in range(int(5 / ts)):                          # feedback above target: falls to 0.7
        f.step(2000.0, 4000.0)
    assert f.factor == pytest.approx(0.7)
    f.reset()
    f.reference_n = 3000.0                                # reference model settled on the target
    f.step(3000.0, 2000.0)
    up = f.factor
    assert up > 1.0
    for _ in range(50):                                   # error inside the dead band (0.5 %): holds
        f.step(3000.0, 3015.0)
    assert f.factor == pytest.approx(up)
    for _ in range(50):                                   # target too small: holds
        f.step(100.0, 0.0)
    assert f.factor == pytest.approx(up)
    f.reset()
    f.reference_n = 3000.0
    for _ in range(50):                                   # slip limiter acting: no increase (anti-windup)
        f.step(3000.0, 1000.0, freeze_increase=True)
    assert f.factor == 1.0
    f.reset()
    f.reference_n = -3000.0
    for _ in range(50):                                   # regen: shortfall is in magnitude
        f.step(-3000.0, -1500.0)
    assert f.factor > 1.0


def test_fx_factor_relative_dead_band_closes_small_steady_errors(cal):
    """A 3 % steady shortfall (rolling resistance, wheel inertia of the bench plant) is closed at
    any level; the first version's +-150 N dead band hid it below ~5000 N per axle."""
    for target in (900.0, 3000.0):
        f = FxAdjustFactor(cal)
        for _ in range(300):
            f.step(target, 0.97 * target * f.factor)
        assert 0.97 * f.factor == pytest.approx(1.0, abs=0.012)


def test_fx_factor_does_not_integrate_the_expected_rise(cal):
    """Reference model: a force that follows a step with the expected ~50 ms lag is no error."""
    f = FxAdjustFactor(cal)
    est, tau, ts = 0.0, cal.fx_adjust.reference_time_constant_s, cal.tasks.vcu_period_s
    for _ in range(100):
        est += (1.0 - math.exp(-ts / tau)) * (3000.0 - est)
        f.step(3000.0, est)
    assert f.factor == pytest.approx(1.0, abs=0.01)


def test_fx_factor_rate_is_slow(cal):
    """Fig 4.24: the factor adapts over a fraction of a second, not in one task."""
    f = FxAdjustFactor(cal)
    f.step(8000.0, 0.0)
    assert f.factor - 1.0 <= 1.0 * cal.tasks.vcu_period_s + 1e-9


def test_slip_limiter_factor_form_reduces_fast_and_recovers_slowly(cal):
    """Without demand/road force (no feed-forward): the dissertation's fuzzy-rate factor (on the
    relative slip error (s - s*)/s* of the shipped calibration)."""
    s = SlipLimiter(cal)
    ts = cal.tasks.vcu_period_s
    tgt = cal.slip.target
    assert cal.slip.relative_error
    assert s.step(0.5 * tgt) == 1.0 and not s.active     # under target: no intervention
    t_down = 0
    while s.step(3.0 * tgt) > 0.5:                        # twice the target over it
        t_down += 1
    assert s.active and 0 < t_down * ts < 0.2              # halves within 0.2 s when slip is far over target
    for _ in range(5):
        s.step(tgt)                                        # slip rate settles
    held = s.factor
    for _ in range(10):                                    # at the target: holds
        s.step(tgt)
    assert s.factor == pytest.approx(held, abs=0.01)
    t_up = 0
    while s.step(0.0) < 0.999:
        t_up += 1
    assert t_up * ts > 4 * t_down * ts                    # recovery much slower than reduction
    for _ in range(10):
        s.step(0.0)
    assert s.factor == 1.0                                 # and complete
    for _ in range(1000):
        s.step(5.0)
    assert s.factor == pytest.approx(cal.slip.factor_min)


def test_slip_limiter_feeds_forward_the_road_force_and_never_starves(cal):
    """Force form: over target the allowed force jumps to ~margin x the carried force in one task;
    after the spin it recovers to the road's capacity within a few tenths of a second (the form of
    split friction and of speeds over ``launch_regulation_speed_m_s``; at 0 m/s without spin-down)."""
    s = SlipLimiter(cal)
    s.wheels_alike = False
    ts = cal.tasks.vcu_period_s
    c = cal.slip
    demand, road = 4000.0, 2000.0
    for _ in range(20):                                    # grip: carried = request, no intervention
        assert s.step(0.02, demand, road) == 1.0
    f = s.step(0.6, demand, road)                          # spinning: cut to what the road carries
    assert f * demand <= c.feedforward_margin * road + 1.0
    assert f * demand >= c.capacity_floor * 0.95 * road   # ... but never far below it (road low-passed)
    for _ in range(5):
        f = s.step(0.6, demand, 0.5 * road)                # estimate dips in the wheel oscillation
    assert f * demand >= c.capacity_floor * 0.5 * road
    n = 0
    while s.step(0.02, demand, f * demand) * demand < 0.9 * road and n < 100:
        f = s.factor
        n += 1
    # fast recovery towards the capacity; the 50 % dip while sliding far over target is learnt
    # as a lower friction (capacity_decay_s, the friction-drop reaction), so it takes longer
    # than before (0.4 s) to climb back to the old level
    assert n * ts < 0.6
    for _ in range(2000):                                  # grip all along: disengages
        s.step(0.0, demand, s.factor * demand)
    assert s.factor == 1.0 and not s.active


def test_slip_prediction_acts_before_the_slip_reaches_the_target(cal):
    s = SlipLimiter(cal)
    tgt = cal.slip.target
    ts = cal.tasks.vcu_period_s
    ramp = [0.0, 0.0, 0.2 * tgt, 0.4 * tgt, 0.6 * tgt, 0.8 * tgt]                   # rising to 0.8 s*
    out = [s.step(x, 4000.0, 2000.0) for x in ramp]
    assert out[-1] < 1.0 and s.slip_pred > tgt
    assert cal.slip.prediction_time_s > 2 * ts


def test_pedal_map_and_invalid_ramp(cal):
    p = PedalMap(cal)
    ts = cal.tasks.vcu_period_s
    for _ in range(100):
        f = p.step(50.0, True)
    assert f == pytest.approx(0.5 * cal.pedal.max_force_n)
    assert p.step(0.0, True) == pytest.approx(f - cal.pedal.target_rate_limit_n_s * ts)   # slewed
    for _ in range(100):
        p.step(0.0, True)
    assert p.target_n == cal.pedal.zero_pedal_force_n
    for _ in range(100):
        p.step(80.0, True)
    prev = p.target_n
    steps = []
    for _ in range(200):
        steps.append(prev - p.step(80.0, False))
        prev = p.target_n
    assert max(steps) <= cal.pedal.invalid_ramp_n_s * ts + 1e-9 and p.target_n == 0.0


def test_slip_target_follows_the_friction_estimate(cal):
    """Issue 15: once the limiter has acted, its target is 0.65 x the brush peak slip of the
    capacity it learnt (1.5 capacity / C_x), ~0.034 for an axle on ice carrying 2000 N."""
    from ecu.control.friction import peak_slip_of_capacity

    s = SlipLimiter(cal)
    c = cal.slip
    assert s.step(0.0, 4000.0, 2000.0) == 1.0 and s.target == pytest.approx(c.target)
    for _ in range(30):
        s.step(0.6, 4000.0, 2000.0)                          # spinning: engages, learns ~2000 N
    assert s.engaged_once and s.capacity_n == pytest.approx(2000.0, rel=0.05)
    s.step(0.02, 4000.0, 2000.0)
    expect = c.target_peak_share * peak_slip_of_capacity(s.capacity_n, cal.vehicle.tyre_long_stiffness_n)
    assert s.target == pytest.approx(expect, rel=1e-3) and 0.025 < s.target < 0.04


def test_spin_down_cut_grows_with_speed(cal):
    """Far over target the cut goes below the carried force by J Vx (s - s_ff) / (R^2 T): deep
    at 68 km/h, almost nothing at walking pace."""
    cut, cap = {}, {}
    for v in (0.5, 19.0):
        s = SlipLimiter(cal)
        s.vx_m_s = v
        for _ in range(5):
            s.step(0.01, 6000.0, 3000.0)
        s.step(0.4, 6000.0, 3000.0)
        cut[v], cap[v] = s.factor * 6000.0, s.capacity_n
    assert cut[19.0] < cut[0.5] - 1000.0
    assert cut[0.5] >= 0.9 * cap[0.5]                       # at walking pace: hardly below the floor


def test_preview_engages_before_the_wheels_spin(cal):
    """Front-to-rear preview: a lower capacity from the road ahead caps the allowed force at
    once, without any slip."""
    s = SlipLimiter(cal)
    for _ in range(20):
        s.step(0.01, 5000.0, 5000.0)
    assert not s.active and s.capacity_n > 4000.0
    s.preview_capacity(1500.0)
    f = s.step(0.01, 5000.0, 1500.0)                       # on the new road the axle carries 1500 N
    assert s.active and f * 5000.0 <= 1500.0 * 1.02


def test_slip_limiter_at_walking_pace_holds_the_wheel_speed(cal):
    """Below launch_regulation_speed_m_s the engaged limiter allows the carried force plus what the
    wheels need to follow the car, less m_w (dv - dv*) / T: at the target slip exactly the carried
    force + m_w Ax, over it less, and it never asks more than the demand."""
    c = cal.slip
    assert c.launch_regulation_speed_m_s > 0.0
    s = SlipLimiter(cal)
    s.vx_m_s, s.ax_m_s2 = 0.5, 2.5
    m_w = 2.0 * cal.drivetrain.wheel_inertia_kg_m2 / cal.vehicle.wheel_radius_m ** 2
    demand, carried = 4000.0, 2000.0
    for _ in range(5):
        s.step(0.01, demand, carried)                       # grip: no intervention
    f = s.step(0.2, demand, carried) * demand               # over target: engaged
    dv = (s.slip_pred - s.target) * 1.0                     # slip (4.2) at the 1 m/s floor speed
    assert f == pytest.approx(carried + m_w * (2.5 - dv / c.launch_regulation_time_s), abs=1.0)
    assert f < carried
    for _ in range(20):                                     # at the target: carried + m_w Ax
        f = s.step(s.target, demand, carried) * demand
    assert f == pytest.approx(carried + m_w * 2.5, abs=5.0)
    s.wheels_alike = False                                  # split friction: the rate/feed-forward form
    s2 = SlipLimiter(cal)
    s2.vx_m_s = 0.5
    s2.wheels_alike = False
    for _ in range(5):
        s2.step(0.01, demand, carried)
    assert s2.step(0.2, demand, carried) * demand <= c.feedforward_margin * carried + 1.0



def test_slip_limiter_engages_only_once_the_tyres_carry_force(cal):
    """A slip over target while the axle carries under ``engage_min_road_n`` is the sensors' noise
    (walking pace: the slip is the wheel's speed error over 1 m/s): no engagement, so no friction
    estimate of that force (at the press on ice one noisy sample engaged the limiter at 71 N and its
    lowest target held the launch near 440 N to 3 m/s); once the tyres carry it, it engages as before,
    and at speed at any force."""
    c = cal.slip
    assert c.engage_min_road_n > 0.0
    s = SlipLimiter(cal)
    s.vx_m_s = 0.01
    for _ in range(3):
        assert s.step(0.2, 500.0, 0.2 * c.engage_min_road_n) == 1.0       # noise at the press
    assert not s.engaged_once and s.allowed_n == math.inf
    for _ in range(10):                                                   # the tyres take the force
        s.step(0.02, 2000.0, 1800.0)
    assert s.step(0.2, 2000.0, 1800.0) < 1.0 and s.engaged_once
    cruise = SlipLimiter(cal)                    # at speed the bound does not apply (an axle at cruise)
    cruise.vx_m_s = 2.0 * c.launch_regulation_speed_m_s
    assert cruise.step(0.2, 500.0, 0.2 * c.engage_min_road_n) < 1.0 and cruise.engaged_once

def _gripping_on_ice(cal, vx_m_s=8.0):
    """A limiter that learnt an ice capacity (~2000 N) and then found more grip (grip ramp on)."""
    s = SlipLimiter(cal)
    s.vx_m_s = vx_m_s
    for _ in range(30):
        s.step(0.6, 8000.0, 2000.0)                          # spinning: engages, learns ~2000 N
    low = 0.3 * s.target                                     # far under target: more grip
    for _ in range(int(round(cal.slip.grip_time_s / s.ts_s)) + 1):
        s.step(low, 8000.0, 2000.0)
    assert s.gripping
    return s, low


def test_grip_ramp_pauses_near_the_exit_and_goes_on_without_a_new_search(cal):
    """Issue 15, friction rise: the ramp's own slip (slip rate, tyre relaxation) puts the error
    near grip_exit_error; there the ramp pauses and goes on as soon as the error is back under
    grip_error. Without the pause each such moment started the grip_time_s search again."""
    from msgspec.structs import replace

    c = replace(cal.slip, prediction_time_s=0.0)             # the error straight from the slip
    cal = replace(cal, slip=c)
    rate_n = c.grip_rate_1_s * 2000.0 * cal.tasks.vcu_period_s            # ramp step per task
    steps = {}
    for pause in (c.grip_pause_s, 0.0):
        s, low = _gripping_on_ice(replace(cal, slip=replace(c, grip_pause_s=pause)))
        near = (1.0 + 0.5 * (c.grip_exit_error + 0.0)) * s.target          # error between exit and 0
        a0 = s.allowed_n
        s.step(near, 8000.0, 2000.0)
        s.step(near, 8000.0, 2000.0)
        paused = s.allowed_n - a0
        a1 = s.allowed_n
        s.step(low, 8000.0, 2000.0)
        steps[pause] = (paused, s.allowed_n - a1, s.gripping)
    paused, resumed, gripping = steps[c.grip_pause_s]
    assert c.grip_pause_s > 0.0 and gripping
    assert paused < 0.5 * rate_n                             # no ramp while near the exit
    assert resumed >= 0.9 * rate_n                           # on again at once
    _, resumed_old, gripping_old = steps[0.0]
    assert not gripping_old and resumed_old < 0.5 * rate_n   # without the pause: a new search
    s, _ = _gripping_on_ice(cal)
    a0 = s.allowed_n
    s.step(1.2 * s.target, 8000.0, 2000.0)                   # one task over target: paused
    assert s.gripping and s.allowed_n <= a0
    s.step(1.2 * s.target, 8000.0, 2000.0)                   # two: the phase ends (a drop)
    assert not s.gripping
    s, low = _gripping_on_ice(cal)
    for _ in range(int(round(c.grip_pause_s / s.ts_s))):     # near the exit for grip_pause_s
        s.step(near, 8000.0, 2000.0)
    assert s.gripping
    s.step(near, 8000.0, 2000.0)                             # no way back within grip_pause_s: ends
    assert not s.gripping
    s, _ = _gripping_on_ice(cal)
    s.step((2.0 + c.feedforward_error) * s.target, 8000.0, 2000.0)   # sliding: ends at once
    assert not s.gripping


def test_rise_preview_starts_the_grip_ramp_and_holds_it_on(cal):
    """Issue 15, friction rise: the front found the grip of the road the rear meets now
    (preview_grip): the rear's allowed force jumps to the feed-forward level of it and its grip
    ramp starts at once, going on through the slip swing of the rising force (under the
    feed-forward error) for preview_rise_hold_s."""
    from msgspec.structs import replace

    c = replace(cal.slip, prediction_time_s=0.0)             # the error straight from the slip
    cal = replace(cal, slip=c)
    s = SlipLimiter(cal)
    s.vx_m_s = 8.0
    for _ in range(30):
        s.step(0.6, 9000.0, 1800.0)                          # the rear on ice
    s.preview_grip(5000.0)
    assert s.capacity_n == 5000.0 and s.allowed_n >= c.feedforward_margin * 5000.0 and s.gripping
    a0 = s.allowed_n
    n = int(round(c.preview_rise_hold_s / s.ts_s))
    for k in range(n):                                       # the force rises: slip up to 0.9 s*
        s.step((0.3 + 0.6 * k / n) * s.target, 9000.0, 1800.0 + 3000.0 * k / n)
    assert s.allowed_n - a0 >= 0.9 * n * c.grip_rate_1_s * 5000.0 * s.ts_s
    s2 = SlipLimiter(cal)
    s2.vx_m_s = 8.0
    for _ in range(30):
        s2.step(0.6, 9000.0, 1800.0)
    s2.preview_grip(5000.0)
    s2.step(0.6, 9000.0, 1800.0)                             # sliding past the feed-forward error
    assert not s2.gripping


def _settled_on_ice(cal, vx_m_s=9.0):
    """A limiter at speed that learnt an ice capacity (~2000 N) and regulates at its target (the
    slip brought down gently: no slip-rate transient in the prediction)."""
    s = SlipLimiter(cal)
    s.vx_m_s = vx_m_s
    for _ in range(30):
        s.step(0.6, 8000.0, 2000.0)                          # spinning: engages, learns ~2000 N
    slip = 0.6
    for _ in range(60):
        slip = max(s.target, slip - 0.02)
        s.step(slip, 8000.0, 2000.0)
    assert s.allowed_n != math.inf and not s.gripping
    return s


def test_grip_search_takes_no_regulation_dip_for_more_grip(cal):
    """Issue 15 item 6, launch-low-mu on the wall clock: after a cut of the ice regulation the slip
    dips under grip_error (a fast fall, a slower recovery) and comes back. The search counted the
    predicted slip s + T_p ds/dt alone; the wall clock's phase drift and held samples made some of
    those dips the 8 tasks of grip_time_s long (on the virtual clock at most 7), the ramp then put
    8 capacity/s over the ice's capacity (a 160-170 N step a task; the virtual clock's largest
    65.5 N) and the slip overshot (band 0.06-0.16). At speed a task counts now only with both the
    predicted and the measured slip under grip_error: the prediction leads the slip, so on the
    recovery it is back over grip_error first. Dips to 0 (falling in 10-30 ms, back in 60-100 ms)
    whose measured part under grip_error lasts up to 9 tasks, at every 1 ms phase, with and without a held sample: no
    grip step (the predicted slip alone fired on 11 of them). A low slip that stays (a friction
    rise: the tyre carries the force at 0.5 s*) finds the grip within grip_time_s and a task."""
    c = cal.slip
    ts = cal.tasks.vcu_period_s
    ramp_n = c.grip_rate_1_s * 2000.0 * ts                    # a grip step on this capacity (160 N)

    def dip(t_s: float, fall_s: float, rise_s: float, depth: float) -> float:
        if t_s < 0.0 or t_s >= fall_s + rise_s:
            return 0.0
        return depth * (t_s / fall_s if t_s < fall_s else 1.0 - (t_s - fall_s) / rise_s)

    n_dips = 0
    for fall_s in (0.01, 0.02, 0.03):
        for rise_s in (0.06, 0.08, 0.1):
            for depth in (1.0,):
                for phase_ms in range(10):
                    for held in (None, 3, 5):
                        s = _settled_on_ice(cal)
                        target = s.target
                        slips = [target * (1.0 - dip(k * ts + phase_ms * 1e-3 - 0.02, fall_s, rise_s, depth))
                                 for k in range(int((fall_s + rise_s) / ts) + 5)]
                        if held is not None:
                            slips[held] = slips[held - 1]    # the VCU read the last sample again
                        runs = "".join("u" if x / target - 1.0 < c.grip_error else " " for x in slips).split()
                        if max(map(len, runs)) > 9:
                            continue
                        n_dips += 1
                        for x in slips + [target] * 5:
                            a0 = s.allowed_n
                            s.step(x, 8000.0, 2000.0)
                            assert s.allowed_n - a0 < 0.5 * ramp_n, (fall_s, rise_s, depth, phase_ms, held)
                            assert not s.gripping, (fall_s, rise_s, depth, phase_ms, held)
    assert n_dips >= 200
    s = _settled_on_ice(cal)                                  # a rise: the low slip stays
    steps = []
    for _ in range(int(round(c.grip_time_s / ts)) + 1):
        a0 = s.allowed_n
        s.step(0.5 * s.target, 8000.0, 2000.0)
        steps.append(s.allowed_n - a0)
    assert s.gripping and max(steps) >= 0.9 * ramp_n


def test_grip_phase_found_under_the_walking_pace_regulation_ends_at_the_hand_over(cal):
    """Under the walking-pace regulation a grip phase (the predicted slip's search, as it was) is an
    offset on the carried force the regulation starts from each task. Once the regulation hands the
    axle over (launch_regulation_speed_m_s) that phase went on as a ramp of the allowed force, 160 N
    a task over the ice's capacity: on the wall clock the slip reached 0.19-0.20 at 3.4-4.1 m/s, just
    after the hand-over (launch-low-mu). The search starts afresh there instead."""
    c = cal.slip
    ts = cal.tasks.vcu_period_s
    s = SlipLimiter(cal)
    s.vx_m_s, s.ax_m_s2 = 2.9, 2.5
    demand, carried = 8000.0, 2000.0
    for _ in range(5):
        s.step(0.01, demand, carried)
    s.step(0.2, demand, carried)                              # over target: engaged
    for _ in range(int(round(c.grip_time_s / ts)) + 2):      # far under target: grip found (regulating)
        s.step(0.3 * s.target, demand, carried)
    assert s.gripping
    s.vx_m_s = c.launch_regulation_speed_m_s + 0.1            # handed over
    a0 = s.allowed_n
    s.step(0.3 * s.target, demand, carried)
    assert not s.gripping
    assert s.allowed_n - a0 < 0.5 * c.grip_rate_1_s * carried * ts
