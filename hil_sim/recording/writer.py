"""Writing one bench recording (MCAP, JSON messages, small zstd/lz4 chunks).

Crash safety: the writer goes straight to the file descriptor (no user-space
buffer), and a chunk is closed when it reaches ``chunk_size`` or after
``flush_interval_s`` of wall time, so a writer killed with SIGKILL loses at
most the open chunk.
"""
from __future__ import annotations

import functools
import json
import math
import os
import struct
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Mapping

from hil_sim.core.jsonsafe import loads
from hil_sim.recording.decoding import DbcMessage, FrameDecoder
from hil_sim.recording.kept import KeptCopy
from hil_sim.recording.schema import (BENCH_METADATA, DEFAULT_CHANNEL, DEFAULT_CHUNK_SIZE, FRAME_SCHEMA,
                                      FRAME_SCHEMA_NAME, META_SCHEMA, META_SCHEMA_NAME, PROFILE,
                                      RECORDER_METADATA, TOPIC_META, FrameJson, can_topic, dumps, dumps_row,
                                      message_schema, side_schema, stamp)


class _DirectFile:
    """Unbuffered file for the MCAP writer: every record batch the writer emits
    (a finished chunk and its indexes) goes to the kernel at once, so a killed
    process leaves every finished chunk on disk."""

    def __init__(self, path: Path):
        self._fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")   # MCAP Message record: opcode, length, channel, sequence, times
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIXED = 2 + 4 + 8 + 8               # the record's length without its data


_BATCH = 1024                  # the close's decoded records written between two looks at the flush clock

_INDEX_HEAD = struct.Struct("<BQHI")      # MCAP MessageIndex record: opcode, length, channel, records' bytes
_INDEX_OPCODE = 0x07


@functools.cache
def _fast_message_index():
    """A subclass of ``mcap.records.MessageIndex`` whose ``records`` are flat, log time and
    offset of each message in turn (no tuple a message: nothing for the garbage collector), and
    whose ``write`` packs them at once, where the library writes two 8-byte values per message
    with a call each (the chunk's indexes, written when it closes): the same record bytes. Only
    `_MessageAppender` makes and fills these (mcap's ``ChunkBuilder.add_message`` is not called
    when it is in use)."""
    from mcap.records import MessageIndex

    class FastMessageIndex(MessageIndex):
        def write(self, stream) -> None:
            records = self.records
            n = len(records)
            stream.write(_INDEX_HEAD.pack(_INDEX_OPCODE, 2 + 4 + 8 * n, self.channel_id, 8 * n))
            stream.write(struct.pack(f"<{n}Q", *records))
    return FastMessageIndex


