"""The recorder's batch paths at close: `FrameDecoder.decode_many` is `decode` frame by frame, and
live decoding one frame at a time writes what the batch path writes for it; a
row it calls exact is what reading its JSON back gives, to the bit; the decoded-message tables of
a `Recording` are built when first read, the same tables as built at once."""
from __future__ import annotations

import math
import random
import threading

import numpy as np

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


def test_decode_many_is_decode_frame_by_frame():
    db = load_dbc()
    frames = _frames(db, 3000, seed=7)
    one, many = FrameDecoder(db, "eawd0"), FrameDecoder(db, "eawd0")
    want = []
    for t, lt, can_id, ext, data in frames:
        got = one.decode(t, can_id, ext, data)
        if got is not None:
            want.append((got[0].topic, lt, got[1]))
    entries, times, rows, exact = many.decode_many(frames)
    assert [(e.topic, lt, r) for e, lt, r in zip(entries, times, rows)] == want
    for (_t, _lt, w), r in zip(want, rows):
        assert [type(v) for v in w.values()] == [type(v) for v in r.values()]
    assert (many.unknown_ids, many.decode_errors, many.error_ids) == (one.unknown_ids, one.decode_errors,
                                                                      one.error_ids)
    assert one.unknown_ids > 0 and one.decode_errors > 0          # the odd frames are there
    assert 0 < sum(exact) < len(exact)


def _live(path, db, frames, batch: bool):
    """``frames`` through a live-decoding recorder that keeps its copy: one `_write_decoded_one` a
    frame, or (``batch``) `_write_decoded` of a one-frame list; the file's bytes and the kept rows."""
    from hil_sim.recording import Recorder

    rec = Recorder(path, db, "eawd0", chunk_size=2048, flush_interval_s=1e9, keep=True)
    if batch:
        rec._write_decoded_one = lambda *frame: rec._write_decoded([frame])
    for k, (t, _lt, can_id, ext, data) in enumerate(frames):
        rec.write_fields(t, can_id, ext, False, False, False, len(data), data, "P")
        if k % 50 == 0:
            rec.write_side("/plant/truth", t, {"k": k})
    rec.close()
    cids, lts, rows, datas = rec._kept.decoded
    return path.read_bytes(), (cids, lts, [_bits(r) for r in rows], datas), rec.stats


def test_live_decoding_one_frame_at_a_time_is_the_batch_path_of_one_frame(tmp_path):
    db = load_dbc()
    frames = _frames(db, 3000, seed=5)
    one = _live(tmp_path / "one.mcap", db, frames, batch=False)
    batch = _live(tmp_path / "batch.mcap", db, frames, batch=True)
    assert len(one[0]) > 50_000 and one[0] == batch[0]              # the same file, byte for byte
    assert one[1] == batch[1] and len(one[1][0]) > 2000            # the same kept rows, bit for bit
    assert one[2] == batch[2] and one[2]["decode_errors"] > 0 and one[2]["unknown_ids"] > 0


def _bits(row: dict) -> list:
    return [(k, type(v), v.hex() if isinstance(v, float) else v) for k, v in row.items()]


def test_an_exact_row_is_what_its_json_reads_back_as():
    """Every shipped message's compiled rows are exact (`json_exact`), and on random payloads each
    exact row is `loads(dumps_row(row))` key by key, type by type and bit by bit."""
    db = load_dbc()
    assert all(json_exact(m) for m in db.messages)
    dec = FrameDecoder(db, "eawd0")
    frames = _frames(db, 6000, seed=11)
    entries, times, rows, exact = dec.decode_many(frames)
    checked = 0
    for entry, lt, row, ok in zip(entries, times, rows, exact):
        t, _lt, _id, _ext, data = frames[lt // 1_000_000]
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
