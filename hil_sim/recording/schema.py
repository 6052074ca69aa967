"""What a bench recording looks like on disk: topics, metadata records, the JSON
encoding of every record and the JSON schema of every channel.

One JSON schema per channel; messages are compact JSON with NaN/inf written as
null (JSON has neither). The raw-frame record is assembled from cached pieces
(`FrameJson`), byte for byte what `dumps` writes.
"""
from __future__ import annotations

import json
from typing import Any, Mapping

import msgspec
import numpy as np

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


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# --------------------------------------------------------------------------- JSON encoding

# what json.dumps(payload, separators=(",", ":"), allow_nan=False, default=json_default)
# builds on every call, built once
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=json_default)


def dumps(payload: Any) -> bytes:
    """Compact JSON; NaN and inf are written as null."""
    try:
        text = _ENCODER.encode(payload)
    except ValueError:  # a NaN or inf somewhere
        text = _ENCODER.encode(jsonable(payload))
    return text.encode()


_ROW_ENCODER = msgspec.json.Encoder(enc_hook=json_default)
_STAMP_TEXT = msgspec.json.Encoder().encode


def dumps_row(row: dict) -> bytes:
    """`dumps` of a decoded-message row (``{signal: int | float | bool}``, built by
    `hil_sim.recording.decoding.FrameDecoder`) by msgspec's encoder, ten times faster: the
    same values (NaN and inf as null, numpy scalars as numbers), numbers in msgspec's
    shortest form (``1e-05`` as ``0.00001``), which JSON reads alike."""
    return _ROW_ENCODER.encode(row)


def stamp(t: float) -> bytes:
    """A raw-frame record's timestamp text, as `dumps` writes it: a float as repr(), NaN/inf as
    null; msgspec writes repr()'s text where repr() is positional (1e-4 <= t < 1e16,
    hil_sim.core.jsonsafe), faster."""
    return _STAMP_TEXT(t) if 1e-4 <= t < 1e16 else (repr(t) if t - t == 0.0 else "null").encode()


class FrameJson:
    """The `dumps` bytes of a raw-frame record (``/can/<channel>``), assembled from
    cached pieces: the text around the timestamp and the payload depends only on
    (id, extended, dlc) and (sender, error, remote, fd, process), which repeat frame after frame."""

    def __init__(self) -> None:
        self._heads: dict[tuple, str] = {}
        self._tails: dict[tuple, str] = {}

    def _pieces(self, can_id: int, extended: bool, dlc: int, sender: str, error_frame: bool, remote_frame: bool,
                fd: bool, process: str) -> tuple[str, str]:
        """``(head, tail)`` from the caches: ``"id":...,"data":"`` and ``","sender":...}``."""
        key = (can_id, extended, dlc)
        head = self._heads.get(key)
        if head is None:
            head = self._heads[key] = _ENCODER.encode(
                {"id": can_id, "extended": extended, "dlc": dlc})[1:-1] + ',"data":"'
        key = (sender, error_frame, remote_frame, fd, process)
        tail = self._tails.get(key)
        if tail is None:
            tail = self._tails[key] = '",' + _ENCODER.encode(
                {"sender": sender, "error_frame": error_frame, "remote_frame": remote_frame,
                 "fd": fd, "process": process})[1:]
        return head, tail

    def parts(self, can_id: int, extended: bool, dlc: int, sender: str, error_frame: bool, remote_frame: bool,
              fd: bool, process: str = "") -> tuple[bytes, bytes]:
        """``(before, after)``: the record's bytes before its payload's hex, from just after the
        timestamp (``,"id":...,"data":"``), and after it (`__call__`'s pieces, from its caches):
        ``b'{"timestamp":' + stamp(t) + before + hex + after`` is `__call__`'s result."""
        head, tail = self._pieces(can_id, extended, dlc, sender, error_frame, remote_frame, fd, process)
        return ("," + head).encode(), tail.encode()

    def __call__(self, t: float, can_id: int, extended: bool, dlc: int, data_hex: str,
                 sender: str, error_frame: bool, remote_frame: bool, fd: bool, process: str = "") -> bytes:
        head, tail = self._pieces(can_id, extended, dlc, sender, error_frame, remote_frame, fd, process)
        return f'{{"timestamp":{stamp(t).decode()},{head}{data_hex}{tail}'.encode()


# --------------------------------------------------------------------------- JSON schemas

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


def schema_bytes(title: str, properties: dict, description: str = "") -> bytes:
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
              "type": "object", "properties": properties}
    if description:
        schema["description"] = description
    return json.dumps(schema, separators=(",", ":")).encode()


FRAME_SCHEMA_NAME = "hil_sim.CanFrame"
FRAME_SCHEMA = schema_bytes(FRAME_SCHEMA_NAME, {
    "timestamp": {"type": "number", "description": "delivery time [s]"},
    "id": {"type": "integer", "description": "arbitration identifier"},
    "extended": {"type": "boolean"},
    "dlc": {"type": "integer"},
    "data": {"type": "string", "description": "payload as hex"},
    "sender": {"type": "string", "description": "transmitting node of the message by the DBC "
                                                "(the process when the DBC does not know the ID)"},
    "error_frame": {"type": "boolean"},
    "remote_frame": {"type": "boolean"},
    "fd": {"type": "boolean"},
    "process": {"type": "string", "description": "the bus client (process) that sent the frame"},
}, "one CAN frame as delivered on the bus")

META_SCHEMA_NAME = "hil_sim.bench.meta"
META_SCHEMA = schema_bytes(META_SCHEMA_NAME, {})


def comment(obj) -> str:
    """The DBC comment of a cantools message or signal ("" when none)."""
    c = getattr(obj, "comment", None)
    if isinstance(c, dict):
        c = next(iter(c.values()), None)
    return str(c) if c else ""


def message_schema(message, e2e_data_id: int = 0) -> tuple[str, bytes]:
    """(schema name, JSON schema) of the decoded topic of one DBC message: one number
    per signal (unit, comment and value table in the description), ``e2e_ok`` for a
    protected message."""
    props: dict = {"timestamp": {"type": "number", "description": "delivery time [s]"}}
    for s in message.signals:
        d = {"type": "number"}
        desc = " ".join(x for x in (s.unit or "", comment(s)) if x)
        if s.choices:
            desc = (desc + " " if desc else "") + "; ".join(
                f"{int(k)}={v}" for k, v in s.choices.items())
        if desc:
            d["description"] = desc
        props[s.name] = d
    if e2e_data_id:
        props["e2e_ok"] = {"type": "boolean",
                           "description": f"E2E profile 1 CRC valid (data ID {e2e_data_id})"}
    name = f"eawd.{message.name}"
    return name, schema_bytes(name, props, comment(message))


def side_schema(topic: str, payload: Mapping) -> tuple[str, bytes]:
    """(schema name, JSON schema) of a side-channel topic: ``/events`` has a field set
    per event; other topics (truth) keep the fields of their first record."""
    if topic == TOPIC_EVENTS:
        props = {"t_s": {"type": "number"}, "kind": {"type": ["string", "null"]}}
    else:
        props = {str(k): {"type": _json_type(v)} for k, v in payload.items()}
    name = "hil_sim" + topic.replace("/", ".")
    return name, schema_bytes(name, props)
