"""`hil-sim bench`: launch the bench on a scenario, supervise it, score it.

Starts the virtual bus server (for ``-i hilsim``), the recorder (in this
process, as a lossless monitor client), the plant, the VCU and both MCUs as
separate OS processes, shows progress, and at the end writes
``summary.json``, PNG plots and ``recording.mcap`` into ``--out``
(`hil_sim.bench.launch`, `hil_sim.bench.supervise`, `hil_sim.bench.summary`).
This module: the arguments and the run configuration made from them.

Exit status: 0 the scenario's ``[pass]`` criteria hold, 1 they fail,
2 bad input (scenario, fault spec, arguments), 3 the bench itself failed, 4 stopped by
SIGINT/SIGTERM (`hil_sim.core.exitcodes`).
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ecu.vcu.options import CONTROLLERS
from hil_sim.bus.server import MAX_PACE      # --pace: the server's bound on the virtual clock's speed-up
from hil_sim.core.busargs import add_bus_arguments, check_bus_args
from hil_sim.core.exitcodes import EXIT_BAD_INPUT

DEFAULT_SCENARIO = "launch-low-mu"
MAX_TIMEOUT_S = 7 * 24 * 3600.0  # --timeout: at most a week of wall time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", "-s", default=DEFAULT_SCENARIO,
                   help="scenario name (see 'hil-sim scenarios') or path to a TOML file")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="vehicle-level lateral controller (default: the scenario's [ecu] controller)")
    p.add_argument("--clock", choices=("virtual", "wall"), default=None,
                   help="virtual: deterministic, as fast as possible (default for hilsim); "
                        "wall: free running (required for socketcan / hardware)")
    p.add_argument("--pace", type=float, default=None,
                   help="virtual clock only: run at PACE x wall-clock speed (1.0 = real time)")
    p.add_argument("--out", "-o", default=None,
                   help="run folder (default: runs/<scenario>-<controller>-<time>)")
    p.add_argument("--fault", "-f", action="append", default=[], metavar="SPEC",
                   help="fault to inject, KIND:TARGET[@START[-END]][,param=value] "
                        "(repeatable), e.g. drop:VCU_AxleReq_F@2.0-2.5, kill:mcu-rear@3.0")
    p.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    p.add_argument("--duration", type=float, default=None, help="override the scenario duration [s]")
    g = p.add_argument_group("ECU function switches (dissertation comparisons)")
    g.add_argument("--no-slip-control", action="store_true", help="turn the fuzzy wheel-slip limiting off (4.8.2)")
    g.add_argument("--no-fx-adjust", action="store_true", help="turn the fuzzy Fx tracking adjustment off (4.5)")
    g.add_argument("--no-yaw-ref-limit", action="store_true", help="use the unlimited yaw-rate reference (5.8)")
    g.add_argument("--no-tv", action="store_true", help="torque vectoring off (TV motor torque 0)")
    g.add_argument("--mz-ftv-surface", default=None, help="Mz-to-F_TV fuzzy surface: linear or a nonlinear one (5.6.5)")
    p.add_argument("--in-process", action="store_true",
                   help="run bus, plant, VCU, MCUs and recorder in this one process, in lockstep "
                        "(virtual clock; the same frames as the process bench, less CPU: campaigns, CI)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, only the summary")
    p.add_argument("--timeout", type=float, default=None,
                   help="wall-clock limit for the run [s] (default: generous, from the duration)")
    p.add_argument("--start-timeout", type=float, default=None, metavar="S",
                   help="wall clock: every node up within S seconds of the processes' launch (the time "
                        "origin of the start_gate event's up_s too): each ECU has sent a frame of a message "
                        "the DBC has it send, the plant said ready at its start gate (built, on the bus); "
                        "else the bench stops with one line naming each late node and the rule it "
                        "failed, exit 3 (default 120)")
    add_bus_arguments(p)


@dataclass
class BenchConfig:
    scenario_path: Path
    scenario: object            # hil_sim.scenario.Scenario (its [ecu] goes to the VCU whole)
    controller: str
    clock: str
    pace: float | None
    out_dir: Path
    faults: list
    interface: str
    channel: str
    bitrate: int
    bus_args: list
    plots: bool = True
    quiet: bool = False
    timeout_s: float = 600.0
    in_process: bool = False
    start_timeout_s: float | None = None     # wall clock: hil_sim.bench.launch.START_TIMEOUT_S


def run(args: argparse.Namespace) -> int:
    try:
        cfg = make_config(args)
    except BenchInputError as exc:
        print(f"hil-sim bench: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return make_bench(cfg).run()


def make_bench(cfg: BenchConfig):
    """The bench of ``cfg``: ``.run()`` returns the exit status and leaves ``.recording``
    (the recording read back for the summary, or None)."""
    if cfg.in_process:
        from hil_sim.inprocess import InProcessBench as Bench
    else:
        from hil_sim.bench.supervise import Bench
    return Bench(cfg)


class BenchInputError(ValueError):
    pass


def make_config(args: argparse.Namespace) -> BenchConfig:
    from hil_sim.core.faults import FaultError, parse_faults
    from hil_sim.core.dbc import load_dbc
    from hil_sim.scenario import (MAX_DURATION_S, ScenarioError, apply_overrides, load_scenario,
                                  resolve_scenario_path)

    try:
        path = resolve_scenario_path(args.scenario)
        scenario = load_scenario(path)
    except ScenarioError as exc:
        raise BenchInputError(str(exc)) from None
    overrides = {}
    if args.controller:
        overrides["controller"] = args.controller
    if args.no_slip_control:
        overrides["slip_control"] = False
    if args.no_fx_adjust:
        overrides["fx_adjust"] = False
    if args.no_yaw_ref_limit:
        overrides["yaw_ref_limit"] = False
    if args.no_tv:
        overrides["tv_enable"] = False
    if args.mz_ftv_surface:
        overrides["mz_ftv_surface"] = args.mz_ftv_surface
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.duration is not None:
        if not 0.0 < args.duration <= MAX_DURATION_S:
            raise BenchInputError(f"--duration {args.duration:g}: expected a number of seconds > 0 and "
                                  f"<= {MAX_DURATION_S:g}")
        overrides["duration_s"] = args.duration
    try:
        scenario = apply_overrides(scenario, **overrides)
    except ScenarioError as exc:
        raise BenchInputError(str(exc)) from None
    try:
        faults = parse_faults(args.fault, tuple(m.name for m in load_dbc().messages))
    except FaultError as exc:
        raise BenchInputError(str(exc)) from None
    clock = args.clock or ("virtual" if args.interface == "hilsim" else "wall")
    if clock == "virtual" and args.interface != "hilsim":
        raise BenchInputError(f"--clock virtual needs the hilsim interface (got -i {args.interface}); use --clock wall")
    try:
        check_bus_args(args)
    except ValueError as exc:
        raise BenchInputError(str(exc)) from None
    in_process = bool(getattr(args, "in_process", False))
    if in_process and (args.interface != "hilsim" or clock != "virtual"):
        raise BenchInputError("--in-process runs on the built-in virtual bus and clock only "
                              "(-i hilsim --clock virtual); use the process bench for the wall clock and hardware")
    if args.pace is not None and (not 0.0 < args.pace <= MAX_PACE or clock != "virtual"):
        raise BenchInputError(f"--pace {args.pace:g}: expected a factor > 0 and <= {MAX_PACE:g}, "
                              "with --clock virtual only")
    if args.timeout is not None and not 0.0 < args.timeout <= MAX_TIMEOUT_S:
        raise BenchInputError(f"--timeout {args.timeout:g}: expected a wall-clock limit > 0 s and "
                              f"<= {MAX_TIMEOUT_S:g} s")
    start_timeout = getattr(args, "start_timeout", None)
    if start_timeout is not None and (not 0.0 < start_timeout <= MAX_TIMEOUT_S or clock != "wall"):
        raise BenchInputError(f"--start-timeout {start_timeout:g}: expected a limit > 0 s, with --clock wall only")
    if clock == "virtual":
        from hil_sim.process_faults import ProcessFaultError, check_virtual_clock_faults

        try:
            check_virtual_clock_faults(faults)
        except ProcessFaultError as exc:
            raise BenchInputError(f"--fault {exc}") from None
    controller = scenario.ecu.controller
    if args.out:
        out_dir = Path(args.out)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out_dir = Path("runs") / f"{scenario.name}-{controller}-{stamp}"
    timeout = args.timeout if args.timeout is not None else max(120.0, 40.0 * scenario.duration_s)
    return BenchConfig(
        scenario_path=path, scenario=scenario, controller=controller, clock=clock, pace=args.pace,
        out_dir=out_dir, faults=faults, interface=args.interface, channel=args.channel,
        bitrate=args.bitrate if args.bitrate is not None else 500_000, bus_args=list(args.bus_arg),
        plots=not args.no_plots, quiet=args.quiet, timeout_s=timeout, in_process=in_process,
        start_timeout_s=start_timeout)
