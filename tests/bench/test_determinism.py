"""On the virtual clock every controller's run repeats bit for bit (issue 10 item 5).

The NLMPC step reads no clock (`ecu/control/lateral/nlmpc.py`) and puts its SQP iteration
count, not a wall-clock solve time, on the bus (`VCU_Lateral.SolveIterCount`), so two runs
of the same lane change give the same raw CAN trace for all four lateral controllers. The
runs are short: 4.5 s of dlc-high-mu, whose lane change starts at 3 s (100 m lead-in at
120 km/h), so the controllers command a yaw moment for the last 1.5 s.
"""
from __future__ import annotations

import numpy as np
import pytest
from benchrun import bench_many, raw_trace

from hil_sim.recording import read_recording

DURATION_S = 4.5


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["wosa", "nlmpc", "flc", "smc"])
def test_two_virtual_clock_lane_changes_give_identical_raw_can_traces(tmp_path, controller):
    args = ("--scenario", "dlc-high-mu", "--controller", controller, "--duration", str(DURATION_S),
            "--no-plots")
    runs = bench_many([(tmp_path / f"run{i}", args) for i in (1, 2)])
    for proc, summary in runs:
        assert proc.returncode == 0, proc.stderr            # beta <= 3 deg and completed hold
        assert summary["controller"] == controller
    a, b = (raw_trace(tmp_path / f"run{i}" / "recording.mcap", DURATION_S) for i in (1, 2))
    assert len(a) > 2000
    assert a == b
    # the lateral controller was at work: a yaw moment in the lane change, its solver figures
    lat = read_recording(tmp_path / "run1" / "recording.mcap").messages["VCU_Lateral"]
    busy = (lat["t_s"] > 3.2) & (lat["t_s"] <= DURATION_S)
    assert np.max(np.abs(lat["MzCmd"][busy])) > 500.0
    assert np.all(lat["SolveStatus"][busy] == 1)                     # Ok every period
    iters = lat["SolveIterCount"][busy]
    assert np.all(iters == 0) if controller != "nlmpc" else np.all((iters >= 1) & (iters <= 3))
