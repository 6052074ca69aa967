"""Repair of a damaged recording (``hil-sim convert --repair IN OUT``): every
record the salvage scan recovers (`hil_sim.recording.salvage`: each chunk that
validates, before and after a bad one) copied into a new, finished MCAP file,
with how much was lost."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from hil_sim.recording.salvage import NotMcap, salvage
from hil_sim.recording.schema import DEFAULT_CHUNK_SIZE, MCAP_MAGIC, PROFILE, RecordingError


@dataclass
class RepairResult:
    messages: int              # messages written
    channels: int              # channels written
    reason: str                # what is missing ("" = the source was complete and intact)
    chunks: int = 0            # chunks of the source that validated
    chunks_lost: int = 0
    messages_lost: int = 0     # messages of the lost chunks (a lower bound unless messages_lost_known)
    messages_lost_known: bool = True
    orphans: int = 0           # recovered messages whose channel definition was lost (not written)

    @property
    def lost(self) -> str:
        """How much was lost, one phrase ("nothing lost" when nothing was)."""
        if not self.chunks_lost and not self.orphans:
            return "nothing lost"
        n = self.messages_lost + self.orphans
        count = f"{n}" if self.messages_lost_known else f"at least {n}"
        return f"{self.chunks_lost} of {self.chunks + self.chunks_lost} chunks lost, {count} messages"


def repair_recording(src: str | os.PathLike, dst: str | os.PathLike, *,
                     compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE) -> RepairResult:
    """Copy every record of ``src`` that can be read (a recording whose writer was
    killed, or one with a corrupt chunk) into a new, finished MCAP ``dst``."""
    from mcap.writer import Writer

    from hil_sim.recording.writer import compression_type

    comp = compression_type(compression)          # (ValueError for another name, as the recorder's)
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
            got = salvage(f.read())
        except NotMcap:
            raise RecordingError(f"{s}: not an MCAP file") from None
    schema_map: dict[int, int] = {}
    chan_map: dict[int, int] = {}
    n_msgs = orphans = 0
    with open(d, "wb") as out:
        w = Writer(out, chunk_size=chunk_size, compression=comp)
        w.start(profile=PROFILE, library="eawd-hil-sim repair")
        # every definition first: a channel defined in a chunk that was lost may still be
        # known from the summary section, and its later messages are kept
        for sid in sorted(got.schemas):
            r = got.schemas[sid]
            schema_map[sid] = w.register_schema(name=r.name, encoding=r.encoding, data=r.data)
        for cid in sorted(got.channels):
            r = got.channels[cid]
            chan_map[cid] = w.register_channel(topic=r.topic, message_encoding=r.message_encoding,
                                               schema_id=schema_map.get(r.schema_id, 0),
                                               metadata=dict(r.metadata))
        for r in got.messages:
            cid = chan_map.get(r.channel_id)
            if cid is None:
                orphans += 1
                continue
            w.add_message(channel_id=cid, log_time=r.log_time, data=r.data,
                          publish_time=r.publish_time, sequence=r.sequence)
            n_msgs += 1
        for r in got.metadata:
            w.add_metadata(r.name, dict(r.metadata))
        for r in got.attachments:
            w.add_attachment(create_time=r.create_time, log_time=r.log_time, name=r.name,
                             media_type=r.media_type, data=r.data)
        w.finish()
    reason = got.reason
    if orphans:
        reason = (reason + "; " if reason else "") + f"{orphans} messages of channels whose definition was lost"
    return RepairResult(messages=n_msgs, channels=len(chan_map), reason=reason, chunks=got.chunks,
                        chunks_lost=got.chunks_lost, messages_lost=got.messages_lost,
                        messages_lost_known=got.messages_lost_known, orphans=orphans)
