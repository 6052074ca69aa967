"""launch-low-mu's walking pace under wall-clock-like task timing (issue 15 item 6; docs/traction-log.md (18)).

On the wall clock the first cuts at walking pace undershot: a wheel driven backwards to slip -0.12 to
-0.26 at 0.45-0.9 s (the scenario's criterion: no wheel below -0.1 during the launch), where the
virtual clock's fixed phasing gives -0.046. `run_with_task_timing` (tests/control/
test_tv_lsd_task_timing.py) runs the VCU, both MCUs and the plant in-process with seeded task phases
and start delays (simulated time only: deterministic, whatever this machine's load). With the
walking-pace regulation's law unfiltered, timing seeds 0-39 give 6 of 40 under -0.1 (10: -0.144,
16: -0.119, 18: -0.165, 29: -0.110, 34: -0.186, 39: -0.333) and seeds 0-99 11 of 100; with
``[slip] launch_regulation_filter_s`` 0.02 s none of 0-39 (worst -0.078) and 1 of 0-99 (96: -0.107)."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_tv_lsd_task_timing import run_with_task_timing  # noqa: E402

MIN_LAUNCH_SLIP = -0.1            # scenarios/launch-low-mu.toml [pass] min_launch_min_slip


def _lowest_launch_slip(timing_seed: int) -> float:
    """The lowest wheel slip from the first pedal press on, over the first 2 s (walking pace ends
    at ~1.3 s; the first cut comes at ~0.35-0.5 s)."""
    rows = run_with_task_timing("launch-low-mu", 2.0, timing_seed)
    pressed = np.flatnonzero(rows[:, 1] > 0.0)
    return float(rows[pressed[0]:, 4].min())


@pytest.mark.slow
def test_walking_pace_regulation_drives_no_wheel_backwards_under_task_jitter():
    """Timing seeds 0-39: every one keeps every wheel at slip >= -0.1 (6 of 40 did not before)."""
    lowest = {seed: _lowest_launch_slip(seed) for seed in range(40)}
    failing = {s: round(v, 3) for s, v in lowest.items() if v < MIN_LAUNCH_SLIP}
    assert not failing, f"lowest launch slip under {MIN_LAUNCH_SLIP} at timing seeds {failing}"
