"""The TV limited slip's P action and its width parameter ``[tv_lsd] proportional_speed_m_s``
(ecu/control/tv_limited_slip.py, docs/traction-log.md (15) (b)):

    p_width = max(s_width, s* v_p / max(|V_x|, v_floor)),
    p = -sign(d_p) P_n min(max((|d_p| - p_width) / p_width, 0), e_max),

s* the axle's slip target, s_width the slip-difference width (s* or the sensor-noise floor, the
larger), v_p = proportional_speed_m_s, v_floor the slip's floor speed, P_n = proportional_n,
e_max = error_max. Under v_p the P action's gain per m/s of wheel-speed difference stays
P_n / (s* v_p) instead of growing as 1 / V_x. One task from rest (no rate yet: d_p = d), the
P part is the shift less its integral part.
"""
import pytest

from ecu.control.calibration import load_calibration
from ecu.control.tv_limited_slip import TvLimitedSlip
from hil_sim.core.config import replace

BASE = load_calibration()
FLOOR = BASE.slip.floor_speed_m_s          # 1 m/s


def _cal(**tv_lsd):
    fields = dict(proportional_n=300.0, error_max=4.0, proportional_speed_m_s=6.0, low_speed_m_s=3.0)
    fields.update(tv_lsd)
    return replace(BASE, tv_lsd=replace(BASE.tv_lsd, **fields))


def _p_action(cal, d: float, target: float, vx: float) -> tuple[float, TvLimitedSlip]:
    lsd = TvLimitedSlip(cal)
    shift = lsd.step(d, 0.0, target, vx, 0.0, True)          # s_L = d, s_R = 0, no yaw rate
    assert abs(shift) < lsd.f_tv_max_n                        # not clamped: shift = integral + P
    return shift - lsd.integral_n, lsd


@pytest.mark.parametrize("d, target, vx, p_width", [
    (0.12, 0.05, 4.0, 0.05 * 6.0 / 4.0),      # under v_p: the width is s* v_p / V_x (0.075)
    (-0.12, 0.05, -4.0, 0.05 * 6.0 / 4.0),    # |V_x|, and the sign follows d
    (0.12, 0.05, 12.0, 0.05),                 # over v_p: the slip-difference width s*
    (0.12, 0.05, 6.0, 0.05),                  # at v_p both are s*
])
def test_p_action_over_its_width(d, target, vx, p_width):
    p, _ = _p_action(_cal(), d, target, vx)
    err = (abs(d) - p_width) / p_width
    assert 0.0 < err < 4.0
    assert p == pytest.approx(-300.0 * err if d > 0 else 300.0 * err, rel=1e-9)


def test_under_its_width_there_is_no_p_action():
    """|d| over s* (the shift's integral grows) but under s* v_p / V_x: no P action."""
    p, lsd = _p_action(_cal(), 0.07, 0.05, 4.0)              # width 0.075
    assert lsd.error > 0.0 and lsd.integral_n < 0.0
    assert p == 0.0


def test_walking_pace_uses_the_floor_speed_and_the_target():
    """Under the floor speed V_x counts as v_floor; the width scales the slip target s*, while
    the sensor-noise floor widens only the slip-difference width (the first term)."""
    cal = _cal()
    p, lsd = _p_action(cal, 0.27, 0.03, 0.5)
    s_width = max(0.03, lsd.noise_width_m_s / FLOOR)
    assert s_width > 0.03                                     # the noise floor acts here
    p_width = max(s_width, 0.03 * 6.0 / FLOOR)               # 0.18
    assert p == pytest.approx(-300.0 * (0.27 - p_width) / p_width, rel=1e-9)


def test_zero_is_the_slip_difference_width_and_the_error_is_clamped():
    p, _ = _p_action(_cal(proportional_speed_m_s=0.0), 0.12, 0.05, 4.0)
    assert p == pytest.approx(-300.0 * (0.12 - 0.05) / 0.05, rel=1e-9)
    p, _ = _p_action(_cal(), 0.5, 0.05, 2.0 * 6.0)           # error 9 over s*: clamped at 4
    assert p == pytest.approx(-300.0 * 4.0, rel=1e-9)


def test_the_shipped_calibration():
    """The shipped width, through the same equation (docs/traction-log.md (15) (b): s* x 6 m/s / V_x)."""
    c = BASE.tv_lsd
    assert c.proportional_speed_m_s == 6.0
    p, _ = _p_action(BASE, 0.12, 0.05, 4.0)
    p_width = 0.05 * c.proportional_speed_m_s / 4.0
    assert p == pytest.approx(-c.proportional_n * min((0.12 - p_width) / p_width, c.error_max), rel=1e-9)
