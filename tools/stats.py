"""`hil-sim stats`: canbusload-style bus load, per-ID rates and cycle-time jitter.

The computation is the library :mod:`hil_sim.bus.load` (frames in, a report
out; frame lengths from :mod:`hil_sim.bus.timing`). This module is the command:
:func:`run` feeds it from a bus (or a file) and prints a rich table per interval.

Times are the frames' own timestamps (the bus time: virtual seconds on a
virtual-clock bench, wall-clock seconds otherwise); when no frames arrive
for a while the wall clock stands in, so an idle bus still reports every
interval.
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from pathlib import Path

import can

from hil_sim.bus.load import Frame, Key, Nominal, Report, StatsAccumulator, compute_stats, cycle_table, format_key
from hil_sim.core.busargs import DEFAULT_BITRATE, MAX_BITRATE, add_bus_arguments, open_bus
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_OK, EXIT_STOPPED
from hil_sim.core.process import error, one_line

PROG = "hil-sim stats"


# --------------------------------------------------------------------------- rendering

def _ms(v: float | None, signed: bool = False) -> str:
    if v is None:
        return "-"
    return f"{v:+.2f}" if signed else f"{v:.2f}"


def load_bar(load: float, width: int = 20) -> str:
    """canbusload's bar: ``|XXXXX...............|``."""
    n = max(0, min(width, int(round(load * width))))
    return "|" + "X" * n + "." * (width - n) + "|"


def render(report: Report, channel: str, console, title: str | None = None, origin: float = 0.0) -> None:
    """Print one report: a canbusload-like header line, a rich table per ID and
    a line naming the deviating IDs. Times are shown relative to ``origin``."""
    from rich.table import Table

    head = (f"{channel}@{report.bitrate}  t {report.t_start - origin:.3f}..{report.t_end - origin:.3f} s  "
            f"frames {report.frames}  bits {report.bits_exact} exact / {report.bits_worst} worst case  "
            f"load {report.load_exact * 100:.1f} % exact / {report.load_worst * 100:.1f} % worst case "
            f"{load_bar(report.load_worst)}")
    if report.error_frames:
        head += f"  error frames {report.error_frames}"
    table = Table(title=title, title_justify="left", show_edge=False, pad_edge=False)
    for col, kw in (("ID", {}), ("message", {}), ("frames", {"justify": "right"}),
                    ("rate/s", {"justify": "right"}), ("cycle ms", {"justify": "right"}),
                    ("period ms", {"justify": "right"}), ("std ms", {"justify": "right"}),
                    ("mean err", {"justify": "right"}), ("max err", {"justify": "right"}),
                    ("flag", {})):
        table.add_column(col, **kw)
    for s in report.ids:
        style = "bold red" if s.deviates else ("dim" if s.flag else None)
        table.add_row(format_key(s.key), s.name or "?", str(s.frames), f"{s.rate_hz:.1f}",
                      f"{s.cycle_ms:g}" if s.cycle_ms else "-", _ms(s.period_mean_ms),
                      _ms(s.period_std_ms), _ms(s.err_mean_ms, True), _ms(s.err_max_ms),
                      s.flag, style=style)
    console.print(head, highlight=False, markup=False)
    if report.ids:
        console.print(table)
    timing_flags = [s for s in report.flagged if s.flag != "MISSING"]
    missing = [s for s in report.flagged if s.flag == "MISSING"]
    notes = []
    if timing_flags:
        notes.append("cycle time deviates: " + ", ".join(f"{format_key(s.key)} {s.name} {s.flag}"
                                                         for s in timing_flags))
    if missing:
        notes.append(f"{len(missing)} cyclic DBC message{'s' if len(missing) != 1 else ''} not seen")
    if notes:
        console.print("; ".join(notes), style="bold red", highlight=False, markup=False)
    console.print()


# --------------------------------------------------------------------------- command

