"""`hil-sim bench` end to end, with real processes on the virtual bus.

Kept few and short (virtual clock, 1-3 s of simulated time): the outcome of each
run is checked, never its speed.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from benchrun import bench as run_bench
from benchrun import channel as _channel
from benchrun import no_processes_left, wait_until_running

from hil_sim.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]


def bench(tmp_path: Path, *args: str, name: str = "run"):
    out = tmp_path / name
    proc, _ = run_bench(out, *args)
    return proc, out


@pytest.fixture(scope="module")
def short_launch(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("launch")
    proc, out = bench(tmp, "--scenario", "launch-high-mu", "--duration", "2.0")
    return proc, out


def test_bench_writes_summary_plots_and_a_valid_recording(short_launch):
    proc, out = short_launch
    assert proc.returncode == 0, proc.stderr                  # 2 s of launch-high-mu meet its criteria
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "controller", "clock", "sim_time_s", "wall_time_s", "realtime_factor", "completed",
                "passed", "max_abs_beta_deg", "yaw_rate_mse", "max_abs_lateral_deviation_m", "max_slip_front",
                "max_slip_rear", "mean_traction_force_n", "fx_tracking_rmse_n", "final_speed_kph",
                "max_abs_ay_g", "cones_hit"):
        assert key in summary, key
    assert summary["scenario"] == "launch-high-mu" and summary["clock"] == "virtual"
    assert summary["sim_time_s"] == pytest.approx(2.0, abs=0.06)
    assert summary["final_speed_kph"] > 5.0                    # the car was driven by the ECUs
    assert summary["passed"] == (proc.returncode == 0)
    assert "launch-high-mu" in proc.stdout and "real-time factor" in proc.stdout
    pngs = sorted(out.glob("*.png"))
    assert {p.name for p in pngs} >= {"long_fx_tracking.png", "long_wheel_slip.png", "long_speed_accel.png",
                                      "long_motor_torques.png"}, pngs
    from matplotlib.image import imread
    for p in pngs:                                            # a figure with data drawn in colour
        img = imread(str(p))[..., :3]
        coloured = (img.max(axis=-1) - img.min(axis=-1)) > 0.3   # axes and text are black/grey
        assert img.shape[1] >= 1000 and coloured.sum() > 500, (p.name, img.shape, int(coloured.sum()))
    rec = read_recording(out / "recording.mcap")              # CRCs validated by the mcap reader
    senders = set(rec.frames.sender)             # the DBC's transmitters; the process beside them
    assert {"IMU", "ESC", "SAS", "APP", "INV_F", "INV_R", "VCU", "MCU_F", "MCU_R"} <= senders
    assert set(rec.frames.process) == {"PLANT", "VCU", "MCU_F", "MCU_R"}
    for name in ("VCU_AxleReq_F", "MCU_R_InvCmd", "IMU_Data", "ESC_WheelSpeeds_F", "INV_F_Fb"):
        assert len(rec.messages[name]["t_s"]) > 10, name
    assert len(rec.truth["t_s"]) >= 190                       # /plant/truth every 10 ms
    assert rec.meta and rec.meta.get("scenario", {}).get("name") == "launch-high-mu"
    # ground truth is not on the ECU bus: no frame carries a truth-only quantity
    from hil_sim.core.dbc import load_dbc

    names = {s.name for m in load_dbc().messages for s in m.signals}
    assert not {"Vy", "Beta", "SlipRatio", "TireForce"} & names
    for name in ("plant", "vcu", "mcu-front", "mcu-rear", "bus"):
        assert (out / "logs" / f"{name}.log").stat().st_size > 0


def test_same_scenario_twice_gives_a_bit_identical_can_trace(tmp_path, short_launch):
    _, out1 = short_launch
    proc, out2 = bench(tmp_path, "--scenario", "launch-high-mu", "--duration", "2.0", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    a, b = read_recording(out1 / "recording.mcap").frames, read_recording(out2 / "recording.mcap").frames
    end = 2.0                                                  # the manoeuvre; stop messages follow
    ka, kb = a.t_s <= end, b.t_s <= end
    assert ka.sum() > 1000
    np.testing.assert_array_equal(a.t_s[ka], b.t_s[kb])
    np.testing.assert_array_equal(a.id[ka], b.id[kb])
    assert [a.data[i] for i in np.flatnonzero(ka)] == [b.data[i] for i in np.flatnonzero(kb)]
    assert list(np.asarray(a.sender)[ka]) == list(np.asarray(b.sender)[kb])


@pytest.mark.parametrize("args,fragment", [
    (["--scenario", "no-such-scenario"], "no-such-scenario"),
    (["--fault", "drop:NoSuchMessage@1"], "NoSuchMessage"),
    (["--fault", "explode:IMU_Data"], "unknown kind"),
    (["--duration", "-1"], "--duration"),
    (["--clock", "virtual", "-i", "socketcan"], "--clock virtual needs the hilsim interface"),
    (["--fault", "pause:vcu@1.0-1.2"], "needs --clock wall"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, fragment):
    proc, out = bench(tmp_path, *args)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and fragment in lines[0], proc.stderr
    assert not (out / "recording.mcap").exists()


def test_faults_are_detected_and_reacted_to(tmp_path):
    proc, out = bench(tmp_path, "--scenario", "launch-high-mu", "--duration", "3.0", "--no-plots",
                      "--fault", "drop:VCU_AxleReq_F@1.0-1.5", "--fault", "kill:mcu-rear@2.2",
                      "--fault", "bias:yaw_rate@0.5,value=0.05")
    assert proc.returncode == 0, proc.stderr            # the car copes: launch-high-mu's criteria hold
    rec = read_recording(out / "recording.mcap")
    ev = rec.events
    kinds = [(e.get("kind"), e.get("node") or e.get("source")) for e in ev]
    assert ("fault_activated", "bus") in kinds and ("fault_deactivated", "bus") in kinds
    assert ("fault_activated", "plant") in kinds                       # sensor fault
    # the sensor fault's effect: the IMU reports the truth + 0.05 rad/s from 0.5 s on
    imu = rec.messages["IMU_Data"]
    truth = np.interp(imu["t_s"], rec.truth["t_s"], rec.truth["yaw_rate_rad_s"])
    err = imu["YawRate"] - truth
    res = 1e-3                                                         # a little over the DBC resolution
    assert np.all(np.abs(err[imu["t_s"] < 0.49]) < res)
    assert np.all(np.abs(err[(imu["t_s"] > 0.52) & (imu["t_s"] < 3.0)] - 0.05) < res)
    dtc = [e for e in ev if e.get("kind") == "dtc" and e.get("active")]
    u0100 = [e for e in dtc if e["node"] == "MCU_F" and e["code"] == "U0100"]
    assert u0100 and 1.0 < u0100[0]["t_s"] <= 1.06                      # detected within 3 cycles + margin
    # reaction of MCU_F: request invalid, torque ramped (never stepped) to zero, back after the window
    st = rec.messages["MCU_F_Status"]
    during = (st["t_s"] > 1.1) & (st["t_s"] < 1.45)
    assert np.all(st["ReqValid"][during] == 0) and np.all(st["McuMode"][during] == 3)
    after = st["t_s"] > 1.7
    assert np.all(st["ReqValid"][after & (st["t_s"] < 2.2)] == 1)
    cmd = rec.messages["MCU_F_InvCmd"]
    win = (cmd["t_s"] > 1.0) & (cmd["t_s"] < 1.5)
    steps = np.abs(np.diff(cmd["TracTorqueCmd"][win]))
    assert np.max(cmd["TracTorqueCmd"][win][:3]) > 20.0                # there was torque to remove
    assert np.min(np.abs(cmd["TracTorqueCmd"][win][-5:])) < 1.0         # ramped to zero
    assert np.max(steps) < 0.5 * np.max(np.abs(cmd["TracTorqueCmd"][win]))  # a ramp, not a step
    # killed rear MCU: the VCU detects it and reports the axle unavailable
    assert any(e.get("kind") == "fault" and e["fault"]["kind"] == "kill" for e in ev)
    assert any(e["node"] == "VCU" and e["code"] == "U0111" for e in dtc)
    vs = rec.messages["VCU_Status"]
    assert np.all(vs["AxleAvailR"][vs["t_s"] > 2.5] == 0) and np.all(vs["AxleAvailR"][(vs["t_s"] > 0.5) & (vs["t_s"] < 2.0)] == 1)


def test_process_faults_act_at_their_virtual_time_and_repeat_bit_identically(tmp_path):
    """kill/restart on the virtual clock: applied in the first free 1 ms tick after their time
    (hil_sim/process_faults.py), so two runs give the same CAN trace, and the killed MCU's
    last frames are those of its task at 1.5 s."""
    args = ("--scenario", "launch-high-mu", "--duration", "2.0", "--no-plots",
            "--fault", "kill:mcu-rear@1.5", "--fault", "restart:mcu-front@1.0")
    runs = [bench(tmp_path, *args, name=f"r{i}") for i in (1, 2)]
    recs = []
    for proc, out in runs:
        assert proc.returncode == 0, proc.stderr
        recs.append(read_recording(out / "recording.mcap"))
    a, b = (r.frames for r in recs)
    assert len(a.t_s) > 1000
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.id, b.id)
    assert list(a.data) == list(b.data)
    faults = [e for e in recs[0].events if e.get("kind") == "fault"]
    assert sorted((e["fault"]["kind"], e["t_s"]) for e in faults) == [("kill", 1.501), ("restart", 1.001)]
    rear = a.t_s[np.asarray(a.sender) == "MCU_R"]
    assert 1.5 <= rear.max() < 1.51              # frames of the 1.5 s task (delivered up to 3.5 ms later), none later
    front = a.t_s[np.asarray(a.sender) == "MCU_F"]
    assert front.max() > 1.9                                           # the restarted MCU runs on


def test_a_process_dying_stops_the_bench_naming_it(tmp_path):
    channel = _channel()
    out = tmp_path / "die"
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu", "--duration", "20",
            "--pace", "1.0", "--out", str(out), "--quiet", "--no-plots", "-c", channel]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    victim = None
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline:
        time.sleep(0.3)
        ps = subprocess.run(["ps", "-ww", "-eo", "pid,args"], capture_output=True, text=True).stdout
        for ln in ps.splitlines():
            if "ecu.mcu" in ln and "--axle rear" in ln and channel in ln:
                victim = int(ln.split()[0])
    assert victim, "MCU rear never started"
    wait_until_running(channel, deadline)
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3
    assert "mcu-rear" in err and "died unexpectedly" in err
    assert no_processes_left(channel)
    rec = read_recording(out / "recording.mcap")                # still finalised and valid
    assert any(e.get("kind") == "client_dropped" and e.get("node") == "MCU_R" for e in rec.events)


def _sigterm_a_running_bench(tmp_path, name: str, *args: str):
    """Start a 30 s launch-high-mu bench, SIGTERM it once it runs; returns (stderr, run folder,
    channel) after checking it stopped as SIGTERM says and left no process behind."""
    channel = _channel()
    out = tmp_path / name
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu", "--duration", "30",
            "--out", str(out), "--quiet", "--no-plots", "-c", channel, *args]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    wait_until_running(channel, time.monotonic() + 60)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 4 and "stopped (signal SIGTERM)" in err
    assert no_processes_left(channel)
    return err, out, channel


def test_sigterm_stops_everything_and_finalises_the_recording(tmp_path):
    _, out, _ = _sigterm_a_running_bench(tmp_path, "term", "--pace", "1.0")
    rec = read_recording(out / "recording.mcap")
    assert len(rec.frames.t_s) > 100
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped"] == "signal" and summary["signal"] == "SIGTERM"


def test_sigterm_with_a_process_fault_pending_applies_nothing_more(tmp_path):
    """Stopping cancels the fault timer first (hil_sim/bench/launch.py `Launch.stop`), so a
    pending fault (a restart at 25 s) is never applied while the bench shuts down."""
    _, out, _ = _sigterm_a_running_bench(tmp_path, "pending", "--fault", "restart:vcu@25.0")
    rec = read_recording(out / "recording.mcap")
    assert not any(e.get("kind") == "fault" for e in rec.events)
    assert rec.frames.t_s.max() < 20.0


def test_a_channel_in_use_is_refused_without_touching_the_other_bench(tmp_path):
    from hil_sim.bus.server import BusServer

    channel = _channel()
    server = BusServer(channel=channel, clock="virtual").start_thread()
    try:
        out = tmp_path / "busy"
        proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--duration", "1", "--out", str(out),
                               "--quiet", "--no-plots", "-c", channel], capture_output=True, text=True,
                              cwd=ROOT, timeout=120)
        assert proc.returncode == 3 and "is in use" in proc.stderr
        assert server.snapshot()["participants_joined"] == 0       # nobody joined the other clock
    finally:
        server.stop()
    assert no_processes_left(channel)
