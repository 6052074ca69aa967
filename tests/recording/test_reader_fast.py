"""The reader's own chunk parser (`_indexed_messages`) against mcap's reader, and the trace hash
`read_recording(trace_hash=True)` computes in its pass against the campaign's file-based one."""
from __future__ import annotations

import pytest
from recsynth import write_synthetic

from hil_sim.campaign.runs import trace_sha256
from hil_sim.recording import RecordingError, read_recording
from hil_sim.recording.reader import _indexed_messages


def _library(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return list(make_reader(f, validate_crcs=True).iter_messages(log_time_order=False))


def _ours(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return _indexed_messages(f, make_reader(f).get_summary())


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunk_parser_gives_mcaps_messages_in_its_order(tmp_path, compression):
    path = write_synthetic(tmp_path / "r.mcap", chunk_size=4096, compression=compression)   # many chunks
    lib, ours = _library(path), _ours(path)
    assert len(ours) == len(lib) > 500
    for (s1, c1, m1), (s2, c2, m2) in zip(lib, ours):
        assert (c1.topic, c1.id, s1 and s1.id) == (c2.topic, c2.id, s2 and s2.id)
        assert (m1.channel_id, m1.sequence, m1.log_time, m1.publish_time, m1.data) == \
            (m2.channel_id, m2.sequence, m2.log_time, m2.publish_time, m2.data)


def test_trace_hash_of_the_read_is_the_files(tmp_path):
    path = write_synthetic(tmp_path / "r.mcap", chunk_size=4096)
    rec = read_recording(path, trace_hash=True)
    assert rec.trace_sha256 == trace_sha256(path)
    assert read_recording(path).trace_sha256 is None            # only when asked


def test_a_corrupt_chunk_is_still_a_one_line_error(tmp_path):
    path = write_synthetic(tmp_path / "r.mcap", compression="none")
    raw = bytearray(path.read_bytes())
    i = raw.index(b"YawRateRef") + 40                 # inside the first chunk's messages
    raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(RecordingError, match="corrupt MCAP chunk"):
        read_recording(path)
