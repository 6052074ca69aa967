"""Helpers shared by the tool tests (imported by name: this folder has no __init__.py,
so that it does not shadow the ``tools`` package)."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def default_sigint() -> None:
    """``preexec_fn`` of a tool the test stops with SIGINT, as Ctrl-C in a terminal would: the
    child gets SIGINT's default action. A child inherits an ignored SIGINT (pytest started from
    a non-interactive shell's background job, ``cmd &``), and Python then installs no
    KeyboardInterrupt handler, so a stock tool (``can.logger``) would never see the signal."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def hil_sim_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil_sim", *args]


def run_cli(*args: str, env=None, timeout=30, input_text=None) -> subprocess.CompletedProcess:
    return subprocess.run(hil_sim_cmd(*args), env=env, capture_output=True, text=True, timeout=timeout,
                          input=input_text, cwd=str(REPO))


def wait_for_client(server, pid: int, timeout: float = 20.0, rx_frames: int | None = None) -> dict:
    """Wait until the process ``pid`` is connected to ``server`` (and, if given,
    has received at least ``rx_frames`` frames); returns its client info."""
    deadline = time.monotonic() + timeout
    while True:
        for c in server.snapshot()["clients"]:
            if c.get("pid") == pid and (rx_frames is None or c.get("rx_frames", 0) >= rx_frames):
                return c
        if time.monotonic() > deadline:
            raise AssertionError(f"process {pid} did not connect to the bus server "
                                 f"(clients: {server.snapshot()['clients']})")
        time.sleep(0.05)
