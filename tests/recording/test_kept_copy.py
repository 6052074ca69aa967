"""The recorder's own copy (`Recorder(keep=True).recording()`, hil_sim/recording/kept.py) against
`read_recording` of the finished file: the same `Recording`, column by column and bit for bit,
for odd records (non-finite and out-of-order timestamps, error, remote, FD and unknown frames,
NaN and None in side records, nested events, several meta records) and for a bench run with
faults; and the cases in which there is no copy and the bench reads its file."""
from __future__ import annotations

import math

import can
import numpy as np
import pytest

from hil_sim.core.dbc import load_dbc
from hil_sim.recording import Recorder, read_recording
from hil_sim.recording.kept import KeptCopy


def _same_array(a, b, where):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype.kind == "f":
        assert a.tobytes() == b.tobytes(), where           # NaN payloads and signed zeros included
    else:
        assert a.tolist() == b.tolist(), where


def assert_same_recording(got, want):
    assert got.path == want.path and got.channel == want.channel
    assert got.topics == want.topics
    assert got.meta == want.meta and got.events == want.events and got.side == want.side
    assert got.recorder_stats == want.recorder_stats
    assert got.trace_sha256 == want.trace_sha256 and got.trace_sha256 is not None
    assert (got.truncated, got.truncation_reason) == (want.truncated, want.truncation_reason)
    for name in ("t_s", "id", "extended", "dlc", "sender", "error_frame", "remote_frame", "fd", "process"):
        _same_array(getattr(got.frames, name), getattr(want.frames, name), f"frames.{name}")
    assert got.frames.data == want.frames.data
    assert sorted(got.messages) == sorted(want.messages)
    for name, table in [("truth", None)] + sorted(want.messages.items()):
        g = got.truth if table is None else got.messages[name]
        w = want.truth if table is None else table
        assert list(g) == list(w), name
        for col in w:
            _same_array(g[col], w[col], f"{name}.{col}")


def _odd_recording(path, **kw):
    db = load_dbc()
    lat = db.get_message_by_name("VCU_Lateral")
    rec = Recorder(path, db, "eawd0", keep=True, **kw)
    rec.write_meta({"scenario": {"name": "odd"}, "argv": ["x"]}, t_s=0.0)
    rec.write_meta({"controller": "wosa"})
    data = lat.encode({"YawRateRef": 0.1, "MzCmd": 5.0, "SteerAngleFront": 0.0, "SolveIterCount": 1,
                       "SolveStatus": 1, "DtcCount": 0})
    for k, t in enumerate([0.01, 0.03, 0.02, 0.02, float("nan"), 0.05, float("inf"), 0.04]):
        rec.write_frame(can.Message(timestamp=t, arbitration_id=lat.frame_id, data=data, is_extended_id=False),
                        "VCU" if k % 2 else "replay")
    rec.write_frame(can.Message(timestamp=0.06, arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True), "x")
    rec.write_frame(can.Message(timestamp=0.07, arbitration_id=0x7FF, is_remote_frame=True, dlc=3), "")
    rec.write_frame(can.Message(timestamp=0.08, is_error_frame=True, arbitration_id=0), "bus")
    rec.write_frame(can.Message(timestamp=0.09, arbitration_id=0x123, data=bytes(range(12)), is_fd=True,
                                dlc=12), "MCU_F")
    rec.write_frame(can.Message(timestamp=0.095, arbitration_id=lat.frame_id, data=b"\x00"), "VCU")  # short: a decode error
    for k in range(20):
        t = 0.01 * k
        rec.write_side("/plant/truth", t, {"t_s": t, "vx_m_s": np.float64(1.0 + t), "beta_rad": math.nan if k == 3 else -0.0,
                                           "lateral_deviation_m": None, "done": k == 19, "n_int": k})
    rec.write_side("/events", 0.015, {"kind": "fault_injected", "fault": {"spec": "drop:X@1-2", "args": (1, 2)}})
    rec.write_side("events", 0.005, {"kind": "note", "text": "é ü", "nested": [{"a": 1}, None]})
    rec.write_side("/diag/uds", 0.02, {"service": 0x19, "ok": True})
    return rec


@pytest.mark.parametrize("decode", [True, "deferred"])
def test_the_copy_is_what_the_file_reads_back(tmp_path, decode):
    rec = _odd_recording(tmp_path / "r.mcap", decode=decode)
    rec.close()
    got = rec.recording(trace_hash=True)
    assert got is not None
    want = read_recording(tmp_path / "r.mcap", trace_hash=True)
    assert_same_recording(got, want)
    assert len(got.frames) == 13 and got.recorder_stats["unknown_ids"] >= 1, got.recorder_stats


