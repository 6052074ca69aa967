"""What every ECU process shares: command line, bus, clock, runtime, exit codes.

An ECU main parses its options with `add_common_arguments`, then runs its body
through `hil_sim.core.process.run_main` (one-line errors, SIGTERM/SIGINT) and calls
`run_ecu` with a ``setup(rt)`` function that declares its I/O and tasks.
`run_ecu` opens the bus (hilsim, socketcan, ... through
``hil_sim.core.busargs.open_bus``), makes the clock and the `Runtime`, runs it,
publishes the ``task_stats`` event and shuts the bus down.

Exit status (`hil_sim.core.exitcodes`): 0 after ``--until`` or when the bus (server)
goes away (logged); 2 on bad input (bus cannot be opened, bad calibration or
options; one line on stderr); 3 when the ECU itself failed; 4 stopped by
SIGTERM/SIGINT (in the runtime loop or before/after it).
"""
from __future__ import annotations

import argparse
import logging
import sys
from typing import Callable

import can

from ecu.common.runtime import Runtime
from hil_sim.core.busargs import add_bus_arguments, open_bus
from hil_sim.core.clock import make_clock
from hil_sim.core.dbc import load_dbc
from hil_sim.core.exitcodes import EXIT_ERROR, EXIT_OK, EXIT_STOPPED
from hil_sim.core.process import CommandError

log = logging.getLogger("ecu.process")
MAX_LATENCY_CYCLES = 1.5      # RX data age limit (ecu.common.rx), in cycles of the message
RX_TIMEOUT_CYCLES = 3.0       # RX timeout (ecu.common.rx), in cycles of the message


def rx_settings(clock_kind: str, rx_timeout_cycles: float = RX_TIMEOUT_CYCLES) -> dict:
    """The RX supervision a bench ECU runs with (`Runtime` keyword arguments); process replay
    builds its ECU with the same, so a recorded RX error or late frame gets the same reaction.

    CRC/counter errors count from the first bad frame (issue 11: within 1 frame); frames later
    than 1.5 cycles on their counter's schedule are stale (virtual clock: senders keep their
    schedule exactly; on the wall clock an overloaded sender skips releases)."""
    return {"rx_timeout_factor": rx_timeout_cycles, "rx_error_debounce": 1,
            "rx_max_latency_cycles": MAX_LATENCY_CYCLES if clock_kind == "virtual" else None}


class EcuInputError(CommandError):
    """Bad input for an ECU process (options, calibration); one-line message, exit 2."""


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("--clock", choices=("virtual", "wall"), default="virtual",
                        help="virtual: a participant of the hilsim clock barrier; "
                             "wall: free running (socketcan, hardware) (default: %(default)s)")
    parser.add_argument("--until", type=float, default=None, metavar="S",
                        help="stop at this time [s] (default: run until SIGTERM or bus loss)")
    parser.add_argument("--run-duration", type=float, default=None, metavar="S",
                        help="wall clock: the run is S seconds from the vehicle's first frame; DTCs and "
                             "modes are monitored only within it (ecu.common.diagnostics.RunWindow)")
    parser.add_argument("--run-start-monotonic", type=float, default=None, metavar="T",
                        help="wall clock, with --run-duration: the run began at this time.monotonic() "
                             "reading [s] (the bench gives it to an ECU it restarts during the run: its "
                             "window ends where the run's does, not --run-duration after its restart)")
    parser.add_argument("--rx-timeout-cycles", type=float, default=RX_TIMEOUT_CYCLES, metavar="K",
                        help="RX timeout in cycle times (default: %(default)s)")
    parser.add_argument("--nvm", metavar="FILE", default=None,
                        help="non-volatile memory file (fault memory, written calibration values); "
                             "default: $HILSIM_RUN_DIR/nvm/<node>.json, else memory only")
    parser.add_argument("--log-level", default="INFO",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="log level (default: %(default)s)")


