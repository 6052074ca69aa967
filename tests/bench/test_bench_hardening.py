"""Issue 16 items 5 and 7 (bench side): a channel claimed atomically by one bench, a
stop by signal that is prompt at any run length, and bad input refused with one line
and exit 2 (never a traceback).

Timing is never a pass criterion here except one loose upper bound on the stop by
signal (the figure is printed)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from benchrun import no_processes_left, wait_until_running

from hil_sim.core.faults import FaultSpec
from hil_sim.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable


def _channel() -> str:
    return "h" + uuid.uuid4().hex[:8]


def _one_line_exit_2(proc: subprocess.CompletedProcess) -> str:
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(err.splitlines()) == 1, proc.stderr
    return err


# ------------------------------------------------------------------ bad input (item 7)

def _scenario_with(tmp_path: Path, text_from: str, old: str, new: str) -> Path:
    src = (ROOT / "scenarios" / f"{text_from}.toml").read_text()
    assert old in src
    p = tmp_path / "edited.toml"
    p.write_text(src.replace(old, new, 1))
    return p


def _bad_bench_inputs(tmp_path: Path) -> dict:
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    import re

    src = (ROOT / "scenarios" / "launch-high-mu.toml").read_text()
    m = re.search(r"^duration_s\s*=\s*[0-9.]+", src, re.M)
    assert m, "launch-high-mu.toml has a duration_s line"
    huge = _scenario_with(tmp_path, "launch-high-mu", m.group(0), "duration_s = 1e9")
    return {
        "binary-scenario": ["--scenario", str(binary)],
        "delay-ms-nan": ["--fault", "delay:VCU_AxleReq_F@1.0-2.0,ms=nan"],
        "out-not-creatable": ["--out", str(blocker / "sub")],
        "pace-nan": ["--pace", "nan"],
        "pace-huge": ["--pace", "1e12"],
        "mz-ftv-surface-nope": ["--mz-ftv-surface", "nope"],
        "timeout-negative": ["--timeout", "-1"],
        "timeout-nan": ["--timeout", "nan"],
        "scenario-duration-1e9": ["--scenario", str(huge)],
        "duration-1e9": ["--duration", "1e9"],
        "duration-nan": ["--duration", "nan"],
    }


BENCH_CASES = ["binary-scenario", "delay-ms-nan", "out-not-creatable", "pace-nan", "pace-huge",
               "mz-ftv-surface-nope", "timeout-negative", "timeout-nan", "scenario-duration-1e9",
               "duration-1e9", "duration-nan"]


@pytest.mark.parametrize("case", BENCH_CASES)
def test_bad_bench_input_is_one_line_and_exit_2(tmp_path, case):
    args = _bad_bench_inputs(tmp_path)[case]
    channel = _channel()
    argv = [PY, "-m", "hil_sim", "bench", "--quiet", "--no-plots", "-c", channel, "--duration", "1"]
    if "--out" not in args:
        argv += ["--out", str(tmp_path / "run")]
    if case.startswith("duration"):
        argv.remove("--duration")
        argv.remove("1")
    proc = subprocess.run(argv + args, capture_output=True, text=True, cwd=ROOT, timeout=120)
    err = _one_line_exit_2(proc)
    assert err.startswith("hil-sim bench: ")
    assert not (tmp_path / "run" / "recording.mcap").exists()     # refused before anything ran
    assert no_processes_left(channel)


def _dbc_text() -> str:
    return (ROOT / "dbc" / "eawd.dbc").read_text()


def _cut_mid_line(text: str, frac: float) -> str:
    """``text`` cut in the middle of the line at ``frac`` of it: inside a statement (a cut
    right after a whole line leaves a shorter, complete DBC that no check can tell)."""
    c = int(len(text) * frac)
    start = text.rfind("\n", 0, c) + 1
    end = text.find("\n", c)
    end = len(text) if end < 0 else end
    return text[: start + (end - start) // 2]


def _bad_dbcs(tmp_path: Path) -> dict:
    text = _dbc_text()
    out = {}
    for frac in (0.1, 0.3, 0.875, 0.975):        # cut inside a statement: cantools alone loads these
        p = tmp_path / f"cut-{frac}.dbc"
        p.write_text(_cut_mid_line(text, frac))
        out[f"truncated-{frac}"] = p
    g = tmp_path / "garbage.dbc"
    g.write_text("garbage\n")
    out["garbage"] = g
    b = tmp_path / "binary.dbc"
    b.write_bytes(b"\x00\x01\x02\xff" * 64)
    out["binary"] = b
    out["missing"] = tmp_path / "no-such.dbc"
    return out


@pytest.mark.parametrize("case", ["truncated-0.1", "truncated-0.3", "truncated-0.875", "truncated-0.975",
                                  "garbage", "binary", "missing"])
@pytest.mark.parametrize("e2e", [False, True])
def test_send_reads_and_refuses_a_bad_dbc(tmp_path, case, e2e):
    dbc = _bad_dbcs(tmp_path)[case]
    channel = _channel()
    argv = [PY, "-m", "hil_sim", "send", "050#00101027E803", "--dbc", str(dbc), "-c", channel]
    proc = subprocess.run(argv + (["--e2e"] if e2e else []), capture_output=True, text=True, cwd=ROOT,
                          timeout=60)
    err = _one_line_exit_2(proc)
    assert "DBC" in err and str(dbc) in err


@pytest.mark.parametrize("frac", [0.1, 0.3, 0.875, 0.975])
def test_the_dbc_loader_refuses_a_truncated_file(tmp_path, frac):
    from hil_sim.core.dbc import DbcError, load_dbc

    text = _dbc_text()
    p = tmp_path / "cut.dbc"
    p.write_text(_cut_mid_line(text, frac))
    with pytest.raises(DbcError, match="truncated"):
        load_dbc(str(p))
    whole = tmp_path / "whole.dbc"
    whole.write_text(text)
    assert len(load_dbc(str(whole)).messages) == len(load_dbc().messages)    # the complete file loads


def test_a_binary_scenario_file_is_one_line(tmp_path):
    from hil_sim.scenario import ScenarioError, load_scenario

    p = tmp_path / "b.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(p)


# ------------------------------------------------------------- channel claim (item 5)

def test_two_benches_started_at_once_on_one_channel_one_runs_the_other_exits_3(tmp_path):
    channel = _channel()
    own = {"a": "drop:VCU_AxleReq_F@0.5-0.8", "b": "delay:IMU_Data@0.5-0.8,ms=5"}
    argvs = {k: [PY, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu", "--duration", "1.5",
                 "--quiet", "--no-plots", "-c", channel, "--out", str(tmp_path / k), "--fault", f,
                 "--timeout", "900"]
             for k, f in own.items()}
    procs = {k: subprocess.Popen(a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
             for k, a in argvs.items()}                       # the same instant, as near as two forks get
    res = {k: p.communicate(timeout=1000) for k, p in procs.items()}
    codes = {k: p.returncode for k, p in procs.items()}
    losers = [k for k, c in codes.items() if c == 3]
    winners = [k for k, c in codes.items() if c in (0, 1)]
    assert len(losers) == 1 and len(winners) == 1, (codes, res)
    loser, winner = losers[0], winners[0]
    err = res[loser][1].strip()
    assert len(err.splitlines()) == 1 and "is in use" in err, err
    assert not (tmp_path / loser / "recording.mcap").exists()
    summary = json.loads((tmp_path / winner / "summary.json").read_text())
    assert summary["faults"] == [FaultSpec.parse(own[winner]).format()]     # its own fault only
    rec = read_recording(tmp_path / winner / "recording.mcap")
    assert [f["kind"] for f in rec.meta["faults"]] == [own[winner].split(":")[0]]
    nodes = set(rec.frames.process)
    assert "FAULTS" not in nodes
    bus_log = (tmp_path / winner / "logs" / "bus.log").read_text()
    assert own[loser].split(":")[0] + ":" not in bus_log          # the loser's fault never reached the server
    assert no_processes_left(channel)


def test_a_claimed_channel_refuses_a_second_claim(tmp_path):
    from hil_sim.bench.claim import ChannelBusy, ChannelClaim

    channel = _channel()
    with ChannelClaim("hilsim", channel):
        with pytest.raises(ChannelBusy, match="is in use"):
            ChannelClaim("hilsim", channel).acquire()
        other = ChannelClaim("hilsim", channel + "x").acquire()     # another channel: free
        other.release()
    ChannelClaim("hilsim", channel).acquire().release()             # released with the first


# ------------------------------------------------------------------ stop by signal (item 5)

@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_after_a_long_simulation_stops_promptly_with_summary_and_recording(tmp_path, sig):
    channel = _channel()
    out = tmp_path / "long"
    argv = [PY, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu", "--duration", "600",
            "--quiet", "--no-plots", "-c", channel, "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    # a long run's worth of frames; the recording trails the server's clock by the frames in flight
    wait_until_running(channel, time.monotonic() + 900, min_time_s=20.5)
    t0 = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    stop_s = time.monotonic() - t0
    print(f"\n{sig.name} stop after the simulation passed 20 s: {stop_s:.2f} s (issue 16 asks < 2 s)")
    assert proc.returncode == 4, err
    assert f"stopped (signal {sig.name})" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped"] == "signal" and summary["signal"] == sig.name
    assert summary["passed"] is False and summary["sim_time_s"] >= 20.0
    rec = read_recording(out / "recording.mcap")                 # footer and CRCs: a finished MCAP
    assert rec.sim_time_s >= 20.0 and len(rec.frames) > 1000
    assert rec.recorder_stats.get("undecoded_frames", 0) > 0      # decoding left to the reader ...
    assert "VCU_AxleReq_F" in rec.messages and rec.messages["VCU_AxleReq_F"].n > 1000   # ... which does it
    assert no_processes_left(channel)
    assert stop_s < 10.0                                         # loose bound; the figure is printed


def test_lazily_decoded_topics_equal_the_ones_the_recorder_writes(tmp_path):
    """A recorder closed without its deferred decoding (a stop by signal): the reader
    decodes the raw frames into the same tables as a normal close writes."""
    import can

    from hil_sim.core.dbc import load_dbc
    from hil_sim.recording import Recorder

    db = load_dbc()
    frames = []
    for i, m in enumerate(db.messages * 5):
        data = bytes((i * 7 + k) & 0xFF for k in range(m.length))
        frames.append(can.Message(timestamp=0.001 * i, arbitration_id=m.frame_id,
                                  is_extended_id=m.is_extended_frame, data=data))
    tabs = {}
    for mode, full in (("full", True), ("lazy", False)):
        path = tmp_path / f"{mode}.mcap"
        rec = Recorder(path, db, decode="deferred")
        for f in frames:
            rec.write_frame(f, sender="T")
        rec.write_side("/plant/truth", 0.0, {"t_s": 0.0, "beta_rad": 0.0})
        rec.close(decode_deferred=full)
        tabs[mode] = read_recording(path).messages
    assert sorted(tabs["full"]) == sorted(tabs["lazy"]) and tabs["full"]
    for name, full in tabs["full"].items():
        lazy = tabs["lazy"][name]
        assert sorted(full) == sorted(lazy), name
        for col in full:
            assert list(map(repr, full[col])) == list(map(repr, lazy[col])), (name, col)


def test_no_stale_claim_after_a_killed_bench(tmp_path):
    """The claim is a lock of the process: a bench killed with SIGKILL leaves none."""
    channel = _channel()
    code = ("import sys, time; from hil_sim.bench.claim import ChannelClaim; "
            f"ChannelClaim('hilsim', {channel!r}).acquire(); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([PY, "-c", code], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert holder.stdout.readline().strip() == "held"
        from hil_sim.bench.claim import ChannelBusy, ChannelClaim

        with pytest.raises(ChannelBusy, match=f"pid {holder.pid}"):
            ChannelClaim("hilsim", channel).acquire()
    finally:
        holder.kill()
        holder.wait(10)
    ChannelClaim("hilsim", channel).acquire().release()
