"""What every ECU process shares: command line, bus, clock, runtime, exit codes.

An ECU main parses its options with `add_common_arguments`, then calls
`run_ecu` with a ``setup(rt)`` function that declares its I/O and tasks.
`run_ecu` opens the bus (hilsim, socketcan, ... through
``hil_sim.core.busargs.open_bus``), makes the clock and the `Runtime`, runs it,
publishes the ``task_stats`` event and shuts the bus down.

Exit status: 0 after ``--until``, SIGTERM/SIGINT or when the bus (server)
goes away (logged); 2 on bad input (bus cannot be opened, bad calibration or
options; one line on stderr); 3 when the ECU itself failed.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
from typing import Callable

import can

from hil_sim.core.clock import make_clock
from ecu.common.runtime import Runtime

EXIT_OK, EXIT_BAD_INPUT, EXIT_ECU_ERROR = 0, 2, 3

log = logging.getLogger("ecu.process")


class EcuInputError(Exception):
    """Bad input for an ECU process (options, calibration); one-line message."""


class Terminated(Exception):
    """SIGTERM/SIGINT outside the runtime loop (start-up: building the controller can take s)."""


def _terminate(signum, frame) -> None:
    raise Terminated(signal.Signals(signum).name)


def guarded_main(prog: str, body: Callable[[], int]) -> int:
    """Run ``body`` so that SIGTERM/SIGINT outside `Runtime.run` also exits 0 (one line)."""
    previous = {sig: signal.signal(sig, _terminate) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return body()
    except Terminated as exc:
        print(f"{prog}: {exc} before the runtime started or after it ended; exiting",
              file=sys.stderr)
        return EXIT_OK
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    from hil_sim.core.busargs import add_bus_arguments

    add_bus_arguments(parser)
    parser.add_argument("--clock", choices=("virtual", "wall"), default="virtual",
                        help="virtual: a participant of the hilsim clock barrier; "
                             "wall: free running (socketcan, hardware) (default: %(default)s)")
    parser.add_argument("--until", type=float, default=None, metavar="S",
                        help="stop at this time [s] (default: run until SIGTERM or bus loss)")
    parser.add_argument("--rx-timeout-cycles", type=float, default=3.0, metavar="K",
                        help="RX timeout in cycle times (default: %(default)s)")
    parser.add_argument("--log-level", default="INFO",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="log level (default: %(default)s)")


def setup_logging(node: str, level: str) -> None:
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format=f"%(asctime)s {node} %(levelname)s %(message)s")


def _err(prog: str, text: str) -> None:
    print(f"{prog}: {text}", file=sys.stderr)


def run_ecu(args: argparse.Namespace, node: str, prog: str,
            setup: Callable[[Runtime], None]) -> int:
    """Open bus and clock, build the runtime, ``setup(rt)``, run; returns the exit status."""
    from hil_sim.core.busargs import open_bus
    from hil_sim.core.dbc import load_dbc

    try:
        db = load_dbc()
    except Exception as exc:  # noqa: BLE001 - a broken install is bad input, one line
        _err(prog, f"cannot load the DBC: {exc}")
        return EXIT_BAD_INPUT
    try:
        bus = open_bus(args, node=node, clocked=(args.clock == "virtual"))
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        _err(prog, f"cannot open bus {args.interface}:{args.channel}: {text}")
        return EXIT_BAD_INPUT
    try:
        try:
            clock = make_clock(args.clock, bus)
        except ValueError as exc:
            _err(prog, str(exc))
            return EXIT_BAD_INPUT
        rt = Runtime(node, bus, clock, db, rx_timeout_factor=args.rx_timeout_cycles)
        try:
            setup(rt)
        except EcuInputError as exc:
            _err(prog, str(exc))
            return EXIT_BAD_INPUT
        # receive only the supervised messages (hilsim filters in the server, socketcan in
        # the kernel): the ECU parses a fraction of the bus instead of every frame
        filters = rt.rx.can_filters()
        if filters and hasattr(bus, "set_filters"):
            try:
                bus.set_filters(filters)
            except can.CanError as exc:          # a backend without filters: software filtering
                log.warning("%s: receive filters not applied (%s)", node, exc)
        log.info("%s up on %s:%s, clock %s", node, args.interface, args.channel, clock.kind)
        rt.event("process_start", clock=clock.kind, interface=args.interface, channel=args.channel)
        try:
            reason = rt.run(until_s=args.until)
        except Exception as exc:  # noqa: BLE001 - a bug in a task: traceback, event, exit 3
            log.exception("%s: task failed at t=%.3f s", node, clock.now_s())
            try:
                rt.publish_task_stats()
                rt.event("process_error", error=f"{type(exc).__name__}: {exc}")
            except Exception:  # noqa: BLE001
                pass
            return EXIT_ECU_ERROR
        if reason == "bus_lost":
            log.warning("%s: bus went away at t=%.3f s (%s); exiting", node, clock.now_s(),
                        rt.bus_lost_error)
        else:
            log.info("%s: stopping at t=%.3f s (%s)", node, clock.now_s(), reason)
        # on a lost bus the side channel fails and these events go to the log
        rt.publish_task_stats()
        rt.event("process_stop", reason=reason)
        _log_stats(node, rt)
        return EXIT_OK
    finally:
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001
            pass


def _log_stats(node: str, rt: Runtime) -> None:
    for name, st in rt.task_stats().items():
        if st["runs"]:
            log.info("%s task %s: %d runs, p50 %.3f ms, p99 %.3f ms, max %.3f ms, "
                     "%d deadline misses, %d skipped", node, name, st["runs"],
                     st["p50_s"] * 1e3, st["p99_s"] * 1e3, st["max_s"] * 1e3,
                     st["deadline_misses"], st["skipped"])
    for name, st in rt.step_stats().items():
        if st["count"]:
            log.info("%s %s: %d calls, p50 %.3f ms, p99 %.3f ms, max %.3f ms", node, name,
                     st["count"], st["p50_s"] * 1e3, st["p99_s"] * 1e3, st["max_s"] * 1e3)
    active = rt.dtc.active()
    if active:
        log.info("%s active DTCs at exit: %s", node, ", ".join(active))
