"""Process replay (openpilot style): each ECU run against the recorded inputs of a
virtual-clock bench run with a medium fault reproduces its recorded outputs bit for bit (the
frames the bus dropped are missing in the recording, not differences), and a changed
calibration is caught as a difference (exit 1). A wall-clock recording whose nodes came up late
is replayed from where the ECU started (`hil_sim.replay_wall`). Rest-bus simulation (`hil-sim restbus`):
live ECUs against the replayed rest of the network reproduce the run's whole raw trace."""
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu",
                           "--duration", "1.5", "--out", str(out), "--quiet", "--no-plots",
                           "--fault", "drop:VCU_AxleReq_F@0.6-0.8",
                           "-c", "r" + uuid.uuid4().hex[:8]], capture_output=True, text=True, cwd=ROOT,
                          timeout=240)
    assert proc.returncode in (0, 1), proc.stderr      # 1: the launch criteria fail under the fault
    return out / "recording.mcap"


def replay(path, *args):
    return subprocess.run([sys.executable, "-m", "hil_sim", "replay", str(path), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)


@pytest.mark.parametrize("ecu", ["vcu", "mcu-front", "mcu-rear"])
def test_replayed_ecu_outputs_equal_the_recording(recording, ecu):
    proc = replay(recording, "--ecu", ecu)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "outputs identical to the recording" in proc.stdout


@pytest.fixture(scope="module")
def rx_error_recording(tmp_path_factory):
    """A run whose ECUs see CRC/counter errors (corrupt) and late frames (delay): the RX
    reactions the bench ECU had (`ecu.common.process.rx_settings`) must come out of replay too."""
    out = tmp_path_factory.mktemp("replay-rx") / "run"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu",
                           "--duration", "1.5", "--out", str(out), "--quiet", "--no-plots", "--in-process",
                           "--fault", "corrupt:VCU_AxleReq_F@0.6-0.65",
                           "--fault", "delay:ESC_WheelSpeeds_F@0.8-1.1,ms=25",
                           "-c", "rx" + uuid.uuid4().hex[:8]], capture_output=True, text=True, cwd=ROOT,
                          timeout=240)
    assert proc.returncode in (0, 1), proc.stderr
    return out / "recording.mcap"


@pytest.mark.parametrize("ecu", ["vcu", "mcu-front"])
def test_replay_reproduces_the_ecus_reactions_to_rx_errors_and_late_frames(rx_error_recording, ecu):
    # before: replay's runtime had the default debounce of 2 errors and no data-age limit, so
    # the MCU's first-bad-frame reaction and the VCU's stale-ESC reaction were differences
    proc = replay(rx_error_recording, "--ecu", ecu)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "outputs identical to the recording" in proc.stdout


def test_the_fault_is_in_the_recording_and_not_a_difference(recording):
    proc = replay(recording, "--ecu", "vcu")
    row = next(ln for ln in proc.stdout.splitlines() if "VCU_AxleReq_F" in ln)
    cells = [c.strip() for c in row.split("\u2502") if c.strip()]
    recorded, replayed, under_fault = int(cells[1]), int(cells[2]), int(cells[6])
    assert replayed - recorded == 20 and under_fault >= 20          # 200 ms of a 10 ms message dropped


def _trace(path):
    from hil_sim.recording import read_recording

    f = read_recording(path, require_truth=False).frames
    return [(round(float(f.t_s[i]) * 1e9), int(f.id[i]), bytes(f.data[i])) for i in range(len(f))]


def test_restbus_with_live_ecus_reproduces_the_whole_trace(recording, tmp_path):
    out = tmp_path / "rb"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "restbus", str(recording), "--live", "vcu,mcu-front",
                           "--out", str(out), "-c", "rb" + uuid.uuid4().hex[:8]],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "outputs identical to the recording" in proc.stdout
    assert "faults applied again: drop:VCU_AxleReq_F" in proc.stdout
    # every frame at its recorded virtual time: the live ones and the replayed ones
    assert _trace(out / "recording.mcap") == _trace(recording)
    from hil_sim.recording import read_recording

    fr = read_recording(out / "recording.mcap", require_truth=False).frames
    senders = dict(zip(fr.sender, fr.process))
    assert senders["VCU"] == "VCU" and senders["IMU"] == "REPLAY" and senders["MCU_R"] == "REPLAY"


def test_restbus_with_a_silent_node_differs_with_a_table(recording, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "restbus", str(recording), "--live", "vcu",
                           "--exclude-nodes", "APP", "--out", str(tmp_path / "rb"),
                           "-c", "rb" + uuid.uuid4().hex[:8]],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "OUTPUTS DIFFER" in proc.stdout and "silent: APP" in proc.stdout and "VCU_Long" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "restbus", str(recording), "--live", "plant"],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_a_changed_calibration_shows_up_as_a_difference(recording, tmp_path):
    cal = (ROOT / "ecu" / "data" / "calibration.toml").read_text()
    assert "max_force_n = 12121.0" in cal
    changed = tmp_path / "calibration.toml"
    changed.write_text(cal.replace("max_force_n = 12121.0", "max_force_n = 11000.0"))
    proc = replay(recording, "--ecu", "vcu", "--calibration", str(changed))
    assert proc.returncode == 1
    assert "OUTPUTS DIFFER" in proc.stdout and "VCU_AxleReq_F" in proc.stdout


LATE_S = 1.7        # how late the nodes came up on the bus: a wall-clock run's start gate


def _started_late(rec):
    """``rec`` as a wall-clock bench records a run whose nodes came up ``LATE_S`` into it: every
    frame, bus event and fault window ``LATE_S`` later, the ECUs' own events on their own clocks
    (which started when they connected) as they were."""
    import dataclasses

    def later(spec):
        return {**spec, "start_s": spec["start_s"] + LATE_S, "end_s": spec["end_s"] + LATE_S}

    events = []
    for e in rec.events:
        if e.get("source") == "bus":
            e = {**e, "t_s": e["t_s"] + LATE_S}
            if isinstance(e.get("spec"), dict):
                e["spec"] = later(e["spec"])
        events.append(e)
    meta = {**rec.meta, "clock": "wall", "faults": [later(f) for f in rec.meta["faults"]]}
    return dataclasses.replace(rec, frames=dataclasses.replace(rec.frames, t_s=rec.frames.t_s + LATE_S),
                               events=events, meta=meta)


@pytest.mark.parametrize("ecu", ["vcu", "mcu-front"])
def test_replay_of_a_late_start_wall_recording_starts_with_the_ecu(recording, ecu, capsys):
    """A wall-clock recording: the ECU came up 1.7 s into it (before: the replay started at t = 0,
    the VCU saw no input for 1.7 s and went to safe mode at 0.3 s). The replay runs on the ECU's
    own clock from where it connected: no mode entry the recorded ECU did not have, and (its
    inputs at the recorded times, its releases on the recorded grid) its outputs as recorded."""
    from hil_sim.core.dbc import load_dbc
    from hil_sim.ecu_replay import ECU_NODES, replay_ecu
    from hil_sim.recording import read_recording

    rec = read_recording(recording, require_truth=False)
    res = replay_ecu(_started_late(rec), ecu, load_dbc())
    assert res.identical, [(d.name, d.identical, d.compared, d.missing, d.extra) for d in res.diffs]
    assert sum(d.compared for d in res.diffs) > 200          # 1.5 s of a 10 ms and a 20 ms message at least
    assert abs(res.origin.zero_s - LATE_S) < 1e-9 and res.origin.start_s == 0.0
    assert ECU_NODES[ecu] in res.origin.how
    assert res.modes.have_events and res.modes.unmatched == [] and res.ok
    assert res.modes.replayed == res.modes.recorded and res.modes.recorded      # the fault's mode changes
    if ecu == "vcu":
        assert all(m != "safe" for _t, m, _r in res.modes.replayed)
    from hil_sim.ecu_replay import print_result

    print_result(res)
    out = capsys.readouterr().out
    assert "compared: the mode entries" in out and f"its 0 at recording time {LATE_S:.6f} s" in out
    assert "replay consistent with the wall-clock recording" in out


def test_a_mode_entry_the_wall_recording_lacks_fails_the_replay(recording):
    """The recorded MCU_F's mode events taken out of the wall recording: the replayed MCU's
    entries (the drop fault's safe mode) have no recorded counterpart: the replay fails."""
    import dataclasses

    from hil_sim.core.dbc import load_dbc
    from hil_sim.ecu_replay import replay_ecu
    from hil_sim.recording import read_recording

    late = _started_late(read_recording(recording, require_truth=False))
    late = dataclasses.replace(late, events=[e for e in late.events
                                             if not (e.get("node") == "MCU_F" and e.get("kind") == "mode")])
    res = replay_ecu(late, "mcu-front", load_dbc())
    assert res.identical and not res.ok
    assert "safe" in {m for _t, m, _r in res.modes.unmatched}


