"""`hil-sim`: the bench's command line. Each subcommand lives in its own module
with ``add_arguments(parser)`` and ``run(args) -> int`` and is imported only when used.

Exit status (`hil_sim.core.exitcodes`, every command): 0 ok/passed, 1 the check failed,
2 bad input, 3 the bench or tool failed, 4 stopped by SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, SUMMARY
from hil_sim.core.process import run_main

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("hil_sim.bench.command", "launch the bench (bus, plant, VCU, 2 MCUs) on a scenario"),
    "bus": ("hil_sim.bus.cli", "run a standalone virtual CAN bus server"),
    "dump": ("tools.dump", "candump-style monitor with DBC decoding"),
    "send": ("tools.send", "cansend-style: send one frame"),
    "stats": ("tools.stats", "canbusload-style bus load, per-ID rates and cycle-time jitter"),
    "convert": ("tools.logconv", "convert recordings and logs (MCAP, candump -L, BLF, ASC)"),
    "replay": ("hil_sim.replay", "put a recording back on a bus, or replay one ECU against it"),
    "restbus": ("hil_sim.restbus", "rest-bus simulation: chosen ECUs live, the other nodes replayed from a recording"),
    "inject": ("hil_sim.inject", "change faults on a running bench"),
    "diag": ("tools.diag", "UDS tester: read/clear DTCs, read DIDs, sessions, ECU reset, scan"),
    "report": ("hil_sim.report", "plots and metrics from a recording"),
    "compare": ("hil_sim.compare", "run controllers x scenarios and compare them"),
    "campaign": ("hil_sim.campaign.command", "run a fault campaign: scenarios x faults as isolated benches"),
    "scenarios": ("hil_sim.scenario_cli", "list the shipped scenarios or check a scenario file"),
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Raw epilogs; ``(default: X)`` added to an option's help only where the help does not
    already say its default, and only for a default worth saying (not None, False, an
    empty list: "(default: None)" after "(default: from the scenario)" says nothing)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text.lower() or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return text + " (default: %(default)s)"
        return text


_Formatter = HelpFormatter


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; ``only``: the arguments of that one subcommand only (``""``: of
    none); the others are listed, their modules not imported (``hil-sim dump`` need not import
    the bench)."""
    parser = argparse.ArgumentParser(
        prog="hil-sim",
        description="eAWD software-in-the-loop bench: VCU and two MCU ECU processes and a vehicle "
                    "plant on a virtual CAN bus defined by dbc/eawd.dbc.",
        epilog="Examples:\n"
               "  hil-sim bench                                # default scenario, virtual clock\n"
               "  hil-sim bench --scenario dlc-low-mu --controller nlmpc --out runs/dlc\n"
               "  hil-sim dump -c eawd0 --decode               # watch a running bench\n"
               "  hil-sim send 123#DEADBEEF                    # or cansend's order: send eawd0 123#DEADBEEF\n"
               "  hil-sim dump eawd0 100:7F0,200:700 -l        # candump-style filters, candump-<date>.log\n"
               "  hil-sim stats eawd0@500000                   # canbusload-style bus load\n"
               "  hil-sim report runs/dlc/recording.mcap\n"
               f"Exit status: {SUMMARY}.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=_Formatter)
        p.set_defaults(_module=module)
        if only is None or only == name:
            importlib.import_module(module).add_arguments(p)
        p.formatter_class = _Formatter         # one help style; a module's own choice is replaced
    parser._subcommands = sub.choices          # name -> subparser, for errors in its own usage
    return parser


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    # only the named subcommand's module is imported (a second or so of imports for the others);
    # none named (--help, a typo): none, the list of commands is all the help and error need
    parser = build_parser(only=words[0] if words and words[0] in COMMANDS else "")
    args, extra = parser.parse_known_args(argv)
    if extra:
        # argparse reports a subcommand's surplus arguments with the top-level usage;
        # the user needs the subcommand's own (exit 2)
        target = parser._subcommands.get(args.command) if args.command else None
        (target or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if not args.command:
        parser.print_help()
        return EXIT_BAD_INPUT
    mod = importlib.import_module(args._module)
    return run_main(f"hil-sim {args.command}", lambda: mod.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
