"""The recorder's fast MCAP message path (`_MessageAppender`) writes the same file, byte for
byte, as mcap's own ``Writer.add_message``."""
from __future__ import annotations

import can
import pytest

from hil_sim.core.dbc import load_dbc
from hil_sim.recording import Recorder
from hil_sim.recording.writer import _MessageAppender


def _write(path, fast: bool, chunk_size: int, compression: str, decode) -> bytes:
    db = load_dbc()
    imu = db.get_message_by_name("IMU_Data")
    rec = Recorder(path, db, chunk_size=chunk_size, compression=compression, flush_interval_s=1e9,
                   decode=decode)
    assert (rec._append is not None) is True       # the installed mcap has the state it reads
    if not fast:
        rec._append = None
    rec.write_meta({"scenario": "x", "seed": 3})
    for k in range(400):
        # times out of order now and then (a late frame), a side record between frames
        t = 0.001 * k - (0.0005 if k % 37 == 5 else 0.0)
        rec.write_frame(can.Message(timestamp=t, arbitration_id=imu.frame_id,
                                    data=bytes([k & 0xFF, 1, 2, 3, 4, 5, 6, 7]), is_extended_id=False), "PLANT")
        rec.write_frame(can.Message(timestamp=t, arbitration_id=0x7FE, data=b"\x01\x02",
                                    is_extended_id=False), "TESTER")
        if k % 10 == 0:
            rec.write_side("/plant/truth", t, {"vx": 0.1 * k, "yaw": -0.01 * k})
        if k == 200:
            rec.flush()
    rec.close()
    return path.read_bytes()


@pytest.mark.parametrize("chunk_size,compression,decode", [(4096, "zstd", True), (1 << 20, "none", "deferred"),
                                                             (512, "lz4", False), (4096, "zstd", "deferred"),
                                                             (700, "none", "deferred")])
def test_fast_message_path_writes_the_same_bytes(tmp_path, chunk_size, compression, decode):
    fast = _write(tmp_path / "fast.mcap", True, chunk_size, compression, decode)
    slow = _write(tmp_path / "slow.mcap", False, chunk_size, compression, decode)
    assert len(fast) > 10_000
    assert fast == slow


