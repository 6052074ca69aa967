"""Sensor plausibility checks of the VCU against their equations (ecu/vcu/plausibility.py)."""
import math
import random

import pytest

from ecu.control.calibration import load_calibration
from ecu.vcu.plausibility import Plausibility, PlausibilityInputs, rough_term, wheel_speed_yaw_rate
from hil_sim.core.config import replace

CAL = load_calibration()
RES = {"yaw_rate": 1e-4, "ay": 1e-3, "steering_wheel_angle": math.radians(0.1), "pedal": 0.1, "wheel": 0.01}
R_W, TRACK = CAL.vehicle.wheel_radius_m, CAL.vehicle.track_m


def checker(**cal):
    pc = replace(CAL.plausibility, **cal) if cal else CAL.plausibility
    return Plausibility(pc, R_W, TRACK, RES, 0.01)


def cornering(t, vx=20.0, r_fault=None, ay_bias=0.0, wheel=None):
    """A car on a sine steer: r = A sin(w t), Ay = Vx r (steady side slip), wheels from
    Vx and r (b/2 r on each side)."""
    r = 0.3 * math.sin(2.0 * math.pi * 0.5 * t)
    sw = math.radians(60.0) * math.sin(2.0 * math.pi * 0.5 * t)
    w0, dw = vx / R_W, 0.5 * TRACK * r / R_W
    wheels = {"fl": w0 - dw, "fr": w0 + dw, "rl": w0 - dw, "rr": w0 + dw}
    if wheel:
        wheels.update(wheel)
    return PlausibilityInputs(t_s=t, vx_m_s=vx, yaw_rate_rad_s=r if r_fault is None else r_fault,
                              ay_m_s2=vx * r + ay_bias, steering_wheel_angle_rad=sw, pedal_pct=20.0,
                              wheel_rad_s=wheels, axle_torque_nm={"F": 50.0, "R": 50.0})


def run(fn, t_end=4.0):
    p = checker()
    for k in range(1, int(t_end / 0.01)):
        p.step(fn(k * 0.01))
    return p


def second_differences(x) -> list[float]:
    """``x[k] - 2 x[k-1] + x[k-2]`` of a sequence."""
    x = list(x)
    return [x[k] - 2.0 * x[k - 1] + x[k - 2] for k in range(2, len(x))]


def rough(x, threshold: float, count: int) -> bool:
    """At least ``count`` of the `rough_term` of ``x`` (the noise check's count over a window)."""
    return sum(rough_term(x[k - 2], x[k - 1], x[k], threshold) for k in range(2, len(x))) >= count


def test_second_differences_and_roughness():
    assert rough_term(0.0, 1.0, 0.0, 1.9) and not rough_term(0.0, 1.0, 0.0, 2.0)   # |d2| = 2
    assert not rough_term(0.0, 0.0, 13.2, 8.0) and not rough_term(0.0, 13.2, 13.2, 8.0)  # no reversal
    assert second_differences([0.0, 1.0, 4.0, 9.0]) == [2.0, 2.0]        # x = k^2: constant 2
    # a term is a reversal whose second difference is beyond the threshold, on any three samples
    rnd = random.Random(2)
    for _ in range(2000):
        x = [rnd.choice([0.0, 1.0, 2.5, -3.0, 7.0]) for _ in range(3)]
        reversal = (x[1] - x[0]) * (x[2] - x[1]) < 0.0
        assert rough_term(*x, 2.9) == (reversal and abs(second_differences(x)[0]) > 2.9), x
    assert not rough([0.0, 1.0, 2.0, 3.0, 4.0], 0.1, 1)                   # a ramp is smooth
    assert rough([0.0, 1.0, 0.0, 1.0, 0.0, 1.0], 1.0, 4)                  # alternating: |d2| = 2
    # the wall clock's pedal ramp 0 -> 66 % in 50 ms, sampled with a held and a skipped frame:
    # second differences of 13.2 and 26.4 %, but monotonic: not noise
    assert not rough([0.0, 0.0, 13.2, 13.2, 39.6, 52.8, 66.0, 66.0, 66.0, 66.0, 66.0, 66.0], 8.0, 4)
    assert rough([0.0, 13.2, 13.2, 39.6, 52.8, 66.0], 8.0, 1) is False
    assert rough([10.0, 25.0, 5.0, 20.0, 2.0, 18.0], 8.0, 4)              # noise of std 10 %