@pytest.mark.parametrize("decode", [True, "deferred"])
def test_the_copy_read_for_another_channel_is_the_file_read_for_it(tmp_path, decode):
    """Read for a channel it has no frames of, the decoded topics are side topics: the copy takes
    their rows from the JSON bytes, as the file's are read."""
    rec = _odd_recording(tmp_path / "r.mcap", decode=decode)
    rec.close()
    got = rec.recording(channel="other", trace_hash=True)
    want = read_recording(tmp_path / "r.mcap", channel="other", trace_hash=True)
    assert_same_recording(got, want)
    assert len(got.frames) == 0 and not got.messages and "/eawd0/VCU_Lateral" in got.side


@pytest.mark.parametrize("decode", [True, "deferred"])
def test_side_records_on_a_decoded_topic_read_the_file(tmp_path, decode):
    rec = _odd_recording(tmp_path / "r.mcap", decode=decode)
    rec.write_side("/eawd0/VCU_Lateral", 0.5, {"note": "not a frame"})
    rec.close()
    assert rec.recording() is None                           # the copy cannot tell the file's order
    assert read_recording(tmp_path / "r.mcap").message("VCU_Lateral").n == 8 + 1


def test_no_copy_when_not_kept_not_closed_cut_short_or_too_long(tmp_path):
    rec = Recorder(tmp_path / "a.mcap", load_dbc(), "eawd0")
    rec.write_side("/plant/truth", 0.0, {"t_s": 0.0})
    rec.close()
    assert rec.recording() is None                           # keep=False

    rec = _odd_recording(tmp_path / "b.mcap", decode="deferred")
    assert rec.recording() is None                           # still open
    rec.close(decode_deferred=False)                         # a signal: the decoded topics left out
    assert rec.recording() is None

    rec = _odd_recording(tmp_path / "c.mcap")
    rec._kept.limit = 10                                     # more records than the copy may hold
    rec.write_side("/plant/truth", 1.0, {"t_s": 1.0})
    rec.close()
    assert rec.recording() is None and rec._kept.frames == [] and rec._kept.messages == []
    read_recording(tmp_path / "c.mcap")                      # the file is whole

    rec = _odd_recording(tmp_path / "d.mcap")
    rec.close()
    rec.drop_copy()
    assert rec.recording() is None


def test_a_close_that_fails_writing_the_decoded_topics_loses_nothing_recorded(tmp_path, monkeypatch):
    """An I/O error in the middle of the deferred decoded topics: close raises, there is no copy,
    and the file (no footer) still has every raw frame and side record of the run."""
    rec = _odd_recording(tmp_path / "r.mcap", decode="deferred", flush_interval_s=1e9)
    calls = []

    def failing(*args):
        calls.append(args)
        raise OSError(28, "No space left on device")

    from hil_sim.recording.writer import _MessageAppender

    monkeypatch.setattr(_MessageAppender, "add_many", failing)
    with pytest.raises(OSError):
        rec.close()
    assert calls and rec.recording() is None
    got = read_recording(tmp_path / "r.mcap", allow_truncated=True)
    assert got.truncated and len(got.frames) == 13 and got.truth.n == 20 and len(got.events) == 2


_ODD_STAMPS = [(10_000_000, "Infinity", math.inf), (20_000_000, "-Infinity", -math.inf), (30_000_000, "NaN", math.nan),
               (40_000_000, "1e999", math.inf), (50_000_000, "0.05", 0.05), (60_000_000, "null", None)]


def test_a_non_finite_timestamp_takes_the_log_time_in_the_file_and_in_the_copy(tmp_path):
    """One rule for a record's time (frames, decoded rows, truth): its timestamp when that is a
    finite number, else its log time. A file of another writer carries NaN and +-Infinity tokens
    (the recorder writes null); the recorder's copy given the same records (the frames' and rows'
    values as floats) reads the same. Before, the file's frames and rows took the infinities."""
    from mcap.writer import Writer

    from hil_sim.recording.schema import FRAME_SCHEMA, dumps_row

    db = load_dbc()
    lat = db.get_message_by_name("VCU_Lateral")
    data = lat.encode({"YawRateRef": 0.1, "MzCmd": 5.0, "SteerAngleFront": 0.0, "SolveIterCount": 1,
                       "SolveStatus": 1, "DtcCount": 0})
    path = tmp_path / "odd.mcap"
    kept = KeptCopy("/can/eawd0")
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another writer")
        sid = w.register_schema(name="f", encoding="jsonschema", data=FRAME_SCHEMA)
        cids = [w.register_channel(topic=t, message_encoding="json", schema_id=sid)
                for t in ("/can/eawd0", "/eawd0/VCU_Lateral", "/plant/truth")]
        for cid, topic in zip(cids, ("/can/eawd0", "/eawd0/VCU_Lateral", "/plant/truth")):
            kept.channel(cid, topic)
        for log_ns, token, value in _ODD_STAMPS:
            frame = (f'{{"timestamp":{token},"id":{lat.frame_id},"extended":false,"dlc":{len(data)},'
                     f'"data":"{data.hex()}","sender":"VCU","error_frame":false,"remote_frame":false,'
                     f'"fd":false,"process":"VCU"}}').encode()
            row = {"timestamp": value, **lat.decode(data, decode_choices=False)}
            row_json = dumps_row(row).replace(b'"timestamp":null', b'"timestamp":' + token.encode())
            truth = f'{{"t_s":{token},"vx_m_s":1.0}}'.encode()
            for cid, body in zip(cids, (frame, row_json, truth)):
                w.add_message(channel_id=cid, log_time=log_ns, data=body, publish_time=log_ns)
            kept.frame(log_ns, value, lat.frame_id, False, len(data), data, "VCU", False, False, False, "VCU")
            kept.decoded_rows([cids[1]], [log_ns], [row], [row_json])
            kept.message(cids[2], log_ns, truth)
        w.finish()
    want_t = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]
    from_file = read_recording(path, trace_hash=True)
    assert from_file.frames.t_s.tolist() == want_t
    assert from_file.message("VCU_Lateral").t_s.tolist() == want_t
    assert from_file.truth.t_s.tolist() == want_t
    from_copy = kept.recording(path, trace_hash=True)
    assert from_copy.frames.t_s.tolist() == want_t and from_copy.message("VCU_Lateral").t_s.tolist() == want_t
    assert from_copy.truth.t_s.tolist() == want_t