def open_nvm(args: argparse.Namespace, node: str):
    """The ECU's `NvmStore` (``--nvm``, else the run folder's, else memory only)."""
    from ecu.common.nvm import NvmStore, default_path

    path = getattr(args, "nvm", None) or default_path(node)
    try:
        return NvmStore(path, node)
    except OSError as exc:
        raise EcuInputError(f"--nvm {path}: cannot open ({exc.strerror or exc})") from None


def setup_logging(node: str, level: str) -> None:
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format=f"%(asctime)s {node} %(levelname)s %(message)s")


def run_ecu(args: argparse.Namespace, node: str, prog: str,
            setup: Callable[[Runtime], None]) -> int:
    """Open bus and clock, build the runtime, ``setup(rt)``, run; returns the exit status.

    Bad input (DBC, bus, clock, `EcuInputError` from ``setup``) raises a
    `CommandError` that `run_main` reports in one line (exit 2)."""
    try:
        db = load_dbc()
    except Exception as exc:  # noqa: BLE001 - a broken install is bad input, one line
        raise CommandError(f"cannot load the DBC: {exc}") from None
    bus = open_bus(args, node=node, clocked=(args.clock == "virtual"))
    try:
        try:
            clock = make_clock(args.clock, bus)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        resets = 0
        window = None
        if getattr(args, "run_duration", None) is not None:
            from ecu.common.diagnostics import RunWindow

            if not args.run_duration > 0.0:
                raise CommandError(f"--run-duration {args.run_duration:g}: expected a duration > 0 s")
            origin = getattr(args, "run_start_monotonic", None)
            if origin is not None:
                if clock.kind != "wall":
                    raise CommandError("--run-start-monotonic needs --clock wall")
                origin = clock.at_monotonic(origin)      # the run's start on this process's clock
            window = RunWindow(None, args.run_duration, origin_s=origin)
        elif getattr(args, "run_start_monotonic", None) is not None:
            raise CommandError("--run-start-monotonic needs --run-duration")
        while True:
            # one pass per power cycle: a UDS ECUReset ends the runtime with "ecu_reset" and the
            # ECU is built anew on the same bus and clock (its NVM store outlives the runtime)
            rt = Runtime(node, bus, clock, db, **rx_settings(clock.kind, args.rx_timeout_cycles))
            if window is not None:
                window.attach(rt)            # before setup: the RX diagnostics take it
            setup(rt)
            # receive only the supervised messages and the diagnostic requests (hilsim filters
            # in the server, socketcan in the kernel): the ECU parses a fraction of the bus
            filters = rt.can_filters()
            if filters and hasattr(bus, "set_filters"):
                try:
                    bus.set_filters(filters)
                except can.CanError as exc:          # a backend without filters: software filtering
                    log.warning("%s: receive filters not applied (%s)", node, exc)
            log.info("%s up on %s:%s, clock %s%s", node, args.interface, args.channel, clock.kind,
                     f" (after ECU reset {resets})" if resets else "")
            rt.event("process_start", clock=clock.kind, interface=args.interface, channel=args.channel,
                     **({"ecu_resets": resets} if resets else {}))
            try:
                reason = rt.run(until_s=args.until)
            except Exception as exc:  # noqa: BLE001 - a bug in a task: traceback, event, exit 3
                log.exception("%s: task failed at t=%.3f s", node, clock.now_s())
                try:
                    rt.publish_task_stats()
                    rt.event("process_error", error=f"{type(exc).__name__}: {exc}")
                except Exception:  # noqa: BLE001
                    pass
                return EXIT_ERROR
            if reason != "ecu_reset":
                break
            resets += 1
            log.info("%s: ECU reset at t=%.3f s (UDS ECUReset): power cycle", node, clock.now_s())
            _log_stats(node, rt)
        if reason == "bus_lost":
            log.warning("%s: bus went away at t=%.3f s (%s); exiting", node, clock.now_s(),
                        rt.bus_lost_error)
        else:
            log.info("%s: stopping at t=%.3f s (%s)", node, clock.now_s(), reason)
        # on a lost bus the side channel fails and these events go to the log
        rt.publish_task_stats()
        rt.event("process_stop", reason=reason)
        _log_stats(node, rt)
        return EXIT_STOPPED if reason == "signal" else EXIT_OK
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
