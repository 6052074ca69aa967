"""Reading a bench recording back into column arrays (`Recording`), for reports,
metrics, replay and conversion.

A finished file is read with the official reader, chunk CRCs validated
(``mcap.reader.make_reader(..., validate_crcs=True)``). A file without footer (the
writer died) is refused with a one-line error unless ``allow_truncated=True``; it is
then read by the salvage scan (`hil_sim.recording.salvage`), every chunk that
validates.
"""
from __future__ import annotations

import hashlib
import heapq
import json
import math
import os
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Iterable, Iterator, Mapping, NamedTuple

import msgspec
import numpy as np

from hil_sim.core.jsonsafe import loads
from hil_sim.recording.salvage import salvage
from hil_sim.recording.schema import (BENCH_METADATA, DEFAULT_CHANNEL, RECORDER_METADATA, TOPIC_EVENTS,
                                      TOPIC_META, TOPIC_TRUTH, RecordingError, can_topic, one_line)


class Table(Mapping):
    """Column arrays of one topic: ``t_s`` (seconds) plus one array per field."""

    def __init__(self, name: str, columns: dict[str, np.ndarray]):
        self.name = name
        self._cols = columns

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self._cols[key]
        except KeyError:
            raise KeyError(f"{self.name}: no field {key!r}") from None

    def __iter__(self):
        return iter(self._cols)

    def __len__(self) -> int:            # number of fields
        return len(self._cols)

    @property
    def t_s(self) -> np.ndarray:
        return self._cols["t_s"]

    @property
    def n(self) -> int:                  # number of samples
        return int(self._cols["t_s"].size) if "t_s" in self._cols else 0

    @property
    def fields(self) -> list[str]:
        return [k for k in self._cols if k != "t_s"]

    def has(self, key: str) -> bool:
        return key in self._cols and self._cols[key].size > 0

    def __repr__(self) -> str:
        return f"Table({self.name!r}, n={self.n}, fields={len(self._cols) - 1})"


class Tables(Mapping):
    """A recording's decoded-message tables by name (`Recording.messages`), each table built from its
    rows when it is first read (`_table`, the same `Table` as built at once): scoring reads two of the
    twenty, a replay or a plot a few. Iteration, ``len`` and ``in`` build nothing."""

    def __init__(self, rows: dict[str, tuple[list, list]]):
        self._names = dict.fromkeys(rows)   # the names in order (a dict: `in` without a scan)
        self._pending = dict(rows)          # name -> (rows, times), until the table is built
        self._built: dict[str, Table] = {}

    def __getitem__(self, name: str) -> Table:
        try:
            return self._built[name]
        except KeyError:
            pass
        got = self._pending.get(name)
        if got is None:                     # not a topic, or built meanwhile by another thread
            return self._built[name]
        table = self._built.setdefault(name, _table(name, *got))
        self._pending.pop(name, None)       # the rows are no longer needed
        return table

    def __contains__(self, name) -> bool:
        return name in self._names

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return f"Tables({list(self._names)!r})"


@dataclass
class Frames:
    """Raw frames in delivery order."""

    t_s: np.ndarray
    id: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    data: list[bytes]
    sender: np.ndarray              # transmitting node by the DBC (`hil_sim.recording.senders`)
    error_frame: np.ndarray
    remote_frame: np.ndarray
    fd: np.ndarray
    process: np.ndarray | None = None   # the bus client that sent it (same as sender if unknown)

    def __post_init__(self) -> None:
        if self.process is None:
            self.process = self.sender.copy()

    def __len__(self) -> int:
        return int(self.t_s.size)

    def messages(self, channel: str | None = None) -> Iterator:
        """The frames as ``can.Message`` objects (timestamps as recorded)."""
        import can
        for i in range(len(self)):
            yield can.Message(timestamp=float(self.t_s[i]), arbitration_id=int(self.id[i]),
                              is_extended_id=bool(self.extended[i]), dlc=int(self.dlc[i]),
                              data=self.data[i], is_error_frame=bool(self.error_frame[i]),
                              is_remote_frame=bool(self.remote_frame[i]), is_fd=bool(self.fd[i]),
                              channel=channel, check=False)


