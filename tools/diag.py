"""`hil-sim diag`: a UDS tester for the bench's ECUs (udsoncan + can-isotp, any python-can bus).

    hil-sim diag -c eawd0 --ecu mcu-front read-dtc [--mask 0x08]
    hil-sim diag --ecu mcu-front clear-dtc [--dtc U0100]
    hil-sim diag --ecu vcu read-did F190 F189 0102
    hil-sim diag --ecu mcu-front snapshot U0100
    hil-sim diag --ecu vcu session extended
    hil-sim diag --ecu mcu-rear reset
    hil-sim diag scan                       # functional TesterPresent: which ECUs answer
    hil-sim diag --ecu vcu raw 1003         # any request, hex; prints the response hex

``--json`` prints one JSON document instead of the table. Exit status: 0 ok,
1 the ECU answered with a negative response, 2 bad input or no answer
(bus cannot be opened, the ECU does not answer within ``--timeout``: one line).
"""
from __future__ import annotations

import argparse
import json
import sys

from hil_sim.core.busargs import add_bus_arguments, parse_bus_kwargs
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK

ACTIONS = ("read-dtc", "clear-dtc", "read-did", "snapshot", "session", "reset", "scan", "raw")


def _hex_int(text: str) -> int:
    try:
        return int(text, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a hexadecimal number like F190") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ecu", choices=("vcu", "mcu-front", "mcu-rear"), default=None,
                   help="the ECU to talk to (every action but scan)")
    p.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="wall-clock wait for each response (P2client) [s]")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("action", choices=ACTIONS, help="what to do")
    p.add_argument("args", nargs="*", metavar="ARG",
                   help="read-did: DIDs (hex); snapshot: a DTC (U0100); session: default|extended; raw: hex bytes")
    p.add_argument("--mask", type=_hex_int, default=None,
                   help="read-dtc: DTC status mask, hex (default 2F: any failure bit)")
    p.add_argument("--dtc", default=None, help="clear-dtc: one DTC (e.g. U0100) instead of all")
    add_bus_arguments(p)