def test_a_copy_of_frames_on_another_can_topic_is_not_used(tmp_path):
    copy = KeptCopy("/can/eawd0")
    copy.channel(1, "/can/eawd0")
    assert copy.usable
    copy.channel(2, "/can/other")
    assert not copy.usable and copy.recording(tmp_path / "x.mcap") is None


def test_a_bench_run_is_scored_from_its_copy_as_from_its_file(tmp_path):
    """An in-process bench with a medium fault and a process kill: the recording the bench scored
    (its recorder's copy) is the file read back, and the summary's trace hash is the file's."""
    from hil_sim.campaign.runs import run_bench

    run = run_bench("dlc-high-mu", out_dir=tmp_path / "run", channel="kept-copy", duration_s=1.2,
                    faults=["drop:VCU_AxleReq_F@0.4-0.6", "kill:mcu-rear@0.8"])
    kept = run._rec                                          # what the bench's summary scored
    assert kept is not None
    want = read_recording(tmp_path / "run" / "recording.mcap", trace_hash=True)
    assert_same_recording(kept, want)
    kinds = {e.get("kind") for e in kept.events}
    assert {"fault_activated", "fault", "dtc", "process_stop"} <= kinds, kinds


@pytest.mark.parametrize("payload", [
    {"t_s": 0.25, "vx_m_s": 12.5, "tiny": 1e-05, "big": 1e16, "n": 3, "ok": True, "none": None, "txt": "é \u2603",
     "nested": {"a": [1, 2.5, None]}},
    {"t_s": 0.5, "nan_value": float("nan")},           # NaN: the bus writes a token, the recorder null
    {"vx_m_s": 1.0},                                    # no t_s: the recorder adds it
    {"t_s": 1.0, "inf": float("-inf")},
])
def test_side_records_are_written_as_the_bus_sent_them_when_that_is_what_dumps_writes(tmp_path, payload):
    """The recorder writes a side record's JSON as the bus carried it (`pack_side`) when it equals
    what it would write itself, else its own encoding: the file's bytes are the same either way."""
    from hil_sim.bus import protocol as P
    from hil_sim.core.jsonsafe import loads

    record = P.pack_side("/plant/truth", 250_000_000, payload)
    _topic, _t_ns, sent = P.unpack_side(record[P.HEADER.size:])
    files = []
    for k, sent_json in enumerate((None, sent)):
        path = tmp_path / f"{k}.mcap"
        with Recorder(path, load_dbc(), "eawd0") as rec:
            rec.write_side("/plant/truth", 0.25, loads(sent), sent_json=sent_json)
        from mcap.reader import make_reader
        with open(path, "rb") as f:
            files.append([bytes(m.data) for _s, _c, m in make_reader(f).iter_messages()])
    assert files[0] == files[1] and len(files[0]) == 1
    assert b"NaN" not in files[0][0] and b"Infinity" not in files[0][0] and b'"t_s":' in files[0][0]


def test_the_record_benchmark_prints_its_figures(tmp_path):
    """tools/bench_record.py on a synthetic recording: it runs and prints its four figures (no
    timing is asserted: which is faster is the benchmark's business, not a test's)."""
    import subprocess
    import sys
    from pathlib import Path

    from recsynth import write_synthetic

    rec = write_synthetic(tmp_path / "synthetic.mcap", events=[{"t_s": 1.0, "kind": "note"}])
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-m", "tools.bench_record", str(rec)], capture_output=True, text=True,
                         cwd=root, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert lines[0].startswith("scoring a run of 5.0 s (500 frames): recorder's copy"), lines[0]
    assert lines[1].startswith("frame codec, mean over 25 messages") and lines[2].startswith("a truth record of")
    assert lines[3].startswith("a frame recorded and decoded (close included): "), lines[3]