@dataclass
class Recording:
    path: Path
    channel: str
    frames: Frames
    messages: Mapping[str, Table]          # `Tables`: each built when first read
    truth: Table
    events: list[dict]
    meta: dict
    topics: dict[str, int]
    side: dict[str, list[dict]] = field(default_factory=dict)   # other side-channel topics
    recorder_stats: dict = field(default_factory=dict)
    truncated: bool = False            # read with allow_truncated from a file without footer
    truncation_reason: str = ""
    trace_sha256: str | None = None    # with read_recording(trace_hash=True): see there
    # the log time [s] of each of ``events`` (same order): when the record reached the recording's
    # (bus) time line; an ECU's event ``t_s`` is on its own clock on the wall clock
    event_log_s: list[float] = field(default_factory=list)

    def message(self, name: str) -> Table:
        try:
            return self.messages[name]
        except KeyError:
            raise RecordingError(f"{self.path}: no {name} messages recorded") from None

    def has_message(self, name: str) -> bool:
        return name in self.messages and self.messages[name].n > 0

    @property
    def has_truth(self) -> bool:
        return self.truth.n > 0

    @property
    def scenario(self) -> dict | None:
        s = self.meta.get("scenario")
        return s if isinstance(s, dict) else None

    @property
    def scenario_name(self) -> str:
        s = self.scenario or {}
        return str(self.meta.get("scenario_name") or s.get("name") or self.path.stem)

    @property
    def controller(self) -> str:
        c = self.meta.get("controller")
        if not c:
            c = ((self.scenario or {}).get("ecu") or {}).get("controller")
        return str(c or "?")

    @property
    def sim_time_s(self) -> float:
        """Bus time of the last truth sample (else the last frame); 0 when empty."""
        if self.truth.n:
            return float(self.truth.t_s[-1])
        if len(self.frames):
            return float(self.frames.t_s[-1])
        return 0.0

    @property
    def duration_s(self) -> float:
        ts = [a for a in (self.truth.t_s if self.truth.n else None,
                          self.frames.t_s if len(self.frames) else None) if a is not None]
        if not ts:
            return 0.0
        return float(max(a[-1] for a in ts) - min(a[0] for a in ts))

    def iter_decoded(self, names: Iterable[str] | None = None) -> Iterator[tuple[float, str, dict]]:
        """Decoded messages merged in time order: ``(t_s, name, {signal: value})``.
        Stable for equal times (message order by name)."""
        wanted = sorted(self.messages if names is None else [n for n in names if n in self.messages])
        def rows(name: str):
            tab = self.messages[name]
            cols = [(k, v) for k, v in tab.items() if k != "t_s"]
            for i in range(tab.n):
                yield float(tab.t_s[i]), name, {k: v[i].item() if hasattr(v[i], "item") else v[i]
                                                 for k, v in cols}
        yield from heapq.merge(*(rows(n) for n in wanted), key=lambda r: r[0])


def _column(values: list) -> np.ndarray:
    if values and all(isinstance(v, bool) for v in values):
        return np.asarray(values, dtype=bool)
    try:
        return np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return np.asarray(values, dtype=object)


def _table(name: str, rows: list[dict], times: list[float]) -> Table:
    keys: dict[str, None] = {}
    for r in rows:
        if r.keys() != keys.keys():      # a row of other fields (rare): their union, first seen first
            for k in r:
                keys.setdefault(k, None)
    cols: dict[str, np.ndarray] = {"t_s": np.asarray(times, dtype=float)}
    names = [k for k in keys if k not in ("t_s", "timestamp")]
    try:                                 # every row has every field: the columns in one C pass
        values = list(zip(*map(itemgetter(*names), rows))) if len(names) > 1 else \
            [[r[names[0]] for r in rows]] if names else []
    except KeyError:
        values = [[r.get(k) for r in rows] for k in names]
    for k, v in zip(names, values):
        cols[k] = _column(list(v))
    return Table(name, cols)


def _empty_frames() -> Frames:
    e = np.zeros(0)
    return Frames(e.astype(float), e.astype(np.int64), e.astype(bool), e.astype(np.int64), [],
                  e.astype(object), e.astype(bool), e.astype(bool), e.astype(bool))

