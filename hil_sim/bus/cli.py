"""``hil-sim bus``: run a standalone virtual CAN bus server until SIGINT/SIGTERM."""
from __future__ import annotations

import argparse
import logging
import signal
import sys

from hil_sim.core.busargs import DEFAULT_BITRATE, DEFAULT_CHANNEL
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_OK


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--channel", default=DEFAULT_CHANNEL, help="bus channel")
    parser.add_argument("--bitrate", type=int, default=DEFAULT_BITRATE,
                        help="modelled bitrate in bit/s (0 = unlimited)")
    parser.add_argument("--clock", choices=("virtual", "wall"), default="virtual",
                        help="virtual: the server is the simulation master; wall: free running")
    parser.add_argument("--pace", type=float, default=None,
                        help="virtual clock: keep virtual time <= PACE x wall time (1.0 = real time)")
    parser.add_argument("--socket", default=None, metavar="PATH", help="Unix socket path instead of the one named from the channel")
    parser.add_argument("--participant-timeout", type=float, default=10.0, metavar="S",
                        help="drop a clocked participant that does not finish a tick within S wall seconds "
                             "(also: a recorder whose full queue holds the clock that long); max 3600")
    parser.add_argument("--join-timeout", type=float, default=None, metavar="S",
                        help="wall seconds a participant has for its first clock_wait before the first "
                             "tick (default: max(60, --participant-timeout))")
    parser.add_argument("--allow-group", default=None, metavar="GROUP",
                        help="also accept clients of users in GROUP (they get no control token: they "
                             "may send and receive frames, not change faults or stop the bus)")
    parser.add_argument("--participants", "--expect-participants", dest="participants", type=int, default=0,
                        metavar="N",
                        help="virtual clock: hold time 0 until N clocked participants joined")
    parser.add_argument("--end", type=float, default=None, metavar="S",
                        help="virtual clock: open no tick after S seconds (a deterministic end of run)")
    parser.add_argument("--fault-origin", choices=("start", "plant"), default="start",
                        help="wall clock: medium fault times count from the server's start (default) or "
                             "from the vehicle's time 0, the plant's first truth record (the bench's rule); "
                             "'plant' with the virtual clock: an error (exit 2)")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="debug log output")


def run(args: argparse.Namespace) -> int:
    from .server import BusSecurityError, BusServer, BusServerError

    level = logging.WARNING - 10 * min(2, args.verbose + 1)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.bitrate < 0:
        print(f"hil-sim bus: --bitrate {args.bitrate}: expected >= 0 (0 = unlimited)", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        server = BusServer(channel=args.channel, bitrate=args.bitrate, clock=args.clock, pace=args.pace,
                           socket_path=args.socket, participant_timeout_s=args.participant_timeout,
                           join_timeout_s=args.join_timeout, expect_participants=args.participants,
                           end_s=args.end, allow_group=args.allow_group, fault_origin=args.fault_origin)
    except ValueError as exc:
        print(f"hil-sim bus: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    def _stop(signum, _frame):
        server.stop()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.serve_forever()
    except BusSecurityError as exc:       # an unsafe socket folder or file: bad input, nothing used
        print(f"hil-sim bus: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BusServerError as exc:
        print(f"hil-sim bus: {exc}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return EXIT_OK
