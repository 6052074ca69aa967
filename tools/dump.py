"""`hil-sim dump`: a candump-style monitor for any python-can bus, with DBC decoding.

Output lines are candump's, byte for byte, so scripts written for candump
keep working: the screen format ``  eawd0  123   [4]  DE AD BE EF`` and, with
``-L``, the log format ``(1700000000.123456) eawd0 123#DEADBEEF`` that
``candump -l``, ``canplayer``, ``python-can``'s ``CanutilsLogReader`` and
``cantools decode`` read.
"""
from __future__ import annotations

import argparse
import os
import queue
import sys
import threading
import time
from pathlib import Path

import can

from hil_sim.core.busargs import add_bus_arguments, open_bus
from hil_sim.core.dbc import e2e_data_id
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_OK
from hil_sim.core.process import error, one_line
from hil_sim.core.frames import FILTER_SYNTAX, FilterSyntaxError as FrameSyntaxError, looks_like_filter, \
    parse_channel_filters
from tools.canframe import (
    TimestampFormatter,
    candump_frame,
    describe_error_frame,
    format_value,
    log_line,
)

PROG = "hil-sim dump"

EPILOG = f"""\
Output formats (as candump):
  default   "  eawd0  123   [4]  DE AD BE EF"; extended IDs with 8 digits
            ("  eawd0  1F334455   [1]  11"; once one is seen standard IDs are
            indented to line up), "remote request" for RTR frames, CAN FD
            lengths as "[12]", error frames "20000080   [8]  ...   ERRORFRAME"
  -L        log format "(1700000000.123456) eawd0 123#DEADBEEF" ("123#R",
            "123##1..." for CAN FD); always absolute timestamps; read back by
            can.CanutilsLogReader, canplayer, cantools decode
  -t a|A|d|z  timestamp before each line: (a)bsolute "(1700000000.123456)",
            (A)bsolute with local date "(2023-11-14 22:13:20.123456)",
            (d)elta to the previous frame "(000.010012)", (z)ero at the first frame;
            the time base is the bus's: on a wall-clock hilsim bus epoch time,
            as every python-can interface; on a virtual clock virtual seconds
            since the bus started (so -t A shows 1970 dates there)

Filters (as candump; CAN IDs and masks in hex):
  ID:MASK   pass frames with  received_id & MASK == ID & MASK
  ID~MASK   pass frames with  received_id & MASK != ID & MASK
  #ERRMASK  show only error frames whose error class meets ERRMASK (#0: none)
  j         join the filters: a frame must match all of them (logical AND)
  Give several filters comma-separated (100:7F0,200:700) and/or as separate
  arguments; a frame passes when it matches any of them. An 8-digit ID means an extended ID. As
  on SocketCAN the comparison includes the flag bits 0x80000000 (extended)
  and 0x40000000 (remote): 123:7FF also passes extended IDs ending in 123,
  123:C00007FF passes only the standard data frame 123. candump's interface
  prefix is accepted too: "eawd0,123:7FF,400:700" (same as -c eawd0).
  Unlike candump, error frames are shown unless an #ERRMASK says otherwise.

Several channels (candump's "candump can0 can1,100:7F0"): name them first in
a list, "eawd0,eawd1" (both unfiltered), or as separate arguments, each with
its own filters: "eawd0,100:7F0 eawd1,200:700". Lines carry each frame's
channel; filters without a channel name before them belong to -c.

Log file (-l, as candump -l): the frames go, in the log format, to
candump-YYYY-MM-DD_HHMMSS.log in the current folder (local time of the
start; -f PATH names the file instead), nothing to stdout; the file's name is
printed on stderr. python-can's can.LogReader / can.player, canplayer and
cantools read it. On a wall-clock hilsim bus the timestamps are epoch
seconds; on a virtual clock they are virtual seconds from the bus's start.

Decoding (--decode [DBC], default: the DBC shipped with the bench):
  after each frame a line "    NAME: Signal=value unit, ..." (unknown IDs stay
  raw); frames of E2E-protected messages (DBC attribute E2EDataID, AUTOSAR
  E2E profile 1) are checked for CRC and alive counter, and a failing frame
  gets a line starting with "    *** E2E ERROR" (lost frames: "*** E2E WARNING").
  Put filters before --decode, or write --decode=PATH, so that a filter is
  not taken for the DBC path.

Examples:
  hil-sim dump                                 # everything on eawd0 (hilsim bus)
  hil-sim dump -t z --decode                   # relative times, decoded signals
  hil-sim dump 080:7FF,081:7FF -n 10           # ten torque commands, then exit
  hil-sim dump 100:7F0 200~700                 # IDs 100-10F, and all but 2xx
  hil-sim dump -L > bench.log                  # candump log, for canplayer/cantools
  hil-sim dump -l                              # the same into candump-<date>_<time>.log
  hil-sim dump eawd0,eawd1                     # two channels, each line names its own
  hil-sim dump -i socketcan -c vcan0 -ta       # a SocketCAN interface

Exit status: 0 after COUNT frames or the -T timeout; 2 for a bad argument or
filter, no bus server or a bus that cannot be opened; 3 when the bus went away
(the bench ended); 4 stopped by Ctrl-C/SIGTERM."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("candump-style monitor: print the frames on a CAN bus (any python-can\n"
                          "interface) in candump's formats, filter them, decode them with a DBC.")
    parser.epilog = EPILOG
    parser.add_argument("filters", nargs="*", metavar="[CH[,CH2]][,FILTER...]",
                        help=f"channels and candump filters: {FILTER_SYNTAX}")
    parser.add_argument("-L", dest="log_format", action="store_true",
                        help="use candump's log file format (-l/-L) on stdout")
    parser.add_argument("-l", dest="log_file", action="store_true",
                        help="log into the file candump-YYYY-MM-DD_HHMMSS.log (log format), as candump -l")
    parser.add_argument("-f", dest="log_path", default=None, metavar="PATH",
                        help="log into PATH (log format), as candump -f")
    parser.add_argument("-t", dest="timestamp", choices=TimestampFormatter.MODES, default=None,
                        metavar="TYPE", help="timestamp: (a)bsolute / (d)elta / (z)ero / (A)bsolute with date")
    parser.add_argument("-n", dest="count", type=_positive_int, default=None, metavar="COUNT",
                        help="terminate after COUNT frames (counted after filtering)")
    parser.add_argument("-T", dest="timeout_ms", type=_positive_int, default=None, metavar="MSECS",
                        help="terminate after MSECS milliseconds without a frame")
    parser.add_argument("-a", dest="ascii", action="store_true", help="add ASCII output, as candump -a")
    parser.add_argument("-e", dest="error_details", action="store_true",
                        help="dump error frames in human-readable form, as candump -e")
    parser.add_argument("-x", dest="extra", action="store_true",
                        help="print extra message info: RX/TX and CAN FD BRS/ESI, as candump -x")
    parser.add_argument("--decode", nargs="?", const="", default=None, metavar="DBC",
                        help="decode signals with a DBC (default: the shipped eawd.dbc) and check E2E")
    add_bus_arguments(parser)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive integer")
    return value


# --------------------------------------------------------------------------- decoding

class Decoder:
    """Decodes frames with a cantools database and checks E2E profile 1.

    :meth:`lines` returns the text lines to print after a frame (empty for
    IDs the DBC does not know)."""

    def __init__(self, db) -> None:
        from hil_sim.core.e2e import E2eChecker

        self.db = db
        self.by_id = {(m.frame_id, bool(m.is_extended_frame)): m for m in db.messages}
        self.checkers: dict[str, object] = {}
        for m in db.messages:
            data_id = e2e_data_id(m)
            if data_id is not None:
                self.checkers[m.name] = E2eChecker(data_id, max_delta_counter=2)

    def message_for(self, msg: can.Message):
        if msg.is_error_frame or msg.is_remote_frame:
            return None
        return self.by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))

    def lines(self, msg: can.Message) -> list[str]:
        m = self.message_for(msg)
        if m is None:
            return []
        data = bytes(msg.data)
        out = []
        try:
            values = m.decode(data, decode_choices=True, scaling=True)
        except Exception as exc:  # cantools DecodeError, struct errors on short data
            values = None
            why = (f"{len(data)} data bytes, the DBC defines {m.length}" if len(data) != m.length
                   else f"cannot decode: {one_line(exc)}")
            out.append(f"    *** DECODE ERROR {m.name}: {why}")
        if values is not None:
            sigs = {s.name: s for s in m.signals}
            body = ", ".join(f"{k}={format_value(sigs[k], v)}" for k, v in values.items() if k in sigs)
            out.insert(0, f"    {m.name}: {body}")
            if len(data) != m.length:
                out.append(f"    *** DECODE ERROR {m.name}: {len(data)} data bytes, the DBC defines {m.length}")
        checker = self.checkers.get(m.name)
        if checker is not None:
            problem = self._e2e(m.name, checker, data)
            if problem:
                out.append(problem)
        return out

    @staticmethod
    def _e2e(name: str, checker, data: bytes) -> str | None:
        from hil_sim.core.e2e import E2eStatus, p01_crc

        last = checker.last_counter
        status = checker.check(data)
        if status in (E2eStatus.OK, E2eStatus.INITIAL):
            return None
        counter = data[1] & 0x0F if len(data) >= 2 else None
        if status is E2eStatus.WRONG_CRC:
            if len(data) < 2:
                why = f"{len(data)} data bytes, too short for the E2E header"
            else:
                expected = p01_crc(data, checker.data_id)
                if data[0] != expected:
                    why = (f"CRC mismatch: byte 0 is 0x{data[0]:02X}, expected 0x{expected:02X} "
                           f"(data ID {checker.data_id}, counter {counter})")
                else:
                    why = f"invalid alive counter {counter} (P01 counts 0..14)"
            return f"    *** E2E ERROR {name}: {why}"
        if status is E2eStatus.REPEATED:
            return f"    *** E2E ERROR {name}: alive counter {counter} repeated"
        if status is E2eStatus.WRONG_SEQUENCE:
            return f"    *** E2E ERROR {name}: alive counter jumped {last} -> {counter}"
        if status is E2eStatus.OK_SOME_LOST:
            lost = checker.lost
            return (f"    *** E2E WARNING {name}: alive counter {last} -> {counter}, "
                    f"{lost} frame{'s' if lost != 1 else ''} lost")
        return f"    *** E2E ERROR {name}: {status.value}"


# --------------------------------------------------------------------------- options

class Options:
    def __init__(self, args: argparse.Namespace) -> None:
        tokens = list(args.filters or [])
        decode = args.decode
        # "--decode 123:7FF": argparse took a filter for the optional DBC path
        if decode and looks_like_filter(decode) and not Path(decode).exists():
            tokens.insert(0, decode)
            decode = ""
        self.channels: dict[str, object] = {}      # channel -> FilterSet, in the order named
        for group in parse_channel_filters(tokens):
            for name in group.channels or [str(args.channel)]:
                if name in self.channels:
                    raise FrameSyntaxError(f"channel {name!r} named twice: give its filters in one list")
                self.channels[name] = group.filters
        self.channel = next(iter(self.channels))
        args.channel = self.channel
        self.filters = self.channels[self.channel]
        self.log_path = getattr(args, "log_path", None)
        if getattr(args, "log_file", False) and self.log_path is None:
            self.log_path = time.strftime("candump-%Y-%m-%d_%H%M%S.log")
        self.log_format = bool(args.log_format) or self.log_path is not None
        self.timestamps = TimestampFormatter(args.timestamp)
        self.count = args.count
        self.timeout_s = args.timeout_ms / 1000.0 if args.timeout_ms else None
        self.ascii = bool(args.ascii)
        self.error_details = bool(args.error_details)
        self.extra = bool(args.extra)
        self.decoder: Decoder | None = None
        if decode is not None:
            if self.log_format:
                raise ValueError("--decode cannot be combined with -L/-l/-f (the log format has no "
                                 "room for decoded signals)")
            from hil_sim.core.dbc import dbc_path, load_dbc

            path = decode or str(dbc_path())
            if not Path(path).is_file():
                raise ValueError(f"DBC file {path!r} not found")
            try:
                db = load_dbc(path)
            except Exception as exc:
                raise ValueError(f"cannot load DBC {path!r}: {one_line(exc)}") from None
            self.decoder = Decoder(db)


class Printer:
    """Turns received frames into candump lines (state: SFF indent, timestamps)."""

    def __init__(self, opts: Options) -> None:
        self.opts = opts
        self.indent_sff = False

    def lines(self, msg: can.Message, channel: str | None = None) -> list[str]:
        o = self.opts
        channel = channel or o.channel
        if o.log_format:
            return [log_line(msg, channel)]
        if msg.is_extended_id and not msg.is_error_frame:
            self.indent_sff = True
        text = " " + o.timestamps(msg.timestamp) + " " + channel
        if o.extra:
            flags = ("B" if msg.bitrate_switch else "-") + " " + ("E" if msg.error_state_indicator else "-")
            text += f"  {'RX' if msg.is_rx else 'TX'} {flags}"
        text += "  " + candump_frame(msg, indent_sff=self.indent_sff, ascii_=o.ascii)
        if o.error_details and msg.is_error_frame:
            text += "".join("\n\t" + d for d in describe_error_frame(msg))
        out = [text]
        if o.decoder is not None:
            out.extend(o.decoder.lines(msg))
        return out


# --------------------------------------------------------------------------- main loop

class _BusGone(Exception):
    """A bus went away while dumping: its channel and the error."""

    def __init__(self, channel: str, exc: BaseException) -> None:
        super().__init__(channel)
        self.channel, self.exc = channel, exc


def _print_frames(get, opts: Options, out, stop: threading.Event | None) -> int:
    """The dump loop: ``get(wait_s)`` gives ``(channel, msg)`` of a frame to print or None
    (nothing yet), or raises ``_BusGone``; stops after COUNT frames, the timeout since the
    last frame, ``stop`` or Ctrl-C."""
    printer = Printer(opts)
    seen = 0
    last_rx = time.monotonic()
    while stop is None or not stop.is_set():
        wait = 0.2
        if opts.timeout_s is not None:
            left = opts.timeout_s - (time.monotonic() - last_rx)
            if left <= 0:
                return EXIT_OK
            wait = min(wait, left)
        try:
            item = get(wait)
        except _BusGone as gone:
            error(PROG, f"bus '{gone.channel}' went away: {one_line(gone.exc)}")
            return EXIT_ERROR
        if item is None:
            continue
        channel, msg = item
        last_rx = time.monotonic()
        out.write("\n".join(printer.lines(msg, channel)) + "\n")
        out.flush()
        seen += 1
        if opts.count is not None and seen >= opts.count:
            return EXIT_OK
    return EXIT_OK


def dump(bus: can.BusABC, opts: Options, out=None, stop: threading.Event | None = None) -> int:
    """Print frames from ``bus`` until COUNT frames, the timeout, ``stop`` or Ctrl-C."""
    def get(wait_s: float):
        try:
            msg = bus.recv(timeout=wait_s)
        except (can.CanError, OSError, ValueError) as exc:
            raise _BusGone(opts.channel, exc) from None
        return None if msg is None or not opts.filters.match(msg) else (None, msg)

    return _print_frames(get, opts, out or sys.stdout, stop)


def dump_many(buses: dict[str, can.BusABC], opts: Options, out=None,
              stop: threading.Event | None = None) -> int:
    """`dump` over several channels: one reader thread per bus, lines in arrival order,
    each with its channel and filtered with that channel's filters."""
    inbox: queue.Queue = queue.Queue(maxsize=10_000)
    done = threading.Event()

    def reader(name: str, bus: can.BusABC) -> None:
        while not done.is_set():
            try:
                msg = bus.recv(timeout=0.2)
            except (can.CanError, OSError, ValueError) as exc:
                inbox.put((name, exc))
                return
            if msg is not None and opts.channels[name].match(msg):
                inbox.put((name, msg))

    def get(wait_s: float):
        try:
            name, item = inbox.get(timeout=wait_s)
        except queue.Empty:
            return None
        if isinstance(item, BaseException):
            raise _BusGone(name, item)
        return name, item

    threads = [threading.Thread(target=reader, args=item, daemon=True, name=f"dump-{item[0]}")
               for item in buses.items()]
    for t in threads:
        t.start()
    try:
        return _print_frames(get, opts, out or sys.stdout, stop)
    finally:
        done.set()
        for t in threads:
            t.join(timeout=1.0)


