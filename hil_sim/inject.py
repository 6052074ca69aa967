"""`hil-sim inject`: change faults on a running bench.

Medium faults (drop, delay, corrupt, freeze, stale, babble, busoff) go to the
bus server, which applies them from the next frame on; process faults (kill,
pause, restart) and plant faults (sensor stuck/bias/noise, motor derate/trip)
are published on the side channel topic ``/faults``, where the bench
supervisor (on the virtual clock: its process-fault timer, at the exact tick) and
the plant pick them up. Times are simulation seconds; a spec without ``@START``
acts at once. Every change is an event in the recording.

    hil-sim inject drop:VCU_AxleReq_F@2.0-2.5
    hil-sim inject stuck:yaw_rate kill:mcu-rear@6
    hil-sim inject --list
    hil-sim inject --clear
"""
from __future__ import annotations

import argparse
import sys

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_OK


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("specs", nargs="*", metavar="SPEC",
                   help="KIND:TARGET[@START[-END]][,param=value...], e.g. drop:VCU_AxleReq_F@2.0-2.5")
    p.add_argument("-c", "--channel", default="eawd0", help="bench channel (default: %(default)s)")
    p.add_argument("--socket", default=None, help="bus server socket path (default: from the channel)")
    p.add_argument("--list", action="store_true", help="print the medium faults the server applies now")
    p.add_argument("--clear", action="store_true", help="remove all medium faults first")


def run(args: argparse.Namespace) -> int:
    from hil_sim.core.faults import FaultError, parse_faults
    from hil_sim.core.dbc import load_dbc

    try:
        specs = parse_faults(args.specs, tuple(m.name for m in load_dbc().messages))
    except FaultError as exc:
        print(f"hil-sim inject: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not specs and not args.list and not args.clear:
        print("hil-sim inject: nothing to do: give SPEC(s), --list or --clear", file=sys.stderr)
        return EXIT_BAD_INPUT
    from hil_sim.bus.control import Control, ControlError

    try:
        ctl = Control(args.channel, socket_path=args.socket)
    except Exception as exc:  # noqa: BLE001 - one line for any connection problem
        print(f"hil-sim inject: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT              # a server that cannot be reached
    with ctl:
        if ctl.clock_mode == "virtual":
            from hil_sim.process_faults import ProcessFaultError, check_virtual_clock_faults

            try:
                check_virtual_clock_faults(specs)
            except ProcessFaultError as exc:
                print(f"hil-sim inject: {exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
        current = [] if args.clear else [f["spec"] for f in ctl.stats().get("faults", []) if "spec" in f]
        medium = [s.to_medium() for s in specs if s.domain == "medium"]
        if medium or args.clear:
            try:
                ctl.set_faults(current + medium)
            except ControlError as exc:
                print(f"hil-sim inject: {exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
        others = [s.to_dict() for s in specs if s.domain != "medium"]
        if others:
            import can

            bus = can.Bus(interface="hilsim", channel=args.channel, node="INJECT",
                          socket_path=args.socket)
            try:
                bus.publish_side("/faults", {"faults": others})
            finally:
                bus.shutdown()
        for s in specs:
            where = {"medium": "bus server", "process": "supervisor", "plant": "plant"}[s.domain]
            print(f"injected {s.format()} -> {where}")
        if args.list or args.clear:
            faults = ctl.stats().get("faults", [])
            if not faults:
                print("no medium faults active")
            for f in faults:
                print(f"{f['fault']:40s} {'active' if f['active'] else 'waiting/ended':14s} {f['frames']} frames")
    return EXIT_OK
