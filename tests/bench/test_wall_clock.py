"""The bench on the wall clock (issue 15): `--clock wall` is how it runs with SocketCAN and
hardware, tasks drifting in phase and starting late. One launch and one lane change there,
held to behaviour only (what the car does, never how fast the machine was): the launch's slip
limiter acts (without it the ice launch spins the wheels to slip 25, `launch-low-mu-no-slip-
control`) and the car pulls, the lane change passes its own [pass] criteria. The launch is cut
to 4 s (the first saturation, the settling of the slip regulation) to keep the wall time short."""
from __future__ import annotations

import pytest
from benchrun import bench_many

MU_M_G = 0.3 * 1371.0 * 9.81          # launch-low-mu: mu 0.3, calibration mass


@pytest.fixture(scope="module")
def wall_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("wall")
    launch, dlc = bench_many([
        (out / "launch", ("--scenario", "launch-low-mu", "--clock", "wall", "--duration", "4", "--no-plots")),
        (out / "dlc", ("--scenario", "dlc-high-mu", "--clock", "wall", "--no-plots")),
    ], parallel=1)                  # one at a time: two wall-clock benches on 2 cores jitter each other
    for proc, s in (launch, dlc):
        assert s, proc.stderr
        assert proc.returncode in (0, 1), proc.stderr       # the bench ran (1: a criterion failed)
        assert s["clock"] == "wall" and s["completed"]
    return {"launch": launch, "dlc": dlc}


@pytest.mark.slow
def test_a_lane_change_on_the_wall_clock_passes_its_criteria(wall_runs):
    proc, s = wall_runs["dlc"]
    assert proc.returncode == 0, proc.stderr[-500:]
    assert s["max_abs_beta_deg"] <= 3.0


@pytest.mark.slow
def test_a_launch_on_the_wall_clock_is_slip_limited_and_pulls(wall_runs):
    _, s = wall_runs["launch"]
    assert s["max_slip_front"] <= 0.5 and s["max_slip_rear"] <= 0.5, s
    assert s["mean_traction_force_n"] >= 0.75 * MU_M_G, s
    assert s["final_speed_kph"] >= 10.0, s
