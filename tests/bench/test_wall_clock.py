"""The bench on the wall clock (issue 15): `--clock wall` is how it runs with SocketCAN and
hardware, tasks drifting in phase and starting late. One launch and one lane change there,
held to behaviour only (what the car does, never how fast the machine was): the launch's slip
limiter acts (without it the ice launch spins the wheels to slip 25, `launch-low-mu-no-slip-
control`) and the car pulls, the lane change passes its own [pass] criteria. The launch is cut
to 4 s (the first saturation, the settling of the slip regulation) to keep the wall time short."""
from __future__ import annotations

import pytest
from benchrun import bench_many

from hil_sim.recording import read_recording

MU_M_G = 0.3 * 1371.0 * 9.81          # launch-low-mu: mu 0.3, calibration mass
TIMEOUT_MS = 30.0                     # the receivers' lost-communication timeout: 3 x the 10 ms cycle


def _descheduled_ms(summary: dict) -> float:
    """The longest wall time any task of the run took (``max_ms`` of the summary's task timing):
    a task's step costs about 1 ms of CPU, so anything near the timeout is time off the core."""
    return max((float(t.get("max_ms") or 0.0) for t in (summary.get("task_timing") or {}).values()), default=0.0)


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


@pytest.mark.slow
@pytest.mark.parametrize("run", ["launch", "dlc"])
def test_a_clean_wall_clock_run_stores_no_dtc_and_ends_in_normal_mode(wall_runs, run):
    """Issue 11 item 3 on the wall clock: the ECUs start seconds before the plant and outlive
    it; neither the start-up nor the plant leaving first is lost communication (the ECUs
    monitor within the run only, ecu.common.diagnostics.RunWindow). The ECUs' DTCs: an INV_x
    DTC on the wall clock means an MCU's commands were late on the bus (the MCU descheduled for
    30 ms on a loaded machine), a property of the machine, not a behaviour this test holds."""
    _, s = wall_runs[run]
    events = read_recording(s["recording"]).events
    dtcs = [(e.get("node"), e.get("code"), e.get("t_s")) for e in events
            if e.get("kind") == "dtc" and e.get("node") in ("VCU", "MCU_F", "MCU_R")]
    stalled = _descheduled_ms(s)
    if dtcs and stalled > TIMEOUT_MS:
        # the machine, not the bench: a task of the run was held off its core for longer than the
        # receivers' timeout, so its frames were late for everyone (seen at load 6: 305 ms)
        pytest.skip(f"the machine descheduled a task for {stalled:.0f} ms (> the {TIMEOUT_MS:.0f} ms "
                    f"timeout): {len(dtcs)} DTCs are the machine's; this run cannot tell")
    assert dtcs == []
    for node in ("VCU", "MCU_F", "MCU_R"):
        modes = [e["mode"] for e in events if e.get("kind") == "mode" and e.get("node") == node]
        assert not modes or modes[-1] == "normal", (node, modes)
        assert any(e.get("kind") == "run_end" and e.get("node") == node for e in events), node
    stops = [e for e in events if e.get("kind") == "task_stats"]
    assert len(stops) == 3 and all(e["dtcs"] == [] for e in stops)
