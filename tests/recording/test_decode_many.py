"""The recorder's one path for frames and decoded records: `Recorder.write_fields_many` of a
delivery writes what `write_fields` frame by frame writes (the file byte for byte, the kept rows bit
for bit), decoding live or deferred to the close, and the decoded records of both are the same; a
row `FrameDecoder.decode` calls exact is what reading its JSON back gives, to the bit; the
decoded-message tables of a `Recording` are built when first read, the same tables as built at once."""
from __future__ import annotations

import math
import random
import threading

import numpy as np
import pytest

from hil_sim.core.dbc import load_dbc
from hil_sim.core.jsonsafe import loads
from hil_sim.recording.decoding import FrameDecoder, json_exact
from hil_sim.recording.reader import Tables, _table
from hil_sim.recording.schema import dumps_row


def _frames(db, n: int, seed: int) -> list:
    """``(t, log ns, id, extended, data)``: random payloads of every DBC message, some of another
    length (cantools decides), unknown IDs and odd timestamps."""
    rnd = random.Random(seed)
    msgs = list(db.messages)
    out = []
    for k in range(n):
        m = rnd.choice(msgs)
        length = m.length if k % 23 else rnd.choice([1, m.length - 1, m.length + 1])
        can_id, ext = (m.frame_id, bool(m.is_extended_frame)) if k % 31 else (0x7FE, False)
        t = 0.001 * k if k % 41 else rnd.choice([math.nan, math.inf, 0])
        out.append((t, k * 1_000_000, can_id, ext, bytes(rnd.getrandbits(8) for _ in range(max(0, length)))))
    return out


def _write(path, db, frames, decode, batches: bool):
    """``frames`` through a recorder that keeps its copy (the flush clock off): `write_fields` a frame,
    or (``batches``) `write_fields_many` of runs of 1-40 frames; the file's bytes, the kept decoded
    rows and the stats."""
    from hil_sim.recording import Recorder

    rec = Recorder(path, db, "eawd0", chunk_size=2048, flush_interval_s=1e9, keep=True, decode=decode)
    fields = [(t, can_id, ext, False, False, False, len(data), data, "P") for t, _lt, can_id, ext, data in frames]
    fields[7:7] = [(0.007, 0x0, False, False, True, False, 0, b"", "P"),       # an error frame, a remote frame
                   (0.007, frames[3][2], frames[3][3], True, False, False, 0, b"", "P")]
    rnd = random.Random(2)
    for block in range(0, len(fields), 50):              # a side record after every 50 frames
        k, end = block, min(block + 50, len(fields))
        while k < end:
            n = min(rnd.randint(1, 40), end - k)
            if batches:
                rec.write_fields_many(fields[k:k + n])
            else:
                for f in fields[k:k + n]:
                    rec.write_fields(*f)
            k += n
        rec.write_side("/plant/truth", fields[end - 1][0], {"k": block})
    rec.close()
    cids, lts, rows, datas = rec._kept.decoded
    return path.read_bytes(), (cids, lts, [_bits(r) for r in rows], datas), rec.stats


@pytest.mark.parametrize("decode", [True, "deferred"])
def test_a_delivery_at_once_is_its_frames_one_by_one(tmp_path, decode):
    db = load_dbc()
    frames = _frames(db, 3000, seed=5)
    one = _write(tmp_path / "one.mcap", db, frames, decode, batches=False)
    many = _write(tmp_path / "many.mcap", db, frames, decode, batches=True)
    assert len(one[0]) > 50_000 and one[0] == many[0]               # the same file, byte for byte
    assert one[1] == many[1] and len(one[1][0]) > 2000             # the same kept rows, bit for bit
    assert one[2] == many[2] and one[2]["decode_errors"] > 0 and one[2]["unknown_ids"] > 0
    assert one[2]["error_frames"] == 1


def test_live_and_deferred_decoding_write_the_same_decoded_records(tmp_path):
    """The decoded records, decoding live (each after its frame) and at close, are the same records
    per topic; only where they are in the file differs."""
    from hil_sim.recording import read_recording

    db = load_dbc()
    frames = _frames(db, 3000, seed=9)
    got = {}
    for decode in (True, "deferred"):
        _write(tmp_path / f"{decode}.mcap", db, frames, decode, batches=True)
        rec = read_recording(tmp_path / f"{decode}.mcap", require_truth=False)
        got[decode] = {name: [_bits(r) for r in table_rows(rec, name)] for name in rec.messages}
    assert got[True] == got["deferred"] and sum(map(len, got[True].values())) > 2000


