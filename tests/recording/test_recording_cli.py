"""report, convert and replay commands."""
from __future__ import annotations

import argparse
import json
import time
import uuid

import can
import pytest

from hil_sim import report as report_cmd
from hil_sim import replay as replay_cmd
from hil_sim.recording import Recorder, read_recording
from tools import logconv

from pngcheck import assert_plotted
from recsynth import write_synthetic


def _run(mod, argv):
    p = argparse.ArgumentParser()
    mod.add_arguments(p)
    return mod.run(p.parse_args(argv))


def test_report_table_json_and_plots(synthetic, tmp_path, capsys):
    out = tmp_path / "rep"
    assert _run(report_cmd, [str(synthetic), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "max |beta| [deg]" in text and "3.438" in text and "PASSED" in text
    pngs = sorted(out.glob("*.png"))
    assert {"lat_yaw_rate.png", "long_fx_tracking.png"} <= {x.name for x in pngs}
    for png in pngs:
        assert_plotted(png, min_width=1000)               # a figure with its data drawn
    assert _run(report_cmd, [str(synthetic), "--out", str(out), "--json", "--no-plots"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["passed"] is True and rep["metrics"]["yaw_rate_mse"] == pytest.approx(1e-4)
    assert json.loads((out / "report.json").read_text())["scenario"] == "synthetic-dlc"


def test_report_check_fails_on_criteria(tmp_path, capsys):
    p = write_synthetic(tmp_path / "off.mcap", lat_dev_peak=3.0)
    args = [str(p), "--no-plots", "--out", str(tmp_path)]
    assert _run(report_cmd, args) == 0
    assert "FAILED" in capsys.readouterr().out
    assert _run(report_cmd, args + ["--check"]) == 1


def test_report_bad_file_one_line_exit_2(tmp_path, capsys):
    from hil_sim.cli import main
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a recording\n")
    assert main(["report", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err and "not an MCAP file" in err
    assert main(["report", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_convert_to_candump_log_and_back(synthetic, tmp_path, capsys):
    log = tmp_path / "run.log"
    assert _run(logconv, [str(synthetic), str(log)]) == 0
    rec = read_recording(synthetic)
    msgs = list(can.CanutilsLogReader(str(log)))
    assert len(msgs) == len(rec.frames)
    for m, i in zip(msgs, range(len(msgs))):
        assert m.arbitration_id == rec.frames.id[i] and bytes(m.data) == rec.frames.data[i]
        assert m.timestamp == pytest.approx(rec.frames.t_s[i], abs=1e-6)
        assert m.channel == "eawd0"
    back = tmp_path / "back.mcap"
    assert _run(logconv, [str(log), str(back)]) == 0
    r2 = read_recording(back, require_truth=False)
    assert len(r2.frames) == len(rec.frames) and not r2.messages      # raw only
    assert r2.frames.data == rec.frames.data
    for suffix in (".asc", ".blf"):
        assert _run(logconv, [str(synthetic), str(tmp_path / f"run{suffix}")]) == 0
        assert sum(1 for _ in can.LogReader(str(tmp_path / f"run{suffix}"))) == len(rec.frames)
    capsys.readouterr()
    assert _run(logconv, [str(synthetic), str(tmp_path / "x.unknown")]) == 2
    assert _run(logconv, [str(tmp_path / "nope.log"), str(tmp_path / "y.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "x.unknown" in err[0] and "nope.log" in err[1]


def test_convert_repair(tmp_path, capsys):
    p = tmp_path / "whole.mcap"
    with Recorder(p, chunk_size=1024, decode=False) as rec:
        for k in range(500):
            rec.write_frame(can.Message(timestamp=k * 0.001, arbitration_id=0x10, data=bytes(8)), "A")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[:-300])
    assert _run(logconv, ["--repair", str(cut), str(tmp_path / "fixed.mcap")]) == 0
    assert "recovered" in capsys.readouterr().out
    assert 0 < len(read_recording(tmp_path / "fixed.mcap", require_truth=False).frames) <= 500
    (tmp_path / "t.mcap").write_text("x")
    assert _run(logconv, ["--repair", str(tmp_path / "t.mcap"), str(tmp_path / "u.mcap")]) == 2


def test_replay_onto_virtual_bus(synthetic, capsys):
    ch = f"replay-{uuid.uuid4().hex[:8]}"
    rx = can.Bus(interface="virtual", channel=ch)
    try:
        t0 = time.monotonic()
        rc = _run(replay_cmd, [str(synthetic), "-i", "virtual", "-c", ch, "--rate", "20",
                               "--filter", "201:7FF", "--start", "1.0", "--end", "2.0"])
        wall = time.monotonic() - t0
        assert rc == 0
        got = []
        while (m := rx.recv(timeout=0)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    rec = read_recording(synthetic)
    want = [i for i in range(len(rec.frames)) if rec.frames.id[i] == 0x201
            and 1.0 <= rec.frames.t_s[i] - rec.frames.t_s[0] <= 2.0]
    assert [bytes(m.data) for m in got] == [rec.frames.data[i] for i in want]   # order kept
    ts = [m.timestamp for m in got]
    assert ts == sorted(ts)
    span = rec.frames.t_s[want[-1]] - rec.frames.t_s[want[0]]
    assert wall >= 0.5 * span / 20                       # paced, not dumped (loose bound)
    assert "replayed" in capsys.readouterr().out


def test_replay_log_loops_and_bad_input(synthetic, tmp_path, capsys):
    log = tmp_path / "run.log"
    assert _run(logconv, [str(synthetic), str(log)]) == 0
    ch = f"replay-{uuid.uuid4().hex[:8]}"
    rx = can.Bus(interface="virtual", channel=ch)
    try:
        assert _run(replay_cmd, [str(log), "-i", "virtual", "-c", ch, "--rate", "0", "--loop", "2"]) == 0
        n = 0
        while rx.recv(timeout=0) is not None:
            n += 1
    finally:
        rx.shutdown()
    assert n == 2 * len(read_recording(synthetic).frames)
    capsys.readouterr()
    for argv in ([str(tmp_path / "missing.mcap")], [str(log), "--filter", "zz"],
                 [str(log), "--exclude-sender", "VCU"], [str(synthetic), "--start", "99"]):
        assert _run(replay_cmd, argv + ["-i", "virtual", "-c", ch]) == 2
        err = capsys.readouterr().err.strip()
        assert err and "\n" not in err


def test_sender_exclusion_and_ecu_helpers(tmp_path):
    from hil_sim.core.dbc import load_dbc
    p = tmp_path / "s.mcap"
    with Recorder(p) as rec:
        rec.write_frame(can.Message(timestamp=0.0, arbitration_id=80, data=bytes(6), is_extended_id=False), "MCU_F")
        rec.write_frame(can.Message(timestamp=0.001, arbitration_id=0x201, data=bytes(8), is_extended_id=False), "VCU")
    frames = replay_cmd.select_frames(replay_cmd.load_frames(p), exclude_senders=["vcu"])
    assert [f.msg.arbitration_id for f in frames] == [80]
    inputs, outputs = replay_cmd.ecu_messages(load_dbc(), "MCU_F")
    assert "VCU_AxleReq_F" in inputs and "INV_F_Fb" in inputs and "MCU_F_InvCmd" in outputs
    assert "VCU_AxleReq_R" not in inputs
    r = read_recording(p, require_truth=False)
    seq = list(replay_cmd.iter_recorded_inputs(r, ["MCU_F_InvCmd", "VCU_Lateral"]))
    assert [s[1] for s in seq] == ["MCU_F_InvCmd", "VCU_Lateral"]
