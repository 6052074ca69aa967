"""Control-task timing with and without a UDS tester polling every 100 ms (issue 13).

    python -m tools.bench_uds [--scenario dlc-high-mu] [--duration 20] [--clock virtual|wall]

Runs the same bench twice in one sitting (paced at real time on the virtual clock, so
"every 100 ms" is 100 ms of simulation time too): once quiet, once with a tester that
polls each ECU in turn every 100 ms (live-data DIDs, then the DTCs by status mask),
and prints each ECU's control task p99 (wall and thread CPU time) from summary.json
and the ratio polled / quiet. Figures, not a pass/fail test.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

LIVE = {"vcu": [0x0101, 0x0102, 0x0103, 0x0104], "mcu-front": [0x0201, 0x0202, 0x0204, 0x0206],
        "mcu-rear": [0x0201, 0x0202, 0x0204, 0x0206]}


def _bench(out: Path, channel: str, args, poll: bool) -> tuple[dict, int]:
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", args.scenario, "--quiet", "--no-plots",
            "-c", channel, "--out", str(out), "--duration", str(args.duration), "--clock", args.clock]
    if args.clock == "virtual":
        argv += ["--pace", "1.0"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    polls = [0]
    stop = threading.Event()
    if poll:
        threading.Thread(target=_poller, args=(channel, stop, polls, args.duration - 1.5), daemon=True).start()
    proc.wait()
    stop.set()
    return json.loads((out / "summary.json").read_text()), polls[0]


def _poller(channel: str, stop: threading.Event, polls: list, poll_s: float) -> None:
    """One thread per ECU, each polling its ECU every 100 ms until ``poll_s`` after the clock runs."""
    import can

    while not stop.is_set():                  # wait for the clock to run (listen only)
        try:
            bus = can.Bus(interface="hilsim", channel=channel, node="WATCH", connect_timeout_s=0.2)
            try:
                if bus.recv(0.5) is not None:
                    break
            finally:
                bus.shutdown()
        except can.CanError:
            time.sleep(0.2)
    t_end = time.monotonic() + poll_s         # stop before the bench ends (paced: wall ~ simulation time)
    threads = [threading.Thread(target=_poll_one, args=(channel, ecu, stop, polls, t_end), daemon=True)
               for ecu in LIVE]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def _poll_one(channel: str, ecu: str, stop: threading.Event, polls: list, t_end: float) -> None:
    from tools.uds_tester import Tester, TesterError

    try:
        with Tester(ecu, channel=channel, timeout_s=1.0) as tester:
            k = 0
            t_next = time.monotonic()
            while not stop.is_set() and time.monotonic() < t_end:
                try:
                    if k % 2 == 0:
                        tester.read_dids(LIVE[ecu])
                    else:
                        tester.read_dtcs(details=False)
                    polls[0] += 1
                except TesterError:
                    pass
                k += 1
                t_next += 0.100
                time.sleep(max(0.0, t_next - time.monotonic()))
    except TesterError:
        pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="dlc-high-mu")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--clock", choices=("virtual", "wall"), default="virtual")
    ap.add_argument("--out", default="runs/bench-uds")
    args = ap.parse_args(argv)
    out = Path(args.out)
    results = {}
    for label, poll in (("quiet", False), ("polled", True)):
        summary, polls = _bench(out / label, f"bu{os.getpid() % 10000}{label[0]}", args, poll)
        results[label] = (summary["task_timing"], polls)
    print(f"{args.scenario}, {args.duration:g} s, clock {args.clock}; tester requests answered: "
          f"{results['polled'][1]} (~{results['polled'][1] / args.duration:.0f}/s)")
    print(f"{'task':<14} {'quiet p99':>10} {'polled p99':>11} {'ratio':>6}   {'quiet cpu':>10} {'polled cpu':>11} {'ratio':>6}")
    for task in sorted(k for k in results["quiet"][0] if k.endswith(".control") or k.endswith(".uds")):
        q, p = results["quiet"][0][task], results["polled"][0].get(task, {})
        r = (p.get("p99_ms") or 0) / q["p99_ms"] if q.get("p99_ms") else float("nan")
        rc = (p.get("cpu_p99_ms") or 0) / q["cpu_p99_ms"] if q.get("cpu_p99_ms") else float("nan")
        print(f"{task:<14} {q['p99_ms']:>8.3f}ms {p.get('p99_ms', float('nan')):>9.3f}ms {r:>6.2f}   "
              f"{q['cpu_p99_ms']:>8.3f}ms {p.get('cpu_p99_ms', float('nan')):>9.3f}ms {rc:>6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