def test_wheel_speed_yaw_rate_is_the_left_right_difference():
    r = 0.4
    w = {"fl": 60.0 - 0.5 * TRACK * r / R_W, "fr": 60.0 + 0.5 * TRACK * r / R_W}
    w.update(rl=w["fl"], rr=w["fr"])
    assert wheel_speed_yaw_rate(w, R_W, TRACK) == pytest.approx(r)


def test_a_consistent_car_raises_nothing_and_its_kinematic_side_slip_stays_zero():
    p = run(cornering)
    assert p.faults == {} and abs(p.beta_kin_rad) < 1e-9


def test_yaw_rate_offset_drives_the_kinematic_side_slip_to_e_tau():
    """beta_kin' = (Ay/Vx - r) - beta_kin / tau: an offset e gives -e tau (1 - exp(-t/tau))
    (the yaw-rate step check, which sees this offset first, off)."""
    e, t0 = 0.5, 2.0
    p = checker(yaw_step_rad_s=1e9)
    first = None
    for k in range(1, 400):
        t = k * 0.01
        s = cornering(t)
        if t >= t0:
            s.yaw_rate_rad_s += e
        p.step(s)
        if "yaw_rate" in p.faults and first is None:
            first = p.faults["yaw_rate"]
    tau, limit = CAL.plausibility.beta_leak_time_s, CAL.plausibility.beta_kin_limit_rad
    expected = t0 - tau * math.log(1.0 - limit / (e * tau))
    assert first == pytest.approx(expected, abs=0.02)
    assert first - t0 < 0.5 and p.reasons["yaw_rate"] == "kinematic side-slip rate"


def offset_run(offset):
    """The sine steer with ``offset(t)`` added to the measured yaw rate."""
    def fn(t):
        s = cornering(t)
        s.yaw_rate_rad_s += offset(t)
        return s
    return run(fn)


def test_a_yaw_rate_offset_step_is_beyond_the_yaw_inertia():
    """An offset of 0.5 rad/s appearing at 2.0 s: found once it has held yaw_step_hold_s,
    long before the kinematic side slip reaches its bound (2.36 s)."""
    c = CAL.plausibility
    p = offset_run(lambda t: 0.5 if t >= 2.0 - 1e-9 else 0.0)
    assert set(p.faults) == {"yaw_rate"} and p.reasons["yaw_rate"] == "step beyond the yaw inertia"
    assert p.faults["yaw_rate"] == pytest.approx(2.0 + c.yaw_step_hold_s, abs=0.011)


def test_a_one_task_yaw_rate_spike_and_the_fastest_physical_yaw_change_are_not_faults():
    c = CAL.plausibility
    # a spike of 0.5 rad/s for one task: back at once, not an offset
    assert offset_run(lambda t: 0.5 if abs(t - 2.0) < 0.005 else 0.0).faults == {}
    # the fastest clean change of r (0.04 rad/s per task, FLC on iso3888-1), sustained over 0.3 s,
    # with Ay following it (a real yaw motion): not a step
    def fn(t):
        s = cornering(t)
        extra = 4.0 * min(max(t - 2.0, 0.0), 0.3)
        s.yaw_rate_rad_s += extra
        s.ay_m_s2 += s.vx_m_s * extra
        return s
    p = run(fn, t_end=2.6)
    assert "yaw_rate" not in p.faults and c.yaw_step_rad_s > 3.0 * 0.04


def test_stuck_yaw_rate_while_cornering_is_found_within_the_window():
    held = {}

    def fn(t):
        s = cornering(t)
        if t >= 2.0:
            s.yaw_rate_rad_s = held.setdefault("r", s.yaw_rate_rad_s)
        return s

    p = run(fn)
    assert set(p.faults) == {"yaw_rate"} and 2.0 < p.faults["yaw_rate"] <= 2.0 + 0.5
    assert p.reasons["yaw_rate"] == "stuck"


def test_stuck_yaw_rate_driving_straight_is_not_a_fault():
    """A yaw rate stuck at 0 on a straight road is right: nothing to detect."""
    def fn(t):
        s = cornering(t)
        s.yaw_rate_rad_s, s.ay_m_s2, s.steering_wheel_angle_rad = 0.0, 0.0, 0.0
        s.wheel_rad_s = {w: 60.0 for w in ("fl", "fr", "rl", "rr")}
        return s

    assert run(fn).faults == {}


