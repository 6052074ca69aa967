"""`hil-sim replay` onto a virtual-clock hilsim bus: the replayer drives the clock, so a capture
shows the recorded intervals in virtual time (all checks on virtual time: deterministic)."""
from __future__ import annotations

import argparse
import shutil
import tempfile
import threading
import uuid
from pathlib import Path

import can
import pytest

from hil_sim import replay as replay_cmd
from hil_sim.recording import Recorder, read_recording
from hil_sim.replay_virtual import frame_duration_ns

GRID_NS = 1_000_000


@pytest.fixture
def server(monkeypatch):
    from hil_sim.bus.server import BusServer

    d = tempfile.mkdtemp(prefix="hs", dir="/tmp")       # socket paths must be short
    monkeypatch.setenv("HILSIM_SOCKET_DIR", d)
    servers = []

    def make(channel: str):
        s = BusServer(channel=channel, name_to_id={}).start_thread()
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop()
    shutil.rmtree(d, ignore_errors=True)


class Capture:
    """A monitor reading in a thread while the replay runs (lossless: the recorder's role)."""

    def __init__(self, channel: str, lossless: bool = True):
        self.bus = can.Bus(interface="hilsim", channel=channel, node="CAPTURE", monitor=True, lossless=lossless)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                m = self.bus.recv(timeout=0.05)
            except can.CanOperationError:       # the server stopped
                return
            if m is not None:
                self.frames.append(m)

    def wait_for(self, n: int, timeout_s: float = 30.0) -> list[can.Message]:
        import time
        deadline = time.monotonic() + timeout_s
        while len(self.frames) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        self._stop.set()
        self._t.join(2)
        self.bus.shutdown()
        return self.frames


def _run(argv):
    p = argparse.ArgumentParser()
    replay_cmd.add_arguments(p)
    return replay_cmd.run(p.parse_args(argv))


def _log(path: Path, n: int = 40, t0: float = 1_700_000_000.0):
    """A candump log: 0x80 every 10 ms, 0x90 every 20 ms, stamped 0.5 ms into their millisecond."""
    with can.Logger(str(path)) as lg:
        for k in range(n):
            lg(can.Message(timestamp=t0 + k * 0.010 + 0.0005, arbitration_id=0x80, data=bytes([k % 256] * 8),
                           is_extended_id=False, channel="can0"))
            if k % 2 == 0:
                lg(can.Message(timestamp=t0 + k * 0.010 + 0.0007, arbitration_id=0x90, data=bytes(6),
                               is_extended_id=False, channel="can0"))
    return path


def test_a_log_keeps_its_intervals_in_virtual_time_at_any_rate(server, tmp_path, capsys):
    ch = "rv" + uuid.uuid4().hex[:6]
    server(ch)
    log = _log(tmp_path / "cycle.log")
    cap = Capture(ch)
    assert _run([str(log), "-c", ch, "--rate", "0"]) == 0
    got = cap.wait_for(60)
    assert len(got) == 60
    m80 = [m for m in got if m.arbitration_id == 0x80]
    t80 = [round(m.timestamp * 1e9) for m in m80]
    t90 = [round(m.timestamp * 1e9) for m in got if m.arbitration_id == 0x90]
    # each frame starts in its 10 ms tick and ends after its own duration (stuff bits vary with data)
    d80 = [frame_duration_ns(m, 500_000) for m in m80]
    assert [b - a for a, b in zip(t80, t80[1:])] == [10_000_000 + y - x for x, y in zip(d80, d80[1:])]
    # 0x90 is queued in the same tick as 0x80 and waits for it
    assert [t - t90[0] for t in t90] == [20_000_000 * j + d80[2 * j] - d80[0] for j in range(20)]
    assert [m.data[0] for m in got if m.arbitration_id == 0x80] == list(range(40))
    assert "virtual" in capsys.readouterr().out


