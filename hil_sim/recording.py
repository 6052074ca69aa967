"""Bench recordings: MCAP files written while the bench runs and read back for
reports, metrics, replay and conversion.

Format (docs/design.md §9 "Recording"): MCAP, JSON message encoding, one JSON schema
per channel, small zstd/lz4 chunks. Topics:

- ``/can/<channel>``: every frame as the bus delivered it,
  ``{"timestamp", "id", "extended", "dlc", "data" (hex), "sender"}`` plus
  ``error_frame``, ``remote_frame``, ``fd``; log time = delivery time;
- ``/<channel>/<MessageName>``: the same frame decoded with the DBC, one field
  per signal in physical units, enums as numbers (so Foxglove plots them),
  ``e2e_ok`` (AUTOSAR E2E profile 1 CRC check) for protected messages;
- ``/plant/truth``, ``/events`` and any other side-channel topic as published;
- ``/bench/meta``: scenario, calibration, versions, command line.

Crash safety: the writer goes straight to the file descriptor (no user-space
buffer), and a chunk is closed when it reaches ``chunk_size`` or after
``flush_interval_s`` of wall time, so a writer killed with SIGKILL loses at
most the open chunk. Such a file has no footer/summary; ``read_recording``
refuses it with a one-line error unless ``allow_truncated=True``, and
``repair_recording`` (``hil-sim convert --repair IN OUT``) copies every
complete, CRC-valid chunk into a new, finished file.

Reading validates chunk CRCs with the official reader
(``mcap.reader.make_reader(..., validate_crcs=True)``).
"""
from __future__ import annotations

import heapq
import json
import math
import os
import struct
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping

import numpy as np
from e2e.p01 import e2e_p01_check

from hil_sim.core.jsonsafe import json_default, jsonable

TOPIC_TRUTH = "/plant/truth"
TOPIC_EVENTS = "/events"
TOPIC_META = "/bench/meta"
DEFAULT_CHANNEL = "eawd0"
DEFAULT_CHUNK_SIZE = 64 * 1024
RECORDER_METADATA = "recorder"          # MCAP metadata record written by close()
BENCH_METADATA = "bench"                # MCAP metadata record mirroring /bench/meta
PROFILE = ""                            # no ROS profile: plain JSON
MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(Exception):
    """A recording that cannot be read; the message is one line naming the file."""


def can_topic(channel: str) -> str:
    return f"/can/{channel}"


def message_topic(channel: str, name: str) -> str:
    return f"/{channel}/{name}"


# --------------------------------------------------------------------------- JSON helpers

# what json.dumps(payload, separators=(",", ":"), allow_nan=False, default=json_default)
# builds on every call, built once
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=json_default)


def _dumps(payload: Any) -> bytes:
    """Compact JSON; NaN and inf are written as null."""
    try:
        text = _ENCODER.encode(payload)
    except ValueError:  # a NaN or inf somewhere
        text = _ENCODER.encode(jsonable(payload))
    return text.encode()


class _FrameJson:
    """The `_dumps` bytes of a raw-frame record (``/can/<channel>``), assembled from
    cached pieces: the text around the timestamp and the payload depends only on
    (id, extended, dlc) and (sender, error, remote, fd), which repeat frame after frame."""

    def __init__(self) -> None:
        self._heads: dict[tuple, str] = {}
        self._tails: dict[tuple, str] = {}

    def __call__(self, t: float, can_id: int, extended: bool, dlc: int, data_hex: str,
                 sender: str, error_frame: bool, remote_frame: bool, fd: bool) -> bytes:
        key = (can_id, extended, dlc)
        head = self._heads.get(key)
        if head is None:
            head = self._heads[key] = _ENCODER.encode(
                {"id": can_id, "extended": extended, "dlc": dlc})[1:-1] + ',"data":"'
        key = (sender, error_frame, remote_frame, fd)
        tail = self._tails.get(key)
        if tail is None:
            tail = self._tails[key] = '",' + _ENCODER.encode(
                {"sender": sender, "error_frame": error_frame, "remote_frame": remote_frame,
                 "fd": fd})[1:]
        # a float is written as repr(); NaN/inf as null, as _dumps does
        stamp = repr(t) if t - t == 0.0 else "null"
        return f'{{"timestamp":{stamp},{head}{data_hex}{tail}'.encode()


