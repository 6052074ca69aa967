"""The reader's JSON decoding (msgspec, typed frame records) against a plain `json.loads` read of
the same file, on the recorder's own files and on another writer's records; and the decoded
rows the recorder writes with msgspec (`dumps_row`) against `dumps`."""
from __future__ import annotations

import json
import math
import random
import struct

import numpy as np
import pytest
from recsynth import write_synthetic

from hil_sim.recording import RecordingError, read_recording
from hil_sim.recording.schema import FRAME_SCHEMA, FRAME_SCHEMA_NAME, dumps, dumps_row


def _plain(path):
    """Every JSON message of ``path`` by mcap's reader and `json.loads`: {topic: [(log_time, body)]}."""
    from mcap.reader import make_reader

    out: dict = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    return out


def _bits(values) -> list:
    return [struct.pack("<d", float(v)).hex() if v is not None else None for v in values]


def test_the_recorders_file_reads_as_json_loads_reads_it(tmp_path):
    path = write_synthetic(tmp_path / "r.mcap", events=[{"t_s": 1.5, "kind": "note", "text": "é ü"}])
    rec = read_recording(path, trace_hash=True)
    plain = _plain(path)
    frames = [b for _t, b in plain["/can/eawd0"]]
    assert len(rec.frames) == len(frames) == 500
    assert _bits(rec.frames.t_s) == _bits([b["timestamp"] for b in frames])
    assert list(rec.frames.id) == [b["id"] for b in frames]
    assert rec.frames.data == [bytes.fromhex(b["data"]) for b in frames]
    assert list(rec.frames.sender) == [b["sender"] for b in frames]
    assert list(rec.frames.process) == [b["process"] for b in frames]
    lat = [b for _t, b in plain["/eawd0/VCU_Lateral"]]
    for sig in ("YawRateRef", "MzCmd", "SolveStatus"):
        assert _bits(rec.message("VCU_Lateral")[sig]) == _bits([b[sig] for b in lat])
    truth = [b for _t, b in plain["/plant/truth"]]
    assert _bits(rec.truth["beta_rad"]) == _bits([b["beta_rad"] for b in truth])
    assert rec.events == [b for _t, b in plain["/events"]]


def _foreign(path, frame_records, side=(), other_channel=()):
    """A file by mcap's own writer: frame records (dicts or raw bytes) on /can/eawd0, side records
    on /plant/truth, records on /can/other."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(FRAME_SCHEMA_NAME, "jsonschema", FRAME_SCHEMA)
        can = w.register_channel("/can/eawd0", "json", sid)
        truth = w.register_channel("/plant/truth", "json", 0)
        other = w.register_channel("/can/other", "json", sid)
        for i, body in enumerate(frame_records):
            data = body if isinstance(body, bytes) else json.dumps(body).encode()
            w.add_message(can, log_time=1000 * (i + 1), data=data, publish_time=0)
        for i, data in enumerate(side):
            w.add_message(truth, log_time=1000 * (i + 1), data=data, publish_time=0)
        for i, data in enumerate(other_channel):
            w.add_message(other, log_time=1000 * (i + 1) + 1, data=data, publish_time=0)
        w.finish()
    return path


def test_another_writers_frame_records_read_as_before(tmp_path):
    """Records of another writer (an int flag, a float ID, fields left out, extra fields, a null
    stamp) are converted as int()/bool()/str() convert them; the trace hash still forms."""
    path = _foreign(tmp_path / "f.mcap", [
        {"timestamp": 0.5, "id": 0x101, "extended": 1, "dlc": 2, "data": "0a0b", "sender": "VCU", "extra": [1]},
        {"id": 0x102, "data": "ff"},                       # no stamp (the log time), no dlc (the length)
        {"timestamp": None, "id": 7.0, "data": ""},        # a null stamp, a float ID
    ], side=[b'{"t_s": 0.0, "v_m_s": NaN}', b'{"t_s": 0.001, "v_m_s": 1.5}'])
    rec = read_recording(path, trace_hash=True)
    assert list(rec.frames.id) == [0x101, 0x102, 7]
    assert list(rec.frames.extended) == [True, False, False]
    assert list(rec.frames.dlc) == [2, 1, 0]
    assert list(rec.frames.t_s) == [0.5, 2e-6, 3e-6]
    assert rec.frames.data == [b"\x0a\x0b", b"\xff", b""]
    assert math.isnan(rec.truth["v_m_s"][0]) and rec.truth["v_m_s"][1] == 1.5     # json.loads' NaN token
    assert rec.trace_sha256 is not None


def test_a_record_that_is_no_frame_is_a_one_line_error(tmp_path):
    path = _foreign(tmp_path / "g.mcap", [{"id": 1, "data": "00"}, [1, 2, 3]])
    with pytest.raises(RecordingError, match=r"g\.mcap: message on /can/eawd0 at 0\.000002 s is not a CAN "
                                             r"frame record") as exc:
        read_recording(path, require_truth=False)
    assert "\n" not in str(exc.value)
    path = _foreign(tmp_path / "h.mcap", [{"id": 1, "data": "00"}, b"{not json"])
    with pytest.raises(RecordingError, match="is not JSON"):
        read_recording(path, require_truth=False)


def test_another_channels_odd_records_only_cost_the_trace_hash(tmp_path):
    path = _foreign(tmp_path / "o.mcap", [{"id": 1, "data": "00"}], other_channel=[b'"text"'])
    rec = read_recording(path, require_truth=False, trace_hash=True)
    assert list(rec.frames.id) == [1]
    assert rec.trace_sha256 is None                       # a frame the hash cannot take
    assert read_recording(path, require_truth=False, channel="eawd0").topics["/can/other"] == 1


def test_decoded_rows_by_msgspec_read_back_as_dumps_writes_them():
    rng = random.Random(7)
    for _ in range(2000):
        row = {"timestamp": rng.uniform(0, 100), "A": struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0],
               "B": rng.randint(-10**6, 10**6), "C": rng.choice([1e-5, 1e16, -0.0, 5e-324]), "e2e_ok": rng.random() < 0.5}
        if not math.isfinite(row["A"]):
            row["A"] = float("nan")
        assert json.loads(dumps_row(row)) == json.loads(dumps(row))
    assert json.loads(dumps_row({"x": float("inf"), "y": np.float64(2.5), "z": np.int16(3)})) == \
        {"x": None, "y": 2.5, "z": 3}