def test_lateral_acceleration_offset_driving_straight():
    def fn(t):
        s = PlausibilityInputs(t_s=t, vx_m_s=30.0, yaw_rate_rad_s=0.0, ay_m_s2=3.0 if t >= 1.0 else 0.0,
                               steering_wheel_angle_rad=0.0, pedal_pct=20.0,
                               wheel_rad_s={w: 30.0 / R_W for w in ("fl", "fr", "rl", "rr")},
                               axle_torque_nm={"F": 50.0, "R": 50.0})
        return s

    p = run(fn, 2.0)
    assert set(p.faults) == {"ay"} and 1.0 < p.faults["ay"] <= 1.0 + CAL.plausibility.straight_window_s + 0.02 <= 1.5


def test_wheel_spin_and_split_friction_are_not_faults_but_a_slow_wheel_is():
    """Under traction a wheel may spin faster than the others (here 3x), never slower. (A
    spinning wheel's speed moves with the torque and the road; one held to the bit is stuck.)"""
    spin = run(lambda t: cornering(t, wheel={"fl": 3.0 * 20.0 / R_W + 5.0 * math.sin(3.0 * t),
                                             "rl": 2.0 * 20.0 / R_W + 5.0 * math.cos(3.0 * t)}))
    assert spin.faults == {}
    def slow_rr(t):
        s = cornering(t)
        if t >= 2.0:
            s.wheel_rad_s["rr"] -= 8.0
        return s

    slow = run(slow_rr)
    assert set(slow.faults) == {"wheel_speed_rr"} and slow.reasons["wheel_speed_rr"] == "slower than the other wheels"
    assert 2.0 + CAL.plausibility.wheel_low_time_s - 0.02 <= slow.faults["wheel_speed_rr"] <= 2.2


def test_a_wheel_slowed_by_its_tv_motor_is_not_a_fault():
    """The TV motor drives one wheel of its axle and brakes the other (an NLMPC lane change on
    mu 0.5 slows the inner wheel): the slow-wheel check waits for a quiet TV motor."""
    def fn(t):
        s = cornering(t)
        if t >= 2.0:
            s.wheel_rad_s["rr"] -= 8.0
        s.axle_tv_torque_nm = {"F": 0.0, "R": 8.0}
        return s

    assert run(fn).faults == {}


def test_noise_is_rough_motion_is_not():
    import random

    rng = random.Random(1)
    p = run(lambda t: cornering(t, r_fault=None if t < 2.0 else 0.3 * math.sin(math.pi * t) + rng.gauss(0, 0.05)))
    assert set(p.faults) == {"yaw_rate"} and p.reasons["yaw_rate"] == "noise" and p.faults["yaw_rate"] < 2.3


def test_a_wheel_stuck_in_a_lane_change_at_constant_speed_is_found_within_its_window():
    """At constant speed the mean of the other wheels hardly moves in a corner, but left and
    right part: two other wheels move while the stuck one repeats its value to the bit."""
    held = {}

    def fn(t):
        s = cornering(t)
        if t >= 2.0:
            s.wheel_rad_s["fl"] = held.setdefault("fl", s.wheel_rad_s["fl"])
        return s

    p = run(fn)
    assert set(p.faults) == {"wheel_speed_fl"} and p.reasons["wheel_speed_fl"] == "stuck"
    assert 2.0 + CAL.plausibility.wheel_stuck_window_s - 0.02 <= p.faults["wheel_speed_fl"] <= 2.3


def test_one_spinning_wheel_is_not_two_witnesses_of_a_stuck_one():
    """Straight at constant speed, one wheel spins up: the three others hold their speed, each
    with only one moving neighbour: no wheel is stuck."""
    def fn(t):
        w = {k: 60.0 for k in ("fl", "fr", "rl", "rr")}
        if t >= 2.0:
            w["rr"] = 60.0 + 20.0 * (t - 2.0)
        return PlausibilityInputs(t_s=t, vx_m_s=60.0 * R_W, yaw_rate_rad_s=0.0, ay_m_s2=0.0,
                                  steering_wheel_angle_rad=0.0, pedal_pct=40.0, wheel_rad_s=w,
                                  axle_torque_nm={"F": 50.0, "R": 50.0})

    assert run(fn, 3.0).faults == {}


