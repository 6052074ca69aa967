"""Yaw-rate reference (5.7)-(5.9)."""
from hil_sim.core.config import replace
import math

import pytest

from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.model import BicycleModel
from ecu.control.yaw_reference import (YawReference, limited_yaw_rate_ay, limited_yaw_rate_friction,
                                       understeer_gradient, yaw_rate_reference)

CAL = load_lateral_calibration()
V = CAL.vehicle
TS = CAL.ts_s


def test_understeer_gradient_57():
    a, b = V.cg_to_front_axle_m, V.cg_to_rear_axle_m
    k = V.mass_kg / (a + b) * (b / V.cornering_stiffness_front_n_rad - a / V.cornering_stiffness_rear_n_rad)
    assert understeer_gradient(V) == pytest.approx(k)
    assert k > 0.0          # the D-class car understeers (b Cr > a Cf)


@pytest.mark.parametrize("vx", [10.0, 20.0, 33.3])
def test_reference_58_by_hand(vx):
    delta = math.radians(2.0)
    k = understeer_gradient(V)
    expected = vx * math.tan(delta) / (V.wheelbase_m + k * vx * vx)
    assert yaw_rate_reference(vx, delta, V.wheelbase_m, k) == pytest.approx(expected)


@pytest.mark.parametrize("vx", [8.0, 20.0, 33.3, 45.0])
def test_reference_equals_bicycle_steady_state(vx):
    # (5.8) is the steady-state yaw rate of the linear bicycle model for small delta.
    delta = math.radians(0.5)
    _, wz_ss = BicycleModel(V).steady_state(vx, delta)
    w_ref = yaw_rate_reference(vx, delta, V.wheelbase_m, understeer_gradient(V))
    assert w_ref == pytest.approx(wz_ss, rel=1e-4)


def test_limited_reference_59_ay():
    # (5.9): w_lim = Ay[g] g / Vx = Ay[m/s^2] / Vx.
    assert limited_yaw_rate_ay(4.905, 30.0, 1.0) == pytest.approx(0.5 * 9.81 / 30.0)
    assert limited_yaw_rate_ay(-4.905, 30.0, 1.0) == pytest.approx(0.5 * 9.81 / 30.0)
    assert limited_yaw_rate_ay(3.0, 0.0, 2.0) == pytest.approx(1.5)          # Vx floor
    assert limited_yaw_rate_friction(0.5, 30.0, 1.0, 0.85) == pytest.approx(0.85 * 0.5 * 9.81 / 30.0)


def test_yaw_reference_limits_and_flags():
    cal = replace(CAL, yaw_reference=replace(CAL.yaw_reference, ref_filter_tau_s=0.0))   # unfiltered
    ref = YawReference(cal, "ay")
    vx, delta, ay = 33.3, math.radians(3.0), 3.0
    out = None
    for _ in range(100):                       # let the Ay filter settle
        out = ref.step(delta, vx, ay, TS, limit=True)
    lim = (CAL.yaw_reference.ay_limit_gain * ay + CAL.yaw_reference.ay_limit_offset_m_s2) / vx
    assert out.limited
    assert out.yaw_rate_ref_rad_s == pytest.approx(lim, rel=1e-6)
    assert out.yaw_rate_ref_unlimited_rad_s > lim
    out = ref.step(-delta, vx, -ay, TS, limit=True)
    assert out.yaw_rate_ref_rad_s < 0
    free = YawReference(cal, "ay")
    o2 = free.step(delta, vx, ay, TS, limit=False)
    assert not o2.limited and o2.yaw_rate_ref_rad_s == pytest.approx(o2.yaw_rate_ref_unlimited_rad_s)
    fr = YawReference(CAL, "friction")
    o3 = fr.step(delta, vx, ay, TS, limit=True)
    c = CAL.yaw_reference
    assert o3.yaw_rate_limit_rad_s == pytest.approx(c.friction_margin * c.mu_assumed * 9.81 / vx)


def test_reference_next_and_derivative():
    ref = YawReference(CAL, "ay")
    vx = 30.0
    outs = [ref.step(math.radians(0.01 * k), vx, 0.0, TS, limit=False) for k in range(200)]
    slope = (outs[-1].yaw_rate_ref_rad_s - outs[-2].yaw_rate_ref_rad_s) / TS
    assert outs[-1].yaw_rate_ref_dot_rad_s2 == pytest.approx(slope, rel=0.02)
    assert outs[-1].yaw_rate_ref_next_rad_s == pytest.approx(
        outs[-1].yaw_rate_ref_rad_s + TS * outs[-1].yaw_rate_ref_dot_rad_s2)


def test_bad_mode():
    with pytest.raises(ValueError, match="yaw_ref_limit_mode"):
        YawReference(CAL, "banana")
