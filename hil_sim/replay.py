"""`hil-sim replay FILE`: put recorded frames back on a bus with their timing.

Sources: bench recordings (MCAP, ``/can/<channel>``) and the logs python-can
reads (candump ``-L`` ``.log``, ``.asc``, ``.blf``, ``.trc``, ``.csv``; ``.mf4``
with asammdf installed).

Timing: on a virtual-clock hilsim bus the replayer is a clocked participant
that drives the clock to each frame's time (`hil_sim.replay_virtual`), so a
capture on that bus shows the recorded intervals in virtual time; ``--rate``
sets how fast virtual time runs against wall time (1: the recorded pace,
0: as fast as the bus and its other participants go). On a wall-clock bus (or
any other interface) frames are paced in wall time, the recorded intervals
divided by ``--rate`` (0: back to back).

Selection: ``--filter ID:MASK`` (candump style, hex; ``ID~MASK`` inverts),
``--nodes`` / ``--exclude-nodes`` by the DBC's transmitting node (a log has no
senders: the node is the DBC's transmitter of the frame's ID), ``--start/--end``
seconds from the first frame. Error frames are skipped unless
``--error-frames send``; a log with several channels needs ``--channel-map
SRC=DST`` (canplayer's ``can0=vcan0``); frames of unmapped channels are
skipped. Whatever is skipped is counted in the summary line.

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
from hil_sim.core.frames import FilterSet, parse_filter_list
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_FAIL, EXIT_OK
from hil_sim.replay_source import (MCAP_SUFFIXES, RecordedFrame, ReplayError, Skipped,  # noqa: F401 - API
                                   load_frames, parse_channel_map, parse_nodes, route_channels, select_frames)

ECU_NODES = {"vcu": "VCU", "mcu-front": "MCU_F", "mcu-rear": "MCU_R"}


# --------------------------------------------------------------------------- frames

def parse_filter(text: str) -> FilterSet:
    """``--filter 100:7F0,200~700`` (candump's comma list, `hil_sim.core.frames`); `ReplayError`
    otherwise. A frame passes one ``--filter`` when it matches any element of its list."""
    try:
        return parse_filter_list(text)
    except ValueError as exc:
        raise ReplayError(f"--filter: {exc}") from None


@dataclass
class ReplayStats:
    sent: int = 0
    failed: int = 0
    loops: int = 0
    wall_s: float = 0.0
    max_lateness_s: float = 0.0


def _outgoing(m: can.Message) -> can.Message:
    return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, is_fd=m.is_fd,
                       bitrate_switch=m.bitrate_switch, dlc=m.dlc, data=m.data, check=False)


def replay_frames(bus, frames: Sequence[RecordedFrame], *, rate: float = 1.0,
                  loops: int = 1, stop=None, sleep=time.sleep, clock=time.monotonic,
                  targets: Sequence | None = None) -> ReplayStats:
    """Send ``frames`` paced in wall time by their recorded timestamps (divided by
    ``rate``; ``rate <= 0`` sends back to back). ``bus``: one bus, or a dict of buses
    by the destination channels in ``targets``. ``loops`` = 0 repeats until ``stop``
    (a threading.Event) is set. A loop restarts after the last frame plus the
    median frame gap."""
    stats = ReplayStats()
    if not frames:
        return stats
    buses = [bus[t] for t in targets] if targets is not None else [bus] * len(frames)
    t_first = frames[0].t_s
    span = frames[-1].t_s - t_first
    gaps = sorted(b.t_s - a.t_s for a, b in zip(frames, frames[1:]) if b.t_s >= a.t_s)
    period = span + (gaps[len(gaps) // 2] if gaps else 0.0)
    wall0 = clock()
    k = 0
    while loops == 0 or k < loops:
        for f, b in zip(frames, buses):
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
                b.send(_outgoing(f.msg))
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
    p.add_argument("file", metavar="FILE",
                   help="recording (.mcap) or log (.log candump -L, .asc, .blf, .trc, .csv; .mf4 with asammdf)")
    add_bus_arguments(p)
    p.add_argument("--rate", type=float, default=1.0,
                   help="pace against wall time: 1 the recorded pace, 2 twice as fast, 0 as fast as the bus "
                        "goes (virtual clock: frames keep their recorded virtual times at any rate)")
    p.add_argument("--loop", type=int, default=1, metavar="N", help="play N times (0: until Ctrl-C)")
    p.add_argument("--filter", action="append", default=[], metavar="ID:MASK[,...]",
                   help="only IDs matching (hex, candump style, comma list: 100:7F0,200:700; ID~MASK "
                        "inverts); repeatable, ORed")
    p.add_argument("--nodes", action="append", default=[], metavar="NODE[,NODE]",
                   help="only frames these DBC nodes transmit (e.g. IMU,ESC); repeatable")
    p.add_argument("--exclude-nodes", "--exclude-sender", dest="exclude_nodes", action="append", default=[],
                   metavar="NODE[,NODE]", help="drop frames these DBC nodes transmit (e.g. VCU); repeatable")
    p.add_argument("--start", type=float, default=None, metavar="S", help="from S seconds after the first frame")
    p.add_argument("--end", type=float, default=None, metavar="S", help="up to S seconds after the first frame")
    p.add_argument("--source-channel", default=None, metavar="CH",
                   help="which recorded channel of an MCAP file (default: the first /can/ topic)")
    p.add_argument("--channel-map", action="append", default=[], metavar="SRC=DST",
                   help="send the source's channel SRC to bus channel DST (canplayer's can0=vcan0; "
                        "comma list or repeatable); needed for a multi-channel log, unmapped channels "
                        "are skipped")
    p.add_argument("--error-frames", choices=("skip", "send"), default="skip",
                   help="error frames of the source: skip (counted in the summary) or send them")
    p.add_argument("--node-name", default="REPLAY", metavar="NAME",
                   help="the replayer's node name on a hilsim bus")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay the complete chunks of a recording whose writer died")
    p.add_argument("--quiet", "-q", action="store_true", help="no summary line")
    p.add_argument("--ecu", choices=("vcu", "mcu-front", "mcu-rear"), default=None,
                   help="process replay: run this ECU against the recorded inputs (no bus) and compare "
                        "its outputs with the recorded ones; exit 0 identical, 1 different (a wall-clock "
                        "recording: from where the ECU started; exit 0 when it entered no mode the recorded "
                        "one did not, the outputs' differences reported)")
    p.add_argument("--calibration", default=None, help="with --ecu: calibration file (default: shipped)")
    p.add_argument("--include-wallclock", action="store_true",
                   help="with --ecu: compare signals the DBC declares wall-clock measurements too "
                        "(WallClockMeasurement attribute; left out by default)")


def run_ecu_replay(args: argparse.Namespace) -> int:
    from hil_sim.ecu_replay import print_result, replay_ecu
    from hil_sim.recording import RecordingError, read_recording
    from hil_sim.core.dbc import load_dbc

    try:
        rec = read_recording(args.file, require_truth=False, allow_truncated=args.allow_truncated)
        res = replay_ecu(rec, args.ecu, load_dbc(), calibration=args.calibration, end_s=args.end,
                         include_wallclock=args.include_wallclock)
    except (RecordingError, ValueError) as exc:
        print(f"hil-sim replay: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.quiet:
        print_result(res)
    return EXIT_OK if res.ok else EXIT_FAIL


def prepare(args: argparse.Namespace) -> tuple[list[RecordedFrame], list[str], Skipped]:
    """The frames to send and the bus channel of each, from the arguments; `ReplayError`."""
    filters = [parse_filter(f) for f in args.filter]
    if args.rate < 0:
        raise ReplayError(f"--rate {args.rate}: must be >= 0")
    if args.loop < 0:
        raise ReplayError(f"--loop {args.loop}: must be >= 0")
    if args.start is not None and args.end is not None and args.end < args.start:
        raise ReplayError(f"--end {args.end} is before --start {args.start}")
    cmap = parse_channel_map(args.channel_map)
    is_mcap = Path(args.file).suffix.lower() in MCAP_SUFFIXES
    channels = None
    if is_mcap and cmap:
        if args.source_channel:
            raise ReplayError("--source-channel and --channel-map: give one of them")
        channels = sorted(cmap)
    frames = load_frames(args.file, channel=args.source_channel, channels=channels,
                         allow_truncated=args.allow_truncated)
    only, excl = parse_nodes(args.nodes), parse_nodes(args.exclude_nodes)
    if (only or excl) and not any(f.sender for f in frames):
        raise ReplayError(f"{args.file}: --nodes/--exclude-nodes: no frame of this file has a DBC sender")
    skipped = Skipped()
    sources = {f.channel for f in frames}
    frames = select_frames(frames, filters=filters, exclude_senders=excl, nodes=only,
                           start_s=args.start, end_s=args.end,
                           error_frames=args.error_frames == "send", skipped=skipped)
    frames, targets = route_channels(frames, cmap, args.channel, skipped, sources)
    return frames, targets, skipped


def _open_buses(args: argparse.Namespace, channels: Sequence[str]) -> dict:
    buses = {}
    try:
        for ch in channels:
            sub = argparse.Namespace(**{**vars(args), "channel": ch})
            # hilsim: a clocked participant (a virtual clock needs one; the wall clock ignores it)
            # that receives nothing (one filter on an ID it does not matter)
            buses[ch] = open_bus(sub, node=args.node_name if len(channels) == 1 else f"{args.node_name}-{ch}",
                                 clocked=True,
                                 can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])
    except BaseException:
        for b in buses.values():
            b.shutdown()
        raise
    return buses


def run(args: argparse.Namespace) -> int:
    if args.ecu:
        return run_ecu_replay(args)
    try:
        frames, targets, skipped = prepare(args)
    except ReplayError as exc:
        print(f"hil-sim replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not frames:
        what = skipped.describe()
        print(f"hil-sim replay: {args.file}: no frames left after the selection"
              + (f" (skipped {what})" if what else ""), file=sys.stderr)
        return EXIT_BAD_INPUT
    channels = sorted(set(targets))
    buses = _open_buses(args, channels)      # BusOpenError: one line, exit 2
    virtual = [getattr(b, "clock_mode", "wall") == "virtual" for b in buses.values()]
    try:
        if all(virtual):
            from hil_sim.replay_virtual import replay_virtual

            st = replay_virtual(buses, frames, targets, rate=args.rate, loops=args.loop,
                                keep_time=Path(args.file).suffix.lower() in MCAP_SUFFIXES and args.start is None,
                                outgoing=_outgoing)
            sent, failed, loops, wall = st.sent, st.failed, st.loops, st.wall_s
            timing = (f"virtual {st.first_tick_s:.3f}..{st.last_tick_s:.3f} s"
                      + (f" (recorded time {'+' if st.shift_s > 0 else '-'} {abs(st.shift_s):.3f} s)"
                         if st.shift_s else " (recorded times)")
                      + (f", {st.late_ticks} frames late (the bus was past their tick)" if st.late_ticks else ""))
        elif any(virtual):
            print("hil-sim replay: --channel-map mixes virtual-clock and wall-clock buses; "
                  "replay onto one kind", file=sys.stderr)
            return EXIT_BAD_INPUT
        else:
            st = replay_frames(buses, frames, rate=args.rate, loops=args.loop, targets=targets)
            sent, failed, loops, wall = st.sent, st.failed, st.loops, st.wall_s
            timing = "wall clock" + (f", up to {1000 * st.max_lateness_s:.1f} ms late"
                                     if st.max_lateness_s > 0.005 else "")
    finally:
        for b in buses.values():
            b.shutdown()
    if not args.quiet:
        what = skipped.describe()
        print(f"replayed {sent} frames ({loops} loop{'s' if loops != 1 else ''}) in {wall:.2f} s "
              f"on {args.interface}:{','.join(channels)}, {timing}"
              + (f", {failed} send errors" if failed else "")
              + (f"; skipped {what}" if what else ""))
    if failed and not sent:
        print(f"hil-sim replay: every send failed on {args.interface}:{','.join(channels)}", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK
