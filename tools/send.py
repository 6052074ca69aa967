"""`hil-sim send`: cansend for any python-can bus, optionally with E2E protection."""
from __future__ import annotations

import argparse
import time

import can

from hil_sim.core.busargs import add_bus_arguments, open_bus
from hil_sim.core.dbc import e2e_data_id
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_OK
from hil_sim.core.process import error, one_line
from tools.canframe import CANSEND_SYNTAX, FrameSyntaxError, parse_frame

PROG = "hil-sim send"

EPILOG = """\
Frame syntax (as cansend):
  <can_id>#{data}            data frame, 0..8 bytes:  123#DEADBEEF  123#11.22.33  123#
  <can_id>#R{len}            remote request, optional DLC 0..8:  123#R  123#R4
  <can_id>##<flags>{data}    CAN FD frame, 0..64 bytes; flags hex digit 1 = BRS,
                             2 = ESI:  123##1DEADBEEF  (the bus must be FD capable)
  can_id: 3 hex digits = standard 11-bit ID (000..7FF), 8 hex digits = extended
  29-bit ID (00000000..1FFFFFFF); 8 digits with 0x20000000 set send an error
  frame (20000080#0000000000000000) where the bus supports that.

--e2e fills in the E2E profile-1 header of a protected message from the DBC
(messages with the E2EDataID attribute): the alive counter (byte 1, low
nibble; the value given in FRAME is the first one, 15 starts at 0) and the
CRC (byte 0, whatever FRAME has there). With --count the counter advances by
one per frame (0..14), as a real sender's would. FRAME must have the DBC length.

Examples:
  hil-sim send 123#DEADBEEF
  hil-sim send eawd0 123#DEADBEEF           # cansend's order: channel first
  hil-sim send 1F334455#11 -i socketcan -c vcan0
  hil-sim send 123#R
  hil-sim send 050#00101027E803 --e2e --count 100 --interval 0.010
      # MCU_F_InvCmd (ID 0x050 = 80) every 10 ms: InvMode Torque, 100 Nm traction,
      # 1 Nm TV, counter 0, 1, 2, ... and a valid CRC in each frame

Exit status: 0 sent; 2 malformed frame, bad argument, no bus server or a bus
that cannot be opened; 3 the bus refused a frame; 4 stopped by Ctrl-C/SIGTERM."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "cansend-style: put one CAN frame (or --count of them) on a bus."
    parser.epilog = EPILOG
    parser.add_argument("positional_channel", nargs="?", metavar="CHANNEL",
                        help="the bus channel, cansend's order 'CHANNEL FRAME' (same as -c)")
    parser.add_argument("frame", metavar="FRAME", help="frame in cansend syntax, e.g. 123#DEADBEEF")
    parser.add_argument("--count", type=_non_negative_int, default=1, metavar="N",
                        help="send the frame N times (0: until Ctrl-C; default 1)")
    parser.add_argument("--interval", type=_non_negative_float, default=0.1, metavar="S",
                        help="seconds between repeated frames (default 0.1; 0 = back to back)")
    parser.add_argument("--e2e", action="store_true",
                        help="fill in alive counter and CRC (E2E profile 1) from the DBC")
    parser.add_argument("--dbc", default=None, metavar="PATH",
                        help="DBC for --e2e (default: the shipped eawd.dbc)")
    add_bus_arguments(parser)


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must not be negative")
    return value


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must not be negative")
    return value


def make_protector(msg: can.Message, dbc: str | None):
    """The E2E protector for ``msg``'s message in the DBC (ValueError if not protected)."""
    from hil_sim.core.e2e import COUNTER_MODULUS, E2eProtector
    from hil_sim.core.dbc import dbc_path, load_dbc

    if msg.is_remote_frame or msg.is_error_frame:
        raise ValueError("--e2e needs a data frame")
    path = dbc or str(dbc_path())
    try:
        db = load_dbc(path)
    except Exception as exc:
        raise ValueError(f"cannot load DBC {path!r}: {one_line(exc)}") from None
    m = next((m for m in db.messages if m.frame_id == msg.arbitration_id
              and bool(m.is_extended_frame) == bool(msg.is_extended_id)), None)
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    if m is None:
        raise ValueError(f"--e2e: ID {ident} is not in the DBC {path}")
    data_id = e2e_data_id(m)
    if data_id is None:
        raise ValueError(f"--e2e: {m.name} ({ident}) has no E2E protection in the DBC "
                         "(no E2EDataID attribute)")
    if len(msg.data) != m.length:
        raise ValueError(f"--e2e: {m.name} ({ident}) has {m.length} data bytes in the DBC, "
                         f"FRAME has {len(msg.data)}")
    first = msg.data[1] & 0x0F
    return E2eProtector(data_id, first_counter=first if first < COUNTER_MODULUS else 0)


def run(args: argparse.Namespace) -> int:
    if args.positional_channel is not None:
        if "#" in args.positional_channel:
            error(PROG, f"expected [CHANNEL] FRAME (cansend's order, e.g. 'hil-sim send eawd0 123#11'), "
                        f"got {args.positional_channel!r} {args.frame!r}")
            return EXIT_BAD_INPUT
        args.channel = args.positional_channel
    try:
        msg = parse_frame(args.frame)
    except FrameSyntaxError as exc:
        error(PROG, f"bad frame {args.frame!r}: {exc}; expected {CANSEND_SYNTAX}")
        return EXIT_BAD_INPUT
    protector = None
    if args.dbc is not None and not args.e2e:     # a DBC given is read and checked, used or not
        from hil_sim.core.dbc import load_dbc

        try:
            load_dbc(args.dbc)
        except Exception as exc:  # noqa: BLE001 - any unusable DBC: one line
            error(PROG, f"cannot load DBC {args.dbc!r}: {one_line(exc)}")
            return EXIT_BAD_INPUT
    if args.e2e:
        try:
            protector = make_protector(msg, args.dbc)
        except ValueError as exc:
            error(PROG, str(exc))
            return EXIT_BAD_INPUT
    bus = open_bus(args, node="send")      # BusOpenError: one line, exit 2 (hil_sim.core.process)
    sent = 0
    try:
        start = time.monotonic()
        while args.count == 0 or sent < args.count:
            if sent and args.interval > 0:
                delay = start + sent * args.interval - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if protector is not None:
                msg.data = protector.protect(bytearray(msg.data))
            try:
                bus.send(msg, timeout=1.0)
            except (can.CanError, OSError, ValueError) as exc:
                error(PROG, f"frame {sent + 1} not sent on {args.channel!r}: {one_line(exc)}")
                return EXIT_ERROR
            sent += 1
        return EXIT_OK
    finally:
        try:
            bus.shutdown()
        except Exception:
            pass