def _decode_raw(frames: Frames, channel: str, msg_rows: dict, msg_times: dict) -> None:
    """The decoded topics of a recording whose recorder stopped before writing them (a
    bench stopped by a signal): each raw data frame decoded with the shipped DBC, the
    rows the recorder would have written."""
    from hil_sim.core.dbc import load_dbc
    from hil_sim.recording.decoding import FrameDecoder

    decoder = FrameDecoder(load_dbc(), channel)
    for i in range(len(frames)):
        if frames.error_frame[i] or frames.remote_frame[i]:
            continue
        t = float(frames.t_s[i])
        got = decoder.decode(t, int(frames.id[i]), bool(frames.extended[i]), frames.data[i])
        if got is None:
            continue
        entry, row, _exact = got
        name = entry.message.name            # (its topic is /<channel>/<name>)
        msg_rows[name].append(row)
        msg_times[name].append(t)


def _senders(senders: list, processes: list, ids: list, ext: list, err: list) -> tuple[list, list]:
    """(sender, process) per frame. A recording made before the sender was the DBC node
    (no ``process`` field) named the process as sender: its DBC node is found the way the
    recorder finds it now (`hil_sim.recording.senders`), so old recordings read alike."""
    if set(map(type, processes)) == {str}:
        return senders, processes            # (what str() of each gives)
    if all(p is not None for p in processes):
        return senders, [str(p) for p in processes]
    from hil_sim.recording.senders import shipped_sender_map

    node_of = shipped_sender_map().node_of
    out_s, out_p = [], []
    for s, p, i, x, e in zip(senders, processes, ids, ext, err):
        if p is None:
            p = s
            s = s if e else node_of(i, x, s)
        out_s.append(s)
        out_p.append(str(p))
    return out_s, out_p


def _iter_salvaged(path: Path) -> tuple[list, str, list]:
    """``(schema, channel, message)`` in log-time order, the reason the scan gives and
    the metadata records of a file read by the salvage scan."""
    with open(path, "rb") as f:
        got = salvage(f.read())
    schemas, channels = got.schemas, got.channels
    msgs = [(schemas.get(channels[m.channel_id].schema_id), channels[m.channel_id], m)
            for m in got.messages if m.channel_id in channels]
    msgs.sort(key=lambda x: x[2].log_time)
    return msgs, got.reason, got.metadata


def trace_line(log_time_ns: int, frame: dict) -> bytes:
    """A recorded frame's line of the trace hash (``Recording.trace_sha256``,
    `hil_sim.campaign.runs.trace_sha256`): log time [ns], ID (hex) and payload (hex) of its
    ``/can/`` record ``frame`` (the decoded JSON body)."""
    return _trace_bytes(log_time_ns, frame["id"], frame["data"])


def _log_time(item) -> int:
    return item[2].log_time


def _indexed_messages(f, summary) -> list:
    """Every message of an indexed file as ``(schema, channel, message)``, in the order of mcap's
    ``SeekingReader.iter_messages(log_time_order=False)`` (the summary's chunk indexes in turn,
    each chunk's messages in file order) with the same `mcap.records.Message` records and chunk
    CRCs validated alike; a chunk's records are split with `struct` where mcap's reader makes a
    dozen Python calls per message (tests/recording/test_reader_fast.py compares the two)."""
    import zlib

    from mcap import stream_reader
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import UnsupportedCompressionError
    from mcap.records import Chunk, Message
    from mcap.stream_reader import CRCValidationError

    channels, schemas = summary.channels, summary.schemas
    unpack_from = struct.unpack_from
    out: list = []
    append = out.append
    chan_of: dict = {}
    for index in summary.chunk_indexes:
        f.seek(index.chunk_start_offset + 1 + 8)
        chunk = Chunk.read(ReadDataStream(f))
        if chunk.compression == "zstd":
            if stream_reader.zstandard is None:
                raise UnsupportedCompressionError("zstandard")
            data = stream_reader.zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            if stream_reader.lz4 is None:
                raise UnsupportedCompressionError("lz4")
            data = stream_reader.lz4.decompress(chunk.data)
        else:
            data = chunk.data
        if chunk.uncompressed_crc != 0:
            crc = zlib.crc32(data)
            if crc != chunk.uncompressed_crc:
                raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
        pos, end = 0, len(data)
        while pos < end:
            if pos + 9 > end:
                raise ValueError("a record cut short in a chunk")
            opcode = data[pos]
            length = unpack_from("<Q", data, pos + 1)[0]
            body = pos + 9
            pos = body + length
            if pos > end:
                raise ValueError("a record cut short in a chunk")
            if opcode != 0x05:              # Opcode.MESSAGE; channels and schemas come from the summary
                continue
            if length < 22:
                raise ValueError("a message record cut short in a chunk")
            channel_id, sequence, log_time, publish_time = unpack_from("<HIQQ", data, body)
            got = chan_of.get(channel_id)
            if got is None:
                channel = channels[channel_id]
                got = chan_of[channel_id] = (None if channel.schema_id == 0 else schemas[channel.schema_id], channel)
            append((got[0], got[1], Message(channel_id=channel_id, log_time=log_time, data=data[body + 22:pos],
                                            publish_time=publish_time, sequence=sequence)))
    return out