def _open_buses(args: argparse.Namespace, opts: Options) -> dict[str, can.BusABC]:
    buses: dict[str, can.BusABC] = {}
    try:
        for name in opts.channels:
            args.channel = name
            buses[name] = open_bus(args, node="dump")   # BusOpenError: one line, exit 2
    except BaseException:
        for bus in buses.values():
            bus.shutdown()
        raise
    args.channel = opts.channel
    return buses


def _open_log(path: str):
    try:
        f = open(path, "x" if Path(path).name.startswith("candump-") else "w", encoding="ascii")
    except OSError as exc:
        raise ValueError(f"cannot write log file {path!r}: {exc.strerror or exc}") from None
    print(f"Enabling Logfile '{path}'", file=sys.stderr)
    return f


def run(args: argparse.Namespace) -> int:
    try:
        opts = Options(args)
    except (FrameSyntaxError, ValueError) as exc:
        error(PROG, str(exc))
        return EXIT_BAD_INPUT
    buses = _open_buses(args, opts)
    out = None
    try:
        if opts.log_path is not None:
            try:
                out = _open_log(opts.log_path)
            except ValueError as exc:
                error(PROG, str(exc))
                return EXIT_BAD_INPUT
        if len(buses) == 1:
            return dump(buses[opts.channel], opts, out)   # SIGINT/SIGTERM: buses shut down, exit 4
        return dump_many(buses, opts, out)
    except BrokenPipeError:
        # stdout closed by the reader (dump | head): stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return EXIT_OK
    finally:
        if out is not None:
            out.close()
        for bus in buses.values():
            try:
                bus.shutdown()
            except Exception:
                pass
