"""`hil-sim replay FILE`: put recorded frames back on a bus with their timing.

Sources: bench recordings (MCAP, ``/can/<channel>``) and the logs python-can
reads (candump ``-L`` ``.log``, ``.asc``, ``.blf``, ``.csv``, ``.trc``...).
Pacing is wall clock from the recorded timestamps, divided by ``--rate``
(``--rate 0``: as fast as the bus takes them). ``--filter ID:MASK`` (candump
style, hex; ``ID~MASK`` inverts) keeps matching frames, ``--exclude-sender``
drops what a node sent (MCAP only: logs carry no sender), ``--start/--end``
cut a window in seconds from the first frame. Error frames are not sent.

For ECU-level replay the module also offers the recorded decoded messages in
time order (``iter_recorded_inputs``) and the DBC's split of messages into an
ECU's inputs and outputs (``ecu_messages``).

Exit status: 0 done, 2 bad input (one line), 3 the bus failed.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import can

from hil_sim.core.busargs import add_bus_arguments, open_bus
from hil_sim.core.frames import FilterSet, IdFilter, parse_filter_list
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_FAIL, EXIT_OK

MCAP_SUFFIXES = (".mcap",)
ECU_NODES = {"vcu": "VCU", "mcu-front": "MCU_F", "mcu-rear": "MCU_R"}


class ReplayError(Exception):
    """Bad replay input; one line."""


# --------------------------------------------------------------------------- frames

@dataclass(frozen=True)
class RecordedFrame:
    t_s: float              # recorded timestamp
    msg: can.Message
    sender: str = ""


def parse_filter(text: str) -> FilterSet:
    """``--filter 100:7F0,200~700`` (candump's comma list, `hil_sim.core.frames`); `ReplayError`
    otherwise. A frame passes one ``--filter`` when it matches any element of its list."""
    try:
        return parse_filter_list(text)
    except ValueError as exc:
        raise ReplayError(f"--filter: {exc}") from None


def _accept(filters: Sequence[IdFilter], msg: can.Message) -> bool:
    return not filters or any(f.accepts(msg) for f in filters)


def load_frames(path: str | Path, *, channel: str | None = None,
                allow_truncated: bool = False) -> list[RecordedFrame]:
    """All frames of a recording or log in recorded order. ``ReplayError`` (one line)
    for a file that cannot be read."""
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"{p}: no such file")
    if p.suffix.lower() in MCAP_SUFFIXES:
        from hil_sim.recording import RecordingError, read_recording
        try:
            rec = read_recording(p, require_truth=False, allow_truncated=allow_truncated, channel=channel)
        except RecordingError as exc:
            raise ReplayError(str(exc)) from None
        fr = rec.frames
        return [RecordedFrame(float(fr.t_s[i]), m, str(fr.sender[i]))
                for i, m in enumerate(fr.messages(channel=rec.channel))]
    try:
        reader = can.LogReader(str(p))
    except ValueError as exc:        # unknown suffix
        raise ReplayError(f"{p}: {exc}") from None
    out: list[RecordedFrame] = []
    try:
        with reader:
            for m in reader:
                out.append(RecordedFrame(float(m.timestamp), m, ""))
    except Exception as exc:  # noqa: BLE001 - every reader has its own parse errors
        raise ReplayError(f"{p}: not a readable {p.suffix or 'log'} file "
                          f"({type(exc).__name__}: {exc})") from None
    if not out:
        raise ReplayError(f"{p}: no frames in the file")
    return out


def select_frames(frames: Sequence[RecordedFrame], *, filters: Sequence[IdFilter] = (),
                  exclude_senders: Iterable[str] = (), start_s: float | None = None,
                  end_s: float | None = None) -> list[RecordedFrame]:
    """Frames inside ``[start_s, end_s]`` (seconds from the first frame) that pass the
    ID filters, not sent by an excluded node, without error frames."""
    if not frames:
        return []
    t_first = frames[0].t_s
    excl = {s.upper() for s in exclude_senders}
    out = []
    for f in frames:
        rel = f.t_s - t_first
        if start_s is not None and rel < start_s:
            continue
        if end_s is not None and rel > end_s:
            continue
        if f.msg.is_error_frame:
            continue
        if excl and f.sender.upper() in excl:
            continue
        if not _accept(filters, f.msg):
            continue
        out.append(f)
    return out


@dataclass
class ReplayStats:
    sent: int = 0
    failed: int = 0
    loops: int = 0
    wall_s: float = 0.0
    max_lateness_s: float = 0.0


def _outgoing(m: can.Message) -> can.Message:
    return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, is_fd=m.is_fd,
                       bitrate_switch=m.bitrate_switch, dlc=m.dlc, data=m.data, check=False)


def replay_frames(bus: can.BusABC, frames: Sequence[RecordedFrame], *, rate: float = 1.0,
                  loops: int = 1, stop=None, sleep=time.sleep, clock=time.monotonic) -> ReplayStats:
    """Send ``frames`` on ``bus`` paced by their recorded timestamps (divided by
    ``rate``; ``rate <= 0`` sends back to back). ``loops`` = 0 repeats until ``stop``
    (a threading.Event) is set. A loop restarts after the last frame plus the
    median frame gap."""
    stats = ReplayStats()
    if not frames:
        return stats
    t_first = frames[0].t_s
    span = frames[-1].t_s - t_first
    gaps = sorted(b.t_s - a.t_s for a, b in zip(frames, frames[1:]) if b.t_s >= a.t_s)
    period = span + (gaps[len(gaps) // 2] if gaps else 0.0)
    wall0 = clock()
    k = 0
    while loops == 0 or k < loops:
        for f in frames:
            if stop is not None and stop.is_set():
                stats.wall_s = clock() - wall0
                return stats
            if rate > 0:
                due = wall0 + (k * period + (f.t_s - t_first)) / rate
                delay = due - clock()
                if delay > 0:
                    sleep(delay)
                else:
                    stats.max_lateness_s = max(stats.max_lateness_s, -delay)
            try:
                bus.send(_outgoing(f.msg))
                stats.sent += 1
            except can.CanError:
                stats.failed += 1
        k += 1
        stats.loops = k
    stats.wall_s = clock() - wall0
    return stats


# --------------------------------------------------------------------------- ECU-level helpers

def ecu_messages(db, node: str) -> tuple[list[str], list[str]]:
    """(inputs, outputs) of an ECU node by the DBC: messages it receives (a receiver
    of some signal) and messages it sends."""
    inputs, outputs = [], []
    for m in db.messages:
        if node in (m.senders or []):
            outputs.append(m.name)
        elif any(node in (s.receivers or []) for s in m.signals):
            inputs.append(m.name)
    return inputs, outputs


def iter_recorded_inputs(rec, names: Iterable[str]) -> Iterator[tuple[float, str, dict]]:
    """Recorded decoded messages ``names`` merged in time order as
    ``(t_s, message_name, {signal: physical value, ..., "e2e_ok": bool})``: what an
    ECU's input side saw, for running its control step against a recording."""
    yield from rec.iter_decoded(names)


# --------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="recording (.mcap) or log (.log candump -L, .asc, .blf, ...)")
    add_bus_arguments(p)
    p.add_argument("--rate", type=float, default=1.0,
                   help="speed multiplier for the recorded timing (0: as fast as possible)")
    p.add_argument("--loop", type=int, default=1, metavar="N", help="play N times (0: until Ctrl-C)")
    p.add_argument("--filter", action="append", default=[], metavar="ID:MASK[,...]",
                   help="only IDs matching (hex, candump style, comma list: 100:7F0,200:700; ID~MASK "
                        "inverts); repeatable, ORed")
    p.add_argument("--exclude-sender", action="append", default=[], metavar="NODE",
                   help="drop frames the recording says NODE sent (e.g. VCU); repeatable")
    p.add_argument("--start", type=float, default=None, metavar="S", help="from S seconds after the first frame")
    p.add_argument("--end", type=float, default=None, metavar="S", help="up to S seconds after the first frame")
    p.add_argument("--source-channel", default=None, metavar="CH",
                   help="which recorded channel of an MCAP file; None: the first /can/ topic")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay the complete chunks of a recording whose writer died")
    p.add_argument("--quiet", "-q", action="store_true", help="no summary line")
    p.add_argument("--ecu", choices=("vcu", "mcu-front", "mcu-rear"), default=None,
                   help="process replay: run this ECU against the recorded inputs (no bus) and compare "
                        "its outputs with the recorded ones; exit 0 identical, 1 different")
    p.add_argument("--calibration", default=None, help="with --ecu: calibration file (default: shipped)")


def run_ecu_replay(args: argparse.Namespace) -> int:
    from hil_sim.ecu_replay import print_result, replay_ecu
    from hil_sim.recording import RecordingError, read_recording
    from hil_sim.core.dbc import load_dbc

    try:
        rec = read_recording(args.file, require_truth=False, allow_truncated=args.allow_truncated)
        res = replay_ecu(rec, args.ecu, load_dbc(), calibration=args.calibration, end_s=args.end)
    except (RecordingError, ValueError) as exc:
        print(f"hil-sim replay: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.quiet:
        print_result(res)
    return EXIT_OK if res.identical else EXIT_FAIL


def run(args: argparse.Namespace) -> int:
    if args.ecu:
        return run_ecu_replay(args)
    try:
        filters = [parse_filter(f) for f in args.filter]
        if args.rate < 0:
            raise ReplayError(f"--rate {args.rate}: must be >= 0")
        if args.loop < 0:
            raise ReplayError(f"--loop {args.loop}: must be >= 0")
        if args.start is not None and args.end is not None and args.end < args.start:
            raise ReplayError(f"--end {args.end} is before --start {args.start}")
        frames = load_frames(args.file, channel=args.source_channel, allow_truncated=args.allow_truncated)
        if args.exclude_sender and not any(f.sender for f in frames):
            raise ReplayError(f"{args.file}: --exclude-sender needs a bench recording (this file has no senders)")
        frames = select_frames(frames, filters=filters, exclude_senders=args.exclude_sender,
                               start_s=args.start, end_s=args.end)
    except ReplayError as exc:
        print(f"hil-sim replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not frames:
        print(f"hil-sim replay: {args.file}: no frames left after filters and window", file=sys.stderr)
        return EXIT_BAD_INPUT
    bus = open_bus(args, node="REPLAY")      # BusOpenError: one line, exit 2
    try:
        stats = replay_frames(bus, frames, rate=args.rate, loops=args.loop)
    finally:
        bus.shutdown()
    if not args.quiet:
        print(f"replayed {stats.sent} frames ({stats.loops} loop{'s' if stats.loops != 1 else ''}) "
              f"in {stats.wall_s:.2f} s on {args.interface}:{args.channel}"
              + (f", {stats.failed} send errors" if stats.failed else "")
              + (f", up to {1000 * stats.max_lateness_s:.1f} ms late" if stats.max_lateness_s > 0.005 else ""))
    if stats.failed and not stats.sent:
        print(f"hil-sim replay: every send failed on {args.interface}:{args.channel}", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK
