"""Recorder/reader round trip, DBC decoding, CRC validation, crash safety."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import can
import pytest
from e2e.p01 import e2e_p01_protect
from mcap.reader import make_reader

from hil_sim.recording import (Recorder, RecordingError, RecorderThread, read_recording,
                               repair_recording)
from hil_sim.core.dbc import load_dbc

from recsynth import write_synthetic

REPO = Path(__file__).resolve().parents[2]


def _frames(db):
    """A few frames of several messages, encoded by cantools."""
    out = []
    imu = db.get_message_by_name("IMU_Data")
    st = db.get_message_by_name("VCU_Status")
    req = db.get_message_by_name("VCU_AxleReq_F")
    for k in range(50):
        t = 0.001 * k
        d = bytearray(imu.encode({"CRC": 0, "AliveCounter": k % 15, "ImuStatus": 0, "Ax": 0.5,
                                  "Ay": -1.25 + 0.01 * k, "YawRate": 0.1234}))
        e2e_p01_protect(d, 128, length=len(d), increment_counter=False)
        out.append((can.Message(timestamp=t, arbitration_id=imu.frame_id, data=bytes(d),
                                is_extended_id=False), "IMU"))
        d = st.encode({"VcuMode": 1, "LatCtrlState": 1, "LatController": 2, "SlipCtrlActive": 0,
                       "FxAdjActive": 1, "YawRefLimited": 0, "AxleAvailF": 1, "AxleAvailR": 1,
                       "StatusCounter": k % 16, "VxEst": 33.33, "VyEst": -0.25, "FxEst": 1234})
        out.append((can.Message(timestamp=t + 0.0002, arbitration_id=st.frame_id, data=d,
                                is_extended_id=False), "VCU"))
    d = bytearray(req.encode({"CRC": 0, "AliveCounter": 3, "ReqMode": 1, "TracForceTarget": 1000,
                              "TvForceTarget": -250.5, "TracTorqueLimit": 200, "TvEnable": 1,
                              "SpeedHold": 0}))
    e2e_p01_protect(d, 256, length=len(d), increment_counter=False)
    d[5] ^= 0x01                                      # corrupted payload: CRC no longer matches
    out.append((can.Message(timestamp=0.06, arbitration_id=req.frame_id, data=bytes(d),
                            is_extended_id=False), "VCU"))
    return out


def test_round_trip_crc_and_decoding(tmp_path):
    db = load_dbc()
    path = tmp_path / "rt.mcap"
    frames = _frames(db)
    with Recorder(path, db, "eawd0", chunk_size=2048) as rec:
        rec.write_meta({"scenario": {"name": "x"}, "versions": {"hil_sim": "0.1"}}, t_s=0.0)
        for msg, sender in frames:
            rec.write_frame(msg, sender)
        # undecodable (too short), unknown ID, extended ID, remote and error frames
        rec.write_frame(can.Message(timestamp=0.07, arbitration_id=513, data=b"\x01\x02",
                                    is_extended_id=False), "VCU")
        rec.write_frame(can.Message(timestamp=0.071, arbitration_id=0x7FF, data=b"\xff",
                                    is_extended_id=False), "X")
        rec.write_frame(can.Message(timestamp=0.072, arbitration_id=0x18DAF110, data=b"\x00" * 8,
                                    is_extended_id=True), "Y")
        rec.write_frame(can.Message(timestamp=0.073, arbitration_id=128, is_remote_frame=True, dlc=8,
                                    is_extended_id=False), "Z")
        rec.write_frame(can.Message(timestamp=0.074, is_error_frame=True, is_extended_id=False), "")
        rec.write_side("/plant/truth", 0.0, {"t_s": 0.0, "vx_m_s": 1.0, "done": False})
        rec.write_side("/events", 0.05, {"kind": "fault", "spec": "drop:X@1"})
        stats = rec.stats
    rec.close()                                        # idempotent
    assert stats["decode_errors"] == 1 and stats["error_frames"] == 1 and stats["unknown_ids"] == 2

    # the official reader with CRC validation reads every message
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.chunk_count > 1      # small chunks
        topics = {ch.topic for ch in summary.channels.values()}
        n = sum(1 for _ in reader.iter_messages())
    assert {"/can/eawd0", "/eawd0/IMU_Data", "/eawd0/VCU_Status", "/plant/truth", "/events",
            "/bench/meta"} <= topics
    for ch in summary.channels.values():
        assert ch.message_encoding == "json"
        assert summary.schemas[ch.schema_id].encoding == "jsonschema"
        json.loads(summary.schemas[ch.schema_id].data)
    assert n == len(frames) + 5 + len(frames) + 3      # raw + decoded + side + meta

    r = read_recording(path)
    assert len(r.frames) == len(frames) + 5            # undecodable frames kept raw
    assert list(r.frames.sender[:2]) == ["IMU", "VCU"]
    assert r.frames.error_frame.sum() == 1 and r.frames.remote_frame.sum() == 1
    assert r.frames.extended.sum() == 1
    assert r.frames.data[0] == frames[0][0].data
    assert r.meta["versions"] == {"hil_sim": "0.1"}
    assert r.events[0]["kind"] == "fault" and r.events[0]["t_s"] == 0.05
    assert r.recorder_stats["decode_errors"] == 1

    # decoded topics equal cantools' own decoding (numbers for enums)
    for name in ("IMU_Data", "VCU_Status"):
        tab = r.message(name)
        m = db.get_message_by_name(name)
        raw = [msg for msg, _ in frames if msg.arbitration_id == m.frame_id]
        assert tab.n == len(raw)
        for i, msg in enumerate(raw):
            want = m.decode(msg.data, decode_choices=False)
            for sig, v in want.items():
                assert tab[sig][i] == pytest.approx(v), (name, sig)
            assert tab.t_s[i] == pytest.approx(msg.timestamp)
    assert r.message("IMU_Data")["e2e_ok"].all()
    assert not r.message("VCU_AxleReq_F")["e2e_ok"][0]
    assert "e2e_ok" not in r.message("VCU_Status")

    # merged time order for ECU replay
    seq = list(r.iter_decoded(["IMU_Data", "VCU_Status"]))
    assert [x[0] for x in seq] == sorted(x[0] for x in seq)
    assert seq[0][1] == "IMU_Data" and seq[0][2]["YawRate"] == pytest.approx(0.1234)


def test_bad_files_give_one_line_errors(tmp_path):
    cases = {"missing.mcap": None, "text.mcap": b"hello, not mcap\n" * 10, "empty.mcap": b""}
    for name, content in cases.items():
        p = tmp_path / name
        if content is not None:
            p.write_bytes(content)
        with pytest.raises(RecordingError) as ei:
            read_recording(p)
        msg = str(ei.value)
        assert "\n" not in msg and str(p) in msg


def test_no_truth_is_an_error_unless_allowed(tmp_path):
    p = tmp_path / "raw.mcap"
    with Recorder(p, decode=False) as rec:
        rec.write_frame(can.Message(timestamp=1.0, arbitration_id=1, data=b"\x01"), "A")
    with pytest.raises(RecordingError, match="no /plant/truth"):
        read_recording(p)
    assert len(read_recording(p, require_truth=False).frames) == 1


def test_crc_corruption_detected(tmp_path):
    p = tmp_path / "c.mcap"
    with Recorder(p, compression="none", chunk_size=1 << 20) as rec:
        for k in range(20):
            rec.write_frame(can.Message(timestamp=k * 0.01, arbitration_id=0x700, data=b"\x00"), "AAA")
        rec.write_side("/plant/truth", 0.0, {"t_s": 0.0})
    raw = bytearray(p.read_bytes())
    i = raw.find(b'"sender":"AAA"')
    raw[i + 10] = ord("B")
    p.write_bytes(bytes(raw))
    with pytest.raises(RecordingError, match="CRC|crc"):
        read_recording(p)


WRITER = textwrap.dedent("""
    import os, signal, sys, time
    import can
    from hil_sim.recording import Recorder
    rec = Recorder(sys.argv[1], chunk_size=4096, flush_interval_s=0.2)
    for k in range(3000):
        t = k * 0.001
        rec.write_frame(can.Message(timestamp=t, arbitration_id=0x100 + k % 7,
                                    data=bytes([k & 0xFF] * 8)), "VCU")
        if k % 10 == 0:
            rec.write_side("/plant/truth", t, {"t_s": t, "k": k})
    time.sleep(0.3)
    rec.write_frame(can.Message(timestamp=3.0, arbitration_id=0x100, data=b"\\x00"), "VCU")  # time flush
    sys.stdout.write("written\\n"); sys.stdout.flush()
    if sys.argv[2] == "_exit":
        os._exit(7)                       # no atexit, no close(): like a crash
    os.kill(os.getpid(), getattr(signal, sys.argv[2]))
""")


@pytest.mark.parametrize("how", ["SIGKILL", "_exit"])
def test_killed_writer_leaves_readable_chunks(tmp_path, how):
    p = tmp_path / "killed.mcap"
    proc = subprocess.run([sys.executable, "-c", WRITER, str(p), how], cwd=REPO,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert "written" in proc.stdout, proc.stderr
    assert proc.returncode != 0
    # no footer: the normal read refuses with a one-line hint at the repair
    with pytest.raises(RecordingError, match="truncated.*--repair"):
        read_recording(p)
    part = read_recording(p, allow_truncated=True)
    assert part.truncated and len(part.frames) == 3001      # everything was flushed at the last write
    assert list(part.frames.t_s) == sorted(part.frames.t_s)
    fixed = tmp_path / "fixed.mcap"
    res = repair_recording(p, fixed)
    assert res.messages > 3000 and res.reason
    with open(fixed, "rb") as f:                           # a finished, valid file
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    assert n == res.messages
    full = read_recording(fixed)
    assert len(full.frames) == 3001 and full.truth.n == 300


def test_cut_mid_chunk_repairs_to_a_prefix(tmp_path):
    p = tmp_path / "whole.mcap"
    with Recorder(p, chunk_size=2048, decode=False) as rec:
        for k in range(2000):
            rec.write_frame(can.Message(timestamp=k * 0.001, arbitration_id=0x10, data=bytes(8)), "A")
        rec.write_side("/plant/truth", 0.0, {"t_s": 0.0})
    raw = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) * 2 // 3])
    res = repair_recording(cut, tmp_path / "rep.mcap")
    r = read_recording(tmp_path / "rep.mcap", require_truth=False)
    assert 0 < len(r.frames) < 2000 and res.reason
    assert list(r.frames.t_s) == [k * 0.001 for k in range(len(r.frames))]   # a clean prefix


class _FakeMonitorBus:
    """Frames and side records as a hilsim monitor bus hands them out."""

    def __init__(self, frames, side):
        self.frames, self.side = list(frames), list(side)

    def recv(self, timeout=None):
        return self.frames.pop(0) if self.frames else None

    def recv_side(self, timeout=None):
        return self.side.pop(0) if self.side else None


def test_recorder_thread_pumps_everything(tmp_path):
    import threading
    import time

    db = load_dbc()
    frames = [m for m, _ in _frames(db)]
    side = [("/plant/truth", 0.01 * k, {"t_s": 0.01 * k}) for k in range(30)] + \
           [("/events", 0.5, {"kind": "mode", "mode": "degraded"})]
    bus = _FakeMonitorBus(frames, side)
    p = tmp_path / "thr.mcap"
    rec = Recorder(p, db)
    stop = threading.Event()
    th = RecorderThread(bus, rec, stop)
    th.start()
    assert th.drain(timeout_s=5.0)
    assert th.frames == len(frames) and th.is_alive()
    th.stop()
    rec.close()
    assert th.error is None and th.frames == len(frames) and th.side["/plant/truth"] == 30
    r = read_recording(p)
    assert len(r.frames) == len(frames) and r.truth.n == 30 and len(r.events) == 1


def test_messages_validate_against_their_json_schemas(tmp_path):
    import jsonschema
    p = write_synthetic(tmp_path / "s.mcap", events=[{"t_s": 1.0, "kind": "fault", "spec": "x"},
                                                     {"t_s": 2.0, "kind": "mode", "mode": None}])
    with open(p, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        validators = {}
        n = 0
        for schema, channel, message in reader.iter_messages():
            if channel.id not in validators:
                validators[channel.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[channel.id].validate(json.loads(message.data))
            n += 1
    assert n > 1000 and len(validators) >= 5


# --------------------------------------------------------------------------- repair of a corrupt chunk

def _chunk_table(path):
    """Per chunk of a finished file: (record offset, record length, its messages as
    (topic, log_time, data)), read with the mcap library's own record parsers."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    raw = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        body = raw[ci.chunk_start_offset + 9:ci.chunk_start_offset + ci.chunk_length]
        chunk = Chunk.read(ReadDataStream(BytesIO(body)))
        msgs = {(summary.channels[r.channel_id].topic, r.log_time, r.data)
                for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)}
        out.append((ci.chunk_start_offset, ci.chunk_length, msgs))
    return out


