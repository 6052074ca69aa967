"""Stock python-can tools across the end of a bench: python's own `can.logger` on the
hilsim interface keeps running when the bus server ends (one warning line, no
traceback), logs the next server's frames on the same channel, and Ctrl-C ends it
with exit 0 and a complete log file (hil_sim/bus/client.py, on_server_end="wait")."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import can

from tools_testlib import REPO, default_sigint


def _send(channel: str, ident: int) -> None:
    bus = can.Bus(interface="hilsim", channel=channel, node="SENDER")
    try:
        bus.send(can.Message(arbitration_id=ident, is_extended_id=False, data=[ident & 0xFF]))
    finally:
        bus.shutdown()


def _wait_for_client(server, n: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(server.snapshot()["clients"]) < n:
        assert time.monotonic() < deadline, "can.logger did not connect"
        time.sleep(0.05)


def test_can_logger_survives_the_bench_end_and_stops_cleanly(hilsim, tmp_path):
    from hil_sim.bus.server import BusServer

    channel, env, server = hilsim
    log = tmp_path / "trace.log"
    proc = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "hilsim", "-c", channel, "-f", str(log)],
                            env=env, cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)
    second = None
    try:
        _wait_for_client(server, 1)
        _send(channel, 0x101)
        time.sleep(0.3)
        server.stop()                                  # the bench ends
        time.sleep(1.0)
        assert proc.poll() is None, proc.communicate()  # still running, waiting for a server
        second = BusServer(channel=channel, bitrate=500_000, clock="wall").start_thread()
        _wait_for_client(second, 1)                     # it found the next server by itself
        _send(channel, 0x102)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        if second is not None:
            second.stop()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    warnings = [ln for ln in err.splitlines() if "ended" in ln]
    assert len(warnings) == 1 and f"channel '{channel}'" in warnings[0], err
    with can.LogReader(str(log)) as reader:
        ids = [m.arbitration_id for m in reader]
    assert ids == [0x101, 0x102]


def test_bench_tools_still_end_with_one_line(hilsim):
    """hil-sim's own tools name themselves (node=...): they end when the bus does."""
    channel, env, server = hilsim
    bus = can.Bus(interface="hilsim", channel=channel, node="NAMED")
    try:
        server.stop()
        try:
            bus.recv(5.0)
        except can.CanOperationError as exc:
            assert "shut down" in str(exc) and "\n" not in str(exc)
        else:
            raise AssertionError("a named client's recv did not raise when the server ended")
    finally:
        bus.shutdown()
