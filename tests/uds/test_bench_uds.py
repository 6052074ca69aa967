"""UDS against a running bench on the virtual clock (issue 13 "done when"), and on the wall clock.

One bench per module: dlc-high-mu paced at real time, a 0.5 s drop of VCU_AxleReq_F at 2.0 s
(U0100 at MCU_F), a 0.3 s drop of VCU_AxleReq_R at 1.0 s and a restart of the MCU_R process at
3.0 s (its fault memory must come back from the NVM file). udsoncan is the client; `hil-sim diag`
is checked against the same bench. The bench is stopped with SIGTERM once the checks are done,
so nothing here depends on how a run ends (issue 11: shutdown DTCs).
"""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import isotp
import pytest
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

from hil_sim.cli import main
from tools.uds_tester import NoResponse, Tester, TesterError, scan

pytestmark = pytest.mark.slow

CH = f"tuds{os.getpid() % 10000}"
U0100 = 0xC10000


class _Ascii(udsoncan.DidCodec):
    def __init__(self, n):
        self.n = n

    def decode(self, payload):
        return bytes(payload).decode("ascii").rstrip()

    def __len__(self):
        return self.n


def _start_bench(out: Path, channel: str, extra: list[str]) -> subprocess.Popen:
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", "dlc-high-mu", "--quiet", "--no-plots",
            "-c", channel, "--out", str(out)] + extra
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


def _wait_until(pred, timeout_s: float, what: str, proc: subprocess.Popen):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"bench exited ({proc.returncode}) while waiting for {what}: "
                        f"{proc.stdout.read().decode(errors='replace')[-2000:]}")
        try:
            value = pred()
            if value:
                return value
        except (NoResponse, TesterError) as exc:      # not up yet
            last = exc
        time.sleep(0.3)
    pytest.fail(f"timed out waiting for {what} ({last})")


def _wait_for_traffic(channel: str, proc: subprocess.Popen, timeout_s: float = 240.0) -> None:
    """Listen (send nothing) until the bench's clock runs: a tester frame sent while the bus
    server still holds time 0 for its participants would shift the start (bus server)."""
    def heard():
        try:
            bus = can.Bus(interface="hilsim", channel=channel, node="WATCH", connect_timeout_s=0.2)
        except can.CanError:
            return False
        try:
            return bus.recv(1.0) is not None
        finally:
            bus.shutdown()
    _wait_until(heard, timeout_s, f"traffic on {channel}", proc)


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
    return out.decode(errors="replace")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("uds-bench")
    proc = _start_bench(out, CH, ["--pace", "1.0", "--duration", "120",
                                  "--fault", "drop:VCU_AxleReq_F@2.0-2.5",
                                  "--fault", "drop:VCU_AxleReq_R@1.0-1.3",
                                  "--fault", "restart:mcu-rear@3.0"])

    def u0100_over_at_mcu_f():
        with Tester("mcu-front", channel=CH, timeout_s=2.0) as t:
            rows = [r for r in t.read_dtcs(details=False) if r["code"] == "U0100"]
            return rows and not rows[0]["status"] & 0x01      # seen and the drop is over
    try:
        _wait_for_traffic(CH, proc)
        _wait_until(u0100_over_at_mcu_f, 120.0, "U0100 at MCU_F after the drop", proc)
        # the restart at 3.0 s holds the virtual clock until the new MCU_R has joined: wait for it
        log = out / "logs" / "mcu-rear.log"
        _wait_until(lambda: log.read_text().count("MCU_R up on") == 2, 120.0, "MCU_R restarted", proc)
        _wait_until(lambda: _answers("mcu-rear"), 60.0, "MCU_R answering after its restart", proc)
        yield {"out": out, "proc": proc}
    finally:
        log = _stop(proc)
        (out / "bench-stdout.txt").write_text(log)


def _answers(ecu: str, channel: str = CH) -> bool:
    with Tester(ecu, channel=channel, timeout_s=2.0) as t:
        t.tester_present()
        return True


