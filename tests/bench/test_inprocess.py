"""The in-process bench gives the 5-process bench's trace: the same raw CAN frames with the same
timestamps, the same /plant/truth and the same metrics, with medium, sensor, inverter and
process faults. Each case runs both modes on a short manoeuvre (virtual clock); no timing
is asserted."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]

# (scenario, duration [s], faults): at least three scenarios, faults of every kind
CASES = {
    "launch": ("launch-low-mu", 2.5, []),
    "dlc-medium-sensor": ("dlc-high-mu", 3.0, ["drop:VCU_AxleReq_F@1.0-1.3", "stuck:yaw_rate@1.5-2.0",
                                               "corrupt:MCU_R_Status@2.0-2.2"]),
    "split-inverter-process": ("split-mu-launch", 2.5, ["trip:INV_F@1.2", "derate:INV_R@0.8,factor=0.5",
                                                        "kill:mcu-rear@1.6", "restart:vcu@0.9"]),
}
METRIC_SKIP = {"wall_time_s", "startup_s", "total_wall_s", "cpu_processes_s", "cpu_recorder_s", "cpu_run_s",
               "realtime_factor", "out_dir", "recording", "plots", "task_timing", "mode", "criteria",
               "vcu_step_p99_ms"}


def trace(path: Path) -> dict:
    """Raw CAN frames (log time, id, data, sender) and /plant/truth, hashed; plus counts."""
    can_h, truth_h = hashlib.sha256(), hashlib.sha256()
    n_can = n_truth = 0
    frames, faults = [], []
    with open(path, "rb") as f:
        for _schema, channel, msg in make_reader(f).iter_messages():
            if channel.topic.startswith("/can/"):
                d = json.loads(msg.data)
                line = f"{msg.log_time} {d['id']:x} {d['data']} {d.get('sender')}"
                can_h.update(line.encode() + b"\n")
                n_can += 1
                if len(frames) < 200000:
                    frames.append(line)
            elif channel.topic == "/plant/truth":
                truth_h.update(msg.data)
                n_truth += 1
            elif channel.topic == "/events":
                e = json.loads(msg.data)
                if str(e.get("kind", "")).startswith("fault"):
                    f = e.get("fault")
                    faults.append((str(e["kind"]), round(float(e.get("t_s", -1)), 6),
                                   f.get("kind") if isinstance(f, dict) else str(f)))
    return {"can": can_h.hexdigest(), "truth": truth_h.hexdigest(), "n_can": n_can, "n_truth": n_truth,
            "frames": frames, "faults": sorted(faults)}


def run(tmp: Path, mode: str, scenario: str, duration: float, faults: list) -> tuple[dict, dict]:
    out = tmp / mode
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", scenario, "--duration", str(duration),
            "--out", str(out), "--quiet", "--no-plots", "-c", "t" + uuid.uuid4().hex[:8]]
    for f in faults:
        argv += ["--fault", f]
    if mode == "in-process":
        argv.append("--in-process")
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=400)
    assert proc.returncode in (0, 1), f"{mode} bench failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads((out / "summary.json").read_text()), trace(out / "recording.mcap")


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_in_process_trace_equals_process_bench(tmp_path, case):
    scenario, duration, faults = CASES[case]
    s_proc, t_proc = run(tmp_path, "processes", scenario, duration, faults)
    s_inp, t_inp = run(tmp_path, "in-process", scenario, duration, faults)
    assert s_inp["mode"] == "in-process" and s_proc["mode"] == "processes"
    assert t_proc["n_can"] > 100 * duration and t_proc["n_truth"] >= 99 * duration
    if t_inp["can"] != t_proc["can"]:
        a, b = t_proc["frames"], t_inp["frames"]
        i = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        pytest.fail(f"raw CAN frames differ at frame {i} of {len(a)}/{len(b)}: "
                    f"processes {a[i:i + 3]} vs in-process {b[i:i + 3]}")
    assert t_inp["truth"] == t_proc["truth"]
    # the faults acted, at the same times (bus, plant and process fault events)
    assert t_inp["faults"] == t_proc["faults"]
    kinds = {f.split(":")[0] for f in faults}
    assert kinds <= {k for _, _, k in t_proc["faults"]} | {k.split(":")[0] for _, _, k in t_proc["faults"]}, \
        t_proc["faults"]
    metrics = {k: v for k, v in s_proc.items() if k not in METRIC_SKIP}
    assert metrics == {k: v for k, v in s_inp.items() if k not in METRIC_SKIP}
    assert s_inp["passed"] == s_proc["passed"]
    if any(f.startswith(("kill", "restart")) for f in faults):
        assert s_inp["completed"]


def test_in_process_needs_the_virtual_clock(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--in-process", "--clock", "wall",
                           "--out", str(tmp_path / "x"), "--quiet"], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert proc.returncode == 2
    assert "--in-process" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_outside_clients_attach_to_an_in_process_bench(tmp_path):
    """python-can and `hil-sim inject` reach an in-process bench through its socket, as a process
    bench's: a monitor sees the bench's frames in virtual time, an injected fault acts."""
    import time

    import can

    from hil_sim.bus.control import Control, ControlError

    channel = "t" + uuid.uuid4().hex[:8]
    out = tmp_path / "run"
    bench = subprocess.Popen([sys.executable, "-m", "hil_sim", "bench", "--in-process", "--scenario", "launch-low-mu",
                              "--duration", "10", "--pace", "2.0", "--out", str(out), "--quiet", "--no-plots",
                              "-c", channel], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            time.sleep(0.2)
            try:
                with Control(channel, connect_timeout_s=0.5) as c:
                    if c.stats()["time_s"] >= 0.3:
                        break
            except (ControlError, OSError):
                pass
        else:
            pytest.fail("the in-process bench never ran")
        bus = can.Bus(interface="hilsim", channel=channel, node="OUTSIDE")
        try:
            got = []
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                m = bus.recv(0.2)
                if m is not None:
                    got.append(m)
        finally:
            bus.shutdown()
        ids = {m.arbitration_id for m in got}
        assert len(got) > 50 and {0x100, 0x101} <= ids            # VCU_AxleReq_F/R among them
        stamps = [m.timestamp for m in got]
        assert stamps == sorted(stamps) and stamps[-1] > stamps[0]       # virtual time, advancing
        # the UDS tester (each ECU's UDS server is a task of its runtime, here a task of the loop)
        diag = subprocess.run([sys.executable, "-m", "hil_sim", "diag", "-c", channel, "--ecu", "vcu",
                               "read-did", "F190", "--timeout", "5"], capture_output=True, text=True, cwd=ROOT,
                              timeout=120)
        assert diag.returncode == 0 and "WEAWDSIM0PLY00001" in diag.stdout, diag.stdout + diag.stderr
        inj = subprocess.run([sys.executable, "-m", "hil_sim", "inject", "-c", channel, "drop:VCU_AxleReq_R"],
                             capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert inj.returncode == 0, inj.stderr
        bench.wait(240)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait(10)
    assert bench.returncode in (0, 1), bench.stderr[-2000:]
    from hil_sim.recording import read_recording

    rec = read_recording(out / "recording.mcap")
    assert any(e.get("kind") == "faults_set" and any("VCU_AxleReq_R" in f or "0x101" in f.lower() for f in e["faults"])
               for e in rec.events)
    # the dropped request is seen by the rear MCU: its request becomes invalid (U0100-type DTC)
    assert any(e.get("kind") == "dtc" and e.get("node") == "MCU_R" for e in rec.events)


def test_run_bench_api_both_modes(tmp_path):
    """`hil_sim.campaign.runs.run_bench` (what a campaign and the hil_bench fixture call) runs the
    in-process bench by default and the process bench with ``processes=True``: the same frames."""
    from hil_sim.campaign.runs import RunError, run_bench

    a = run_bench("launch-high-mu", out_dir=tmp_path / "ip", channel="t" + uuid.uuid4().hex[:8], duration_s=1.5)
    assert a.exit_code == 0 and a.summary["mode"] == "in-process" and a.summary["completed"]
    b = run_bench("launch-high-mu", out_dir=tmp_path / "pr", channel="t" + uuid.uuid4().hex[:8], duration_s=1.5,
                  processes=True)
    assert b.exit_code == 0 and b.summary["mode"] == "processes"
    assert a.trace_sha256 == b.trace_sha256
    with pytest.raises(RunError):
        run_bench("no-such-scenario", out_dir=tmp_path / "bad", channel="t" + uuid.uuid4().hex[:8])
