"""Helpers for the tool tests: python-can ``virtual`` buses (in-process) and a
hilsim bus server on a unique channel in a private socket folder."""
from __future__ import annotations

import os
import uuid
from pathlib import Path

import can
import pytest

from tools_testlib import REPO


@pytest.fixture
def channel() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def vbus(channel):
    """(rx, tx): two virtual buses on one fresh channel; rx is created first so it sees tx's frames."""
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    yield rx, tx
    tx.shutdown()
    rx.shutdown()


@pytest.fixture
def hilsim(tmp_path, monkeypatch, channel):
    """A wall-clock hilsim bus server on a unique channel, sockets in a private folder.

    Yields (channel, env, server) where env is the environment for subprocesses."""
    from hil_sim.bus.server import BusServer

    sock_dir = Path("/tmp") / f"hs-{uuid.uuid4().hex[:8]}"     # short: Unix socket paths <= 107 bytes
    sock_dir.mkdir(mode=0o700)
    monkeypatch.setenv("HILSIM_SOCKET_DIR", str(sock_dir))
    server = BusServer(channel=channel, bitrate=500_000, clock="wall").start_thread()
    env = dict(os.environ)
    env["HILSIM_SOCKET_DIR"] = str(sock_dir)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("COLUMNS", None)
    try:
        yield channel, env, server
    finally:
        server.stop()
        for p in sock_dir.glob("*"):
            p.unlink(missing_ok=True)
        sock_dir.rmdir()