def _json_type(value: Any) -> list[str]:
    """JSON schema type of a side-channel field from its first value (nullable:
    NaN is written as null)."""
    if isinstance(value, bool):
        return ["boolean", "null"]
    if isinstance(value, (int, float, np.number)) or value is None:
        return ["number", "null"]
    if isinstance(value, str):
        return ["string", "null"]
    if isinstance(value, (list, tuple)):
        return ["array", "null"]
    return ["object", "null"]


def _schema_bytes(title: str, properties: dict, description: str = "") -> bytes:
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
              "type": "object", "properties": properties}
    if description:
        schema["description"] = description
    return json.dumps(schema, separators=(",", ":")).encode()


_FRAME_SCHEMA = _schema_bytes("hil_sim.CanFrame", {
    "timestamp": {"type": "number", "description": "delivery time [s]"},
    "id": {"type": "integer", "description": "arbitration identifier"},
    "extended": {"type": "boolean"},
    "dlc": {"type": "integer"},
    "data": {"type": "string", "description": "payload as hex"},
    "sender": {"type": "string", "description": "sending node as the bus server saw it"},
    "error_frame": {"type": "boolean"},
    "remote_frame": {"type": "boolean"},
    "fd": {"type": "boolean"},
}, "one CAN frame as delivered on the bus")


# --------------------------------------------------------------------------- writer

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


@dataclass
class _DbcMessage:
    message: Any            # cantools Message
    topic: str
    channel_id: int = 0
    e2e_data_id: int = 0    # 0: not protected
    codec: Any = None       # hil_sim.core.codec.FrameCodec when it covers the message