def test_late_start_wall_recording_without_bus_events_uses_the_frames(recording):
    """No ``client_connected`` / ``process_start`` (a recording without bus events): the origin
    comes from the phase of the ECU's own frames; the MCU's outputs are still as recorded, the
    replay reports no mode entry the recording lacks."""
    import dataclasses

    from hil_sim.core.dbc import load_dbc
    from hil_sim.ecu_replay import replay_ecu
    from hil_sim.recording import read_recording

    late = _started_late(read_recording(recording, require_truth=False))
    late = dataclasses.replace(late, events=[e for e in late.events
                                             if e.get("kind") not in ("client_connected", "process_start")])
    res = replay_ecu(late, "mcu-rear", load_dbc())
    assert "own frames" in res.origin.how
    assert LATE_S - 0.03 < res.origin.zero_s < LATE_S      # a cycle's phase, one 20 ms cycle before
    assert res.ok and res.identical


def test_a_clock_made_late_after_connecting_takes_the_frames_phase(recording):
    """The MCU connected 6 ms before it made its clock (a loaded machine): its frames come
    7 ms after that grid's releases, more than half a cycle; the zero is their median phase
    (near the connection), the replay's first run still the recorded first, outputs as recorded."""
    import dataclasses

    from hil_sim.core.dbc import load_dbc
    from hil_sim.ecu_replay import replay_ecu
    from hil_sim.recording import read_recording

    late = _started_late(read_recording(recording, require_truth=False))
    events = [{**e, "t_s": e["t_s"] - 0.006} if e.get("kind") == "client_connected" and e.get("node") == "MCU_R"
              else e for e in late.events]
    res = replay_ecu(dataclasses.replace(late, events=events), "mcu-rear", load_dbc())
    assert "median phase" in res.origin.how and "connected" in res.origin.how
    assert abs(res.origin.zero_s - LATE_S) < 0.001
    assert res.ok and res.identical


def test_bad_recording_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    proc = replay(bad, "--ecu", "vcu")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "x.mcap" in proc.stderr


def test_repair_of_a_real_recording_loses_only_the_corrupt_chunk(recording, tmp_path):
    """`hil-sim convert --repair` on a bench recording with one corrupt chunk in the middle:
    every other chunk, before and after it, is in the repaired file, and the command says
    how many chunks and messages were lost."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    def messages(path):
        with open(path, "rb") as f:
            return {(ch.topic, m.log_time, m.data) for _s, ch, m in make_reader(f, validate_crcs=True).iter_messages()}

    raw = bytearray(recording.read_bytes())
    with open(recording, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    bad_ci = chunks[len(chunks) // 2]
    body = bytes(raw[bad_ci.chunk_start_offset + 9:bad_ci.chunk_start_offset + bad_ci.chunk_length])
    lost = {(summary.channels[r.channel_id].topic, r.log_time, r.data)
            for r in breakup_chunk(Chunk.read(ReadDataStream(BytesIO(body))), validate_crc=True)
            if isinstance(r, Message)}
    at = bad_ci.chunk_start_offset + bad_ci.chunk_length // 2
    raw[at:at + 16] = bytes(b ^ 0xFF for b in raw[at:at + 16])
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(raw))
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "convert", "--repair", str(bad), str(fixed)],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert f"1 of {len(chunks)} chunks lost, {len(lost)} messages" in proc.stdout
    assert messages(fixed) == messages(recording) - lost


def test_bench_ecu_prints_each_ecus_cpu_and_checks_its_outputs(recording, tmp_path):
    """tools.bench_ecu: the three ECUs' CPU per simulated ms by process replay (a figure, no
    timing criterion), exit 0 while their outputs equal the recording; bad input exits 2."""
    proc = subprocess.run([sys.executable, "-m", "tools.bench_ecu", str(recording), "--repeats", "1"],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = {ln.split()[0]: float(ln.split()[1]) for ln in proc.stdout.splitlines() if "us CPU per simulated ms" in ln}
    assert set(rows) == {"vcu", "mcu-front", "mcu-rear", "total"}
    assert all(v > 0.0 for v in rows.values())
    assert abs(rows["total"] - (rows["vcu"] + rows["mcu-front"] + rows["mcu-rear"])) < 0.05
    bad = subprocess.run([sys.executable, "-m", "tools.bench_ecu", str(tmp_path / "none.mcap")],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "no such file" in bad.stderr
