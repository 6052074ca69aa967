"""The bench on the wall clock (issue 15): `--clock wall` is how it runs with SocketCAN and
hardware, tasks drifting in phase and starting late. One launch and one lane change there,
held to behaviour only (what the car does, never how fast the machine was): the launch's slip
limiter acts (without it the ice launch spins the wheels to slip 25, `launch-low-mu-no-slip-
control`), the lane change passes its own [pass] criteria. The launch is cut to 4 s (the
first saturation, the settling of the slip regulation) to keep the wall time short."""
from __future__ import annotations

import pytest

from benchrun import bench_many

MU_M_G = 0.3 * 1371.0 * 9.81          # launch-low-mu: mu 0.3, calibration mass


@pytest.mark.slow
def test_a_launch_and_a_lane_change_on_the_wall_clock(tmp_path):
    (p_l, s_l), (p_d, s_d) = bench_many([
        (tmp_path / "launch", ("--scenario", "launch-low-mu", "--clock", "wall", "--duration", "4", "--no-plots")),
        (tmp_path / "dlc", ("--scenario", "dlc-high-mu", "--clock", "wall", "--no-plots")),
    ])
    for proc, s in ((p_l, s_l), (p_d, s_d)):
        assert s, proc.stderr
        assert proc.returncode in (0, 1), proc.stderr       # the bench ran (1: a criterion failed)
        assert s["clock"] == "wall" and s["completed"]
    # the launch: the slip limiter holds the wheels near the tyre's peak and the car pulls
    assert s_l["max_slip_front"] <= 0.5 and s_l["max_slip_rear"] <= 0.5, s_l
    assert s_l["mean_traction_force_n"] >= 0.75 * MU_M_G, s_l
    assert s_l["final_speed_kph"] >= 10.0, s_l
    # the lane change: its own pass criteria (peak side slip <= 3 deg, completed)
    assert p_d.returncode == 0, (s_d.get("failed"), p_d.stderr[-500:])
    assert s_d["max_abs_beta_deg"] <= 3.0
