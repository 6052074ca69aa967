"""python-can bus arguments shared by every command and process.

`-i/--interface` (default ``hilsim``), `-c/--channel` (default ``eawd0``),
`--bitrate`, and `--bus-arg KEY=VALUE` for any extra backend keyword
(``--bus-arg fd=True``, ``--bus-arg receive_own_messages=True``), so the same
command works on ``socketcan``/``vcan0``, ``pcan``, ``vector``...
"""
from __future__ import annotations

import argparse
import ast
import socket

import can

from hil_sim.core.process import CommandError, one_line

DEFAULT_INTERFACE = "hilsim"
DEFAULT_CHANNEL = "eawd0"
DEFAULT_BITRATE = 500_000
MAX_BITRATE = 10_000_000      # bit/s: --bitrate upper bound (CAN FD data phases reach 8 Mbit/s)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("CAN bus (python-can arguments)")
    g.add_argument("-i", "--interface", default=DEFAULT_INTERFACE,
                   help="python-can interface (default: %(default)s, the built-in virtual bus; "
                        "e.g. socketcan, pcan, vector)")
    g.add_argument("-c", "--channel", default=DEFAULT_CHANNEL,
                   help="bus channel (default: %(default)s; e.g. vcan0, can0)")
    g.add_argument("--bitrate", type=int, default=None,
                   help="bit rate in bit/s where the interface takes one (hilsim server default 500000)")
    g.add_argument("--bus-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="extra keyword argument for can.Bus (repeatable)")


def parse_bus_kwargs(items: list[str]) -> dict:
    """``["fd=True", "socket_path=/tmp/x"]`` -> ``{"fd": True, "socket_path": "/tmp/x"}``."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--bus-arg {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        out[key.strip()] = value
    return out


def check_bus_args(args: argparse.Namespace) -> dict:
    """Validate the bus arguments before anything starts; returns the parsed ``--bus-arg``s.

    Raises ValueError with one line: a bitrate outside 0..MAX_BITRATE, a ``--bus-arg`` that is
    not KEY=VALUE, ``-i socketcan`` on a kernel without SocketCAN (AF_CAN)."""
    bitrate = getattr(args, "bitrate", None)
    if bitrate is not None and not 0 <= bitrate <= MAX_BITRATE:
        raise ValueError(f"--bitrate {bitrate}: expected 0..{MAX_BITRATE} bit/s (0 = unlimited, hilsim only)")
    kwargs = parse_bus_kwargs(getattr(args, "bus_arg", []) or [])
    if args.interface == "socketcan":
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        except (AttributeError, OSError) as exc:
            raise ValueError(f"-i socketcan: this kernel has no SocketCAN (AF_CAN): "
                             f"{getattr(exc, 'strerror', None) or exc}") from None
    return kwargs


class BusOpenError(CommandError):
    """The bus the arguments name cannot be opened (bad input, exit 2); one line
    ``cannot open bus INTERFACE:CHANNEL: why``."""


def open_bus(args: argparse.Namespace, **extra) -> can.BusABC:
    """Open the bus the command-line arguments name. ``extra`` are hilsim-only
    keywords (``node``, ``clocked``, ``monitor``); they are dropped for other
    interfaces, which do not know them. Raises `BusOpenError` (one line) when the
    bus cannot be opened: no server, unknown interface, bad ``--bus-arg``..."""
    try:
        kwargs = parse_bus_kwargs(getattr(args, "bus_arg", []) or [])
        if args.bitrate is not None and args.interface != "hilsim":
            kwargs.setdefault("bitrate", args.bitrate)
        if args.interface == "hilsim":
            kwargs.update(extra)
        return can.Bus(interface=args.interface, channel=args.channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise BusOpenError(f"cannot open bus {args.interface}:{args.channel}: {one_line(exc)}") \
            from exc
