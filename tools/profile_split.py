"""Where a bench run's CPU goes, per simulated millisecond, from its cProfile files.

    HILSIM_PROFILE_DIR=/tmp/prof hil-sim bench --scenario launch-low-mu [--in-process] ...
    python -m tools.profile_split /tmp/prof --sim-s 13

Reads every ``*.prof`` in the folder (the process bench writes one per process and one for
the recorder thread; the in-process bench one for its loop thread) and adds up each
function's own time (cProfile ``tottime``) by the part of the bench its source file belongs
to (a builtin such as ``len`` counts for its callers' parts): the plant model, the plant's I/O, the VCU and MCU control steps, the ECU runtime and
I/O sides, the frame codec and E2E, the bus client and wire format, the medium model and
server, the recorder, waiting in the kernel (select/recv: process wake-ups), start-up
(imports, building controllers) and the rest. cProfile slows small functions more than
large ones, so read the shares, not the absolute microseconds.
"""
from __future__ import annotations

import argparse
import pstats
import sys
from pathlib import Path

BLOCKED = "blocked in select/recv/sleep (wall, not CPU)"
# (category, path fragments) in match order: the first that matches a function's file wins
CATEGORIES = (
    ("start-up (imports, set-up)", ("<frozen importlib", "importlib/", "built-in method builtins.compile",
                                    "built-in method marshal.loads", "built-in method _imp.",
                                    "built-in method builtins.exec", "built-in method posix.stat",
                                    "built-in method builtins.__build_class__",
                                    "skfuzzy/", "casadi/", "scipy/", "cantools/", "inspect.py", "tomllib",
                                    "numba/", "llvmlite/",
                                    "ecu/control/fuzzy.py", "ecu/control/calibration.py", "plant/params.py")),
    (BLOCKED, ("method 'poll' of 'select.", "built-in method select.select", "method 'recv' of '_socket",
               "built-in method time.sleep", "method 'acquire' of '_thread", "method 'wait' of")),
    ("socket writes (process wake-ups)", ("method 'sendall' of '_socket", "method 'send' of '_socket",
                                          "selectors.py")),
    ("plant model (vehicle, tyres, eAWD, driver, sensors)", ("plant/model/", "plant/sim.py", "plant/inverter.py",
                                                            "plant/driver.py", "plant/sensors.py", "plant/paths.py",
                                                            "plant/truth.py")),
    ("plant I/O (frames, truth)", ("plant/process.py", "plant/io.py")),
    ("frame codec + E2E", ("hil_sim/core/codec.py", "hil_sim/core/tx.py", "hil_sim/core/e2e.py",
                           "ecu/common/rx.py", "e2e/", "crccheck/")),
    ("UDS server + ISO-TP", ("ecu/common/uds/", "isotp/", "udsoncan/")),
    ("MCU control step", ("ecu/mcu/control.py", "ecu/control/motor_")),
    ("VCU control step", ("ecu/vcu/control.py", "ecu/control/")),
    ("ECU runtime + input/output sides", ("ecu/common/", "ecu/vcu/", "ecu/mcu/")),
    ("bus client + wire format", ("hil_sim/bus/client.py", "hil_sim/bus/protocol.py", "hil_sim/bus/local.py",
                                  "can/", "struct")),
    ("medium model + bus server + clock", ("hil_sim/bus/",)),
    ("recorder (MCAP)", ("hil_sim/recording/", "mcap/", "zstandard", "json/", "{method 'write' of",
                         "{built-in method posix.write}")),
)
OTHER = "other (bench, builtins)"


def category_of(key: tuple) -> str:
    filename, _line, func = key
    where = filename if filename != "~" else func
    for name, fragments in CATEGORIES:
        if any(frag in where for frag in fragments):
            return name
    return OTHER


def _own_category(key: tuple, callers: dict) -> list[tuple[str, float]]:
    """Where a function's own time goes: its category, or for a builtin that no category
    names (``len``, ``isinstance``, ``dict.get``...) its callers' categories, in proportion
    to the time it spent for each (cProfile's caller edges)."""
    cat = category_of(key)
    if cat != OTHER or key[0] != "~" or not callers:
        return [(cat, 1.0)]
    weights = [(category_of(caller), edge[2]) for caller, edge in callers.items()]
    total = sum(w for _, w in weights)
    if total <= 0:
        return [(cat, 1.0)]
    return [(c, w / total) for c, w in weights]


def split(folder: Path) -> tuple[dict[str, float], dict[str, float]]:
    """Own time per category over all profiles, and per profile file [s]."""
    per_cat: dict[str, float] = {}
    per_file: dict[str, float] = {}
    files = sorted(folder.glob("*.prof"))
    if not files:
        raise FileNotFoundError(f"no *.prof files in {folder}")
    for path in files:
        st = pstats.Stats(str(path))
        total = 0.0
        for key, (_cc, _nc, tt, _ct, callers) in st.stats.items():
            for cat, share in _own_category(key, callers):
                per_cat[cat] = per_cat.get(cat, 0.0) + tt * share
            total += tt
        per_file[path.stem] = total
    return per_cat, per_file


def report(folder: Path, sim_s: float, out=sys.stdout) -> dict[str, float]:
    per_cat, per_file = split(folder)
    sim_ms = sim_s * 1000.0
    total = sum(v for k, v in per_cat.items() if k != BLOCKED)
    print(f"{folder}: {total:.2f} s of own time (not blocked) profiled over {sim_s:g} s simulated "
          f"({', '.join(f'{k} {v:.2f}' for k, v in per_file.items())})", file=out)
    print(f"  {'part':52s} {'us per sim ms':>14s} {'share':>7s}", file=out)
    rows = {}
    for cat, t in sorted(per_cat.items(), key=lambda kv: -kv[1]):
        us = t / sim_ms * 1e6
        rows[cat] = us
        share = "" if cat == BLOCKED else f"{t / total:7.1%}"
        print(f"  {cat:52s} {us:14.1f} {share:>7s}", file=out)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.profile_split", description=__doc__.splitlines()[0])
    p.add_argument("folder", help="HILSIM_PROFILE_DIR of one run")
    p.add_argument("--sim-s", type=float, required=True, help="simulated seconds of that run")
    args = p.parse_args(argv)
    if args.sim_s <= 0:
        print("profile_split: --sim-s must be > 0", file=sys.stderr)
        return 2
    try:
        report(Path(args.folder), args.sim_s)
    except (FileNotFoundError, OSError, TypeError, ValueError) as exc:
        print(f"profile_split: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
