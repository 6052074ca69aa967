"""What `hil-sim replay` sends: the frames of a recording or log, selected and routed.

Sources: bench recordings (MCAP, ``/can/<channel>``) and the logs python-can reads
(candump ``.log``, ``.asc``, ``.blf``, ``.trc``, ``.csv``; ``.mf4`` with asammdf). A
log's frames get the DBC's transmitter of their ID as sender. `select_frames` keeps a
window, IDs, nodes and (optionally) error frames; `route_channels` sends each source
channel to a bus channel (``--channel-map``). What they leave out is counted in
`Skipped`, for the summary line: nothing is dropped silently.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import can

from hil_sim.core.frames import IdFilter

MCAP_SUFFIXES = (".mcap",)
MDF_SUFFIXES = (".mf4", ".mdf")


class ReplayError(Exception):
    """Bad replay input; one line."""


@dataclass(frozen=True)
class RecordedFrame:
    t_s: float              # recorded timestamp
    msg: can.Message
    sender: str = ""        # transmitting node (DBC); "" when unknown
    channel: str = ""       # the source's channel of the frame ("" for a one-channel source)


def parse_channel_map(items: Iterable[str]) -> dict[str, str]:
    """``["1=eawd0", "2=eawd1"]`` (also comma lists) -> ``{"1": "eawd0", "2": "eawd1"}``."""
    out: dict[str, str] = {}
    for item in items:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            src, sep, dst = part.partition("=")
            if not sep or not src.strip() or not dst.strip():
                raise ReplayError(f"--channel-map {part!r}: expected SRC=DST, e.g. 1=eawd0 or can0=eawd0")
            if src.strip() in out:
                raise ReplayError(f"--channel-map: source channel {src.strip()!r} mapped twice")
            out[src.strip()] = dst.strip()
    return out


def parse_nodes(items: Iterable[str]) -> set[str]:
    """Node names from repeatable, comma-separated options (upper case, as in the DBC)."""
    return {n.strip().upper() for item in items for n in item.split(",") if n.strip()}


def _mcap_frames(p: Path, channels: Sequence[str] | None, allow_truncated: bool) -> list[RecordedFrame]:
    from hil_sim.recording import RecordingError, read_recording

    try:
        first = read_recording(p, require_truth=False, allow_truncated=allow_truncated,
                               channel=channels[0] if channels else None)
        recs = [first]
        can_topics = sorted(t[5:] for t in first.topics if t.startswith("/can/"))
        if channels is None:
            channels = [first.channel]
        missing = [c for c in channels if c not in can_topics]
        if missing:
            raise ReplayError(f"{p}: no /can/{missing[0]} topic (recorded channels: "
                              f"{', '.join(can_topics) or 'none'})")
        for ch in channels[1:]:
            recs.append(read_recording(p, require_truth=False, allow_truncated=allow_truncated, channel=ch))
    except RecordingError as exc:
        raise ReplayError(str(exc)) from None
    out: list[RecordedFrame] = []
    label = len(channels) > 1
    for rec in recs:
        fr = rec.frames
        out += [RecordedFrame(float(fr.t_s[i]), m, str(fr.sender[i]), rec.channel if label else "")
                for i, m in enumerate(fr.messages(channel=rec.channel))]
    if label:
        out.sort(key=lambda f: f.t_s)
    return out


def load_frames(path: str | Path, *, channel: str | None = None, channels: Sequence[str] | None = None,
                allow_truncated: bool = False) -> list[RecordedFrame]:
    """All frames of a recording or log in recorded order. ``ReplayError`` (one line)
    for a file that cannot be read. MCAP: ``channel`` (or several ``channels``) names the
    recorded channel(s); None: the first ``/can/`` topic. A log's frames carry the log's
    channel (``RecordedFrame.channel``) and, as sender, the DBC's transmitter of the ID."""
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"{p}: no such file")
    if p.suffix.lower() in MCAP_SUFFIXES:
        return _mcap_frames(p, list(channels) if channels else ([channel] if channel else None),
                            allow_truncated)
    if p.suffix.lower() in MDF_SUFFIXES:
        try:
            import asammdf  # noqa: F401
        except ImportError:
            raise ReplayError(f"{p}: MF4 needs asammdf: pip install asammdf "
                              f"(or convert it to .blf/.asc with asammdf elsewhere)") from None
    from hil_sim.recording.senders import shipped_sender_map

    node_of = shipped_sender_map().node_of
    out = [RecordedFrame(float(m.timestamp), m,
                         "" if m.is_error_frame else node_of(m.arbitration_id, m.is_extended_id, ""),
                         "" if m.channel is None else str(m.channel))
           for m in read_log(p)]
    if not out:
        raise ReplayError(f"{p}: no frames in the file")
    return out