def table_rows(rec, name: str) -> list[dict]:
    table = rec.messages[name]
    cols = list(table)
    return [{c: (v.item() if hasattr(v, "item") else v) for c, v in zip(cols, vals)}
            for vals in zip(*(table[c] for c in cols))]


def _bits(row: dict) -> list:
    return [(k, type(v), v.hex() if isinstance(v, float) else v) for k, v in row.items()]


def test_an_exact_row_is_what_its_json_reads_back_as():
    """Every shipped message's compiled rows are exact (`json_exact`), and on random payloads each
    exact row is `loads(dumps_row(row))` key by key, type by type and bit by bit."""
    db = load_dbc()
    assert all(json_exact(m) for m in db.messages)
    dec = FrameDecoder(db, "eawd0")
    frames = _frames(db, 6000, seed=11)
    checked = 0
    for t, _lt, can_id, ext, data in frames:
        got = dec.decode(t, can_id, ext, data)
        if got is None:
            continue
        entry, row, ok = got
        # not exact: a payload of another length (cantools decoded it) or a timestamp not a finite float
        assert ok == (len(data) == entry.message.length and isinstance(t, float) and math.isfinite(t))
        if ok:
            assert _bits(loads(dumps_row(row))) == _bits(row), row
            checked += 1
    assert checked > 5000


def test_json_exact_refuses_what_could_leave_the_bound():
    class Conv:
        def __init__(self, scale, offset):
            self.scale, self.offset = scale, offset

    class Sig:
        def __init__(self, length, scale, offset=0):
            self.length, self.conversion = length, Conv(scale, offset)

    class Msg:
        def __init__(self, *signals):
            self.signals = signals

    assert json_exact(Msg(Sig(16, 0.01, -40.0), Sig(8, 1), Sig(64, 1), Sig(64, 1000, -7)))   # ints of any size
    assert not json_exact(Msg(Sig(16, 0.01), Sig(8, 1e300)))        # a float that could overflow to inf
    assert not json_exact(Msg(Sig(64, 1, 2e300)))
    assert not json_exact(Msg(Sig(8, np.float64(0.5))))             # not a plain float


def test_64_bit_and_larger_integers_read_back_as_themselves():
    for v in (2**64 - 1, -2**63, 2**64 + 1, -2**63 - 1, 10**30):
        got = loads(dumps_row({"timestamp": 1.0, "x": v}))["x"]
        assert type(got) is int and got == v


def _rows(n: int, seed: int):
    rnd = random.Random(seed)
    rows = [{"timestamp": 0.01 * k, "a": rnd.random(), "n": k, "ok": k % 3 == 0} for k in range(n)]
    rows[5] = {"timestamp": 0.05, "a": 1.5, "extra": "x"}          # a row of other fields
    return rows, [r["timestamp"] for r in rows]


def test_tables_are_built_when_read_and_are_the_eager_tables():
    data = {f"M{k}": _rows(50 + k, seed=k) for k in range(5)}
    tables = Tables(data)
    assert list(tables) == list(data) and len(tables) == 5
    assert "M3" in tables and "nope" not in tables
    assert tables._built == {}                                      # iteration, len and `in` built nothing
    assert tables.get("nope") is None
    for name, (rows, times) in data.items():
        eager = _table(name, rows, times)
        lazy = tables[name]
        assert tables[name] is lazy                                 # built once
        assert list(lazy) == list(eager)
        for col in eager:
            a, b = np.asarray(lazy[col]), np.asarray(eager[col])
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes() if a.dtype.kind != "O" else \
                a.tolist() == b.tolist()
    assert tables._pending == {}                                    # the rows are let go once built


def test_tables_read_from_several_threads_give_one_table():
    tables = Tables({"M": _rows(2000, seed=1)})
    got, barrier = [], threading.Barrier(4)

    def read():
        barrier.wait()
        got.append(tables["M"])

    threads = [threading.Thread(target=read) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(got) == 4 and all(t is got[0] for t in got)
