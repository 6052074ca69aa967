"""Fingerprints of bench recordings, to check that a refactor left the traces bit for bit alone.

    python tools/trace_hash.py runs/a/recording.mcap runs/b/recording.mcap
    python tools/trace_hash.py --same main/recording.mcap branch/recording.mcap   # exit 1 if they differ

Per file it prints ``CAN-hash truth-hash truth-records path``:

- the CAN hash: ``Recording.trace_sha256``, the sha256 of every raw frame of the ``/can/`` topics in
  log-time order (log time in ns, ID, payload; `hil_sim.recording.reader.frames_trace_sha256`, the
  value a campaign row's ``trace_sha256`` holds);
- the truth hash: the sha256 of the ``/plant/truth`` messages as (log time, 8 bytes little-endian,
  then the message's bytes) in log-time order: the plant's whole state as recorded;
- the number of truth records.

Both modes of the bench give the same two hashes for a run on the virtual clock (issue 12); the
first 16 hex digits are printed unless ``--full``. Exit status: 0, 1 (``--same``: the files differ),
2 (a file that is missing or not a readable bench recording, one line on stderr).
"""
from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK  # noqa: E402

PROG = "python tools/trace_hash.py"


def truth_sha256(path: str | Path) -> tuple[str, int]:
    """(sha256 hex, record count) of the ``/plant/truth`` messages of ``path`` in log-time order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        msgs = [(m.log_time, m.data) for _s, _ch, m in make_reader(f).iter_messages(topics=["/plant/truth"])]
    msgs.sort(key=lambda x: x[0])          # stable: records of one log time keep their file order
    h = hashlib.sha256()
    for t, data in msgs:
        h.update(int(t).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest(), len(msgs)


def fingerprint(path: str | Path) -> tuple[str, str, int]:
    """(CAN hash, truth hash, truth records) of one recording."""
    from hil_sim.recording.reader import frames_trace_sha256

    can = frames_trace_sha256(path)
    truth, n = truth_sha256(path)
    return can, truth, n


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog=PROG, description="Print the CAN-frame and /plant/truth hashes of "
                                "bench recordings (MCAP), to check that two runs are bit-identical.")
    p.add_argument("recordings", nargs="+", metavar="REC", help="recording.mcap of a run")
    p.add_argument("--full", action="store_true", help="print the whole sha256, not its first 16 hex digits")
    p.add_argument("--same", action="store_true", help="exit 1 unless every file has the same two hashes")
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    width = 64 if args.full else 16
    seen = []
    for rec in args.recordings:
        try:
            can, truth, n = fingerprint(rec)
        except Exception as exc:  # noqa: BLE001 - OSError, or mcap's own errors on a damaged file
            print(f"{PROG}: {rec}: not a readable bench recording ({type(exc).__name__}: {exc})", file=sys.stderr)
            return EXIT_BAD_INPUT
        seen.append((can, truth))
        print(f"{can[:width]} {truth[:width]} {n} {rec}", flush=True)
    if args.same and len(set(seen)) > 1:
        print(f"{PROG}: the recordings differ", file=sys.stderr)
        return EXIT_FAIL
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