def _err(text: str) -> int:
    print(f"hil-sim diag: {text}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _print(args, data, text: str) -> None:
    if args.json:
        print(json.dumps(data, indent=2, default=lambda v: v.hex() if isinstance(v, bytes) else str(v)))
    else:
        print(text)


def _dtc_table(node: str, rows: list[dict], mask: int) -> str:
    if not rows:
        return f"{node}: no DTC matches status mask 0x{mask:02X}"
    lines = [f"{node}: {len(rows)} DTC(s) matching status mask 0x{mask:02X}"]
    for r in rows:
        first = "-" if r.get("first_s") is None else f"{r['first_s']:.3f} s"
        last = "-" if r.get("last_s") is None else f"{r['last_s']:.3f} s"
        lines.append(f"  {r['code']} ({r['dtc']}) status 0x{r['status']:02X}  {r['description']}")
        lines.append(f"      bits: {', '.join(r['status_names']) or '-'}")
        lines.append(f"      first seen {first}, last seen {last}, occurrences {r.get('occurrences')}, "
                     f"aging {r.get('aging')}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from tools.uds_tester import FAILED_MASK, Negative, NoResponse, Tester, TesterError, scan

    if args.timeout <= 0:
        return _err(f"--timeout {args.timeout}: expected a positive number of seconds")
    try:
        bus_kwargs = parse_bus_kwargs(args.bus_arg)
    except ValueError as exc:
        return _err(str(exc))
    if args.bitrate is not None and args.interface != "hilsim":
        bus_kwargs.setdefault("bitrate", args.bitrate)
    if args.action == "scan":
        try:
            found = scan(interface=args.interface, channel=args.channel, timeout_s=args.timeout)
        except TesterError as exc:
            return _err(str(exc))
        if not found:
            return _err(f"no ECU answered the functional request on {args.interface}:{args.channel} "
                        f"within {args.timeout:g} s")
        _print(args, found, "\n".join(f"{f['node']:<6} request 0x{f['request_id']:03X} response "
                                      f"0x{f['response_id']:03X}: answers" for f in found))
        return EXIT_OK
    if args.ecu is None:
        return _err(f"{args.action} needs --ecu vcu|mcu-front|mcu-rear")
    try:
        request = _parse_action(args)
    except ValueError as exc:
        return _err(str(exc))
    try:
        with Tester(args.ecu, interface=args.interface, channel=args.channel, timeout_s=args.timeout,
                    bus_kwargs=bus_kwargs) as t:
            return _act(args, t, request, FAILED_MASK)
    except Negative as exc:
        print(f"hil-sim diag: {args.ecu}: {exc}", file=sys.stderr)
        return EXIT_FAIL
    except NoResponse as exc:
        return _err(str(exc))
    except TesterError as exc:
        return _err(str(exc))


def _parse_action(args):
    from ecu.common.dtc import dtc_number

    a = args.action
    if a == "read-did":
        if not args.args:
            raise ValueError("read-did needs DIDs, e.g. read-did F190 F189")
        try:
            return [int(x, 16) for x in args.args]
        except ValueError:
            raise ValueError(f"read-did {' '.join(args.args)}: DIDs are hex numbers like F190") from None
    if a == "snapshot":
        if len(args.args) != 1:
            raise ValueError("snapshot needs one DTC, e.g. snapshot U0100")
        dtc_number(args.args[0])
        return args.args[0]
    if a == "session":
        if len(args.args) != 1 or args.args[0] not in ("default", "extended"):
            raise ValueError("session needs default or extended")
        return args.args[0]
    if a == "clear-dtc" and args.dtc is not None:
        dtc_number(args.dtc)
    if a == "raw":
        try:
            data = bytes.fromhex("".join(args.args))
        except ValueError:
            raise ValueError(f"raw {' '.join(args.args)}: expected hex bytes like 22F190") from None
        if not data:
            raise ValueError("raw needs request bytes, e.g. raw 22F190")
        return data
    if args.args:
        raise ValueError(f"{a} takes no arguments (got {' '.join(args.args)})")
    return None


def _act(args, t, request, failed_mask: int) -> int:
    a, node = args.action, t.node
    if a == "read-dtc":
        mask = failed_mask if args.mask is None else args.mask
        rows = t.read_dtcs(mask)
        _print(args, {"ecu": node, "mask": mask, "dtcs": rows}, _dtc_table(node, rows, mask))
    elif a == "clear-dtc":
        t.clear_dtcs(args.dtc)
        what = args.dtc or "all DTCs (group 0xFFFFFF)"
        _print(args, {"ecu": node, "cleared": args.dtc or "all"}, f"{node}: cleared {what}")
    elif a == "read-did":
        values = t.read_dids(request)
        rows = []
        for did in request:
            spec = t.tables.did(did)
            v = values.get(did)
            rows.append({"did": f"0x{did:04X}", "name": spec.name if spec else "",
                         "value": v.hex() if isinstance(v, bytes) else v, "unit": spec.unit if spec else ""})
        _print(args, {"ecu": node, "dids": rows},
               "\n".join(f"{node} {r['did']} {r['name']:<22} {r['value']} {r['unit']}".rstrip() for r in rows))
    elif a == "snapshot":
        snaps = t.snapshots(request)
        names = {1: "first occurrence", 2: "latest occurrence"}
        text = [f"{node} {request}: " + ("no freeze frame (not occurred since the last clear)" if not snaps
                                         else f"{len(snaps)} freeze frame(s)")]
        for num, s in sorted(snaps.items()):
            text.append(f"  record {num} ({names.get(num, '?')}): t {s.get('time_s'):.3f} s, "
                        f"vehicle speed {s.get('speed_m_s'):.2f} m/s, mode {s.get('mode')}")
        _print(args, {"ecu": node, "dtc": request, "snapshots": {str(k): v for k, v in snaps.items()}},
               "\n".join(text))
    elif a == "session":
        info = t.session(request)
        _print(args, {"ecu": node, **info}, f"{node}: {request} session (P2server {info['p2_server_ms']} ms, "
                                            f"P2*server {info['p2_star_server_ms']} ms)")
    elif a == "reset":
        t.reset()
        _print(args, {"ecu": node, "reset": "hard"}, f"{node}: hard reset accepted")
    elif a == "raw":
        resp = t.raw(request)
        _print(args, {"ecu": node, "request": request.hex().upper(), "response": resp.hex().upper()},
               f"{node}: {resp.hex(' ').upper()}")
        if resp[:1] == b"\x7F":
            return EXIT_FAIL
    return EXIT_OK
