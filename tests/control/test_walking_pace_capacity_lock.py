"""launch-low-mu's walking pace after an early engagement under wall-clock-like task timing (issue 15
item 6; docs/traction-log.md (20)): two levers of the slip limiter, off in the shipped calibration.

On the wall clock some launches held the walking pace at 0.5-0.75 of the road's offer to ~1.5 s
(0.90 mu m g over the launch, criterion 0.93). The task-timing loop (`run_with_task_timing`,
tests/control/test_tv_lsd_task_timing.py) reproduces it: a slip spike engaged the limiter at 800-1300 N
carried on an axle of ~2000 N, the capacity learnt there gave a low target, and the slip stayed under
it. Two rules kept it there: two equal wheel slips at or under 0 (after each cut) failed the ratio test
of ``_wheels_alike`` and each hand-over restarted the grip search, and the search ran on the predicted
slip, whose slip-rate term carries the task jitter at walking pace. With both levers (``[slip]
launch_regulation_alike_width = 0.005``, ``grip_walking_measured = true``), timing seeds 0-99 (6.3 s):
all the scenario's criteria 83 -> 90 of 100, traction >= 0.93 mu m g 90 -> 100, band 94 -> 96, but the
lowest slip 96 -> 92 (and 40 -> 34 of 40 over 2 s): why they are not shipped.
"""
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest

from ecu.control.calibration import load_calibration

sys.path.insert(0, str(Path(__file__).parent))
from test_tv_lsd_task_timing import run_with_task_timing  # noqa: E402


def _levers():
    cal = load_calibration()
    return msgspec.structs.replace(cal, slip=msgspec.structs.replace(
        cal.slip, launch_regulation_alike_width=0.005, grip_walking_measured=True))


def _limits():
    from hil_sim.scenario import load_scenario

    return {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}


def test_two_equal_slips_at_or_under_zero_count_as_alike_with_the_width():
    """With ``launch_regulation_alike_width`` two equal slips of the axle's wheels count as alike, also at
    or under 0 where the ratio test lo >= 0.5 hi cannot hold; a split (one wheel spinning) does not.
    Without it (shipped): the ratio test alone."""
    from ecu.vcu.control import VcuController

    vcu = VcuController(_levers(), lateral=None)
    assert vcu._wheels_alike("F", -0.008, -0.008, 1.0)
    assert vcu._wheels_alike("F", -0.006, -0.004, 1.0)
    assert vcu._wheels_alike("F", 0.02, 0.03, 1.0)            # the ratio test, as before
    assert not vcu._wheels_alike("F", 0.01, 0.2, 1.0)         # split friction
    shipped = VcuController(load_calibration(), lateral=None)
    assert not shipped._wheels_alike("F", -0.008, -0.008, 1.0)
    assert shipped._wheels_alike("F", 0.02, 0.03, 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("timing_seed", [23, 27, 34, 42, 80, 94])
def test_walking_pace_recovers_from_a_capacity_learnt_low_with_the_levers(timing_seed):
    """Timing seeds whose launch stays starved with the shipped calibration (0.851-0.916 mu m g over the
    pedal-on phase, 0.51-0.77 of the offer at 0.5-1.5 s; seed 80 band 0.181 too): with the two levers the
    scenario's launch criteria (traction share, band, lowest slip) are met (0.935-0.949 mu m g)."""
    lim = _limits()
    rows = run_with_task_timing("launch-low-mu", 6.3, timing_seed, _levers())
    t, pressed = rows[:, 0], rows[:, 1] > 0.0
    i0 = np.flatnonzero(pressed)[0]
    share = rows[pressed, 2].mean() / rows[pressed, 11].mean()
    band_win = pressed & (t >= t[i0] + 1.5)
    band = rows[band_win, 10].max() - rows[band_win, 10].min()
    assert share >= lim["launch_traction_mu_share"]
    assert band <= lim["launch_slip_band"]
    assert rows[pressed, 4].min() >= lim["launch_min_slip"]
