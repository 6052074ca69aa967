"""CPU of each ECU per simulated millisecond, by process replay of a recording.

    python -m tools.bench_ecu runs/x/recording.mcap [--repeats 5] [--ecu vcu,mcu-front]

Each ECU (the real `VcuProcess` / `McuProcess` on its `Runtime`: `hil_sim.ecu_replay`) runs
against the recording's inputs; the thread CPU time of its runtime loop (RX supervision,
diagnostics, input side, control step, output side, the TX layer's packing, the UDS task) is
taken best of ``--repeats`` and divided by the simulated time. The replay's own bus is a
queue; the bench's bus client, medium, plant and recorder are not in the figure. The outputs
must equal the recorded ones (exit 1 otherwise: a changed ECU's figure is not comparable).
Timing figures for comparing two versions on one machine, not pass criteria.
"""
from __future__ import annotations

import argparse
import sys

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK

ECUS = ("vcu", "mcu-front", "mcu-rear")


def measure(path: str, ecus=ECUS, repeats: int = 3) -> dict:
    """ECU -> {"us_per_sim_ms": best of ``repeats``, "identical": outputs equal the recording}."""
    from hil_sim.core.dbc import load_dbc
    from hil_sim.ecu_replay import replay_ecu
    from hil_sim.recording import read_recording

    rec = read_recording(path, require_truth=False)
    db = load_dbc()
    out = {}
    for ecu in ecus:
        best, identical = None, True
        for _ in range(repeats):
            res = replay_ecu(rec, ecu, db)
            identical = identical and res.identical
            per = res.run_cpu_s * 1e6 / (res.end_s * 1e3) if res.end_s > 0 else float("nan")
            best = per if best is None else min(best, per)
        out[ecu] = {"us_per_sim_ms": best, "identical": identical, "sim_s": res.end_s}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench_ecu", description=__doc__.splitlines()[0])
    p.add_argument("recording", help="a virtual-clock bench recording (.mcap)")
    p.add_argument("--repeats", type=int, default=3, help="replays per ECU, the best counts (default 3)")
    p.add_argument("--ecu", default=",".join(ECUS), help=f"comma list of {', '.join(ECUS)} (default all)")
    args = p.parse_args(argv)
    ecus = [e.strip() for e in args.ecu.split(",") if e.strip()]
    bad = [e for e in ecus if e not in ECUS]
    if bad or not ecus or args.repeats < 1:
        print(f"bench_ecu: --ecu {args.ecu!r} / --repeats {args.repeats}: expected ECUs among "
              f"{', '.join(ECUS)} and repeats >= 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    from hil_sim.recording import RecordingError

    try:
        res = measure(args.recording, ecus, args.repeats)
    except (RecordingError, OSError, ValueError) as exc:
        print(f"bench_ecu: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    total = 0.0
    for ecu, r in res.items():
        total += r["us_per_sim_ms"]
        flag = "" if r["identical"] else "  OUTPUTS DIFFER from the recording"
        print(f"{ecu:10s} {r['us_per_sim_ms']:7.2f} us CPU per simulated ms{flag}")
    print(f"{'total':10s} {total:7.2f} us CPU per simulated ms (best of {args.repeats}, "
          f"{next(iter(res.values()))['sim_s']:.2f} s simulated)")
    return EXIT_OK if all(r["identical"] for r in res.values()) else EXIT_FAIL


if __name__ == "__main__":
    raise SystemExit(main())