class Recorder:
    """Writes one bench recording.

    ``db``: cantools database for the decoded topics (default: the shipped DBC;
    ``None`` with ``decode=False`` writes raw frames only; ``decode="deferred"``
    writes the decoded topics at close(), off the hot path). Safe to call from
    several threads. ``close()`` is idempotent; the recorder is also a context
    manager."""

    def __init__(self, path: str | os.PathLike, db: Any = None, channel: str = DEFAULT_CHANNEL, *,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = "zstd",
                 flush_interval_s: float = 1.0, decode: bool | str = True):
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}.get(str(compression).lower())
        if comp is None:
            raise ValueError(f"compression {compression!r}: expected zstd, lz4 or none")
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
        self.decode_errors = 0
        self.error_frames = 0
        self.unknown_ids = 0
        self.side_records: dict[str, int] = defaultdict(int)
        self._decode_error_ids: dict[int, str] = {}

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
        self._topics: dict[str, int] = {}
        self._frame_channel = self._channel_for(can_topic(channel), "hil_sim.CanFrame",
                                                _FRAME_SCHEMA)
        self._frame_json = _FrameJson()
        self._by_id: dict[tuple[int, bool], _DbcMessage] = {}
        if self._db is not None:
            from hil_sim.core.codec import FrameCodec

            from hil_sim.core.dbc import e2e_data_id

            for m in self._db.messages:
                data_id = e2e_data_id(m) or 0     # 0: not protected
                codec = FrameCodec(m)
                self._by_id[(m.frame_id, bool(m.is_extended_frame))] = _DbcMessage(
                    m, message_topic(channel, m.name), 0, data_id, codec if codec.fast else None)

    # -- channels ---------------------------------------------------------------------
    def _channel_for(self, topic: str, schema_name: str, schema: bytes) -> int:
        cid = self._topics.get(topic)
        if cid is None:
            sid = self._writer.register_schema(name=schema_name, encoding="jsonschema", data=schema)
            cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._topics[topic] = cid
        return cid

    def _message_channel(self, entry: _DbcMessage) -> int:
        if not entry.channel_id:
            m = entry.message
            props: dict = {"timestamp": {"type": "number", "description": "delivery time [s]"}}
            for s in m.signals:
                d = {"type": "number"}
                desc = " ".join(x for x in (s.unit or "", _comment(s)) if x)
                if s.choices:
                    desc = (desc + " " if desc else "") + "; ".join(
                        f"{int(k)}={v}" for k, v in s.choices.items())
                if desc:
                    d["description"] = desc
                props[s.name] = d
            if entry.e2e_data_id:
                props["e2e_ok"] = {"type": "boolean",
                                   "description": f"E2E profile 1 CRC valid (data ID {entry.e2e_data_id})"}
            entry.channel_id = self._channel_for(entry.topic, f"eawd.{m.name}",
                                                 _schema_bytes(f"eawd.{m.name}", props, _comment(m)))
        return entry.channel_id

    def _side_channel(self, topic: str, payload: Mapping) -> int:
        cid = self._topics.get(topic)
        if cid is None:
            if topic == TOPIC_EVENTS:     # every event has its own fields
                props = {"t_s": {"type": "number"}, "kind": {"type": ["string", "null"]}}
            else:                         # fixed field sets (truth): from the first record
                props = {str(k): {"type": _json_type(v)} for k, v in payload.items()}
            name = "hil_sim" + topic.replace("/", ".")
            cid = self._channel_for(topic, name, _schema_bytes(name, props))
        return cid

    # -- writing ----------------------------------------------------------------------
    def _add(self, channel_id: int, log_ns: int, data: bytes) -> None:
        self._writer.add_message(channel_id=channel_id, log_time=log_ns, data=data,
                                 publish_time=log_ns)
        self._dirty = True
        if log_ns > self._last_log_ns:
            self._last_log_ns = log_ns
        self._flush_if_due()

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
        Never raises for a frame that does not decode; those are counted."""
        with self._lock:
            if self._closed:
                return
            data = bytes(msg.data or b"")
            t = float(msg.timestamp or 0.0)
            log_ns = self._ns(t)
            # the record {"timestamp", "id", "extended", "dlc", "data", "sender", "error_frame",
            # "remote_frame", "fd"} as _dumps writes it
            self._add(self._frame_channel, log_ns, self._frame_json(
                t, int(msg.arbitration_id), bool(msg.is_extended_id), int(msg.dlc), data.hex(),
                str(sender or ""), bool(msg.is_error_frame), bool(msg.is_remote_frame),
                bool(msg.is_fd)))
            self.frames += 1
            if msg.is_error_frame:
                self.error_frames += 1
                return
            if msg.is_remote_frame or self._db is None:
                return
            if self._deferred is not None:
                self._deferred.append((t, log_ns, int(msg.arbitration_id), bool(msg.is_extended_id), data))
                return
            self._write_decoded(t, log_ns, int(msg.arbitration_id), bool(msg.is_extended_id), data)

    def _write_decoded(self, t: float, log_ns: int, can_id: int, extended: bool, data: bytes) -> None:
        entry = self._by_id.get((can_id, extended))
        if entry is None:
            self.unknown_ids += 1
            return
        try:
            if entry.codec is not None and len(data) == entry.codec.length:
                signals = entry.codec.decode(data)      # the same values, precomputed layout
            else:
                signals = entry.message.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # noqa: BLE001 - any undecodable frame is only counted
            self.decode_errors += 1
            self._decode_error_ids.setdefault(can_id, f"{type(exc).__name__}: {exc}")
            return
        row: dict = {"timestamp": t}
        for k, v in signals.items():
            row[k] = v if isinstance(v, (int, float)) else float(v)
        if entry.e2e_data_id:
            row["e2e_ok"] = e2e_p01_ok(data, entry.e2e_data_id)
        self._add(self._message_channel(entry), log_ns, _dumps(row))
        self.decoded += 1

    def write_side(self, topic: str, t_s: float, payload: Mapping) -> None:
        """Record one side-channel record (``/plant/truth``, ``/events``, ...)."""
        with self._lock:
            if self._closed:
                return
            if not topic.startswith("/"):
                topic = "/" + topic
            body = dict(payload) if isinstance(payload, Mapping) else {"value": payload}
            body.setdefault("t_s", t_s)
            self._add(self._side_channel(topic, body), self._ns(t_s), _dumps(body))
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
            cid = self._channel_for(TOPIC_META, "hil_sim.bench.meta",
                                    _schema_bytes("hil_sim.bench.meta", {}))
            self._add(cid, log_ns, _dumps(body))
            self._writer.add_metadata(BENCH_METADATA, {str(k): _dumps(v).decode() for k, v in body.items()})

    def flush(self) -> None:
        """Close the open chunk now (it is on disk when this returns)."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._dirty = False
                self._last_flush = time.monotonic()

    @property
    def stats(self) -> dict:
        return {"frames": self.frames, "decoded": self.decoded, "decode_errors": self.decode_errors,
                "error_frames": self.error_frames, "unknown_ids": self.unknown_ids,
                "side_records": dict(self.side_records),
                "decode_error_ids": {f"0x{k:X}": v for k, v in self._decode_error_ids.items()}}

    def close(self) -> None:
        """Write the summary and footer; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self._deferred:
                    deferred, self._deferred = self._deferred, None
                    for item in deferred:
                        self._write_decoded(*item)
                self._writer.add_metadata(RECORDER_METADATA, {k: json.dumps(v) for k, v in self.stats.items()})
                self._writer.finish()
                self._file.fsync()
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _comment(obj) -> str:
    c = getattr(obj, "comment", None)
    if isinstance(c, dict):
        c = next(iter(c.values()), None)
    return str(c) if c else ""


def e2e_p01_ok(data: bytes, data_id: int) -> bool:
    """AUTOSAR E2E profile 1 check of one frame on its own: CRC-8 SAE J1850 over the
    data ID (DATAID_BOTH) and payload in byte 0 (by the ``autosar-e2e`` package), and
    an alive counter that P01 allows (0..14, low nibble of byte 1). Sequence checks
    are the receivers' business (RX supervision), not the recorder's."""
    if len(data) < 2 or (data[1] & 0x0F) == 0x0F:
        return False
    try:
        return bool(e2e_p01_check(bytearray(data), int(data_id), length=len(data)))
    except (ValueError, TypeError):
        return False


# --------------------------------------------------------------------------- bus pump

def _default_sender(msg) -> str:
    s = getattr(msg, "sender", None)
    if s:
        return str(s)
    return ""


class RecorderThread(threading.Thread):
    """Pumps a monitor bus (frames and, on hilsim, side-channel records) into a
    Recorder until ``stop_event`` is set, then drains what is still queued.

    The hilsim server keeps lossless queues for monitor clients, so every frame is
    recorded. Counts: ``frames``, ``side`` (per topic); a bus failure stops the
    thread and is kept in ``error`` (the bench reports it)."""

    MAX_FRAMES_PER_ROUND = 256     # then the side records get their turn

    def __init__(self, bus, recorder: Recorder, stop_event: threading.Event | None = None, *,
                 poll_s: float = 0.01, drain_s: float = 2.0,
                 sender_of: Callable[[Any], str] | None = None, name: str = "recorder"):
        super().__init__(name=name, daemon=True)
        self.bus = bus
        self.recorder = recorder
        self.stop_event = stop_event or threading.Event()
        self.poll_s = poll_s
        self.drain_s = drain_s
        self.sender_of = sender_of or _default_sender
        self.frames = 0
        self.side: dict[str, int] = defaultdict(int)
        self.on_side = None          # optional callback(topic, t_s, payload), e.g. the supervisor
        self.sim_time_s = 0.0        # latest bus time seen (frames and side records): progress
        self.error: BaseException | None = None
        self._last_data = time.monotonic()
        self._recv_side = getattr(bus, "recv_side", None)

    def _pump(self, timeout: float) -> bool:
        """One round: the frames already queued (waiting up to ``timeout`` for the first;
        at most ``MAX_FRAMES_PER_ROUND``), then all queued side records. True when
        anything was recorded. (Each empty ``recv`` asks the socket again; taking the
        queued frames in a row asks once per round, not once per frame.)"""
        got = False
        write_frame, sender_of = self.recorder.write_frame, self.sender_of
        msg = self.bus.recv(timeout=timeout)
        n = 0
        while msg is not None:
            write_frame(msg, sender_of(msg))
            self.frames += 1
            if msg.timestamp and msg.timestamp > self.sim_time_s:
                self.sim_time_s = float(msg.timestamp)
            got = True
            n += 1
            if n >= self.MAX_FRAMES_PER_ROUND:
                break
            msg = self.bus.recv(timeout=0.0)
        if self._recv_side is not None:
            while True:
                rec = self._recv_side(0.0)
                if rec is None:
                    break
                topic, t_s, payload = rec
                self.recorder.write_side(topic, t_s, payload)
                self.side[topic] += 1
                if self.on_side is not None:
                    self.on_side(topic, t_s, payload)
                if t_s is not None and t_s > self.sim_time_s:
                    self.sim_time_s = float(t_s)
                got = True
        if got:
            self._last_data = time.monotonic()
        return got

    def drain(self, timeout_s: float = 0.5, quiet_s: float = 0.05) -> bool:
        """Wait (in the caller) until the pump has had nothing to record for ``quiet_s``,
        i.e. what the bus had queued is in the recorder; at most ``timeout_s``. True when
        drained. The thread keeps running."""
        deadline = time.monotonic() + timeout_s
        while self.is_alive():
            now = time.monotonic()
            if now - self._last_data >= quiet_s:
                return True
            if now >= deadline:
                return False
            time.sleep(min(quiet_s / 2, 0.01))
        return True

    def run(self) -> None:
        prof_dir = os.environ.get("HILSIM_PROFILE_DIR")    # developer aid, as for the children
        if not prof_dir:
            self._run()
            return
        import cProfile

        prof = cProfile.Profile()
        try:
            prof.runcall(self._run)
        finally:
            prof.dump_stats(str(Path(prof_dir) / f"{self.name}.prof"))

    def _run(self) -> None:
        try:
            while not self.stop_event.is_set():
                # drain everything queued without waiting, then wait a little
                while self._pump(0.0) and not self.stop_event.is_set():
                    pass
                if not self.stop_event.is_set() and not self._pump(self.poll_s):
                    self.recorder.maybe_flush()
            deadline = time.monotonic() + self.drain_s
            while time.monotonic() < deadline and self._pump(0.0):
                pass
        except Exception as exc:  # noqa: BLE001 - reported by the owner
            self.error = exc
        finally:
            try:
                self.recorder.flush()
            except Exception:  # noqa: BLE001
                pass

    def stop(self, timeout: float | None = 5.0) -> None:
        self.stop_event.set()
        self.join(timeout)

    @property
    def counts(self) -> dict:
        return {"frames": self.frames, "side": dict(self.side), "sim_time_s": self.sim_time_s,
                "error": None if self.error is None else f"{type(self.error).__name__}: {self.error}"}


# --------------------------------------------------------------------------- reading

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


@dataclass
class Frames:
    """Raw frames in delivery order."""

    t_s: np.ndarray
    id: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    data: list[bytes]
    sender: np.ndarray
    error_frame: np.ndarray
    remote_frame: np.ndarray
    fd: np.ndarray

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
    messages: dict[str, Table]
    truth: Table
    events: list[dict]
    meta: dict
    topics: dict[str, int]
    side: dict[str, list[dict]] = field(default_factory=dict)   # other side-channel topics
    recorder_stats: dict = field(default_factory=dict)
    truncated: bool = False            # read with allow_truncated from a file without footer
    truncation_reason: str = ""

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
        for k in r:
            keys.setdefault(k, None)
    cols: dict[str, np.ndarray] = {"t_s": np.asarray(times, dtype=float)}
    for k in keys:
        if k in ("t_s", "timestamp"):
            continue
        cols[k] = _column([r.get(k) for r in rows])
    return Table(name, cols)


def _empty_frames() -> Frames:
    e = np.zeros(0)
    return Frames(e.astype(float), e.astype(np.int64), e.astype(bool), e.astype(np.int64), [],
                  e.astype(object), e.astype(bool), e.astype(bool), e.astype(bool))


def iter_complete_records(stream) -> tuple[list, str]:
    """Every complete record of an MCAP stream whose writer may have died:
    returns ``([(kind, record)...], reason)`` with kind in schema/channel/message/
    metadata/attachment, stopping at the first incomplete or CRC-invalid record
    (``reason`` says where; empty when the file ended properly)."""
    from mcap.exceptions import InvalidMagic, McapError
    from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

    out: list = []
    reason = ""
    reader = StreamReader(stream, emit_chunks=True, validate_crcs=False)
    chunks = 0
    try:
        for rec in reader.records:
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except CRCValidationError:
                    reason = f"chunk {chunks + 1} fails its CRC"
                    break
                chunks += 1
                for r in inner:
                    kind = {Schema: "schema", Channel: "channel", Message: "message"}.get(type(r))
                    if kind:
                        out.append((kind, r))
            elif isinstance(rec, (Schema, Channel, Message)):
                out.append(({Schema: "schema", Channel: "channel", Message: "message"}[type(rec)], rec))
            elif isinstance(rec, Metadata):
                out.append(("metadata", rec))
            elif isinstance(rec, Attachment):
                out.append(("attachment", rec))
            elif isinstance(rec, Footer):
                break
    except InvalidMagic:
        raise
    except (McapError, struct.error, EOFError) as exc:
        reason = f"no footer: the file stops after {chunks} complete chunks ({type(exc).__name__})"
    except Exception as exc:  # noqa: BLE001 - e.g. a decompressor error on a cut chunk
        reason = f"unreadable record after {chunks} complete chunks ({type(exc).__name__}: {_one_line(exc)})"
    return out, reason


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _iter_truncated(path: Path) -> tuple[list, str, list]:
    with open(path, "rb") as f:
        records, reason = iter_complete_records(f)
    schemas = {r.id: r for k, r in records if k == "schema"}
    channels = {r.id: r for k, r in records if k == "channel"}
    msgs = [(schemas.get(channels[r.channel_id].schema_id), channels[r.channel_id], r)
            for k, r in records if k == "message" and r.channel_id in channels]
    msgs.sort(key=lambda x: x[2].log_time)
    metadata = [r for k, r in records if k == "metadata"]
    return msgs, reason or "", metadata


def read_recording(path: str | os.PathLike, *, require_truth: bool = True,
                   allow_truncated: bool = False, channel: str | None = None) -> Recording:
    """Read a bench recording into column arrays.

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
                msgs = list(reader.iter_messages(log_time_order=True))
                metadata = list(reader.iter_metadata())
    except CRCValidationError as exc:
        raise RecordingError(f"{p}: corrupt MCAP chunk ({_one_line(exc)}); "
                             f"recover the intact chunks with 'hil-sim convert --repair {p} OUT.mcap'") from None
    except RecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - any decoder/decompressor failure of a bad file
        raise RecordingError(f"{p}: unreadable MCAP ({type(exc).__name__}: {_one_line(exc)})") from None
    if not truncated and summary is None:
        # a finished file without summary section (another writer): read it linearly
        msgs, reason, metadata = _iter_truncated(p)
        if reason:
            raise RecordingError(f"{p}: unreadable MCAP ({reason})")
    if truncated:
        if not allow_truncated:
            raise RecordingError(f"{p}: truncated MCAP (no footer: the recorder did not finish); "
                                 f"recover the complete chunks with 'hil-sim convert --repair {p} OUT.mcap'")
        msgs, reason, metadata = _iter_truncated(p)
    return _assemble(p, msgs, metadata, require_truth=require_truth, channel=channel,
                     truncated=truncated, reason=reason)


