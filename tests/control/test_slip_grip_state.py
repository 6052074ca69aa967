"""Issue 15 review: the slip limiter's grip search (SlipLimiter._grip_phase) starts afresh on each
engagement and at the walking-pace hand-over (SlipLimiter.reset_grip)."""
import math

import pytest
from msgspec.structs import replace

from ecu.control.calibration import load_calibration
from ecu.control.longitudinal import SlipLimiter

TARGET = 0.05                 # a fixed slip target (no friction-based target): errors as written
DEMAND_N = 8000.0
ROAD_N = 2000.0


@pytest.fixture(scope="module")
def cal():
    cal = load_calibration()
    return replace(cal, slip=replace(cal.slip, prediction_time_s=0.0))   # the error straight from the slip


def _tasks(s: SlipLimiter, seconds: float) -> int:
    return int(round(seconds / s.ts_s))


def _step(s: SlipLimiter, slip: float, demand_n: float = DEMAND_N, road_n: float = ROAD_N) -> float:
    return s.step(slip, demand_n, road_n, target=TARGET)


def _search(s: SlipLimiter, low: float) -> int:
    """Tasks far under target until the grip phase is found (at most twice grip_time_s)."""
    for k in range(1, 2 * _tasks(s, s.c.grip_time_s) + 1):
        _step(s, low)
        if s.gripping:
            return k
    return -1


def _disengaged_after_grip(cal):
    """A limiter whose grip ramp reached the demand: disengaged straight out of a grip phase."""
    s = SlipLimiter(cal)
    s.vx_m_s = 8.0
    for _ in range(30):
        _step(s, 0.6)                                        # spinning: engages, learns ~2000 N
    assert s.allowed_n != math.inf
    low = 0.3 * TARGET                                       # relative error -0.7: more grip
    n_search = _search(s, low)
    assert n_search == _tasks(s, cal.slip.grip_time_s)
    _step(s, low, demand_n=0.5 * s.allowed_n)                # the ramp reaches the demand: disengage
    assert s.allowed_n == math.inf and s.factor == 1.0 and not s.gripping
    return s, low, n_search


def test_a_grip_phase_does_not_survive_a_disengagement(cal):
    """Before: the grip ramp reached the demand, the limiter disengaged with grip_s past
    grip_time_s, and at the next engagement it was ``gripping`` at once (no 80 ms search)."""
    c = cal.slip
    s, low, n_search = _disengaged_after_grip(cal)
    just_over = (1.0 + 0.5 * c.feedforward_error) * TARGET   # over target, under the sliding error
    assert _step(s, just_over) < 1.0                         # engages again
    assert not s.gripping and s.grip_s == 0.0                # a new search, not the old phase
    _step(s, 0.6)                                            # spinning: cut to the road's force
    assert s.allowed_n < 0.5 * DEMAND_N
    assert _search(s, low) == n_search                       # found after grip_time_s again


def test_an_engagement_by_the_friction_preview_starts_a_new_grip_search(cal):
    """The front-to-rear friction preview (preview_capacity) engages a disengaged limiter at the
    feed-forward level of the road ahead: a new engagement, so a new search too. Before, the old
    phase went on there (split-mu-launch and split-mu-ice-left/right moved with this)."""
    s, low, n_search = _disengaged_after_grip(cal)
    s.preview_capacity(0.5 * s.capacity_n)
    assert s.allowed_n != math.inf and not s.gripping and s.grip_s == 0.0
    assert _search(s, low) == n_search


def _regulated_with_held_ramp(cal):
    """A limiter in the walking-pace regulation (under launch_regulation_speed_m_s, wheels alike)
    whose grip ramp was started and held on by a rise preview (preview_grip)."""
    c = cal.slip
    s = SlipLimiter(cal)
    s.vx_m_s = 0.5 * c.launch_regulation_speed_m_s
    for _ in range(10):
        _step(s, 0.3)                                        # over target, 2000 N carried: engaged
    assert s.allowed_n != math.inf and s._regulated
    s.preview_grip(2.0 * s.capacity_n)                       # the front found grip: ramp held on
    assert s.gripping and s.grip_hold_s == pytest.approx(c.preview_rise_hold_s)
    return s


@pytest.mark.parametrize("hand_over", ["speed", "wheels-not-alike"])
def test_the_hand_over_restarts_the_whole_grip_search(cal, hand_over):
    """Before: the hand-over cleared grip_s and grip_pause_s but kept the rise preview's hold
    (grip_hold_s), so the grip phase the new search found at speed kept the held ramp's wide exit
    (feed-forward error) and ramped on where a fresh phase pauses."""
    c = cal.slip
    s = _regulated_with_held_ramp(cal)
    if hand_over == "speed":
        s.vx_m_s = 1.2 * c.launch_regulation_speed_m_s
    else:
        s.wheels_alike = False                               # the TV limited slip's split friction
    low = 0.3 * TARGET
    _step(s, low)                                            # the hand-over task
    assert not s._regulated
    assert s.grip_s == pytest.approx(s.ts_s) and s.grip_hold_s == 0.0 and s.grip_pause_s == 0.0
    assert not s._grip_over
    for _ in range(_tasks(s, c.grip_time_s) - 1):            # the rest of a full search
        assert not s.gripping
        _step(s, low)
    assert s.gripping
    # between the grip ramp's exit and the target: a fresh phase pauses (wheels alike) or ends
    # (not alike); a stale hold ramped on by grip_rate_1_s of the capacity
    ramp_n = c.grip_rate_1_s * s.capacity_n * s.ts_s
    a0 = s.allowed_n
    _step(s, (1.0 + 0.5 * c.grip_exit_error) * TARGET)
    assert s.allowed_n - a0 < 0.5 * ramp_n