def _file_order_messages(f, reader, summary) -> list:
    """``(schema, channel, message)`` in file order: the reader's own chunk parser for an indexed
    file, mcap's reader for one without chunk indexes."""
    if summary is not None and summary.chunk_indexes:
        return _indexed_messages(f, summary)
    return list(reader.iter_messages(log_time_order=False))


def frames_trace_sha256(path: str | os.PathLike) -> str:
    """``Recording.trace_sha256`` of a finished file without reading the rest of it: the ``/can/``
    records of every chunk (the reader's own chunk parser, `_indexed_messages`; a file without
    chunk indexes by mcap's reader), stable-sorted on log time, hashed as `trace_line` says."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        msgs = _file_order_messages(f, reader, reader.get_summary())
    frames = [m for _s, ch, m in msgs if ch.topic.startswith("/can/")]
    frames.sort(key=lambda m: m.log_time)
    h = hashlib.sha256()
    for m in frames:
        h.update(trace_line(m.log_time, loads(m.data)))
    return h.hexdigest()


def read_recording(path: str | os.PathLike, *, require_truth: bool = True,
                   allow_truncated: bool = False, channel: str | None = None,
                   trace_hash: bool = False) -> Recording:
    """Read a bench recording into column arrays.

    ``trace_hash``: also compute ``Recording.trace_sha256`` in the same pass, the sha256 of the
    raw CAN frames of every ``/can/`` topic in log-time order (log time in ns, ID, payload: the
    value `hil_sim.campaign.runs.trace_sha256` gives for the file).

    Raises ``RecordingError`` (one line naming the file) for a missing file, a file
    that is not MCAP, a truncated file (unless ``allow_truncated``), a CRC error, or
    (with ``require_truth``) a recording without ``/plant/truth``."""
    from mcap.exceptions import InvalidMagic, McapError
    from mcap.reader import make_reader
    from mcap.stream_reader import CRCValidationError

    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such file")
    truncated, reason = False, ""
    metadata: list = []
    try:
        with open(p, "rb") as f:
            try:
                reader = make_reader(f, validate_crcs=True)
            except (InvalidMagic, struct.error, McapError, EOFError):
                raise RecordingError(f"{p}: not an MCAP file") from None
            try:
                summary = reader.get_summary()
            except Exception:  # noqa: BLE001 - no valid footer at the end: truncated
                summary = None
                truncated = True
            if not truncated and summary is not None:
                # file order, then a stable sort on log time: the order of
                # iter_messages(log_time_order=True) (log time, then position in the file),
                # without the heap of Python-compared wrappers it merges the chunks with
                msgs = _file_order_messages(f, reader, summary)
                msgs.sort(key=_log_time)
                metadata = list(reader.iter_metadata())
    except CRCValidationError as exc:
        raise RecordingError(f"{p}: corrupt MCAP chunk ({one_line(exc)}); "
                             f"recover the intact chunks with 'hil-sim convert --repair {p} OUT.mcap'") from None
    except RecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - any decoder/decompressor failure of a bad file
        raise RecordingError(f"{p}: unreadable MCAP ({type(exc).__name__}: {one_line(exc)})") from None
    if not truncated and summary is None:
        # a finished file without summary section (another writer): read it linearly
        msgs, reason, metadata = _iter_salvaged(p)
        if reason:
            raise RecordingError(f"{p}: unreadable MCAP ({reason})")
    if truncated:
        if not allow_truncated:
            raise RecordingError(f"{p}: truncated MCAP (no footer: the recorder did not finish); "
                                 f"recover the complete chunks with 'hil-sim convert --repair {p} OUT.mcap'")
        msgs, reason, metadata = _iter_salvaged(p)
    # the hash only from the indexed read, the one `hil_sim.campaign.runs.trace_sha256` makes
    return _assemble(p, msgs, metadata, require_truth=require_truth, channel=channel,
                     truncated=truncated, reason=reason, trace_hash=trace_hash and summary is not None)


class _FrameRecord(msgspec.Struct):
    """A ``/can/`` record as the recorder writes it (`hil_sim.recording.schema.FRAME_SCHEMA`)."""

    id: int
    timestamp: float | None = None       # None: the record's log time
    extended: bool = False
    dlc: int | None = None               # None: the payload's length
    data: str = ""
    sender: str = ""
    error_frame: bool = False
    remote_frame: bool = False
    fd: bool = False
    process: str | None = None


_FRAME_JSON = msgspec.json.Decoder(_FrameRecord)


def _frame_records(items: list) -> list | None:
    """``(log time [ns], _FrameRecord)`` of every item, or None when one is not such a record
    (another writer's fields or types: `_frame_bodies` reads those)."""
    dec = _FRAME_JSON.decode
    try:
        return [(m.log_time, dec(m.data)) for is_json, m in items if is_json]
    except (ValueError, TypeError):      # msgspec's DecodeError and ValidationError are ValueErrors
        return None


def _frame_bodies(p: Path, topic: str, items: list, *, strict: bool) -> list | None:
    """``(log time [ns], _FrameRecord)`` from any JSON object with an ``id``, converted as
    ``int``/``bool``/``str`` would (a frame record of another writer). A record that is no frame:
    a `RecordingError` when ``strict`` (the channel read), else None."""
    out = []
    for is_json, m in items:
        if not is_json:
            continue
        where = f"{p}: message on {topic} at {m.log_time / 1e9:.6f} s"
        try:
            body = loads(m.data)
        except ValueError:
            raise RecordingError(f"{where} is not JSON") from None
        try:
            dlc = body.get("dlc")
            out.append((m.log_time, _FrameRecord(
                id=int(body["id"]), timestamp=_seconds(body.get("timestamp")), extended=bool(body.get("extended", False)),
                dlc=None if dlc is None else int(dlc), data=str(body.get("data", "")), sender=str(body.get("sender", "")),
                error_frame=bool(body.get("error_frame", False)), remote_frame=bool(body.get("remote_frame", False)),
                fd=bool(body.get("fd", False)), process=None if body.get("process") is None else str(body["process"]))))
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            if strict:
                raise RecordingError(f"{where} is not a CAN frame record ({one_line(exc)})") from None
            return None
    return out


TRACE_LINE = "%d %x %s\n"          # one frame of the trace hash: log time [ns], CAN ID (hex), data (hex)


def _trace_bytes(log_time_ns: int, can_id: int, data_hex: str) -> bytes:
    return (TRACE_LINE % (log_time_ns, can_id, data_hex)).encode()


def _seconds(value) -> float | None:
    """A record's timestamp as seconds when it is a finite number, else None (missing, null, a
    string, a NaN or +-Infinity token or an integer beyond float range, which another writer
    may have written; the recorder writes a non-finite time as null)."""
    if value.__class__ is float:
        return value if value - value == 0.0 else None
    if isinstance(value, (int, float)):      # (bool is an int: 0 or 1 s, as float() gives)
        try:
            value = float(value)
        except OverflowError:
            return None
        return value if math.isfinite(value) else None
    return None


def record_times(log_times: list, stamps: list) -> list:
    """The times [s] of records (raw frames, decoded rows, truth), one rule for the file's records
    and the recorder's own copy: each record's timestamp (`_seconds`), else its log time [ns]."""
    if set(map(type, stamps)) == {float} and np.isfinite(np.asarray(stamps, float)).all():
        return stamps if isinstance(stamps, list) else list(stamps)      # every one a finite float
    return [lt / 1e9 if (t := _seconds(ts)) is None else t for lt, ts in zip(log_times, stamps)]


def _row_times(log_times: list, rows: list) -> list:
    """`record_times` of decoded rows (their ``timestamp``)."""
    return record_times(log_times, [r.get("timestamp") if isinstance(r, dict) else None for r in rows])


def _frame_columns(records: list) -> tuple:
    """The frame columns (lists) of ``(log time, _FrameRecord)``: t, id, extended, dlc, data, sender,
    error, remote, fd, process."""
    f_data = [bytes.fromhex(r.data) for _lt, r in records]
    return (record_times([lt for lt, _r in records], [r.timestamp for _lt, r in records]),
            [r.id for _lt, r in records], [r.extended for _lt, r in records],
            [r.dlc if r.dlc is not None else len(d) for (_lt, r), d in zip(records, f_data)], f_data,
            [r.sender for _lt, r in records], [r.error_frame for _lt, r in records],
            [r.remote_frame for _lt, r in records], [r.fd for _lt, r in records], [r.process for _lt, r in records])


class _Given(NamedTuple):
    """A message of the recorder's own copy handed to `_assemble` as the reader's message record."""

    log_time: int
    data: bytes


def _assemble(p: Path, msgs: list, metadata: list, *, require_truth: bool, channel: str | None,
              truncated: bool, reason: str, trace_hash: bool = False,
              frames_given: tuple[str, list, tuple] | None = None,
              decoded_given: dict[str, tuple[list, list, list]] | None = None) -> Recording:
    """The `Recording` of ``msgs`` (``(schema, channel, message)`` in log-time order) and the
    file's metadata records. The recorder's own copy (`hil_sim.recording.kept`) hands over, already
    typed and in log-time order, what ``msgs`` then leaves out: ``frames_given``, one ``/can/``
    topic's frames as ``(topic, log times [ns], columns)`` with the columns of
    `_frame_columns`; ``decoded_given``, topic -> ``(log times [ns], rows, JSON bytes)`` of decoded
    topics, each row what `loads` gives for its JSON bytes (a topic that is not of ``channel`` is
    read from the JSON bytes, as the file's)."""
    topics: dict[str, int] = defaultdict(int)
    if frames_given is not None:
        topics[frames_given[0]] = len(frames_given[1])
    for _s, ch, _m in msgs:
        topics[ch.topic] += 1
    for topic, (lts, _rows, _data) in (decoded_given or {}).items():
        topics[topic] += len(lts)
    if channel is None:
        can_topics = [t for t in topics if t.startswith("/can/")]
        channel = can_topics[0][5:] if can_topics else DEFAULT_CHANNEL
    frame_topic, prefix = can_topic(channel), f"/{channel}/"

    # the messages by topic, each topic's in log-time order (a topic's rows never depend on another's)
    by_topic: dict[str, list] = defaultdict(list)
    can_order: list[str] = []                # the /can/ topic of each frame in log-time order (trace hash)
    given_topic = frames_given[0] if frames_given is not None else None
    if given_topic is not None:
        by_topic[given_topic] = []
        if trace_hash:
            can_order = [given_topic] * len(frames_given[1])
    for _s, ch, m in msgs:
        if ch.message_encoding == "json" or ch.topic.startswith("/can/"):
            by_topic[ch.topic].append((ch.message_encoding == "json", m))
            if trace_hash and ch.topic.startswith("/can/"):
                can_order.append(ch.topic)
    rows_given: dict[str, tuple[list, list]] = {}
    for topic, (lts, rows, data) in (decoded_given or {}).items():
        if topic.startswith(prefix):         # (no record of these topics is in msgs)
            rows_given[topic] = (lts, rows)
            by_topic[topic] = []
        else:                                # read as the file's records are
            by_topic[topic].extend((True, _Given(lt, d)) for lt, d in zip(lts, data))

    msg_rows: dict[str, list[dict]] = defaultdict(list)
    msg_times: dict[str, list[float]] = defaultdict(list)
    truth_rows: list[dict] = []
    truth_times: list[float] = []
    events: list[dict] = []
    event_log_s: list[float] = []
    meta: dict = {}
    side: dict[str, list[dict]] = defaultdict(list)
    frame_cols = None                        # the frame topic's columns (`_frame_columns`)
    can_keys: dict[str, tuple] = {}          # per /can/ topic: the log times, ids and payloads (hex) of its frames
    trace_ok = trace_hash
    for topic, items in by_topic.items():
        if topic == given_topic:
            _t, lts, cols = frames_given
            if trace_hash:                   # the payloads' hex, as the records have it
                can_keys[topic] = (lts, cols[1], [d.hex() for d in cols[4]])
            if topic == frame_topic:
                frame_cols = cols
            continue
        if topic.startswith("/can/"):
            records = _frame_records(items) if topic == frame_topic or trace_hash else None
            if records is None:              # not all typed frame records: the JSON bodies as read
                records = _frame_bodies(p, topic, items, strict=topic == frame_topic)
            if records is None:              # another channel's records that are no frames
                trace_ok = False             # a frame the hash cannot take: no trace_sha256 from this read
            elif trace_hash:
                can_keys[topic] = ([lt for lt, _r in records], [r.id for _lt, r in records],
                                   [r.data for _lt, r in records])
            if topic == frame_topic:
                frame_cols = _frame_columns(records)
            continue                 # another channel's frames: read with channel=...
        if topic in rows_given:              # the rows `loads` gives for the topic's JSON (the copy's)
            lts, rows = rows_given[topic]
            name = topic[len(prefix):]
            msg_rows[name] = rows
            msg_times[name] = _row_times(lts, rows)
            continue
        rows = []
        for _j, m in items:
            try:
                rows.append(loads(m.data))
            except ValueError:
                raise RecordingError(f"{p}: message on {topic} at {m.log_time / 1e9:.6f} s is not JSON") from None
        if topic.startswith(prefix):
            name = topic[len(prefix):]
            msg_rows[name] = rows
            msg_times[name] = _row_times([m.log_time for _j, m in items], rows)
        elif topic == TOPIC_TRUTH:
            truth_rows = rows
            truth_times = record_times([m.log_time for _j, m in items],
                                       [b.get("t_s") if isinstance(b, dict) else None for b in rows])
        elif topic == TOPIC_EVENTS:
            for (_j, m), b in zip(items, rows):
                b.setdefault("t_s", m.log_time / 1e9)
            events = rows
            event_log_s = [m.log_time / 1e9 for _j, m in items]
        elif topic == TOPIC_META:
            for b in rows:
                if isinstance(b, dict):
                    meta.update(b)
        else:
            for (_j, m), b in zip(items, rows):
                if isinstance(b, dict):
                    b.setdefault("t_s", m.log_time / 1e9)
            side[topic] = rows

    trace = None
    if trace_ok:
        trace = hashlib.sha256()
        if len(can_keys) == 1:               # one /can/ topic: its frames in order, hashed in one piece
            trace.update("".join(map(TRACE_LINE.__mod__, zip(*next(iter(can_keys.values()))))).encode())
        else:
            pos = dict.fromkeys(can_keys, 0)
            for topic in can_order:
                i = pos[topic]
                pos[topic] = i + 1
                lts, ids, hexes = can_keys[topic]
                trace.update(_trace_bytes(lts[i], ids[i], hexes[i]))

    if require_truth and not truth_rows:
        raise RecordingError(f"{p}: no {TOPIC_TRUTH} records (not a bench run, or the plant never published)")

    if frame_cols is not None and frame_cols[0]:
        f_t, f_id, f_ext, f_dlc, f_data, f_snd, f_err, f_rtr, f_fd, f_proc = frame_cols
        f_snd, f_proc = _senders(f_snd, f_proc, f_id, f_ext, f_err)
        frames = Frames(np.asarray(f_t, float), np.asarray(f_id, np.int64), np.asarray(f_ext, bool),
                        np.asarray(f_dlc, np.int64), f_data, np.asarray(f_snd, dtype=object),
                        np.asarray(f_err, bool), np.asarray(f_rtr, bool), np.asarray(f_fd, bool),
                        np.asarray(f_proc, dtype=object))
    else:
        frames = _empty_frames()
    stats: dict = {}
    for md in metadata:
        if md.name == RECORDER_METADATA:
            for k, v in md.metadata.items():
                try:
                    stats[k] = json.loads(v)
                except ValueError:
                    stats[k] = v
        elif md.name == BENCH_METADATA and not meta:
            for k, v in md.metadata.items():
                try:
                    meta[k] = json.loads(v)
                except ValueError:
                    meta[k] = v
    if stats.get("undecoded_frames") and not msg_rows:
        _decode_raw(frames, channel, msg_rows, msg_times)
    messages = Tables({name: (rows, msg_times[name]) for name, rows in msg_rows.items()})
    truth = _table(TOPIC_TRUTH, truth_rows, truth_times)
    return Recording(path=p, channel=channel, frames=frames, messages=messages, truth=truth,
                     events=events, meta=meta, topics=dict(topics), side=dict(side),
                     recorder_stats=stats, truncated=truncated, truncation_reason=reason,
                     trace_sha256=trace.hexdigest() if trace is not None else None,
                     event_log_s=event_log_s)