def test_default_rate_loses_no_frame_on_a_plain_monitor(server, tmp_path):
    ch = "rv" + uuid.uuid4().hex[:6]
    server(ch)
    log = _log(tmp_path / "short.log", n=20)            # 0.2 s of traffic at the recorded pace
    cap = Capture(ch, lossless=False)
    assert _run([str(log), "-c", ch, "-q"]) == 0
    got = cap.wait_for(30)
    assert len(got) == 30
    t80 = [round(m.timestamp * 1e9) for m in got if m.arbitration_id == 0x80]
    assert all(abs(b - a - 10_000_000) < 50_000 for a, b in zip(t80, t80[1:]))   # stuff bits: a few us


def test_a_bench_recording_replays_at_its_recorded_times(server, tmp_path):
    """On a fresh bus the capture has the recording's timestamps, to the nanosecond: each frame
    is queued in its sender's tick and delivered after its modelled duration."""
    ch = "rv" + uuid.uuid4().hex[:6]
    server(ch)
    rec_path = tmp_path / "r.mcap"
    want = []
    with Recorder(rec_path) as rec:
        for k in range(30):
            imu = can.Message(arbitration_id=0x80, data=bytes([k, 1, 2, 3, 4, 5, 6, 7]), is_extended_id=False)
            vcu = can.Message(arbitration_id=0x100, data=bytes([7, k, 5, 4, 3, 2, 1, 0]), is_extended_id=False)
            t_imu = k * 10 * GRID_NS + frame_duration_ns(imu, 500_000)
            t_vcu = t_imu + frame_duration_ns(vcu, 500_000)      # queued in the same tick: waits for 0x80
            for m, t_ns, node in ((imu, t_imu, "PLANT"), (vcu, t_vcu, "VCU")):
                m.timestamp = t_ns / 1e9
                rec.write_frame(m, node)
                want.append((t_ns, m.arbitration_id))
    frames = read_recording(rec_path, require_truth=False).frames
    assert list(frames.sender[:2]) == ["IMU", "VCU"] and list(frames.process[:2]) == ["PLANT", "VCU"]
    cap = Capture(ch)
    assert _run([str(rec_path), "-c", ch, "--rate", "0", "-q"]) == 0
    got = cap.wait_for(60)
    assert [(round(m.timestamp * 1e9), m.arbitration_id) for m in got] == want


def test_multichannel_log_and_error_frames_are_never_dropped_silently(server, tmp_path, capsys):
    ch = "rv" + uuid.uuid4().hex[:6]
    server(ch)
    log = tmp_path / "two.asc"
    with can.Logger(str(log)) as lg:
        for k in range(5):
            lg(can.Message(timestamp=10 + k * 0.01, arbitration_id=0x80, data=bytes(8), channel=1,
                           is_extended_id=False))
            lg(can.Message(timestamp=10 + k * 0.01 + 0.002, arbitration_id=0x90, data=bytes(6), channel=2,
                           is_extended_id=False))
        lg(can.Message(timestamp=10.2, is_error_frame=True, channel=1))
    assert _run([str(log), "-c", ch, "--rate", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--channel-map" in err
    cap = Capture(ch)
    assert _run([str(log), "-c", ch, "--rate", "0", "--channel-map", f"1={ch}"]) == 0
    out = capsys.readouterr().out
    assert "skipped 1 error frames" in out and "5 frames of channel 2" in out
    assert _run([str(log), "-c", ch, "--rate", "0", "--channel-map", f"1={ch}", "--error-frames", "send",
                 "--exclude-nodes", "SAS"]) == 0
    got = cap.wait_for(11)
    assert [m.arbitration_id for m in got[:5]] == [0x80] * 5
    assert sum(m.is_error_frame for m in got) == 1 and len(got) == 11


def test_can_player_on_a_virtual_clock_is_told_in_one_line(server, tmp_path):
    import os
    import subprocess
    import sys

    ch = "rv" + uuid.uuid4().hex[:6]
    server(ch)
    log = _log(tmp_path / "p.log", n=3)
    proc = subprocess.run([sys.executable, "-m", "can.player", "-i", "hilsim", "-c", ch, str(log)],
                          capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("hilsim:")]
    assert len(lines) == 1 and "virtual clock" in lines[0] and "hil-sim replay" in lines[0] \
        and "--clock wall" in lines[0]
