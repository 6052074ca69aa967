"""The recorder's own copy of what it wrote: a finished run's `Recording` without reading the file.

A bench scores its run from the recording (`hil_sim.bench.summary.score`). Reading the file
back decompresses every chunk and parses every record again: for an 8 s manoeuvre that is
about as much CPU as half the simulation. The recorder already held each record when it
wrote it; `KeptCopy` keeps them in write order (the file's order): the raw frames as the
fields the ``/can/`` record was made of (the payload as bytes: its hex, which only the trace
hash needs, is derived then), a decoded
topic's record as its row where the row is what reading its JSON gives (`FrameDecoder.
decode` proves it per message: the compiled codec's integers and finite floats; the
others are decoded from their JSON bytes as the reader would), every other record as the
JSON bytes written. `KeptCopy.recording` assembles them with the reader's own code
(`reader._assemble`: the other records are decoded from the very bytes in the file), so the
result is the `read_recording` of the finished file; tests/recording/test_kept_copy.py compares
the two, column by column and bit for bit.

Used only for a file that was closed normally (footer, summary, fsync): a recorder that
failed, a bench stopped by a signal, or a run longer than ``limit`` records (the copy stops
growing and the bench reads the file) reads the file as before.
"""
from __future__ import annotations

from operator import gt, itemgetter
from typing import NamedTuple

import numpy as np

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

    __slots__ = ("frame_topic", "frames", "messages", "decoded", "metadata", "channels", "limit", "usable", "_n")

    def __init__(self, frame_topic: str, limit: int = KEEP_LIMIT) -> None:
        self.frame_topic = frame_topic
        self.frames: list[tuple] = []          # (log ns, t [s], id, extended, dlc, data, sender, error, remote,
                                               #  fd, process)
        self.messages: list[tuple] = []        # (None, _Channel, _Message) in write order
        # the decoded topics' records in write order, as parallel lists: channel ids, log times [ns],
        # rows (what `loads` gives for the JSON bytes: `decoded_rows`) and the JSON bytes
        self.decoded: tuple[list, list, list, list] = ([], [], [], [])
        self.metadata: list[_Metadata] = []
        self.channels: dict[int, _Channel] = {}
        self.limit = int(limit)
        self.usable = True
        self._n = 0

    def channel(self, channel_id: int, topic: str) -> None:
        if topic.startswith("/can/") and topic != self.frame_topic:
            self.usable = False                # another channel's frames: the file is read
        self.channels[channel_id] = _Channel(topic, "json")

    def _count(self, n: int = 1) -> bool:
        """Count ``n`` more records; past the limit stop keeping (False)."""
        self._n += n
        if self._n > self.limit:
            self.drop()
            return False
        return True

    def frame(self, log_ns: int, t: float, can_id: int, extended: bool, dlc: int, data: bytes,
              sender: str, error: bool, remote: bool, fd: bool, process: str) -> None:
        if self.usable and self._count():
            self.frames.append((log_ns, t, can_id, extended, dlc, data, sender, error, remote, fd, process))

    def frames_many(self, rows: list) -> None:
        """`frame` of each row (its arguments as a tuple) in turn."""
        if self.usable and self._count(len(rows)):
            self.frames += rows

    def message(self, channel_id: int, log_ns: int, data: bytes) -> None:
        if self.usable and self._count():
            self.messages.append((None, self.channels[channel_id], _Message(log_ns, data)))

    def decoded_rows(self, channel_ids: list, log_ns: list, rows: list, data: list) -> None:
        """Decoded-topic records, in write order: ``rows[i]`` must be what `loads` gives for
        ``data[i]`` (`hil_sim.recording.decoding.FrameDecoder.decode` says which rows are)."""
        if not (self.usable and self._count(len(rows))):
            return
        cids, lts, kept_rows, datas = self.decoded
        cids += channel_ids
        lts += log_ns
        kept_rows += rows
        datas += data

    def add_metadata(self, name: str, metadata: dict) -> None:
        if self.usable:
            self.metadata.append(_Metadata(name, dict(metadata)))

    def drop(self) -> None:
        """Stop keeping (and free what was kept): the bench reads the file."""
        self.usable = False
        self.frames, self.messages, self.metadata = [], [], []
        self.decoded = ([], [], [], [])

    def recording(self, path, *, channel: str | None = None, require_truth: bool = True, trace_hash: bool = False):
        """The `Recording` ``read_recording(path, ...)`` gives for the finished file, with the same
        arguments (None: not kept). Raises `RecordingError` as the reader does (a run without
        ``/plant/truth``)."""
        if not self.usable:
            return None
        from pathlib import Path

        from hil_sim.recording.reader import _assemble, _log_time

        decoded = self._decoded_topics()
        if any(ch.topic in decoded for _s, ch, _m in self.messages):
            return None                        # a decoded topic with other records too (`write_side`): read the file
        # the reader's order: file order, then a stable sort on log time
        msgs = sorted(self.messages, key=_log_time)
        return _assemble(Path(path), msgs, self.metadata, require_truth=require_truth, channel=channel,
                         truncated=False, reason="", trace_hash=trace_hash,
                         frames_given=self._frame_columns(), decoded_given=decoded)

    def _frame_columns(self) -> tuple | None:
        """``(topic, log times, columns)`` of the frames in log-time order, the columns as the
        reader makes them of the ``/can/`` records (`reader._frame_columns`)."""
        from hil_sim.recording.reader import record_times

        frames = self.frames
        if not frames:
            return None
        cols = list(map(list, zip(*frames)))
        if any(map(gt, cols[0], cols[0][1:])):      # out of log-time order: a stable sort
            cols = list(map(list, zip(*sorted(frames, key=itemgetter(0)))))
        lts, ts, ids, ext, dlcs, data, snd, err, rtr, fd, proc = cols
        ts = record_times(lts, ts)             # (a non-finite timestamp was written as null: the log time)
        if None in dlcs:
            dlcs = [n if n is not None else len(d) for n, d in zip(dlcs, data)]
        return self.frame_topic, lts, (ts, ids, ext, dlcs, data, snd, err, rtr, fd, proc)

    def _decoded_topics(self) -> dict[str, tuple[list, list, list]]:
        """Topic -> ``(log times, rows, JSON bytes)`` of the decoded records, each topic's in the
        reader's order (write order, stable-sorted on log time), the topics in the order of their
        first record in it."""
        cids, lts, rows, data = self.decoded
        if not lts:
            return {}
        order = np.arange(len(lts))
        if any(map(gt, lts, lts[1:])):          # out of log-time order: a stable sort
            order = np.asarray(sorted(range(len(lts)), key=lts.__getitem__))
        by_time = np.asarray(cids)[order]
        # each channel's records in log-time order (a stable sort of that order on the channel), the
        # channels in the order of their first record
        grouped = order[np.argsort(by_time, kind="stable")]
        chans, first, count = np.unique(by_time, return_index=True, return_counts=True)
        starts = np.concatenate(([0], np.cumsum(count)[:-1]))
        out = {}
        for k in np.argsort(first, kind="stable").tolist():
            idx = grouped[starts[k]:starts[k] + count[k]].tolist()
            pick = itemgetter(*idx) if len(idx) > 1 else (lambda seq, i=idx[0]: (seq[i],))
            out[self.channels[int(chans[k])].topic] = (list(pick(lts)), list(pick(rows)), list(pick(data)))
        return out
