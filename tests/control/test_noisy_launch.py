"""The ice launch with the sensors' noise on (the scenario override ``noise = true``): the traction
control keeps the four wheels together. With the TV limited slip's request feed-forward on
(`[tv_lsd] request_feedforward`), noise started a small shift and the feed-forward then sent
every rise of the axle request to the favoured wheel: one wheel per axle spun diagonally for
seconds (57 vs 18 rad/s at 3 s) and the VCU stored wheel-speed plausibility DTCs."""
from __future__ import annotations

import numpy as np
import pytest

from hil_sim.campaign.runs import run_bench


@pytest.mark.slow
def test_a_noisy_ice_launch_spins_no_wheel_away(tmp_path):
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel="noisy-launch", duration_s=4.0, seed=1,
                    noise=True)
    assert run.summary["completed"], run.summary.get("failure")
    speeds = {}
    for axle in ("F", "R"):
        t, left = run.signal(f"ESC_WheelSpeeds_{axle}.WheelSpeedL")
        _, right = run.signal(f"ESC_WheelSpeeds_{axle}.WheelSpeedR")
        speeds[axle] = (t, left, right)
    for axle, (t, left, right) in speeds.items():
        late = t >= 2.5                       # past walking pace: the shift's feed-forward acts at speed
        spread = np.abs(left[late] - right[late]) / np.maximum(0.5 * (left[late] + right[late]), 1.0)
        assert spread.max() < 0.5, (axle, float(spread.max()))
    assert [e.get("code") for e in run.dtc_events(node="VCU")] == []
