"""Per-wheel slip control through the TV motor (ecu/control/tv_limited_slip.py, issue 15)."""
import pytest

from ecu.control.calibration import load_calibration
from ecu.control.tv_limited_slip import TvLimitedSlip


@pytest.fixture
def lsd():
    return TvLimitedSlip(load_calibration())


def test_split_friction_shifts_force_to_the_gripping_wheel(lsd):
    """Left wheel spinning on ice, right gripping: F_TV = F_xL - F_xR goes negative and grows,
    and the axle limiter then regulates the gripping wheel's slip."""
    shifts = [lsd.step(0.3, 0.01, 0.03, 10.0, 0.0, True) for _ in range(20)]
    assert shifts[-1] < -lsd.c.engage_n
    assert all(b <= a + 1e-9 for a, b in zip(shifts, shifts[1:]))         # it keeps growing
    assert abs(shifts[-1]) <= lsd.f_tv_max_n
    assert lsd.axle_slip(0.3, 0.01) < 0.3                                  # no longer the spinning wheel
    mirrored = TvLimitedSlip(load_calibration())
    assert [mirrored.step(0.01, 0.3, 0.03, 10.0, 0.0, True) for _ in range(20)] == pytest.approx(
        [-x for x in shifts])


def test_uniform_friction_and_a_turn_shift_nothing(lsd):
    """Equal slips: no shift, the axle limiter sees the larger slip (an open differential).
    In a left turn the inner (left) wheel reads T r / Vx less slip: no shift either."""
    for _ in range(50):
        assert lsd.step(0.2, 0.2, 0.03, 10.0, 0.0, True) == 0.0
    assert lsd.axle_slip(0.2, 0.19) == 0.2
    r, vx = 0.3, 10.0
    kin = lsd.track_m * r / vx                                             # 0.0465 > the target width
    for _ in range(50):
        assert lsd.step(0.1 - kin, 0.1, 0.03, vx, r, True) == 0.0


def test_the_shift_ramps_out_when_not_active(lsd):
    for _ in range(30):
        lsd.step(0.3, 0.0, 0.03, 10.0, 0.0, True)
    s0 = lsd.shift_n
    assert s0 < 0.0
    step_max = lsd.f_tv_max_n * lsd.ts_s / lsd.c.release_time_s
    prev, n = s0, 0
    while lsd.shift_n != 0.0:
        lsd.step(0.3, 0.0, 0.03, 10.0, 0.0, False)
        assert abs(lsd.shift_n - prev) <= step_max + 1e-9                  # never a step
        prev, n = lsd.shift_n, n + 1
        assert n < 100
    assert lsd.axle_slip(0.3, 0.0) == 0.3
