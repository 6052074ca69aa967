"""Decoding recorded frames with the DBC: one row of physical signal values per
frame, with the E2E check of protected messages (the ``/<channel>/<Message>``
topics of a recording)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from e2e.p01 import e2e_p01_check

from hil_sim.recording.schema import message_topic


def e2e_p01_ok(data: bytes, data_id: int) -> bool:
    """AUTOSAR E2E profile 1 check of one frame on its own: CRC-8 SAE J1850 over the
    data ID (DATAID_BOTH) and payload in byte 0 (by the ``autosar-e2e`` package), and
    an alive counter that P01 allows (0..14, low nibble of byte 1). Sequence checks
    are the receivers' business (RX supervision), not the recorder's."""
    if len(data) < 2 or (data[1] & 0x0F) == 0x0F:
        return False
    try:
        # the whole payload (``length=0``: the buffer's length; no keyword to parse, a third of the time)
        return bool(e2e_p01_check(bytearray(data), int(data_id)))
    except (ValueError, TypeError):
        return False


@dataclass
class DbcMessage:
    message: Any            # cantools Message
    topic: str
    channel_id: int = 0     # the writer's MCAP channel, 0 until its first record
    e2e_data_id: int = 0    # 0: not protected
    codec: Any = None       # hil_sim.core.codec.FrameCodec when it covers the message
    exact: bool = False     # the codec's rows read back from their JSON unchanged (`json_exact`)


_FLOAT_BOUND = 1e300        # a float value's magnitude below it: finite


def json_exact(message) -> bool:
    """True when every row `FrameDecoder.decode` makes with the compiled codec (a fast layout) of
    ``message`` is what `hil_sim.core.jsonsafe.loads` gives for its JSON (`dumps_row`): each signal
    value is ``raw`` or ``raw * scale + offset`` with an int or float scale and offset; an int
    (identity, or an int scale and offset) is read back as that int whatever its size, and a
    float, with |raw| <= 2**length, stays finite, whose shortest repr msgspec reads back to the bit
    (tests/recording/test_decode_many.py checks every shipped message on random payloads)."""
    for sig in message.signals:
        conv = sig.conversion
        scale, offset = conv.scale, conv.offset
        if type(scale) not in (int, float) or type(offset) not in (int, float):
            return False
        if type(scale) is int and type(offset) is int:
            continue
        if not 2.0 ** sig.length * abs(scale) + abs(offset) < _FLOAT_BOUND:
            return False
    return True


class FrameDecoder:
    """The DBC's messages by (ID, extended), each with its topic, E2E data ID and fast
    codec. ``decode`` returns ``(entry, row, exact)`` or ``None`` for a frame that is not in
    the DBC or does not decode; those are counted (``unknown_ids``, ``decode_errors``,
    ``error_ids``: the first error per ID)."""

    def __init__(self, db, channel: str):
        from hil_sim.core.codec import FrameCodec
        from hil_sim.core.dbc import e2e_data_id

        self.by_id: dict[tuple[int, bool], DbcMessage] = {}
        self.unknown_ids = 0
        self.decode_errors = 0
        self.error_ids: dict[int, str] = {}
        for m in db.messages:
            data_id = e2e_data_id(m) or 0     # 0: not protected
            codec = FrameCodec(m)
            self.by_id[(m.frame_id, bool(m.is_extended_frame))] = DbcMessage(
                m, message_topic(channel, m.name), 0, data_id, codec if codec.fast else None,
                codec.fast and json_exact(m))

    def decode(self, t: float, can_id: int, extended: bool, data: bytes) -> tuple[DbcMessage, dict, bool] | None:
        """``(entry, row, exact)`` of one frame: its decoded row ``{"timestamp": t, signal: value, ...,
        "e2e_ok"}``, and whether the row is what reading its JSON back gives (the message's codec
        decoded it, it is `json_exact` and the timestamp is a finite float)."""
        entry = self.by_id.get((can_id, extended))
        if entry is None:
            self.unknown_ids += 1
            return None
        codec = entry.codec
        try:
            if codec is not None and len(data) == codec.length:
                signals = codec.decode(data)            # the same values, precomputed layout
            else:
                signals = entry.message.decode(data, decode_choices=False, scaling=True)
                codec = None
        except Exception as exc:  # noqa: BLE001 - any undecodable frame is only counted
            self.decode_errors += 1
            self.error_ids.setdefault(can_id, f"{type(exc).__name__}: {exc}")
            return None
        row: dict = {"timestamp": t}
        if codec is not None:
            row.update(signals)                         # a fast layout's values are ints and floats
        else:
            for k, v in signals.items():
                row[k] = v if isinstance(v, (int, float)) else float(v)
        if entry.e2e_data_id:
            row["e2e_ok"] = e2e_p01_ok(data, entry.e2e_data_id)
        # (a timestamp that is not a finite float is not read back as itself)
        return entry, row, codec is not None and entry.exact and t.__class__ is float and t - t == 0.0