EPILOG = """\
Per interval: the bus load (bits of every frame, stuff bits and the 3-bit
interframe space included, over bitrate x interval) both with the stuff bits
of the actual bit stream ("exact") and with the classic worst-case stuffing
bound; per ID the frames, frames/s and, against the DBC's GenMsgCycleTime,
the measured period: mean, standard deviation, mean error (mean - cycle) and
the largest single deviation. Flags: PERIOD (mean off by more than
--period-tolerance), JITTER (one gap off by more than --jitter-tolerance),
MISSING (a cyclic DBC message not seen), "not in DBC". At the end (after
--duration or Ctrl-C) a summary of the whole run.

Live, counting starts at the first frame seen (started before a bench, stats
waits for it: the idle start-up is not averaged in). Times are the frames'
timestamps (virtual seconds on a virtual-clock bench, epoch seconds on a
wall-clock one); while the bus is idle the wall clock stands in. With --file, one table for a
recording (MCAP) or a python-can log over [--start, --end) of its timestamps.

Examples:
  hil-sim stats                                # eawd0, 1 s intervals, until Ctrl-C
  hil-sim stats --duration 10 --interval 2
  hil-sim stats eawd0@500000                   # canbusload's CH@BITRATE
  hil-sim stats -i socketcan -c can0 --bitrate 250000 --dbc my.dbc
  hil-sim stats --file runs/x/recording.mcap --start 1 --end 9   # offline, one window

Exit status: 0 done; 2 bad argument, no bus server or a bus not opened; 3 the
bus went away (the bench ended); 4 stopped by Ctrl-C/SIGTERM (after the last
report)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("canbusload-style: bus load, per-ID frame rates and cycle-time jitter\n"
                          "against the DBC, printed as a table per interval.")
    parser.epilog = EPILOG
    parser.add_argument("bus_spec", nargs="?", type=_bus_spec, default=None, metavar="CH[@BITRATE]",
                        help="canbusload's form: channel and bit rate, e.g. eawd0@500000 "
                             "(same as -c eawd0 --bitrate 500000)")
    parser.add_argument("--interval", type=_positive_float, default=1.0, metavar="S",
                        help="seconds per report (default 1.0)")
    parser.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                        help="stop after S seconds of bus time, counted from the first frame "
                             "(or after S wall seconds without any frame; default: until Ctrl-C)")
    parser.add_argument("--file", default=None, metavar="PATH",
                        help="offline: a recording (.mcap) or python-can log (.log, .asc, .blf, ...) "
                             "instead of a live bus")
    parser.add_argument("--start", type=float, default=None, metavar="S",
                        help="--file: window start [s of the file's timestamps] (default: first frame)")
    parser.add_argument("--end", type=float, default=None, metavar="S",
                        help="--file: window end, excluded (default: the last frame, included)")
    parser.add_argument("--dbc", default=None, metavar="PATH",
                        help="DBC with the nominal cycle times (default: the shipped eawd.dbc)")
    parser.add_argument("--period-tolerance", type=_positive_float, default=10.0, metavar="PCT",
                        help="flag a mean period off the DBC cycle by more than PCT %% (default 10)")
    parser.add_argument("--jitter-tolerance", type=_positive_float, default=50.0, metavar="PCT",
                        help="flag a single gap off the DBC cycle by more than PCT %% (default 50)")
    add_bus_arguments(parser)
    for action in parser._actions:
        if action.dest == "bitrate":
            action.help = ("bit rate in bit/s for the load figures (default 500000); also passed to "
                           "interfaces that take one")


def _bus_spec(text: str) -> tuple[str, int | None]:
    """``CH`` or ``CH@BITRATE`` (canbusload's ``can0@500000``)."""
    name, at, rate = text.partition("@")
    if not name or (at and not rate.isdigit()) or (at and not 0 < int(rate) <= MAX_BITRATE):
        raise argparse.ArgumentTypeError(f"{text!r}: expected CH or CH@BITRATE with a bit rate "
                                         f"1..{MAX_BITRATE}, e.g. eawd0@500000")
    return name, int(rate) if at else None


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or math.isinf(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


class BusClock:
    """Estimated bus time.

    While frames flow it is the last frame's timestamp, so windows close on
    the frames' own time line, also on a virtual-clock bench running slower or
    faster than real time. When no frame has arrived for ``idle_s`` wall
    seconds (an idle bus), the wall time since the last frame is added, so
    reports keep coming. Before the first frame it is the wall clock."""

    def __init__(self, idle_s: float = 0.5) -> None:
        self.idle_s = idle_s
        self.ref_bus = time.time()
        self.ref_wall = time.monotonic()
        self.started = False

    def now(self) -> float:
        elapsed = time.monotonic() - self.ref_wall
        if self.started and elapsed <= self.idle_s:
            return self.ref_bus
        return self.ref_bus + elapsed

    def frame(self, ts: float) -> float:
        """Register a frame stamped ``ts``; returns the shift applied to the time
        line when the first frame moves it from wall time to bus time."""
        shift = 0.0
        if not self.started:
            shift = ts - self.now()
            self.started = True
        self.ref_bus = max(ts, self.ref_bus) if shift == 0.0 else ts
        self.ref_wall = time.monotonic()
        return shift


def _first_frame(bus: can.BusABC, wait_s: float | None, interval: float, idle_report,
                 stop: threading.Event | None):
    """Block until the first frame (returned), ``stop``, or ``wait_s`` wall seconds without
    one (None); ``idle_report(t_a, t_b)`` after every idle ``interval`` of wall time, so an
    idle bus still shows that stats runs. Bus errors propagate."""
    start = time.monotonic()
    deadline = None if wait_s is None else start + wait_s
    k = 1
    while stop is None or not stop.is_set():
        now = time.monotonic()
        if now >= start + k * interval:
            idle_report(start + (k - 1) * interval - start, start + k * interval - start)
            k += 1
            continue
        left = min(0.25, start + k * interval - now)
        if deadline is not None:
            if now >= deadline:
                return None
            left = min(left, deadline - now)
        msg = bus.recv(timeout=max(left, 0.001))
        if msg is not None:
            return msg
    return None


def monitor(bus: can.BusABC, *, channel: str, bitrate: int, interval: float,
            duration: float | None, nominal: dict[Key, Nominal], console,
            period_tolerance: float = 0.10, jitter_tolerance: float = 0.50,
            stop: threading.Event | None = None) -> int:
    """Live reports. Counting starts at the first frame seen (a monitor started before a
    bench does not average the idle start-up into its load): intervals and ``duration``
    run on the frames' time line from that frame on."""
    # The wall clock stands in for bus time once no frame came for idle_s. On a virtual-clock
    # bench the clock stalls for seconds while a process joins (frames then resume at the
    # stalled time): a short stand-in there closed a window early and put its frames into
    # the next one (1 frame, then 2738 at 30 % load). So only a long silence counts as idle.
    virtual = getattr(bus, "clock_mode", None) == "virtual"
    clock = BusClock(idle_s=max(5.0, 2 * interval) if virtual else min(0.5, interval))
    window = StatsAccumulator(bitrate, nominal)
    total = StatsAccumulator(bitrate, nominal)
    reports = 0

    def emit(t_a: float, t_b: float, acc: StatsAccumulator, title: str | None = None) -> None:
        nonlocal reports
        render(acc.report(t_a, t_b, period_tolerance, jitter_tolerance), channel, console, title,
               origin=run_start)
        reports += 1

    def idle(t_a: float, t_b: float) -> None:
        console.print(f"{channel}@{bitrate}  t {t_a:.3f}..{t_b:.3f} s (wall)  idle: waiting for the first "
                      "frame (counting starts there)", highlight=False, markup=False)

    rc = EXIT_OK
    first = None

    def receive(timeout_s: float):
        """The next frame within ``timeout_s`` (None: none); a bus gone sets ``rc`` (one line)."""
        nonlocal rc
        try:
            return bus.recv(timeout=timeout_s)
        except (can.CanError, OSError, ValueError) as exc:
            error(PROG, f"bus '{channel}' went away: {one_line(exc)}")
            rc = EXIT_ERROR
            return None
    try:
        first = _first_frame(bus, duration, interval, idle, stop)
    except (can.CanError, OSError, ValueError) as exc:
        error(PROG, f"bus '{channel}' went away: {one_line(exc)}")
        return EXIT_ERROR
    except KeyboardInterrupt:
        rc = EXIT_STOPPED
    if first is None:
        console.print(f"{channel}@{bitrate}: no frame seen", highlight=False, markup=False)
        return rc
    run_start = 0.0
    ts = float(first.timestamp) if first.timestamp is not None else clock.now()
    clock.frame(ts)
    run_start = t0 = last_t = ts
    end = ts + duration if duration else None
    frame = Frame.from_message(first, t=ts)
    window.add(frame)
    total.add(frame)
    try:
        while stop is None or not stop.is_set():
            # a frame already waiting first: its own stamp places it (after this monitor was
            # descheduled, the wall clock would close its window, or the run, before it)
            msg = receive(0.0)
            if msg is None and rc == EXIT_OK:
                now = clock.now()
                boundary = t0 + interval
                if end is not None and now >= end and end <= boundary:
                    break
                if now >= boundary:
                    emit(t0, boundary, window)
                    window = StatsAccumulator(bitrate, nominal, window.last_seen)
                    t0 = boundary + math.floor((now - boundary) / interval) * interval
                    continue
                limit = boundary if end is None else min(boundary, end)
                msg = receive(min(max(limit - now, 0.005), 0.25))
            if rc != EXIT_OK:
                break
            if msg is None:
                continue
            ts = float(msg.timestamp) if msg.timestamp is not None else clock.now()
            clock.frame(ts)
            if end is not None and ts >= end:
                break
            while ts >= t0 + interval:
                emit(t0, t0 + interval, window)
                window = StatsAccumulator(bitrate, nominal, window.last_seen)
                t0 += interval * max(1, math.floor((ts - t0) / interval))
            frame = Frame.from_message(msg, t=ts)
            window.add(frame)
            total.add(frame)
            last_t = max(last_t, ts)
    except KeyboardInterrupt:             # Ctrl-C / SIGTERM: the last report, then exit 4
        rc = EXIT_STOPPED
    t_stop = min(clock.now(), end) if end is not None else clock.now()
    if window.frames or t_stop - t0 > 0.05 * interval:
        emit(t0, max(t_stop, t0), window)
    if reports > 1:
        emit(run_start, max(t_stop, last_t), total, title="summary of the run")
    return rc


def _on_sigterm(signum, frame):  # pragma: no cover - exercised through subprocess tests
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from hil_sim.core.dbc import dbc_path, load_dbc

    if args.bus_spec is not None:
        args.channel, spec_rate = args.bus_spec
        if spec_rate is not None:
            if args.bitrate is not None and args.bitrate != spec_rate:
                error(PROG, f"{args.channel}@{spec_rate} and --bitrate {args.bitrate} disagree")
                return EXIT_BAD_INPUT
            args.bitrate = spec_rate
    bitrate = args.bitrate or DEFAULT_BITRATE
    if bitrate <= 0:
        error(PROG, f"--bitrate {bitrate}: expected a positive number of bit/s")
        return EXIT_BAD_INPUT
    path = args.dbc or str(dbc_path())
    try:
        nominal = cycle_table(load_dbc(path))
    except Exception as exc:
        error(PROG, f"cannot load DBC {path!r}: {one_line(exc)}")
        return EXIT_BAD_INPUT
    if args.file:
        return _file_report(args, bitrate, nominal)
    if args.start is not None or args.end is not None:
        error(PROG, "--start/--end work with --file only")
        return EXIT_BAD_INPUT
    bus = open_bus(args, node="stats")     # BusOpenError: one line, exit 2 (hil_sim.core.process)
    from rich.console import Console

    console = Console(width=None if sys.stdout.isatty() else 160)
    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return monitor(bus, channel=str(args.channel), bitrate=bitrate, interval=args.interval,
                       duration=args.duration, nominal=nominal, console=console,
                       period_tolerance=args.period_tolerance / 100.0,
                       jitter_tolerance=args.jitter_tolerance / 100.0)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        try:
            bus.shutdown()
        except Exception:
            pass


def _file_report(args: argparse.Namespace, bitrate: int, nominal: dict[Key, Nominal]) -> int:
    """One report over a window of a recording or log (``--file``)."""
    from rich.console import Console

    from hil_sim.replay import ReplayError, load_frames

    try:
        recorded = load_frames(args.file)
    except ReplayError as exc:
        error(PROG, str(exc))
        return EXIT_BAD_INPUT
    frames = [Frame.from_message(rf.msg, rf.t_s) for rf in recorded]
    t_start = args.start if args.start is not None else frames[0].t
    if args.end is not None and args.end <= t_start:
        error(PROG, f"--end {args.end:g} must be after the window start {t_start:g}")
        return EXIT_BAD_INPUT
    report = compute_stats(frames, bitrate, nominal, t_start=t_start, t_end=args.end,
                           period_tolerance=args.period_tolerance / 100.0,
                           jitter_tolerance=args.jitter_tolerance / 100.0)
    console = Console(width=None if sys.stdout.isatty() else 160)
    render(report, Path(args.file).name, console, title=f"{args.file}, t = {report.t_start:g}..{report.t_end:g} s")
    return EXIT_OK
