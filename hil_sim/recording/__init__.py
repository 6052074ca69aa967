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

The modules, one job each:

- `schema`: topics, metadata records, the JSON encoding and JSON schemas;
- `decoding`: a frame decoded with the DBC (signals, E2E check);
- `writer`: `Recorder`, crash-safe writing (a killed writer loses at most the
  open chunk; such a file has no footer);
- `pump`: `RecorderThread`, a monitor bus into a `Recorder`;
- `reader`: `read_recording` into column arrays (`Recording`), CRCs validated by
  the official reader; a file without footer only with ``allow_truncated=True``;
- `salvage`: the record-by-record scan of a damaged file (every chunk that
  validates, before and after a bad one);
- `repair`: `repair_recording` (``hil-sim convert --repair IN OUT``), what the
  scan recovers as a new, finished file, with how much was lost.
- `origin`: `vehicle_origin_s`, the vehicle's time 0 of a recording on its time line.
"""
from __future__ import annotations

from hil_sim.recording.decoding import e2e_p01_ok
from hil_sim.recording.origin import vehicle_origin_s
from hil_sim.recording.pump import RecorderThread
from hil_sim.recording.reader import Frames, Recording, Table, read_recording
from hil_sim.recording.repair import RepairResult, repair_recording
from hil_sim.recording.schema import (BENCH_METADATA, DEFAULT_CHANNEL, DEFAULT_CHUNK_SIZE, MCAP_MAGIC, PROFILE,
                                      RECORDER_METADATA, TOPIC_EVENTS, TOPIC_META, TOPIC_TRUTH, RecordingError,
                                      can_topic, message_topic)
from hil_sim.recording.writer import Recorder

__all__ = [
    "BENCH_METADATA", "DEFAULT_CHANNEL", "DEFAULT_CHUNK_SIZE", "MCAP_MAGIC", "PROFILE", "RECORDER_METADATA",
    "TOPIC_EVENTS", "TOPIC_META", "TOPIC_TRUTH", "Frames", "Recorder", "RecorderThread", "Recording",
    "RecordingError", "RepairResult", "Table", "can_topic", "e2e_p01_ok", "message_topic", "read_recording",
    "repair_recording", "vehicle_origin_s",
]
