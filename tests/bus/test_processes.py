"""Several real OS processes on one bus: determinism, dying and hanging participants, python-can tools."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import can

from hil_sim.bus.client import HilSimBus
from hil_sim.bus.control import Control

from .helpers import HELPER, default_sigint, subprocess_env

PARTICIPANTS = [
    ("PLANT", "0x300", "0x301", 1),
    ("VCU", "0x120", "0x121", 2),
    ("MCU_F", "0x18FF0010", None, 5),
]


def settle(server, timeout_s=30.0):
    """Wait until the server has no participant and nothing queued: every frame is in a socket."""
    deadline = time.monotonic() + timeout_s
    while True:
        snap = server.snapshot()
        if snap["participants"] == 0 and snap["pending_frames"] == 0 and not any(
                c["queued"] for c in snap["clients"]):
            return
        assert time.monotonic() < deadline, "the bus did not settle"
        time.sleep(0.02)


def spawn(node, can_id, id2, period_ms, *extra):
    cmd = [sys.executable, str(HELPER), "--node", node, "--id", can_id, "--period-ms", str(period_ms), *extra]
    if id2:
        cmd += ["--id2", id2]
    return subprocess.Popen(cmd, env=subprocess_env())


def record_run(make_server, until_ms=40, order=PARTICIPANTS):
    server = make_server(bitrate=500_000, expect_participants=len(PARTICIPANTS))
    mon = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    procs = [spawn(*p, "--until-ms", str(until_ms)) for p in order]
    for p in procs:
        assert p.wait(60) == 0
    settle(server)
    trace = []
    while (m := mon.recv(0.3)) is not None:
        trace.append((m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data), m.sender))
    mon.shutdown()
    server.stop()
    return trace


def test_two_virtual_runs_give_bit_identical_traces(make_server):
    a = record_run(make_server)
    b = record_run(make_server, order=PARTICIPANTS[::-1])     # processes started the other way round
    assert a == b
    assert {s for *_, s in a} == {"PLANT", "VCU", "MCU_F"}
    assert len(a) == 40 * 2 + 20 * 2 + 8
    ts = [t for t, *_ in a]
    assert ts == sorted(ts)
    # frames queued in the same tick leave in identifier order: at t=0 all five compete
    first = [i for t, i, *_ in a[:5]]
    assert first == [0x120, 0x121, 0x300, 0x301, 0x18FF0010]


def test_participant_that_dies_is_dropped_and_others_continue(make_server):
    server = make_server(bitrate=500_000, expect_participants=2)
    mon = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    good = spawn("GOOD", "0x100", None, 1, "--until-ms", "30")
    bad = spawn("BAD", "0x200", None, 1, "--until-ms", "30", "--die-at-ms", "10")
    assert good.wait(60) == 0
    assert bad.wait(60) == 3
    settle(server)
    frames = []
    while (m := mon.recv(0.5)) is not None:
        frames.append((m.timestamp, m.sender))
    assert max(t for t, s in frames if s == "GOOD") > 0.025
    assert max(t for t, s in frames if s == "BAD") < 0.011
    events = [rec[2] for rec in iter(lambda: mon.recv_side(0.2), None) if rec[0] == "/events"]
    assert any(e["kind"] == "client_dropped" and e["node"] == "BAD" for e in events)
    mon.shutdown()


def test_participant_that_hangs_is_dropped_after_timeout_with_event(make_server):
    server = make_server(bitrate=500_000, expect_participants=2, participant_timeout_s=0.5)
    mon = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    good = spawn("GOOD", "0x100", None, 1, "--until-ms", "20")
    hung = spawn("HUNG", "0x200", None, 1, "--until-ms", "20", "--hang-at-ms", "5")
    try:
        assert good.wait(60) == 0
        settle(server)
        events = [rec[2] for rec in iter(lambda: mon.recv_side(0.5), None) if rec[0] == "/events"]
        timeouts = [e for e in events if e["kind"] == "participant_timeout"]
        assert [e["node"] for e in timeouts] == ["HUNG"]
        assert abs(timeouts[0]["t_s"] - 0.005) < 1e-9
        frames = []
        while (m := mon.recv(0.2)) is not None:
            frames.append((m.timestamp, m.sender))
        assert max(t for t, s in frames if s == "GOOD") > 0.015
    finally:
        hung.kill()
        hung.wait()
        mon.shutdown()


def test_python_can_logger_captures_frames(make_server):
    make_server(bitrate=500_000)
    env = subprocess_env()
    env["PYTHONUNBUFFERED"] = "1"                 # can.logger prints each frame as it gets it
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "hilsim", "-c", "tbus"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              preexec_fn=default_sigint)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(logger.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        with Control("tbus") as ctl:
            deadline = time.monotonic() + 30
            while not [c for c in ctl.stats()["clients"] if c["role"] != "control"]:
                assert logger.poll() is None, "".join(lines)
                assert time.monotonic() < deadline, "can.logger did not connect"
                time.sleep(0.05)
        with HilSimBus("tbus", node="TX") as tx:
            tx.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\xde\xad"))
            tx.send(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x01"))
            while not (any("de ad" in ln for ln in lines) and any("1abcdef0" in ln for ln in lines)):
                assert logger.poll() is None, "".join(lines)
                assert time.monotonic() < deadline, "".join(lines)
                time.sleep(0.05)
    finally:
        logger.send_signal(signal.SIGINT)
        logger.wait(30)
        reader.join(5)
    text = "".join(lines)
    assert "Traceback" not in text, text


def test_cli_server_sigterm_removes_socket(sockdir):
    proc = subprocess.Popen([sys.executable, "-m", "hil_sim", "bus", "-c", "clibus", "--bitrate", "0"],
                            env=subprocess_env(), stderr=subprocess.PIPE)
    path = sockdir / "clibus.sock"
    deadline = time.monotonic() + 30
    while not path.exists():
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    with HilSimBus("clibus", connect_timeout_s=5) as bus:
        assert bus.server_bitrate == 0
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0
    assert not path.exists()