class _MessageAppender:
    """``mcap.writer.Writer.add_message(channel_id, log_time, data, publish_time=log_time)``
    for a chunked writer, the same bytes, statistics and indexes, with one ``struct.pack``
    per message instead of the library's half a dozen method calls and writes (the
    recorder adds tens of thousands of messages a run). It uses the writer's private state
    (mcap 1.x: ``Writer.__statistics``, ``__chunk_builder``, ``__chunk_size``,
    ``__finalize_chunk``); `for_writer` returns None when that is not there, and the
    recorder then calls the public method. tests/recording/test_writer_fast.py compares
    the two byte for byte."""

    __slots__ = ("_stats", "_builder", "_chunk_size", "_finalize")

    def __init__(self, stats, builder, chunk_size: int, finalize) -> None:
        self._stats = stats
        self._builder = builder
        self._chunk_size = chunk_size
        self._finalize = finalize

    @classmethod
    def for_writer(cls, writer) -> "_MessageAppender | None":
        try:
            stats = writer._Writer__statistics
            builder = writer._Writer__chunk_builder
            chunk_size = int(writer._Writer__chunk_size)
            finalize = writer._Writer__finalize_chunk
            builder.record_writer._buffer.tell
            builder.message_indices, builder.num_messages, builder.message_start_time
            stats.message_count, stats.channel_message_counts, stats.message_end_time
        except (AttributeError, TypeError, ValueError):
            return None
        if builder is None:
            return None
        return cls(stats, builder, chunk_size, finalize)

    def add(self, channel_id: int, log_ns: int, data: bytes) -> None:
        # Writer.add_message: the file's statistics
        st = self._stats
        if st.message_count == 0 or log_ns < st.message_start_time:
            st.message_start_time = log_ns
        if log_ns > st.message_end_time:
            st.message_end_time = log_ns
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        # ChunkBuilder.add_message: the chunk's times, its message index, the record
        b = self._builder
        if b.num_messages == 0 or log_ns < b.message_start_time:
            b.message_start_time = log_ns
        if log_ns > b.message_end_time:
            b.message_end_time = log_ns
        buf = b.record_writer._buffer          # replaced when a chunk ends: looked up each time
        offset = buf.tell()
        index = b.message_indices.get(channel_id)
        if index is None:
            index = b.message_indices[channel_id] = _fast_message_index()(channel_id=channel_id, records=[])
        index.records.extend((log_ns, offset))
        b.num_messages += 1
        # Message.write: opcode, length, channel id, sequence 0, log time, publish time, data
        buf.write(_MESSAGE_HEAD.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + len(data), channel_id, 0, log_ns, log_ns))
        buf.write(data)
        # Writer.__maybe_finalize_chunk
        if offset + _MESSAGE_HEAD.size + len(data) > self._chunk_size:
            self._finalize()

    def add_many(self, channel_ids: list, log_times: list, datas: list) -> None:
        """`add` of each ``(channel_ids[i], log_times[i], datas[i])`` in turn, the same bytes, statistics,
        indexes and chunks: a chunk's records are packed in one piece and written when the chunk is
        full (or the batch ends), its times and counts taken once."""
        n = len(datas)
        st, b = self._stats, self._builder
        counts, indices = st.channel_message_counts, b.message_indices
        index_cls = _fast_message_index()
        pack = _MESSAGE_HEAD.pack
        head_size, limit = _MESSAGE_HEAD.size, self._chunk_size
        i = 0
        while i < n:
            start = i
            offset = b.record_writer._buffer.tell()
            pieces = []
            full = False
            while i < n:
                cid, log_ns, data = channel_ids[i], log_times[i], datas[i]
                index = indices.get(cid)
                if index is None:
                    index = indices[cid] = index_cls(channel_id=cid, records=[])
                index.records.extend((log_ns, offset))
                pieces.append(pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + len(data), cid, 0, log_ns, log_ns))
                pieces.append(data)
                offset += head_size + len(data)
                i += 1
                if offset > limit:
                    full = True
                    break
            for cid in channel_ids[start:i]:
                counts[cid] += 1
            self._end_segment(log_times[start:i], pieces, full)

    def add_channel(self, channel_id: int, log_times: list, datas: list) -> None:
        """`add_many` of records that all go to ``channel_id`` (a delivery's raw frames): the same
        bytes, statistics, indexes and chunks, the channel's index and count taken once a chunk."""
        n = len(datas)
        st, b = self._stats, self._builder
        pack = _MESSAGE_HEAD.pack
        head_size, limit = _MESSAGE_HEAD.size, self._chunk_size
        fixed = _MESSAGE_FIXED
        i = 0
        while i < n:
            start = i
            offset = b.record_writer._buffer.tell()
            index = b.message_indices.get(channel_id)
            if index is None:
                index = b.message_indices[channel_id] = _fast_message_index()(channel_id=channel_id, records=[])
            records = index.records
            pieces = []
            full = False
            while i < n:
                log_ns, data = log_times[i], datas[i]
                size = len(data)
                records.append(log_ns)
                records.append(offset)
                pieces.append(pack(_MESSAGE_OPCODE, fixed + size, channel_id, 0, log_ns, log_ns))
                pieces.append(data)
                offset += head_size + size
                i += 1
                if offset > limit:
                    full = True
                    break
            st.channel_message_counts[channel_id] += i - start
            self._end_segment(log_times[start:i] if start or i < n else log_times, pieces, full)

    def _end_segment(self, seg: list, pieces: list, full: bool) -> None:
        """The end of one chunk's part of an `add_many`/`add_channel` batch (its log times ``seg``,
        its records' bytes ``pieces``; the channels' counts are the caller's): the file's statistics,
        the chunk's times and count (what `add` leaves after each record), the records written in
        one piece, and the chunk finalized when ``full``."""
        st, b = self._stats, self._builder
        n = len(seg)
        lo, hi = min(seg), max(seg)
        if st.message_count == 0 or lo < st.message_start_time:
            st.message_start_time = lo
        if hi > st.message_end_time:
            st.message_end_time = hi
        st.message_count += n
        if b.num_messages == 0 or lo < b.message_start_time:
            b.message_start_time = lo
        if hi > b.message_end_time:
            b.message_end_time = hi
        b.num_messages += n
        b.record_writer._buffer.write(b"".join(pieces))
        if full:
            self._finalize()


