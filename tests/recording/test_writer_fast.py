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
                                                             (512, "lz4", False)])
def test_fast_message_path_writes_the_same_bytes(tmp_path, chunk_size, compression, decode):
    fast = _write(tmp_path / "fast.mcap", True, chunk_size, compression, decode)
    slow = _write(tmp_path / "slow.mcap", False, chunk_size, compression, decode)
    assert len(fast) > 10_000
    assert fast == slow


def test_fast_path_falls_back_without_the_writer_state():
    class NotMcap:
        pass

    assert _MessageAppender.for_writer(NotMcap()) is None