def _assemble(p: Path, msgs: list, metadata: list, *, require_truth: bool, channel: str | None,
              truncated: bool, reason: str) -> Recording:
    topics: dict[str, int] = defaultdict(int)
    for _s, ch, _m in msgs:
        topics[ch.topic] += 1
    if channel is None:
        can_topics = [t for t in topics if t.startswith("/can/")]
        channel = can_topics[0][5:] if can_topics else DEFAULT_CHANNEL
    frame_topic, prefix = can_topic(channel), f"/{channel}/"

    f_t, f_id, f_ext, f_dlc, f_data, f_snd, f_err, f_rtr, f_fd = ([] for _ in range(9))
    msg_rows: dict[str, list[dict]] = defaultdict(list)
    msg_times: dict[str, list[float]] = defaultdict(list)
    truth_rows: list[dict] = []
    truth_times: list[float] = []
    events: list[dict] = []
    meta: dict = {}
    side: dict[str, list[dict]] = defaultdict(list)
    loads = json.loads
    for _schema, ch, m in msgs:
        topic = ch.topic
        if ch.message_encoding != "json":
            continue
        try:
            body = loads(m.data)
        except ValueError:
            raise RecordingError(f"{p}: message on {topic} at {m.log_time / 1e9:.6f} s is not JSON") from None
        t_log = m.log_time / 1e9
        if topic == frame_topic:
            f_t.append(float(body.get("timestamp", t_log)))
            f_id.append(int(body["id"]))
            f_ext.append(bool(body.get("extended", False)))
            data = bytes.fromhex(body.get("data", ""))
            f_dlc.append(int(body.get("dlc", len(data))))
            f_data.append(data)
            f_snd.append(str(body.get("sender", "")))
            f_err.append(bool(body.get("error_frame", False)))
            f_rtr.append(bool(body.get("remote_frame", False)))
            f_fd.append(bool(body.get("fd", False)))
        elif topic.startswith(prefix):
            name = topic[len(prefix):]
            msg_rows[name].append(body)
            msg_times[name].append(float(body.get("timestamp", t_log)))
        elif topic == TOPIC_TRUTH:
            truth_rows.append(body)
            t = body.get("t_s")
            truth_times.append(float(t) if isinstance(t, (int, float)) else t_log)
        elif topic == TOPIC_EVENTS:
            body.setdefault("t_s", t_log)
            events.append(body)
        elif topic == TOPIC_META:
            if isinstance(body, dict):
                meta.update(body)
        elif topic.startswith("/can/"):
            continue   # another channel's frames: read with channel=...
        else:
            if isinstance(body, dict):
                body.setdefault("t_s", t_log)
            side[topic].append(body)

    if require_truth and not truth_rows:
        raise RecordingError(f"{p}: no {TOPIC_TRUTH} records (not a bench run, or the plant never published)")

    if f_t:
        frames = Frames(np.asarray(f_t, float), np.asarray(f_id, np.int64), np.asarray(f_ext, bool),
                        np.asarray(f_dlc, np.int64), f_data, np.asarray(f_snd, dtype=object),
                        np.asarray(f_err, bool), np.asarray(f_rtr, bool), np.asarray(f_fd, bool))
    else:
        frames = _empty_frames()
    messages = {name: _table(name, rows, msg_times[name]) for name, rows in msg_rows.items()}
    truth = _table(TOPIC_TRUTH, truth_rows, truth_times)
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
    return Recording(path=p, channel=channel, frames=frames, messages=messages, truth=truth,
                     events=events, meta=meta, topics=dict(topics), side=dict(side),
                     recorder_stats=stats, truncated=truncated, truncation_reason=reason)