def _udsoncan_client(bus, req_id, resp_id) -> Client:
    stack = isotp.CanStack(bus, address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=req_id,
                                                      rxid=resp_id),
                           params={"tx_padding": 0xAA, "blocksize": 0, "stmin": 0})
    config = dict(udsoncan.configs.default_client_config)
    config.update({"data_identifiers": {0xF190: _Ascii(17), 0xF189: _Ascii(8)}, "p2_timeout": 2.0,
                   "use_server_timing": False, "p2_star_timeout": 6.0, "request_timeout": 10.0})
    return Client(PythonIsoTpConnection(stack), config=config)


def test_done_when_udsoncan_session_ids_u0100_status_clear_unknown_service(bench, capsys):
    # hil-sim diag shows U0100 with its status bits first
    assert main(["diag", "-c", CH, "--ecu", "mcu-front", "read-dtc", "--json", "--timeout", "2"]) == 0
    shown = json.loads(capsys.readouterr().out)
    row = next(r for r in shown["dtcs"] if r["code"] == "U0100")
    assert row["dtc"] == "0xC10000" and row["status"] == 0x2E and row["occurrences"] == 1
    assert 2.0 <= row["first_s"] <= 2.1            # the drop starts at 2.0 s; 3 cycles of 10 ms

    bus = can.Bus(interface="hilsim", channel=CH, node="TESTER",
                  can_filters=[{"can_id": 0x7E9, "can_mask": 0x7FF, "extended": False}])
    try:
        with _udsoncan_client(bus, 0x7E1, 0x7E9) as client:
            client.change_session(udsoncan.services.DiagnosticSessionControl.Session.extendedDiagnosticSession)
            values = client.read_data_by_identifier([0xF190, 0xF189]).service_data.values
            assert values[0xF190] == "WEAWDSIM0PLY00001" and len(values[0xF190]) == 17
            assert values[0xF189][0].isdigit()
            dtcs = {d.id: d.status for d in client.get_dtc_by_status_mask(0xFF).service_data.dtcs}
            st = dtcs[U0100]
            assert not st.test_failed and st.test_failed_this_operation_cycle and st.pending
            assert st.confirmed and not st.test_not_completed_since_last_clear
            assert st.test_failed_since_last_clear and not st.test_not_completed_this_operation_cycle
            assert not st.warning_indicator_requested
            client.clear_dtc(0xFFFFFF)                  # 0x78 (NVM erase) then 0x54
            after = [d.id for d in client.get_dtc_by_status_mask(0x2F).service_data.dtcs]
            assert U0100 not in after
            # an unknown service: 7F BA 11
            client.conn.send(bytes([0xBA, 0x01]))
            assert client.conn.wait_frame(timeout=2.0) == bytes([0x7F, 0xBA, 0x11])
    finally:
        bus.shutdown()
    assert main(["diag", "-c", CH, "--ecu", "mcu-front", "read-dtc", "--timeout", "2"]) == 0
    assert "no DTC matches" in capsys.readouterr().out
    assert main(["diag", "-c", CH, "--ecu", "mcu-front", "raw", "BA01", "--timeout", "2"]) == 1
    assert "7F BA 11" in capsys.readouterr().out
    assert main(["diag", "-c", CH, "--ecu", "vcu", "read-did", "F190", "F189", "0102", "--timeout", "2"]) == 0
    out = capsys.readouterr().out
    assert "WEAWDSIM0PLY00001" in out and "VehicleSpeedEstimate" in out and "m/s" in out


def test_fault_memory_survives_a_process_restart(bench):
    log = (bench["out"] / "logs" / "mcu-rear.log").read_text()
    assert log.count("--- start:") == 2, "the restart fault did not restart MCU_R"
    with Tester("mcu-rear", channel=CH, timeout_s=2.0) as t:
        def tested_this_cycle():          # the new process's monitors have run (after its grace)
            rows = [r for r in t.read_dtcs() if r["code"] == "U0100"]
            return rows[0] if rows and not rows[0]["status"] & 0x40 else None
        row = _wait_until(tested_this_cycle, 60.0, "U0100 tested in MCU_R's new cycle", bench["proc"])
    # failed in the first process's operation cycle (1.0-1.3 s), kept through the restart
    assert row["occurrences"] == 1 and 1.0 <= row["first_s"] <= 1.1
    assert row["status"] == 0x2C              # pending, confirmed, failed since clear; not this cycle
    nvm = json.loads((bench["out"] / "nvm" / "MCU_R.json").read_text())
    assert nvm["sections"]["dtcs"]["U0100"]["count"] == 1