def compression_type(name: str):
    """The ``mcap.writer.CompressionType`` of ``zstd``, ``lz4`` or ``none`` (``""``); ValueError else."""
    from mcap.writer import CompressionType

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE, "": CompressionType.NONE}.get(str(name).lower())
    if comp is None:
        raise ValueError(f"compression {name!r}: expected zstd, lz4 or none")
    return comp


class Recorder:
    """Writes one bench recording.

    ``db``: cantools database for the decoded topics (default: the shipped DBC;
    ``None`` with ``decode=False`` writes raw frames only; ``decode="deferred"``
    writes the decoded topics at close(), off the hot path). Safe to call from
    several threads. ``close()`` is idempotent; the recorder is also a context
    manager."""

    def __init__(self, path: str | os.PathLike, db: Any = None, channel: str = DEFAULT_CHANNEL, *,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = "zstd",
                 flush_interval_s: float = 1.0, decode: bool | str = True, keep: bool = False):
        from mcap.writer import Writer

        comp = compression_type(compression)
        self.path = Path(path)
        self.channel = channel
        self._lock = threading.RLock()
        self._flush_interval_s = float(flush_interval_s)
        self._last_flush = time.monotonic()
        self._closed = False
        self._dirty = False
        self._last_log_ns = 0
        self.frames = 0
        self.decoded = 0
        self.error_frames = 0
        self.side_records: dict[str, int] = defaultdict(int)

        if decode and db is None:
            from hil_sim.core.dbc import load_dbc
            db = load_dbc()
        self._db = db if decode else None
        # decode="deferred": during the run only raw frames (and side records) are written,
        # the decoded topics are added from them at close(); a crash keeps every raw frame
        # (`hil-sim convert --repair --decode` rebuilds the decoded topics)
        self._deferred: list | None = [] if decode == "deferred" else None
        self._file = _DirectFile(self.path)
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=comp)
        self._writer.start(profile=PROFILE, library="eawd-hil-sim recorder")
        self._append = _MessageAppender.for_writer(self._writer)
        self._topics: dict[str, int] = {}
        # keep=True: a copy of every record for `recording()` (hil_sim/recording/kept.py)
        self._kept = KeptCopy(can_topic(channel)) if keep else None
        self._frame_channel = self._channel_for(can_topic(channel), FRAME_SCHEMA_NAME, FRAME_SCHEMA)
        self._frame_json = FrameJson()
        self._frame_parts: dict[tuple, tuple] = {}   # `_frames_batch`: (id, ...) -> (before, after, node)
        from hil_sim.recording.senders import SenderMap, shipped_sender_map

        self._senders = SenderMap(db) if db is not None else shipped_sender_map()
        self._decoder = FrameDecoder(self._db, channel) if self._db is not None else None

    @property
    def decode_errors(self) -> int:
        return self._decoder.decode_errors if self._decoder else 0

    @property
    def unknown_ids(self) -> int:
        return self._decoder.unknown_ids if self._decoder else 0

    # -- channels ---------------------------------------------------------------------
    def _channel_for(self, topic: str, schema_name: str, schema: bytes) -> int:
        cid = self._topics.get(topic)
        if cid is None:
            sid = self._writer.register_schema(name=schema_name, encoding="jsonschema", data=schema)
            cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._topics[topic] = cid
            if self._kept is not None:
                self._kept.channel(cid, topic)
        return cid

    def _message_channel(self, entry: DbcMessage) -> int:
        if not entry.channel_id:
            name, schema = message_schema(entry.message, entry.e2e_data_id)
            entry.channel_id = self._channel_for(entry.topic, name, schema)
        return entry.channel_id

    def _side_channel(self, topic: str, payload: Mapping) -> int:
        cid = self._topics.get(topic)
        if cid is None:
            cid = self._channel_for(topic, *side_schema(topic, payload))
        return cid

    # -- writing ----------------------------------------------------------------------
    def _add(self, channel_id: int, log_ns: int, data: bytes) -> None:
        """One record (not a decoded topic's: `_write_decoded`) to the file and to the kept copy."""
        if self._kept is not None and channel_id != self._frame_channel:
            self._kept.message(channel_id, log_ns, data)
        self._put(channel_id, log_ns, data)

    def _put(self, channel_id: int, log_ns: int, data: bytes) -> None:
        """One record to the file (the flush clock looked at after it)."""
        self._append_record(channel_id, log_ns, data)
        self._flush_if_due()

    def _append_record(self, channel_id: int, log_ns: int, data: bytes) -> None:
        """One record to the file (`_put` without the look at the flush clock)."""
        if self._append is not None:
            self._append.add(channel_id, log_ns, data)
        else:
            self._writer.add_message(channel_id=channel_id, log_time=log_ns, data=data,
                                     publish_time=log_ns)
        self._dirty = True
        if log_ns > self._last_log_ns:
            self._last_log_ns = log_ns

    def _flush_if_due(self) -> None:
        now = time.monotonic()
        if self._dirty and now - self._last_flush >= self._flush_interval_s:
            self._writer.flush()
            self._dirty = False
            self._last_flush = now

    def maybe_flush(self) -> None:
        """Close the open chunk if it is older than ``flush_interval_s`` (for an idle
        bus: the pump calls this while it waits)."""
        with self._lock:
            if not self._closed:
                self._flush_if_due()

    @staticmethod
    def _ns(t_s: float) -> int:
        if t_s is None or not math.isfinite(t_s) or t_s < 0:
            return 0
        return int(round(t_s * 1e9))

    def write_frame(self, msg, sender: str = "") -> None:
        """Record one delivered frame (raw, and decoded when the DBC knows it).
        ``sender``: the process (bus client) that sent it; the record's ``sender`` is the
        message's transmitter by the DBC, ``process`` this name (`senders`).
        Never raises for a frame that does not decode; those are counted."""
        self.write_fields(float(msg.timestamp or 0.0), int(msg.arbitration_id), bool(msg.is_extended_id),
                          bool(msg.is_remote_frame), bool(msg.is_error_frame), bool(msg.is_fd), int(msg.dlc),
                          bytes(msg.data or b""), str(sender or ""))

    def write_fields(self, t: float, can_id: int, extended: bool, remote: bool, error: bool, fd: bool,
                     dlc: int, data: bytes, process: str) -> None:
        """`write_frame` from the frame's fields: time [s] (float), id, flags as bools, dlc,
        payload (bytes) and the sending process's name (str)."""
        with self._lock:
            if self._closed:
                return
            self._frame(t, can_id, extended, remote, error, fd, dlc, data, process)
            self._flush_if_due()

    def write_fields_many(self, frames) -> None:
        """`write_fields` of each ``(t, id, extended, remote, error, fd, dlc, data, process)`` in
        ``frames``, in order, under one look at the lock and the flush clock (an in-process bench
        hands its recorder every frame of a delivery so, `hil_sim.recording.pump`)."""
        with self._lock:
            if self._closed or not frames:
                return
            if self._append is not None and (self._decoder is None or self._deferred is not None):
                self._frames_batch(frames)
            else:
                frame = self._frame
                for fields in frames:
                    frame(*fields)
            self._flush_if_due()

    def _frames_batch(self, frames) -> None:
        """`_frame` of each frame in ``frames``, in order, when no decoded record comes between
        two frames' records (decoding deferred or off): the same ``/can/`` records (the bytes
        `FrameJson` makes: the pieces around the timestamp and the payload, cached per id,
        flags, dlc and process, with the sending node), written in one piece
        (`_MessageAppender.add_channel`: the same bytes, statistics, indexes and chunks as one
        `add` each), the same kept copy and deferred list."""
        parts = self._frame_parts
        kept, deferred = self._kept, self._deferred
        ns = self._ns
        log_times, datas = [], []
        kept_rows = [] if kept is not None else None
        errors = 0
        for t, can_id, extended, remote, error, fd, dlc, data, process in frames:
            log_ns = ns(t)
            key = (can_id, extended, dlc, remote, error, fd, process)
            got = parts.get(key)
            if got is None:
                node = process if error else self._senders.node_of(can_id, extended, process)
                got = parts[key] = (*self._frame_json.parts(can_id, extended, dlc, node, error, remote, fd,
                                                            process), node)
            before, after, node = got
            log_times.append(log_ns)
            datas.append(b'{"timestamp":' + stamp(t) + before + data.hex().encode() + after)
            if kept_rows is not None:
                kept_rows.append((log_ns, t, can_id, extended, dlc, data if data.__class__ is bytes else bytes(data),
                                  node, error, remote, fd, process))
            if error:
                errors += 1
            elif remote or deferred is None:
                pass
            else:
                deferred.append((t, log_ns, can_id, extended, data))
        self._append.add_channel(self._frame_channel, log_times, datas)   # `_put_many` of one channel
        self._dirty = True
        last = max(log_times)
        if last > self._last_log_ns:
            self._last_log_ns = last
        if kept_rows is not None:
            kept.frames_many(kept_rows)
        self.frames += len(datas)
        self.error_frames += errors

    def _frame(self, t: float, can_id: int, extended: bool, remote: bool, error: bool, fd: bool,
               dlc: int, data: bytes, process: str) -> None:
        """One frame's ``/can/`` record, and (decoding live) its decoded record after it, or (deferred)
        the frame kept for the close; the lock held, the flush clock left to the caller."""
        log_ns = self._ns(t)
        # the record {"timestamp", "id", "extended", "dlc", "data", "sender", "error_frame",
        # "remote_frame", "fd", "process"} as dumps writes it
        node = process if error else self._senders.node_of(can_id, extended, process)
        self._append_record(self._frame_channel, log_ns, self._frame_json(
            t, can_id, extended, dlc, data.hex(), node, error, remote, fd, process))
        if self._kept is not None:
            self._kept.frame(log_ns, t, can_id, extended, dlc, data if data.__class__ is bytes else bytes(data),
                             node, error, remote, fd, process)
        self.frames += 1
        if error:
            self.error_frames += 1
        elif remote or self._decoder is None:
            pass
        elif self._deferred is not None:
            self._deferred.append((t, log_ns, can_id, extended, data))
        else:
            self._write_decoded(((t, log_ns, can_id, extended, data),))

    def _write_decoded(self, frames) -> None:
        """The decoded-topic records of ``frames`` (``(t, log ns, id, extended, data)``, in order: one
        frame's as it is written when decoding live, all at close when deferred), each channel
        registered just before its first record, written in one piece (`_MessageAppender.add_many`)
        between registrations and every `_BATCH` records (then a look at the flush clock; the caller
        looks after the last); the kept copy takes a row itself where it is what reading its JSON
        gives (`FrameDecoder.decode`: ``exact``), else that JSON read."""
        decode, kept = self._decoder.decode, self._kept
        cids, log_times, datas, rows = [], [], [], []
        n = a = 0                              # records made, the first not written yet
        for t, log_ns, can_id, extended, data in frames:
            got = decode(t, can_id, extended, data)
            if got is None:
                continue
            entry, row, exact = got
            cid = entry.channel_id
            if not cid or n - a >= _BATCH:
                if n > a:
                    self._put_many(cids[a:], log_times[a:], datas[a:])
                    a = n
                    self._flush_if_due()
                if not cid:
                    cid = self._message_channel(entry)
            body = dumps_row(row)
            cids.append(cid)
            log_times.append(log_ns)
            datas.append(body)
            if kept is not None:
                rows.append(row if exact else loads(body))
            n += 1
        if a == 0:
            if not n:
                return
            self._put_many(cids, log_times, datas)
        elif a < n:
            self._put_many(cids[a:], log_times[a:], datas[a:])
        self.decoded += n
        if kept is not None:
            kept.decoded_rows(cids, log_times, rows, datas)

    def _put_many(self, cids: list, log_times: list, datas: list) -> None:
        """`_append_record` of each record in turn (the flush clock left to the caller)."""
        if self._append is None:
            for cid, lt, data in zip(cids, log_times, datas):
                self._writer.add_message(channel_id=cid, log_time=lt, data=data, publish_time=lt)
        elif len(datas) == 1:
            self._append.add(cids[0], log_times[0], datas[0])
        else:
            self._append.add_many(cids, log_times, datas)
        self._dirty = True
        last = max(log_times)
        if last > self._last_log_ns:
            self._last_log_ns = last

    def write_side(self, topic: str, t_s: float, payload: Mapping, sent_json: bytes | None = None) -> None:
        """Record one side-channel record (``/plant/truth``, ``/events``, ...). ``sent_json``: the
        record's JSON as the bus carried it (`hil_sim.bus.protocol.pack_side`: compact, the same
        encoder and fallback as `dumps`), with ``payload`` its decoded form; written as it is when
        it is what `dumps` would write: a mapping that has its ``t_s``, no NaN or infinity
        (`pack_side` writes them as tokens, `dumps` as null)."""
        with self._lock:
            if self._closed:
                return
            if not topic.startswith("/"):
                topic = "/" + topic
            if sent_json is not None and isinstance(payload, Mapping) and "t_s" in payload \
                    and b"NaN" not in sent_json and b"Infinity" not in sent_json:
                data, body = sent_json, payload
            else:
                body = dict(payload) if isinstance(payload, Mapping) else {"value": payload}
                body.setdefault("t_s", t_s)
                data = dumps(body)
            self._add(self._side_channel(topic, body), self._ns(t_s), data)
            self.side_records[topic] += 1

    def write_meta(self, meta: Mapping, t_s: float | None = None) -> None:
        """Record bench metadata (scenario, calibration, versions, command line).
        Written as a ``/bench/meta`` message and mirrored as an MCAP metadata record;
        several calls merge (later keys win) when read back."""
        with self._lock:
            if self._closed:
                return
            body = dict(meta)
            log_ns = self._ns(t_s) if t_s is not None else self._last_log_ns
            cid = self._channel_for(TOPIC_META, META_SCHEMA_NAME, META_SCHEMA)
            self._add(cid, log_ns, dumps(body))
            self._add_metadata(BENCH_METADATA, {str(k): dumps(v).decode() for k, v in body.items()})

    def flush(self) -> None:
        """Close the open chunk now (it is on disk when this returns)."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._dirty = False
                self._last_flush = time.monotonic()

    @property
    def stats(self) -> dict:
        error_ids = self._decoder.error_ids if self._decoder else {}
        return {"frames": self.frames, "decoded": self.decoded, "decode_errors": self.decode_errors,
                "error_frames": self.error_frames, "unknown_ids": self.unknown_ids,
                "side_records": dict(self.side_records),
                "decode_error_ids": {f"0x{k:X}": v for k, v in error_ids.items()}}

    def close(self, *, decode_deferred: bool = True) -> None:
        """Write the summary and footer; idempotent. ``decode_deferred=False`` (a bench
        stopped by a signal must stop at once): the deferred decoded topics are left out
        and the recorder stats say how many frames were not decoded (``undecoded_frames``);
        `read_recording` then decodes the raw frames itself."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                undecoded = 0
                if self._deferred:
                    deferred, self._deferred = self._deferred, None
                    if decode_deferred:
                        # what the run recorded on disk first: a close that fails while it writes
                        # the decoded topics (an I/O error, a signal) loses none of it
                        self._writer.flush()
                        self._write_decoded(deferred)
                    else:
                        undecoded = len(deferred)
                stats = self.stats
                if undecoded:
                    stats["undecoded_frames"] = undecoded
                self._add_metadata(RECORDER_METADATA, {k: json.dumps(v) for k, v in stats.items()})
                self._writer.finish()
                self._file.fsync()
                if undecoded and self._kept is not None:
                    self._kept.drop()            # the file lacks the decoded topics the copy would give
            except BaseException:
                if self._kept is not None:
                    self._kept.drop()            # a close that failed: only the file tells what is there
                raise
            finally:
                self._file.close()

    def _add_metadata(self, name: str, metadata: dict) -> None:
        self._writer.add_metadata(name, metadata)
        if self._kept is not None:
            self._kept.add_metadata(name, metadata)

    def recording(self, *, channel: str | None = None, require_truth: bool = True, trace_hash: bool = False):
        """After a normal `close` of a recorder made with ``keep=True``: the `Recording`
        ``read_recording(self.path, ...)`` gives for the file, from the recorder's own copy (no
        file read). None when there is no copy (``keep=False``, a close that failed, too long a
        run, a decoded topic that side records were written to as well) or the file was closed
        without its deferred decoded topics: read the file."""
        with self._lock:
            kept = self._kept
            if kept is None or not self._closed:
                return None
            return kept.recording(self.path, channel=channel, require_truth=require_truth, trace_hash=trace_hash)

    def drop_copy(self) -> None:
        """Free the kept copy (`recording` then returns None)."""
        with self._lock:
            if self._kept is not None:
                self._kept.drop()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
