"""`hil-sim inject` against an in-process bus server: exit codes, medium faults on the
server, process/plant faults on the /faults side channel, pause refused on the virtual clock."""
from __future__ import annotations

import shutil
import tempfile

import pytest

from hil_sim.bus.client import HilSimBus
from hil_sim.bus.control import Control
from hil_sim.bus.server import BusServer
from hil_sim.cli import main
from hil_sim.core.dbc import load_dbc

CH = "tinj"


@pytest.fixture
def server(monkeypatch):
    d = tempfile.mkdtemp(prefix="hs", dir="/tmp")          # short Unix socket paths
    monkeypatch.setenv("HILSIM_SOCKET_DIR", d)
    db = load_dbc()
    s = BusServer(channel=CH, clock="virtual", name_to_id={m.name: m.frame_id for m in db.messages}).start_thread()
    yield s
    s.stop()
    shutil.rmtree(d, ignore_errors=True)


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_bad_spec_and_nothing_to_do_exit_2(server, capsys):
    assert main(["inject", "-c", CH, "explode:IMU_Data"]) == 2
    assert "unknown kind" in _one_line(capsys.readouterr().err)
    assert main(["inject", "-c", CH]) == 2
    assert "nothing to do" in _one_line(capsys.readouterr().err)


def test_no_server_exits_2_with_one_line(capsys, monkeypatch):
    monkeypatch.setenv("HILSIM_SOCKET_DIR", tempfile.mkdtemp(prefix="hs", dir="/tmp"))
    assert main(["inject", "-c", "nobody-here", "drop:VCU_AxleReq_F@1"]) == 2    # cannot be reached
    assert "no hilsim bus server" in _one_line(capsys.readouterr().err)


def test_medium_faults_reach_the_server_list_and_clear(server, capsys):
    assert main(["inject", "-c", CH, "drop:VCU_AxleReq_F@2.0-2.5"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("injected drop:VCU_AxleReq_F@2-2.5") and out.rstrip().endswith("-> bus server")
    with Control(CH) as ctl:
        faults = ctl.stats()["faults"]
    assert len(faults) == 1 and "VCU_AxleReq_F" in faults[0]["fault"]
    assert main(["inject", "-c", CH, "delay:IMU_Data@3.0,ms=15", "--list"]) == 0
    out = capsys.readouterr().out
    assert "VCU_AxleReq_F" in out and "IMU_Data" in out                # added to, not replaced
    assert main(["inject", "-c", CH, "--clear"]) == 0
    assert "no medium faults active" in capsys.readouterr().out
    with Control(CH) as ctl:
        assert ctl.stats()["faults"] == []


def test_process_and_plant_faults_go_to_the_side_channel(server, capsys):
    mon = HilSimBus(CH, node="REC", monitor=True, lossless=True)
    try:
        assert main(["inject", "-c", CH, "kill:mcu-rear@6", "stuck:yaw_rate@3.0"]) == 0
        out = capsys.readouterr().out
        assert "-> supervisor" in out and "-> plant" in out
        rec = mon.recv_side(2.0)
        while rec is not None and rec[0] != "/faults":               # /events: clients connecting
            rec = mon.recv_side(2.0)
        assert rec is not None
        kinds = sorted((f["kind"], f["target"]) for f in rec[2]["faults"])
        assert kinds == [("kill", "mcu-rear"), ("stuck", "yaw_rate")]
    finally:
        mon.shutdown()


def test_pause_is_refused_on_the_virtual_clock(server, capsys):
    assert main(["inject", "-c", CH, "pause:vcu@2.0-2.3"]) == 2
    assert "needs --clock wall" in _one_line(capsys.readouterr().err)
