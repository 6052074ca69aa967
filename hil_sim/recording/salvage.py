"""Salvage scan of an MCAP file that may be damaged: every record that can be
read, every chunk whose CRC validates, before and after a bad one.

The official reader stops at the first bad chunk; a recording whose writer was
killed has no footer; a disk error can garble one chunk in the middle. The scan
walks the file record by record (opcode, length, body):

- a chunk that fails its CRC or does not decompress is counted as lost and the
  scan goes on with the next record (its length field still frames it);
- when the framing itself is lost (a length that runs past the end of the file,
  an unknown opcode, a body that does not parse), the scan looks for the next
  chunk that validates (its opcode, lengths that agree and its CRC-32) and goes
  on from there; with nothing left it jumps to the summary section when the file
  ends with a valid footer;
- schemas and channels come from the chunks and from the summary section (the
  writer repeats them there), so messages after a lost chunk keep their channel
  when the file has a summary.

How much was lost: the summary's statistics give the exact number of chunks and
messages when the file has one; otherwise the message indexes that follow a lost
chunk give its message count; when neither is readable the count is unknown
(``messages_lost`` is then a lower bound and ``messages_lost_known`` is False).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from io import BytesIO

from hil_sim.recording.schema import MCAP_MAGIC, one_line

_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_RECORD_HEAD = 9                 # opcode (1) + length (8)
_FOOTER_BODY = 20                # summary start (8) + summary offset start (8) + summary CRC (4)
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8   # start/end time, sizes, CRC, compression length, data length
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_OP_FOOTER, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x05, 0x06      # MCAP record opcodes


class NotMcap(ValueError):
    """The file does not start with the MCAP magic."""


@dataclass
class Salvage:
    """What a salvage scan recovered, in file order."""

    schemas: dict = field(default_factory=dict)      # id -> mcap.records.Schema
    channels: dict = field(default_factory=dict)     # id -> mcap.records.Channel
    messages: list = field(default_factory=list)     # mcap.records.Message
    metadata: list = field(default_factory=list)     # mcap.records.Metadata
    attachments: list = field(default_factory=list)  # mcap.records.Attachment
    chunks: int = 0                  # chunks that validated
    chunks_lost: int = 0
    messages_lost: int = 0
    messages_lost_known: bool = True
    losses: list = field(default_factory=list)       # one phrase per loss, in file order
    complete: bool = False           # the footer was reached
    end_reason: str = ""             # why the scan stopped before a footer ("" when it reached one)

    @property
    def reason(self) -> str:
        """One line on what is missing ("" for an intact, finished file)."""
        parts = []
        if self.chunks_lost:
            n = f"{self.messages_lost}" if self.messages_lost_known else f"at least {self.messages_lost}"
            parts.append(f"{self.chunks_lost} of {self.chunks + self.chunks_lost} chunks lost "
                         f"({n} messages): " + "; ".join(self.losses))
        elif self.losses:
            parts.append("; ".join(self.losses))
        if self.end_reason:
            parts.append(self.end_reason)
        return "; ".join(parts)


_KINDS: dict = {}


def _parse(opcode: int, body: bytes):
    """The mcap record of one record body (None for record kinds the scan skips)."""
    from mcap import records as R
    from mcap.data_stream import ReadDataStream

    if not _KINDS:
        from mcap.opcode import Opcode

        _KINDS.update({Opcode.SCHEMA: R.Schema, Opcode.CHANNEL: R.Channel, Opcode.CHUNK: R.Chunk,
                       Opcode.MESSAGE_INDEX: R.MessageIndex, Opcode.METADATA: R.Metadata,
                       Opcode.ATTACHMENT: R.Attachment, Opcode.STATISTICS: R.Statistics,
                       Opcode.FOOTER: R.Footer})
    stream = ReadDataStream(BytesIO(body))
    if opcode == _OP_MESSAGE:                 # a message outside a chunk: its data runs to the end of the record
        return R.Message.read(stream, len(body))
    kind = _KINDS.get(opcode)
    return kind.read(stream) if kind is not None else None


def _chunk_records(chunk) -> list:
    """The records inside a chunk; raises when it does not decompress, fails its CRC or
    does not parse."""
    from mcap.stream_reader import breakup_chunk

    return breakup_chunk(chunk, validate_crc=True)


def _framed_chunk(buf, i: int):
    """The chunk record at byte ``i`` when it is one that validates, else None."""
    from mcap.records import Chunk

    n = len(buf)
    if i + _RECORD_HEAD + _CHUNK_FIXED > n:
        return None
    length = _U64.unpack_from(buf, i + 1)[0]
    end = i + _RECORD_HEAD + length
    if length < _CHUNK_FIXED or end > n:
        return None
    body_at = i + _RECORD_HEAD
    comp_len = _U32.unpack_from(buf, body_at + 28)[0]
    if comp_len > 8 or _CHUNK_FIXED + comp_len > length or bytes(buf[body_at + 32:body_at + 32 + comp_len]) not in _COMPRESSIONS:
        return None
    data_len = _U64.unpack_from(buf, body_at + 32 + comp_len)[0]
    if _CHUNK_FIXED + comp_len + data_len != length:
        return None
    try:
        from mcap.data_stream import ReadDataStream

        chunk = Chunk.read(ReadDataStream(BytesIO(bytes(buf[body_at:end]))))
        if chunk.uncompressed_crc == 0:
            return None                # nothing to validate it by: not a safe resync point
        return chunk, end, _chunk_records(chunk)
    except Exception:  # noqa: BLE001 - not a chunk after all
        return None


def _resync(buf, start: int):
    """The next chunk at or after ``start`` that validates: ``(offset, chunk, end, records)``."""
    i = start
    while True:
        i = buf.find(bytes([_OP_CHUNK]), i)
        if i < 0:
            return None
        found = _framed_chunk(buf, i)
        if found is not None:
            return (i, *found)
        i += 1


def _footer_summary_start(buf) -> int | None:
    """Where the summary section starts, from a valid footer at the end of the file."""
    n = len(buf)
    at = n - len(MCAP_MAGIC) - _RECORD_HEAD - _FOOTER_BODY
    if at < len(MCAP_MAGIC) or bytes(buf[n - len(MCAP_MAGIC):]) != MCAP_MAGIC:
        return None
    if buf[at] != _OP_FOOTER or _U64.unpack_from(buf, at + 1)[0] != _FOOTER_BODY:
        return None
    start = _U64.unpack_from(buf, at + _RECORD_HEAD)[0]
    return start if len(MCAP_MAGIC) <= start < at else None


def salvage(buf) -> Salvage:
    """Scan ``buf`` (the bytes of an MCAP file); raises `NotMcap` without the magic."""
    from mcap.records import (Attachment, Channel, Chunk, Footer, Message, MessageIndex, Metadata, Schema,
                              Statistics)
    from mcap.stream_reader import CRCValidationError

    if bytes(buf[:len(MCAP_MAGIC)]) != MCAP_MAGIC:
        raise NotMcap("no MCAP magic")
    out = Salvage()
    stats = None
    n = len(buf)
    pos = len(MCAP_MAGIC)
    chunk_no = 0                 # chunk records met, valid or lost
    lost_state = ""              # after a lost chunk: "lost" until its first message index, then "indexed"
    lost_indexed = 0             # messages of lost chunks, from their message indexes
    lost_unindexed = 0           # lost chunks whose message count is unknown
    summary_at = _footer_summary_start(buf)
    jumped = False

    def take(records) -> None:
        for r in records:
            if isinstance(r, Schema):
                out.schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                out.channels.setdefault(r.id, r)
            elif isinstance(r, Message):
                out.messages.append(r)

    def lose_chunk(phrase: str) -> None:
        nonlocal lost_state, lost_unindexed
        out.chunks_lost += 1
        out.losses.append(phrase)
        lost_unindexed += 1
        lost_state = "lost"

    def lose_framing(at: int, why: str) -> int | None:
        """The record framing is lost at byte ``at``: where the scan goes on (None: it stops)."""
        nonlocal chunk_no, lost_state, jumped
        was_chunk = buf[at] == _OP_CHUNK            # a chunk whose length is garbled
        found = _resync(buf, at + 1)
        if found is not None and (summary_at is None or found[0] < summary_at):
            offset, _chunk, end, records = found
            if was_chunk:
                chunk_no += 1
                lose_chunk(f"chunk {chunk_no} unreadable (bytes {at}..{offset}: {why})")
            else:
                out.losses.append(f"bytes {at}..{offset} unreadable ({why})")
            chunk_no += 1
            out.chunks += 1
            take(records)
            lost_state = ""
            return end
        if summary_at is not None and summary_at > at and not jumped:
            jumped = True
            if was_chunk:
                chunk_no += 1
                lose_chunk(f"chunk {chunk_no} unreadable (bytes {at}..{summary_at}: {why})")
            else:
                out.losses.append(f"bytes {at}..{summary_at} unreadable ({why})")
            lost_state = ""
            return summary_at
        out.end_reason = f"no footer: the file stops after {out.chunks} complete chunks ({why} at byte {at})"
        return None

    while pos < n:
        if n - pos < _RECORD_HEAD:
            out.end_reason = f"no footer: the file stops after {out.chunks} complete chunks (EOFError)"
            break
        opcode = buf[pos]
        length = _U64.unpack_from(buf, pos + 1)[0]
        end = pos + _RECORD_HEAD + length
        if not 0x01 <= opcode <= 0x0F or end > n:
            why = "a record runs past the end of the file" if end > n else f"unknown opcode 0x{opcode:02X}"
            pos = lose_framing(pos, why)
            if pos is None:
                break
            continue
        try:
            record = _parse(opcode, bytes(buf[pos + _RECORD_HEAD:end]))
        except Exception as exc:  # noqa: BLE001 - a record that does not parse
            if opcode == _OP_CHUNK:     # a chunk with a garbled header: its length still frames it
                chunk_no += 1
                lose_chunk(f"chunk {chunk_no} unreadable ({type(exc).__name__})")
                pos = end
                continue
            pos = lose_framing(pos, f"a record that does not parse ({type(exc).__name__})")
            if pos is None:
                break
            continue
        pos = end
        if isinstance(record, MessageIndex):
            if lost_state:
                lost_indexed += len(record.records)
                if lost_state == "lost":
                    lost_unindexed -= 1
                    lost_state = "indexed"
            continue
        lost_state = ""
        if isinstance(record, Chunk):
            chunk_no += 1
            try:
                records = _chunk_records(record)
            except CRCValidationError:
                lose_chunk(f"chunk {chunk_no} fails its CRC")
            except Exception as exc:  # noqa: BLE001 - a decompressor error, a bad inner record
                lose_chunk(f"chunk {chunk_no} unreadable ({type(exc).__name__}: {one_line(exc)})")
            else:
                out.chunks += 1
                take(records)
        elif isinstance(record, (Schema, Channel, Message)):
            take([record])
        elif isinstance(record, Metadata):
            out.metadata.append(record)
        elif isinstance(record, Attachment):
            out.attachments.append(record)
        elif isinstance(record, Statistics):
            stats = record
        elif isinstance(record, Footer):
            out.complete = True
            break
    if not out.complete and not out.end_reason:
        out.end_reason = f"no footer: the file stops after {out.chunks} complete chunks"

    if stats is not None and stats.chunk_count >= out.chunks and stats.message_count >= len(out.messages):
        # the summary's statistics: exact figures
        out.chunks_lost = stats.chunk_count - out.chunks
        out.messages_lost = stats.message_count - len(out.messages)
        out.messages_lost_known = True
    else:
        out.messages_lost = lost_indexed
        out.messages_lost_known = lost_unindexed == 0
    return out

