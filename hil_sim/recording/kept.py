"""The recorder's own copy of what it wrote: a finished run's `Recording` without reading the file.

A bench scores its run from the recording (`hil_sim.bench.summary.score`). Reading the file
back decompresses every chunk and parses every record again: for an 8 s manoeuvre that is
about as much CPU as half the simulation. The recorder already held each record when it
wrote it; `KeptCopy` keeps them in write order (the file's order): the raw frames as the
fields the ``/can/`` record was made of, every other record as the JSON bytes written.
`KeptCopy.recording` assembles them with the reader's own code (`reader._assemble`: the
other records are decoded from the very bytes in the file), so the result is the
`read_recording` of the finished file; tests/recording/test_kept_copy.py compares the two,
column by column and bit for bit.

Used only for a file that was closed normally (footer, summary, fsync): a recorder that
failed, a bench stopped by a signal, or a run longer than ``limit`` records (the copy stops
growing and the bench reads the file) reads the file as before.
"""
from __future__ import annotations

import math
from operator import itemgetter
from typing import NamedTuple

KEEP_LIMIT = 300_000            # records kept (frames + others, ~200 B each: ~60 MB): ~3.5 min of bench
                                # traffic; a longer run (a wall-clock session) frees its copy and reads its file


class _Channel(NamedTuple):
    topic: str
    message_encoding: str


class _Message(NamedTuple):
    log_time: int
    data: bytes


class _Metadata(NamedTuple):
    name: str
    metadata: dict


class KeptCopy:
    """What one `Recorder` wrote, kept while it writes (the recorder holds its lock)."""

    __slots__ = ("frame_topic", "frames", "messages", "metadata", "channels", "limit", "usable", "_n")

    def __init__(self, frame_topic: str, limit: int = KEEP_LIMIT) -> None:
        self.frame_topic = frame_topic
        self.frames: list[tuple] = []          # (log ns, t [s], id, extended, dlc, data, sender, error, remote, fd, process)
        self.messages: list[tuple] = []        # (None, _Channel, _Message) in write order
        self.metadata: list[_Metadata] = []
        self.channels: dict[int, _Channel] = {}
        self.limit = int(limit)
        self.usable = True
        self._n = 0

    def channel(self, channel_id: int, topic: str) -> None:
        if topic.startswith("/can/") and topic != self.frame_topic:
            self.usable = False                # another channel's frames: the file is read
        self.channels[channel_id] = _Channel(topic, "json")

    def _count(self) -> bool:
        self._n += 1
        if self._n > self.limit:
            self.drop()
            return False
        return True

    def frame(self, log_ns: int, t: float, can_id: int, extended: bool, dlc: int, data: bytes, sender: str,
              error: bool, remote: bool, fd: bool, process: str) -> None:
        if self.usable and self._count():
            self.frames.append((log_ns, t, can_id, extended, dlc, data, sender, error, remote, fd, process))

    def message(self, channel_id: int, log_ns: int, data: bytes) -> None:
        if self.usable and self._count():
            self.messages.append((None, self.channels[channel_id], _Message(log_ns, data)))

    def add_metadata(self, name: str, metadata: dict) -> None:
        if self.usable:
            self.metadata.append(_Metadata(name, dict(metadata)))

    def drop(self) -> None:
        """Stop keeping (and free what was kept): the bench reads the file."""
        self.usable = False
        self.frames, self.messages, self.metadata = [], [], []

    def recording(self, path, *, channel: str | None = None, require_truth: bool = True, trace_hash: bool = False):
        """The `Recording` ``read_recording(path, ...)`` gives for the finished file, with the same
        arguments (None: not kept). Raises `RecordingError` as the reader does (a run without
        ``/plant/truth``)."""
        if not self.usable:
            return None
        from pathlib import Path

        from hil_sim.recording.reader import _assemble, _FrameRecord, _log_time

        # the reader's order: file order, then a stable sort on log time
        frames = sorted(self.frames, key=itemgetter(0))
        msgs = sorted(self.messages, key=_log_time)
        # a /can/ record as the reader decodes it: a non-finite timestamp was written as null
        records = [(lt, _FrameRecord(id=can_id, timestamp=t if math.isfinite(t) else None, extended=ext, dlc=dlc,
                                     data=data.hex(), sender=sender, error_frame=err, remote_frame=rtr, fd=fd,
                                     process=proc))
                   for lt, t, can_id, ext, dlc, data, sender, err, rtr, fd, proc in frames]
        return _assemble(Path(path), msgs, self.metadata, require_truth=require_truth, channel=channel,
                         truncated=False, reason="", trace_hash=trace_hash,
                         frames_given=(self.frame_topic, records) if records else None)