def test_ecu_reset_keeps_fault_memory_and_the_ecu_runs_on(bench):
    nvm_path = bench["out"] / "nvm" / "MCU_R.json"
    cycles = json.loads(nvm_path.read_text())["sections"]["operation_cycles"]
    with Tester("mcu-rear", channel=CH, timeout_s=2.0) as t:
        t.reset()
    with Tester("mcu-rear", channel=CH, timeout_s=2.0) as t:
        mode = _wait_until(lambda: t.read_dids([0x0201])[0x0201] == 1 and "normal", 60.0,
                           "MCU_R in normal mode after the reset", bench["proc"])
        assert mode == "normal"
        row = next(r for r in t.read_dtcs() if r["code"] == "U0100")
        assert row["occurrences"] == 1 and row["status"] & 0x08
    assert json.loads(nvm_path.read_text())["sections"]["operation_cycles"] == cycles + 1
    assert "after ECU reset 1" in (bench["out"] / "logs" / "mcu-rear.log").read_text()


def test_scan_finds_every_ecu_and_bus_fuzz_leaves_them_running(bench, capsys):
    assert [f["node"] for f in scan(channel=CH, timeout_s=2.0)] == ["VCU", "MCU_F", "MCU_R"]
    assert main(["diag", "-c", CH, "scan", "--json", "--timeout", "2"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 3
    rng = random.Random(13)
    bus = can.Bus(interface="hilsim", channel=CH, node="FUZZ")
    try:
        for _ in range(600):                     # malformed and random ISO-TP on the real bus
            bus.send(can.Message(arbitration_id=rng.choice((0x7DF, 0x7E0, 0x7E1, 0x7E2)), is_extended_id=False,
                                 data=bytes(rng.randrange(256) for _ in range(rng.randint(0, 8)))))
            if rng.random() < 0.05:
                time.sleep(0.01)
    finally:
        bus.shutdown()
    time.sleep(1.0)
    for ecu in ("vcu", "mcu-front", "mcu-rear"):
        with Tester(ecu, channel=CH, timeout_s=2.0) as t:
            t.tester_present()
            assert t.read_dids([0xF190])[0xF190] == "WEAWDSIM0PLY00001"
    assert bench["proc"].poll() is None


def test_no_answer_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    from hil_sim.bus.server import BusServer

    d = tempfile.mkdtemp(prefix="tud", dir="/tmp")          # short Unix socket paths
    monkeypatch.setenv("HILSIM_SOCKET_DIR", d)
    server = BusServer(channel="lonely", clock="wall").start_thread()
    try:
        t0 = time.monotonic()
        assert main(["diag", "-c", "lonely", "--ecu", "vcu", "read-dtc", "--timeout", "0.5"]) == 2
        assert main(["diag", "-c", "lonely", "scan", "--timeout", "0.5"]) == 2
        assert time.monotonic() - t0 < 20.0
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 2 and "did not answer" in err[0] and "no ECU answered" in err[1]
    finally:
        server.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert main(["diag", "-c", "nobody", "--ecu", "vcu", "read-dtc"]) == 2
    assert "no hilsim bus server" in capsys.readouterr().err
    assert main(["diag", "--ecu", "vcu", "read-did", "XYZ"]) == 2
    assert main(["diag", "read-dtc"]) == 2


def test_wall_clock_bench_answers(tmp_path):
    ch = CH + "w"
    proc = _start_bench(tmp_path / "wall", ch, ["--clock", "wall", "--duration", "60"])
    try:
        _wait_for_traffic(ch, proc)
        found = _wait_until(lambda: len(scan(channel=ch, timeout_s=1.0)) == 3, 120.0, "three ECUs", proc)
        assert found
        with Tester("vcu", channel=ch, timeout_s=1.0) as t:
            assert t.session("extended")["p2_server_ms"] == 50
            assert t.read_dids([0xF190, 0xF187]) == {0xF190: "WEAWDSIM0PLY00001", 0xF187: "EAWD-VCU-1300"}
            assert isinstance(t.read_dtcs(), list)
    finally:
        _stop(proc)