# --------------------------------------------------------------------------- repair

@dataclass
class RepairResult:
    messages: int
    channels: int
    reason: str          # why reading stopped ("" = the source was complete)


def repair_recording(src: str | os.PathLike, dst: str | os.PathLike, *,
                     compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE) -> RepairResult:
    """Copy every complete, CRC-valid record of ``src`` (typically a recording
    whose writer was killed) into a new, finished MCAP ``dst``."""
    from mcap.exceptions import InvalidMagic
    from mcap.writer import CompressionType, Writer

    s, d = Path(src), Path(dst)
    if not s.is_file():
        raise RecordingError(f"{s}: no such file")
    if s.resolve() == d.resolve():
        raise RecordingError(f"{d}: output must differ from the input")
    with open(s, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{s}: not an MCAP file")
        f.seek(0)
        try:
            records, reason = iter_complete_records(f)
        except InvalidMagic:
            raise RecordingError(f"{s}: not an MCAP file") from None
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(compression, CompressionType.NONE)
    schema_map: dict[int, int] = {}
    chan_map: dict[int, int] = {}
    n_msgs = 0
    with open(d, "wb") as out:
        w = Writer(out, chunk_size=chunk_size, compression=comp)
        w.start(profile=PROFILE, library="eawd-hil-sim repair")
        for kind, r in records:
            if kind == "schema" and r.id not in schema_map:
                schema_map[r.id] = w.register_schema(name=r.name, encoding=r.encoding, data=r.data)
            elif kind == "channel" and r.id not in chan_map:
                chan_map[r.id] = w.register_channel(topic=r.topic, message_encoding=r.message_encoding,
                                                    schema_id=schema_map.get(r.schema_id, 0),
                                                    metadata=dict(r.metadata))
            elif kind == "message" and r.channel_id in chan_map:
                w.add_message(channel_id=chan_map[r.channel_id], log_time=r.log_time, data=r.data,
                              publish_time=r.publish_time, sequence=r.sequence)
                n_msgs += 1
            elif kind == "metadata":
                w.add_metadata(r.name, dict(r.metadata))
        w.finish()
    return RepairResult(messages=n_msgs, channels=len(chan_map), reason=reason)