def _all_messages(path):
    with open(path, "rb") as f:
        return {(ch.topic, m.log_time, m.data) for _s, ch, m in make_reader(f, validate_crcs=True).iter_messages()}


@pytest.fixture
def many_chunks(tmp_path):
    """A recording as the bench writes it (real DBC frames, decoded topics, truth,
    metadata) in a hundred small chunks."""
    db = load_dbc()
    p = tmp_path / "many.mcap"
    imu = db.get_message_by_name("IMU_Data")
    with Recorder(p, db, "eawd0", chunk_size=4096, decode="deferred") as rec:
        rec.write_meta({"scenario": {"name": "x"}}, t_s=0.0)
        for k in range(1500):
            t = k * 0.002
            d = bytearray(imu.encode({"CRC": 0, "AliveCounter": k % 15, "ImuStatus": 0, "Ax": 0.01 * (k % 90),
                                      "Ay": -0.3, "YawRate": 0.1234}))
            e2e_p01_protect(d, 128, length=len(d), increment_counter=False)
            rec.write_frame(can.Message(timestamp=t, arbitration_id=imu.frame_id, data=bytes(d),
                                        is_extended_id=False), "IMU")
            if k % 5 == 0:
                rec.write_side("/plant/truth", t, {"t_s": t, "vx_m_s": 0.01 * k})
    chunks = _chunk_table(p)
    assert len(chunks) >= 10
    return p, chunks


def _corrupt(src, dst, at, data):
    raw = bytearray(src.read_bytes())
    raw[at:at + len(data)] = data
    dst.write_bytes(bytes(raw))


def test_repair_keeps_the_chunks_after_a_corrupt_one(many_chunks, tmp_path):
    src, chunks = many_chunks
    k = len(chunks) // 2
    offset, length, lost = chunks[k]
    bad = tmp_path / "bad.mcap"
    _corrupt(src, bad, offset + length // 2, b"\xA5" * 16)      # inside the compressed data
    with pytest.raises(RecordingError, match="corrupt MCAP chunk.*--repair"):
        read_recording(bad)
    fixed = tmp_path / "fixed.mcap"
    res = repair_recording(bad, fixed)
    assert (res.chunks, res.chunks_lost) == (len(chunks) - 1, 1)
    assert res.messages_lost == len(lost) and res.messages_lost_known
    assert f"chunk {k + 1} " in res.reason and "1 of" in res.reason
    got = _all_messages(fixed)                     # a finished file, every CRC valid
    assert got == _all_messages(src) - lost        # only the corrupt chunk's messages are missing
    assert res.messages == len(got)
    for _off, _len, msgs in chunks[k + 1:]:        # every chunk after the bad one survives
        assert msgs <= got
    r = read_recording(fixed)
    assert r.frames.t_s[-1] == pytest.approx(1499 * 0.002) and r.truth.n > 0
    assert r.meta["scenario"] == {"name": "x"}     # the metadata records too


def test_repair_resyncs_after_a_garbled_chunk_length(many_chunks, tmp_path):
    src, chunks = many_chunks
    k = len(chunks) // 3
    offset, _length, lost = chunks[k]
    bad = tmp_path / "bad.mcap"
    _corrupt(src, bad, offset + 1, (2 ** 62).to_bytes(8, "little"))   # the record's length field
    res = repair_recording(bad, tmp_path / "fixed.mcap")
    assert res.chunks_lost == 1 and res.messages_lost == len(lost) and res.messages_lost_known
    assert _all_messages(tmp_path / "fixed.mcap") == _all_messages(src) - lost


def test_repair_of_a_truncated_file_with_a_corrupt_chunk_counts_from_the_indexes(many_chunks, tmp_path):
    """No footer, no summary: the lost chunk's message indexes give its count, and the
    chunks between it and the cut survive."""
    src, chunks = many_chunks
    k = 2
    offset, length, lost = chunks[k]
    cut_at = chunks[-3][0] + chunks[-3][1] // 2                   # in the middle of a later chunk
    bad = tmp_path / "bad.mcap"
    _corrupt(src, bad, offset + length // 2, b"\x00" * 16)
    bad.write_bytes(bad.read_bytes()[:cut_at])
    res = repair_recording(bad, tmp_path / "fixed.mcap")
    assert res.chunks == len(chunks) - 3 - 1 and res.chunks_lost == 1          # cut: the last 3; lost: 1
    assert res.messages_lost == len(lost) and res.messages_lost_known
    assert "no footer" in res.reason
    got = _all_messages(tmp_path / "fixed.mcap")
    for _off, _len, msgs in chunks[k + 1:-3]:
        assert msgs <= got
    assert not lost & got
    part = read_recording(bad, allow_truncated=True)              # the reader takes the same chunks
    assert part.truncated and "1 of" in part.truncation_reason
    assert len(part.frames) == sum(1 for t, _lt, _d in got if t == "/can/eawd0")


def test_convert_repair_says_how_much_was_lost(many_chunks, tmp_path, capsys):
    import argparse

    from tools import logconv

    src, chunks = many_chunks
    offset, length, lost = chunks[len(chunks) // 2]
    bad = tmp_path / "bad.mcap"
    _corrupt(src, bad, offset + length // 2, b"\xA5" * 16)
    p = argparse.ArgumentParser()
    logconv.add_arguments(p)
    assert logconv.run(p.parse_args(["--repair", str(bad), str(tmp_path / "o.mcap")])) == 0
    out = capsys.readouterr().out
    assert f"1 of {len(chunks)} chunks lost, {len(lost)} messages" in out
    assert logconv.run(p.parse_args(["--repair", str(src), str(tmp_path / "p.mcap")])) == 0
    assert "nothing lost" in capsys.readouterr().out
