"""The tools against the hilsim virtual bus and stock tools: python-can's
logger and log reader, cantools' decode CLI. Each test runs its own bus
server on a unique channel (wall clock) and the tools as subprocesses."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import can

from hil_sim.core.dbc import dbc_path

from tools_testlib import REPO, default_sigint, hil_sim_cmd, run_cli, wait_for_client

E2E_CMD = "050#00101027E803"          # MCU_F_InvCmd: InvMode Torque, 100 Nm, 1 Nm


def start(args, env, **kw) -> subprocess.Popen:
    return subprocess.Popen(args, env=env, cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=default_sigint, **kw)


def finish(proc: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"{proc.args} did not finish: {out}\n{err}")
    return proc.returncode, out, err


def send(ch, env, *argv):
    r = run_cli("send", "-c", ch, *argv, env=env)
    assert r.returncode == 0, r.stderr
    return r


def test_can_logger_captures_what_send_sent(hilsim, tmp_path):
    ch, env, server = hilsim
    log = tmp_path / "capture.log"
    logger = start([sys.executable, "-m", "can.logger", "-i", "hilsim", "-c", ch, "-f", str(log)], env)
    try:
        wait_for_client(server, logger.pid)
        send(ch, env, "123#DEADBEEF")
        send(ch, env, "1F334455#11")
        send(ch, env, "123#R4")
        send(ch, env, E2E_CMD, "--e2e", "--count", "2", "--interval", "0.01")
        wait_for_client(server, logger.pid, rx_frames=5)
    finally:
        logger.send_signal(signal.SIGINT)
        finish(logger)
    frames = list(can.CanutilsLogReader(str(log)))
    # (python-can's log writer drops the DLC of remote frames: "123#R", so it is not compared)
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, 0 if m.is_remote_frame else m.dlc)
            for m in frames] == [
        (0x123, False, False, 4), (0x1F334455, True, False, 1), (0x123, False, True, 0),
        (0x050, False, False, 6), (0x050, False, False, 6)]
    assert bytes(frames[0].data) == b"\xde\xad\xbe\xef"
    from hil_sim.core.e2e import E2eChecker, E2eStatus
    checker = E2eChecker(80, max_delta_counter=1)
    assert [checker.check(bytes(m.data)) for m in frames[3:]] == [E2eStatus.INITIAL, E2eStatus.OK]


def test_dump_log_format_reads_back_and_decodes_with_cantools(hilsim, tmp_path):
    ch, env, server = hilsim
    dump = start(hil_sim_cmd("dump", "-L", "-c", ch, "-n", "4"), env)
    wait_for_client(server, dump.pid)
    send(ch, env, E2E_CMD, "--e2e")
    send(ch, env, "1F334455#11.22")
    send(ch, env, "123#R4")
    send(ch, env, "080#0000E803" + "0000" * 2)          # IMU_Data, Ax = 1.0 m/s^2 (E2E ignored here)
    rc, out, err = finish(dump)
    assert rc == 0, err
    lines = out.splitlines()
    assert len(lines) == 4
    assert lines[0].startswith("(") and lines[0].endswith(f") {ch} 050#" + lines[0][-12:])
    assert lines[1].endswith(f" {ch} 1F334455#1122") and lines[2].endswith(f" {ch} 123#R4")
    log = tmp_path / "dump.log"
    log.write_text(out)
    back = list(can.CanutilsLogReader(str(log)))
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in back] == [
        (0x050, False, False), (0x1F334455, True, False), (0x123, False, True), (0x080, False, False)]
    assert bytes(back[1].data) == b"\x11\x22" and back[2].dlc == 4
    assert back[0].timestamp <= back[1].timestamp <= back[3].timestamp
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(dbc_path())], input=out,
                             capture_output=True, text=True, timeout=60)
    assert decoded.returncode == 0, decoded.stderr
    text = decoded.stdout
    assert "MCU_F_InvCmd(" in text and "TracTorqueCmd: 100.0 Nm" in text and "InvMode: Torque" in text
    assert "IMU_Data(" in text and "Ax: 1.0 m/s^2" in text


def test_dump_filters_count_and_timestamps(hilsim):
    ch, env, server = hilsim
    dump = start(hil_sim_cmd("dump", "-c", ch, "-t", "z", "-n", "2", "050:7FF,1F334455:1FFFFFFF"), env)
    wait_for_client(server, dump.pid)
    bus = can.Bus(interface="hilsim", channel=ch, node="test-tx")
    seen = can.Bus(interface="hilsim", channel=ch, node="test-rx")
    try:
        for m in (can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"),
                  can.Message(arbitration_id=0x050, is_extended_id=False, data=b"\x02"),
                  can.Message(arbitration_id=0x051, is_extended_id=False, data=b"\x03"),
                  can.Message(arbitration_id=0x1F334455, is_extended_id=True, data=b"\x04"),
                  can.Message(arbitration_id=0x050, is_extended_id=False, data=b"\x05")):
            bus.send(m)
            # one at a time: the next is sent once this one is on the bus (queued together, 050
            # would win arbitration), however late the server runs
            got = seen.recv(10.0)
            assert got is not None and got.arbitration_id == m.arbitration_id
        rc, out, err = finish(dump)
    finally:
        bus.shutdown()
        seen.shutdown()
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0] == f" (000.000000)  {ch}  050   [1]  02"
    assert lines[1].startswith(" (000.0") and lines[1].endswith(f"  {ch}  1F334455   [1]  04")
    assert len(lines) == 2


def test_dump_decode_flags_a_corrupted_crc(hilsim):
    ch, env, server = hilsim
    dump = start(hil_sim_cmd("dump", "-c", ch, "-n", "3", "--decode"), env)
    wait_for_client(server, dump.pid)
    send(ch, env, E2E_CMD, "--e2e", "--count", "2", "--interval", "0.005")   # counters 0, 1 valid
    send(ch, env, "050#FF121027E803")                                       # counter 2, CRC wrong
    rc, out, err = finish(dump)
    assert rc == 0, err
    decoded = [line for line in out.splitlines() if line.startswith("    MCU_F_InvCmd: ")]
    assert len(decoded) == 3
    assert all("InvMode=Torque, TracTorqueCmd=100.00 Nm, TvTorqueCmd=1.000 Nm" in d for d in decoded)
    errors = [line for line in out.splitlines() if "*** E2E" in line]
    assert len(errors) == 1 and errors[0].startswith("    *** E2E ERROR MCU_F_InvCmd: CRC mismatch: byte 0 is 0xFF")


def test_send_malformed_frames_exit_2(hilsim):
    ch, env, _ = hilsim
    for frame in ("12#34", "123#ABC", "123#R9", "XYZ#00", "123#11223344556677889"):
        r = run_cli("send", "-c", ch, frame, env=env)
        assert r.returncode == 2
        assert r.stderr.startswith(f"hil-sim send: bad frame '{frame}'") and r.stderr.count("\n") == 1


def test_dump_and_send_without_a_server_exit_2(hilsim):
    ch, env, _ = hilsim
    for cmd in (("dump", "-c", ch + "x"), ("send", "-c", ch + "x", "123#00")):
        r = run_cli(*cmd, env=env)
        assert r.returncode == 2, r
        assert "no hilsim bus server" in r.stderr and r.stderr.count("\n") == 1


def test_dump_ends_cleanly_when_the_bus_goes_away_and_on_ctrl_c(hilsim):
    ch, env, server = hilsim
    dump = start(hil_sim_cmd("dump", "-c", ch), env)
    wait_for_client(server, dump.pid)
    dump.send_signal(signal.SIGINT)
    rc, out, err = finish(dump)
    assert rc == 4 and err == "hil-sim dump: stopped (SIGINT)\n" and out == ""     # stopped by signal
    dump = start(hil_sim_cmd("dump", "-c", ch), env)
    wait_for_client(server, dump.pid)
    server.stop()
    rc, out, err = finish(dump)
    assert rc == 3                                   # the tool could not carry on
    assert err.startswith(f"hil-sim dump: bus '{ch}' went away") and err.count("\n") == 1


def test_stats_on_the_bench_bus(hilsim):
    ch, env, server = hilsim
    stats = start(hil_sim_cmd("stats", "-c", ch, "--duration", "1.2", "--interval", "0.5"), env)
    wait_for_client(server, stats.pid)
    bus = can.Bus(interface="hilsim", channel=ch, node="test-tx")
    try:
        t_end = time.monotonic() + 1.5
        k = 0
        while time.monotonic() < t_end and stats.poll() is None:
            bus.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=bytes(8)))
            k += 1
            time.sleep(0.01)
        rc, out, err = finish(stats)
    finally:
        bus.shutdown()
    assert rc == 0, err
    assert out.count(f"{ch}@500000") >= 3
    assert "IMU_Data" in out and "summary of the run" in out