def _appended_file(path, n_channels: int, fill) -> bytes:
    """The bytes of an MCAP file (2 KiB chunks, channels /t1../tN) whose messages ``fill(app)``
    adds through the fast path's `_MessageAppender`."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2048)
        w.start(profile="", library="t")
        for c in range(1, n_channels + 1):
            w.register_channel(topic=f"/t{c}", message_encoding="json", schema_id=0)
        fill(_MessageAppender.for_writer(w))
        w.finish()
    return path.read_bytes()


def test_many_messages_at_once_are_the_same_bytes_as_one_by_one(tmp_path):
    """`_MessageAppender.add_many` (the deferred decoded topics at close) against `add` in turn:
    channels interleaved, times out of order, chunks full in the middle of a batch."""
    import random

    rnd = random.Random(3)
    recs = [(1 + k % 3, 1000 * k + 5000 - (700 if k % 13 == 0 else 0),
             bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 90)))) for k in range(3000)]

    def fill(app, many: bool) -> None:
        if many:
            for a, b in ((0, 1), (1, 1000), (1000, 1001), (1001, 3000)):
                part = recs[a:b]
                app.add_many([r[0] for r in part], [r[1] for r in part], [r[2] for r in part])
        else:
            for cid, lt, data in recs:
                app.add(cid, lt, data)

    files = [_appended_file(tmp_path / f"{many}.mcap", 3, lambda app, m=many: fill(app, m)) for many in (False, True)]
    assert len(files[0]) > 100_000 and files[0] == files[1]


def test_fast_path_falls_back_without_the_writer_state():
    class NotMcap:
        pass

    assert _MessageAppender.for_writer(NotMcap()) is None


def test_reader_orders_like_mcap_log_time_order(tmp_path):
    """read_recording sorts the file's messages by log time itself (stable: ties in file
    order); the result is the order of mcap's ``iter_messages(log_time_order=True)``, here
    with frames late by up to 3 ms, equal stamps and small chunks (ties across chunks)."""
    import json

    from mcap.reader import make_reader

    from hil_sim.recording import read_recording

    path = tmp_path / "r.mcap"
    rec = Recorder(path, load_dbc(), chunk_size=700, flush_interval_s=1e9)
    for k in range(300):
        t = 0.001 * (k // 3) - (0.003 if k % 11 == 0 else 0.0)
        rec.write_frame(can.Message(timestamp=t, arbitration_id=0x100 + k % 5, data=bytes([k & 0xFF]),
                                    is_extended_id=False), "VCU")
        if k % 7 == 0:
            rec.write_side("/plant/truth", t, {"k": k})
    rec.close()
    with open(path, "rb") as f:
        expected = [json.loads(m.data)["data"] for _s, ch, m in make_reader(f).iter_messages(log_time_order=True)
                    if ch.topic.startswith("/can/")]
    got = [bytes(d).hex() for d in read_recording(path).frames.data]
    assert len(got) == 300 and got == expected
    assert got != [f"{k & 0xFF:02x}" for k in range(300)]     # the late frames are out of file order


@pytest.mark.parametrize("decode", ["deferred", False, True])
def test_frames_many_at_once_are_the_same_file_and_copy_as_one_by_one(tmp_path, decode, monkeypatch):
    """`Recorder.write_fields_many` (the in-process bench's recorder: one delivery's frames at a
    time, batched into one write when no decoded record comes between them) against
    `write_fields` frame by frame: the same file byte for byte, the same kept copy and counts,
    with odd frames (error, remote, FD, extended, unknown ids, non-finite and negative times,
    several processes) and chunks that fill in the middle of a batch."""
    db = load_dbc()
    imu = db.get_message_by_name("IMU_Data")
    cmd = db.get_message_by_name("MCU_F_InvCmd")
    frames = []
    for k in range(600):
        t = 0.001 * k
        frames.append((t, imu.frame_id, False, False, False, False, 8, bytes([k & 0xFF] * 8), "PLANT"))
        frames.append((t, cmd.frame_id, False, False, False, False, 8, bytearray([1, k & 0xFF, 0, 0, 0, 0, 0, 0]),
                       "MCU_F" if k % 5 else "tool-1"))
        if k % 50 == 7:
            frames += [(t, 0x1ABCDE, True, False, False, False, 2, b"\x01\x02", "x"),
                       (t, 0x7FF, False, True, False, False, 3, b"", ""),
                       (t, 0, False, False, True, False, 0, b"", "bus"),
                       (t, 0x123, False, False, False, True, 12, bytes(range(12)), "MCU_F"),
                       (float("nan") if k % 100 == 7 else -1.0, 0x7FE, False, False, False, False, 2, b"\x00\x01",
                        "TESTER")]
    files, copies = [], []
    one = _MessageAppender.add
    for many in (True, False):
        path = tmp_path / f"{many}.mcap"
        rec = Recorder(path, db, chunk_size=3000, flush_interval_s=1e9, decode=decode, keep=True)
        rec.write_meta({"scenario": "x"})
        adds = []
        monkeypatch.setattr(_MessageAppender, "add", lambda self, *a: (adds.append(a[0]), one(self, *a))[1])
        if many:
            for a in range(0, len(frames), 7):
                rec.write_fields_many(frames[a:a + 7])
                if a % 70 == 0:
                    rec.write_side("/plant/truth", frames[a][0], {"t_s": frames[a][0], "vx": 0.5 * a})
        else:
            for a in range(0, len(frames), 7):
                for fields in frames[a:a + 7]:
                    rec.write_fields(*fields)
                if a % 70 == 0:
                    rec.write_side("/plant/truth", frames[a][0], {"t_s": frames[a][0], "vx": 0.5 * a})
        copies.append((list(rec._kept.frames), rec.frames, rec.error_frames))
        frame_adds = adds.count(rec._frame_channel)
        # batched: a call's frames go to the file in one `add_many`, not one `add` each (decoding
        # live puts each frame's decoded record after it: frame by frame)
        assert frame_adds == (0 if many and decode is not True else len(frames))
        rec.close()
        files.append(path.read_bytes())
    assert len(files[0]) > 20_000 and files[0] == files[1]
    assert copies[0] == copies[1] and copies[0][1] == len(frames) and copies[0][2] == 12


def test_one_channel_at_once_is_the_same_bytes_as_one_by_one(tmp_path):
    """`_MessageAppender.add_channel` (a delivery's raw frames, one channel) against `add` in turn:
    times out of order, chunks full in the middle of a batch, batches of one."""
    import random

    rnd = random.Random(5)
    recs = [(1000 * k + 5000 - (700 if k % 11 == 0 else 0), bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 120))))
            for k in range(3000)]

    def fill(app, many: bool) -> None:
        for a, b in ((0, 1), (1, 1000), (1000, 1001), (1001, 2500), (2500, 3000)):
            if many:
                part = recs[a:b]
                app.add_channel(2, [r[0] for r in part], [r[1] for r in part])
            else:
                for lt, data in recs[a:b]:
                    app.add(2, lt, data)
            app.add(1, recs[a][0], b"{}")

    files = [_appended_file(tmp_path / f"{many}.mcap", 2, lambda app, m=many: fill(app, m)) for many in (False, True)]
    assert len(files[0]) > 100_000 and files[0] == files[1]