def test_a_steering_wheel_stuck_in_a_sine_steer_is_found_within_its_window():
    held = {}

    def fn(t):
        s = cornering(t)
        if t >= 2.0:
            s.steering_wheel_angle_rad = held.setdefault("sw", s.steering_wheel_angle_rad)
        return s

    p = run(fn)
    assert set(p.faults) == {"steering_wheel_angle"} and p.reasons["steering_wheel_angle"] == "stuck"
    assert 2.0 + CAL.plausibility.steering_stuck_window_s - 0.02 <= p.faults["steering_wheel_angle"] <= 2.35


def _single_track_car(t_end=4.0, vx=22.0, ay_offset_from=None, grip=1.0):
    """Inputs of a car that is the VCU's own linear single-track model (5.1)-(5.6) on a 0.5 Hz
    sine steer; optionally an Ay offset of 3 m/s^2 from ``ay_offset_from``, or tyres that give
    only ``grip`` of the linear force (the car at the limit: less Ay than linear tyres make)."""
    from ecu.control.lateral.model import BicycleModel

    bm, vy, r, out = BicycleModel(CAL.vehicle), 0.0, 0.0, []
    for k in range(1, int(t_end / 0.01)):
        t = k * 0.01
        sw = math.radians(60.0) * math.sin(math.pi * t)
        delta = sw / CAL.vehicle.steering_ratio
        fyf, fyr = bm.tyre_forces(vy, r, vx, delta)
        ay = (fyf + fyr) / bm.m_kg
        vy, r, _ = bm.step_rk4(vy, r, vx, 0.0, delta, 0.01)
        ay *= grip
        if ay_offset_from is not None and t >= ay_offset_from:
            ay += 3.0
        w0, dw = vx / R_W, 0.5 * TRACK * r / R_W
        out.append(PlausibilityInputs(t_s=t, vx_m_s=vx, yaw_rate_rad_s=r, ay_m_s2=ay, steering_wheel_angle_rad=sw,
                                      pedal_pct=20.0, wheel_rad_s={"fl": w0 - dw, "fr": w0 + dw, "rl": w0 - dw,
                                                                   "rr": w0 + dw},
                                      axle_torque_nm={"F": 50.0, "R": 50.0}))
    return out


def _run_with_model(seq):
    p = Plausibility(CAL.plausibility, R_W, TRACK, RES, 0.01, vehicle=CAL.vehicle)
    for s in seq:
        p.step(s)
    return p


def test_an_ay_offset_mid_manoeuvre_is_beyond_the_linear_tyres_and_the_limit_is_not():
    assert _run_with_model(_single_track_car()).faults == {}
    assert _run_with_model(_single_track_car(grip=0.6)).faults == {}      # saturating tyres: physics
    p = _run_with_model(_single_track_car(ay_offset_from=2.0))                 # mid lane change, turning left
    assert set(p.faults) == {"ay"} and p.reasons["ay"] == "lateral acceleration beyond the linear tyres"
    assert 2.0 + CAL.plausibility.ay_excess_window_s - 0.02 <= p.faults["ay"] <= 2.0 + 0.5


def test_an_axle_holding_its_speed_while_the_other_axle_slows_is_not_a_stuck_wheel():
    """dlc-low-mu with the front MCU safe (freeze:VCU_AxleReq_F): the front axle's torque
    ramps to zero, both its wheels slow by 0.3 rad/s, and the rear wheels hold their speed
    to the bit. Two witnesses, but neither is the held wheel's axle partner: physics."""
    def fn(t):
        front = 101.24 - min(max(t - 2.0, 0.0), 0.1) * 3.5
        return PlausibilityInputs(t_s=t, vx_m_s=33.3, yaw_rate_rad_s=0.0, ay_m_s2=0.0,
                                  steering_wheel_angle_rad=0.0, pedal_pct=30.0,
                                  wheel_rad_s={"fl": front, "fr": front, "rl": 101.24, "rr": 101.24},
                                  axle_torque_nm={"F": 0.0, "R": 20.0})
    assert run(fn, t_end=3.0).faults == {}