def read_log(p: Path) -> list[can.Message]:
    """Every message of a python-can log file (.log, .asc, .blf, .trc, .csv, ...); its reader's
    parse errors, an unknown suffix or a reader whose package is missing: ReplayError, one line."""
    try:
        reader = can.LogReader(str(p))
    except ValueError as exc:        # unknown suffix
        raise ReplayError(f"{p}: {exc}") from None
    except (ImportError, NotImplementedError) as exc:
        raise ReplayError(f"{p}: the reader for {p.suffix} is not installed ({exc})") from None
    try:
        with reader:
            return list(reader)
    except Exception as exc:  # noqa: BLE001 - every reader has its own parse errors
        raise ReplayError(f"{p}: not a readable {p.suffix or 'log'} file "
                          f"({type(exc).__name__}: {exc})") from None


@dataclass
class Skipped:
    """Frames left out by the selection, by reason (for the summary line)."""

    error_frames: int = 0
    unmapped: dict = field(default_factory=dict)     # source channel -> frames
    filtered: int = 0
    nodes: int = 0
    window: int = 0

    def describe(self) -> str:
        parts = []
        if self.error_frames:
            parts.append(f"{self.error_frames} error frames (--error-frames send replays them)")
        for ch, n in sorted(self.unmapped.items()):
            parts.append(f"{n} frames of channel {ch or '(none)'} (not in --channel-map)")
        if self.nodes:
            parts.append(f"{self.nodes} frames of deselected nodes")
        if self.filtered:
            parts.append(f"{self.filtered} frames by --filter")
        if self.window:
            parts.append(f"{self.window} frames outside --start/--end")
        return ", ".join(parts)


def select_frames(frames: Sequence[RecordedFrame], *, filters: Sequence[IdFilter] = (),
                  exclude_senders: Iterable[str] = (), nodes: Iterable[str] = (),
                  start_s: float | None = None, end_s: float | None = None,
                  error_frames: bool = False, skipped: Skipped | None = None) -> list[RecordedFrame]:
    """Frames inside ``[start_s, end_s]`` (seconds from the first frame) that pass the
    ID filters, sent by a selected node (``nodes``: only these; ``exclude_senders``: not
    these), error frames only with ``error_frames``. ``skipped`` counts the rest."""
    if not frames:
        return []
    sk = skipped if skipped is not None else Skipped()
    t_first = frames[0].t_s
    excl = {s.upper() for s in exclude_senders}
    only = {s.upper() for s in nodes}
    out = []
    for f in frames:
        rel = f.t_s - t_first
        if (start_s is not None and rel < start_s) or (end_s is not None and rel > end_s):
            sk.window += 1
            continue
        if f.msg.is_error_frame and not error_frames:
            sk.error_frames += 1
            continue
        snd = f.sender.upper()
        if (excl and snd in excl) or (only and snd not in only):
            sk.nodes += 1
            continue
        if (filters and not any(x.accepts(f.msg) for x in filters)):
            sk.filtered += 1
            continue
        out.append(f)
    return out


def route_channels(frames: Sequence[RecordedFrame], channel_map: dict[str, str], default: str,
                   skipped: Skipped | None = None, sources: Iterable[str] | None = None
                   ) -> tuple[list[RecordedFrame], list[str]]:
    """(frames, destination bus channel of each). One source channel and no map: all to
    ``default``. Several source channels need a map (`ReplayError` naming them); frames of
    channels the map leaves out are skipped and counted. ``sources``: the source's channels
    (default: those of ``frames``)."""
    sources = sorted(set(sources) if sources is not None else {f.channel for f in frames})
    if not channel_map:
        if len(sources) > 1:
            raise ReplayError(f"the source has frames on channels {', '.join(s or '(none)' for s in sources)}: "
                              f"choose with --channel-map SRC=DST (e.g. {sources[0] or '0'}={default}); "
                              "frames of unmapped channels are skipped")
        return list(frames), [default] * len(frames)
    unknown = [s for s in channel_map if s not in sources]
    if unknown:
        raise ReplayError(f"--channel-map {unknown[0]}=...: the source has no channel {unknown[0]!r} "
                          f"(it has {', '.join(s or '(none)' for s in sources)})")
    out, dst = [], []
    for f in frames:
        d = channel_map.get(f.channel)
        if d is None:
            if skipped is not None:
                skipped.unmapped[f.channel] = skipped.unmapped.get(f.channel, 0) + 1
            continue
        out.append(f)
        dst.append(d)
    return out, dst
