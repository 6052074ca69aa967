"""Faults sent with `hil-sim inject` while a virtual-clock bench runs act at their simulation
time, exactly like `--fault` ones (issue 11 item 8): a process fault in the first free 1 ms
tick after its time (the process-fault timer, hil_sim/process_faults.py), a plant fault in
the plant step at its time, a medium fault on the frames from its time on.

The bench runs at --pace 0.2 (5 wall seconds per simulated second) so that the command,
sent once the clock runs, reaches the bench long before t = 2.0 s; should the machine stall
it past that anyway, the test is skipped (the command came too late), never passed or
failed on wall time."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from hil_sim.cli import main
from hil_sim.recording import read_recording
from tests.bench.benchrun import ROOT, channel, wait_until_running

FAULT_S = 2.0
DROP_END_S = 2.3


@pytest.mark.slow
def test_faults_sent_while_the_bench_runs_act_at_their_virtual_time(tmp_path, capsys):
    ch, out = channel(), tmp_path / "run"
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-low-mu", "--duration", "2.6",
            "--pace", "0.2", "--out", str(out), "--quiet", "--no-plots", "-c", ch]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until_running(ch, time.monotonic() + 300.0, min_time_s=0.05)   # every participant is in
        specs = [f"kill:mcu-rear@{FAULT_S}", f"stuck:yaw_rate@{FAULT_S}", f"drop:VCU_AxleReq_F@{FAULT_S}-{DROP_END_S}"]
        assert main(["inject", "-c", ch, *specs]) == 0
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert (out / "summary.json").exists(), err[-2000:]
    rec = read_recording(out / "recording.mcap")
    received = [e for e in rec.events if e.get("kind") == "fault_injected"]
    assert [(e["fault"]["kind"], e["due_s"]) for e in received] == [("kill", pytest.approx(FAULT_S + 0.001))]
    if float(received[0]["t_s"]) > FAULT_S - 0.01:
        pytest.skip(f"the inject command reached the bench only at t = {float(received[0]['t_s']):.3f} s")
    sent = [e for e in rec.events if e.get("kind") == "fault" and e.get("phase") == "start"]

    # process fault: the first free tick after 2.0 s, as a --fault one (fault_tick_ns)
    kills = [e for e in sent if e.get("kind") == "fault" and (e.get("fault") or {}).get("kind") == "kill"]
    assert [round(float(e["t_s"]), 6) for e in kills] == [FAULT_S + 0.001], kills
    mcu_r = rec.frames.t_s[np.asarray(rec.frames.sender) == "MCU_R"]     # delivery times
    assert mcu_r.size and FAULT_S <= mcu_r.max() < FAULT_S + 0.010      # its 2.00 s tick went out, no later one

    # plant fault: activated in the plant step at 2.0 s
    plant = [e for e in rec.events if e.get("source") == "plant" and e.get("kind") == "fault_activated"]
    assert [round(float(e["t_s"]), 6) for e in plant] == [FAULT_S], plant

    # medium fault: no axle request on the bus in [2.0, 2.3), one every 10 ms either side
    t_req = rec.message("VCU_AxleReq_F").t_s
    assert not np.any((t_req >= FAULT_S) & (t_req < DROP_END_S))
    assert np.any((t_req > FAULT_S - 0.011) & (t_req < FAULT_S))
    assert np.any((t_req >= DROP_END_S) & (t_req < DROP_END_S + 0.011))
