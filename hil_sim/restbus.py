"""`hil-sim restbus REC --live vcu[,mcu-front,mcu-rear]`: rest-bus simulation from a recording.

The named ECUs run live, as the bench runs them (their own processes on a
virtual-clock hilsim bus), while every other node's frames come from the
recording at their recorded times: `hil-sim replay` is the feeder, a clocked
participant that queues each frame in the tick its sender queued it
(`hil_sim.replay_virtual`). The plant does not run: this is open loop, the
counterpart of process replay (`hil-sim replay --ecu`) through the real bus and
processes. ``--nodes`` / ``--exclude-nodes`` choose the replayed nodes by their
DBC name (an excluded node is silent: neither live nor replayed).

The run is recorded as a bench run is (`hil_sim.bench.launch`: bus server,
recorder, processes, logs, ``recording.mcap`` in ``--out``), then the live
ECUs' outputs are compared with the recording's as process replay compares
them (`hil_sim.output_compare`). Medium faults of the recorded run are applied
again to the messages the live ECUs send (their effect on the replayed frames
is already in the recording).

Exit status: 0 outputs identical, 1 they differ (table of first differences),
2 bad input, 3 the bench failed, 4 stopped by a signal.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from hil_sim.core.busargs import DEFAULT_CHANNEL
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_FAIL, EXIT_OK, EXIT_STOPPED

LIVE_CHOICES = ("vcu", "mcu-front", "mcu-rear")
FEEDER = "replay"


class RestbusError(ValueError):
    """Bad restbus input; one line."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", metavar="REC", help="bench recording (.mcap) made on the virtual clock")
    p.add_argument("--live", required=True, metavar="ECU[,ECU]",
                   help=f"ECUs to run live: comma list of {', '.join(LIVE_CHOICES)}")
    p.add_argument("--nodes", action="append", default=[], metavar="NODE[,NODE]",
                   help="replay only these DBC nodes' frames (default: every node not live)")
    p.add_argument("--exclude-nodes", action="append", default=[], metavar="NODE[,NODE]",
                   help="do not replay these DBC nodes' frames (they stay silent)")
    p.add_argument("--out", "-o", default=None, help="run folder (default: runs/restbus-<scenario>-<time>)")
    p.add_argument("-c", "--channel", default=None,
                   help=f"hilsim bus channel for the run (default: restbus-<pid>; not {DEFAULT_CHANNEL})")
    p.add_argument("--include-wallclock", action="store_true",
                   help="compare signals the DBC declares wall-clock measurements too")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit [s] (default: from the duration)")
    p.add_argument("--quiet", "-q", action="store_true", help="only the verdict line")


@dataclass
class RestbusConfig:
    """What `Launch` reads (as `hil_sim.bench.command.BenchConfig`), plus the rest-bus choices."""

    recording: Path
    scenario_path: Path
    scenario: object
    controller: str
    out_dir: Path
    faults: list
    channel: str
    live: tuple
    replayed_nodes: tuple
    excluded_nodes: tuple
    timeout_s: float
    clock: str = "virtual"
    pace: float | None = None
    interface: str = "hilsim"
    bitrate: int = 500_000
    bus_args: list = field(default_factory=list)
    quiet: bool = False
    skipped_faults: list = field(default_factory=list)   # faults of the recorded run not applied again


@dataclass
class RecordedScenario:
    """The scenario as /bench/meta recorded it: what the live ECUs and `Launch` need."""

    data: dict

    @property
    def name(self) -> str:
        return str(self.data.get("name") or "recording")

    @property
    def duration_s(self) -> float:
        return float(self.data["duration_s"])

    @property
    def ecu(self) -> dict:
        return dict(self.data.get("ecu") or {})

    def to_dict(self) -> dict:
        return dict(self.data)


def _split(items) -> list[str]:
    return [x.strip() for item in items for x in item.split(",") if x.strip()]


def make_config(args: argparse.Namespace, rec, db) -> RestbusConfig:
    from hil_sim.bench.launch import NODE_OF
    from hil_sim.core.faults import FaultSpec

    live = tuple(dict.fromkeys(_split([args.live])))
    bad = [x for x in live if x not in LIVE_CHOICES]
    if bad or not live:
        raise RestbusError(f"--live {args.live!r}: expected a comma list of {', '.join(LIVE_CHOICES)}")
    meta = rec.meta or {}
    if meta.get("clock") != "virtual":
        raise RestbusError(f"{rec.path}: recorded on the {meta.get('clock') or 'unknown'} clock; "
                           "rest-bus simulation needs a virtual-clock bench recording")
    sc = meta.get("scenario")
    if not isinstance(sc, dict) or not isinstance(sc.get("duration_s"), (int, float)):
        raise RestbusError(f"{rec.path}: no scenario in /bench/meta (not a bench recording)")
    scenario = RecordedScenario(sc)
    live_nodes = {NODE_OF[x] for x in live}
    recorded_nodes = sorted({str(s) for s in rec.frames.sender if s})
    dbc_nodes = {n for m in db.messages for n in (m.senders or ())}
    only = {n.upper() for n in _split(args.nodes)}
    excl = {n.upper() for n in _split(args.exclude_nodes)}
    for n in sorted(only | excl):
        if n not in dbc_nodes and n not in recorded_nodes:
            raise RestbusError(f"node {n!r}: not a DBC node ({', '.join(sorted(dbc_nodes))})")
    clash = sorted(only & live_nodes)
    if clash:
        raise RestbusError(f"--nodes {clash[0]}: that node runs live (--live)")
    replayed = [n for n in recorded_nodes if n not in live_nodes and n not in excl and (not only or n in only)]
    if not replayed:
        raise RestbusError("no node left to replay (check --nodes / --exclude-nodes)")
    faults, skipped = [], []
    live_ids = {m.name for m in db.messages if set(m.senders or ()) & live_nodes}
    for f in meta.get("faults") or []:
        spec = FaultSpec.from_dict(f)
        if spec.domain == "medium" and (spec.target in live_ids or spec.target in live_nodes):
            faults.append(spec)
        else:
            skipped.append(spec)
    out = Path(args.out) if args.out else Path("runs") / f"restbus-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    channel = args.channel or f"restbus-{os.getpid()}"
    timeout = args.timeout if args.timeout is not None else max(120.0, 40.0 * scenario.duration_s)
    if not 0 < timeout <= 7 * 24 * 3600:
        raise RestbusError(f"--timeout {timeout:g}: expected a wall-clock limit > 0 s and at most a week")
    controller = str(meta.get("controller") or scenario.ecu.get("controller") or "?")
    return RestbusConfig(recording=Path(rec.path), scenario_path=Path(str(meta.get("scenario_file") or rec.path)),
                         scenario=scenario, controller=controller, out_dir=out, faults=faults, channel=channel,
                         live=live, replayed_nodes=tuple(replayed), excluded_nodes=tuple(sorted(excl)),
                         timeout_s=timeout, quiet=args.quiet, skipped_faults=skipped)


def _launch_class():
    from hil_sim.bench.launch import Launch

    class RestbusLaunch(Launch):
        """The bench's launch with the live ECUs and the replay feeder as participants."""

        def __init__(self, cfg):
            super().__init__(cfg)
            self.participants = tuple(cfg.live) + (FEEDER,)

        def child_argv(self, name: str) -> list:
            if name != FEEDER:
                return super().child_argv(name)
            cfg = self.cfg
            return [sys.executable, "-m", "hil_sim", "replay", str(cfg.recording), "-c", cfg.channel,
                    "--rate", "0", "--node-name", "REPLAY", "--nodes", ",".join(cfg.replayed_nodes)]

        def meta(self) -> dict:
            m = super().meta()
            m["restbus"] = {"recording": str(self.cfg.recording), "live": list(self.cfg.live),
                            "replayed_nodes": list(self.cfg.replayed_nodes),
                            "excluded_nodes": list(self.cfg.excluded_nodes)}
            return m

    return RestbusLaunch


def live_outputs(rec, nodes: set[str]) -> dict:
    """Frame ID -> [(t_s, data)] of the frames ``nodes`` sent (DBC sender), error frames left out."""
    fr = rec.frames
    out: dict = {}
    for i in range(len(fr)):
        if fr.error_frame[i] or fr.sender[i] not in nodes:
            continue
        out.setdefault(int(fr.id[i]), []).append((float(fr.t_s[i]), fr.data[i]))
    return out


def run(args: argparse.Namespace) -> int:
    from hil_sim.bench.launch import NODE_OF, BenchFailure
    from hil_sim.core.dbc import load_dbc
    from hil_sim.output_compare import compare_outputs, fault_windows, print_diffs
    from hil_sim.recording import RecordingError, read_recording

    db = load_dbc()
    try:
        rec = read_recording(args.recording, require_truth=False)
        cfg = make_config(args, rec, db)
    except (RecordingError, RestbusError) as exc:
        print(f"hil-sim restbus: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        cfg.out_dir.mkdir(parents=True, exist_ok=True)
        (cfg.out_dir / "logs").mkdir(exist_ok=True)
    except OSError as exc:
        print(f"hil-sim restbus: --out {cfg.out_dir}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not cfg.quiet:
        print(f"restbus: live {', '.join(cfg.live)}; replayed from {cfg.recording.name}: "
              f"{', '.join(cfg.replayed_nodes)}"
              + (f"; silent: {', '.join(cfg.excluded_nodes)}" if cfg.excluded_nodes else "")
              + (f"; faults applied again: {', '.join(f.format() for f in cfg.faults)}" if cfg.faults else "")
              + (f"; not applied: {', '.join(f.format() for f in cfg.skipped_faults)}"
                 if cfg.skipped_faults else ""))
    launch = _launch_class()(cfg)
    stopped = []

    def on_signal(signum, _frame):
        stopped.append(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    failure = None
    try:
        launch.start(apply_fault=lambda *a: None, on_side=lambda *a: None)
        while not stopped:
            alive = [c for c in launch.children.values() if c.alive()]
            dead = [c for c in launch.children.values() if not c.alive() and c.proc.returncode != 0]
            if dead:
                c = dead[0]
                failure = f"process '{c.name}' exited with code {c.proc.returncode}; last log lines:\n" + c.tail()
                break
            if not alive:
                break
            if time.monotonic() - t0 > cfg.timeout_s:
                failure = f"timeout: the run took longer than {cfg.timeout_s:g} s of wall time"
                break
            time.sleep(0.05)
    except BenchFailure as exc:
        failure = str(exc)
    finally:
        launch.stop(fast=bool(stopped))
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    if stopped:
        print(f"hil-sim restbus: stopped by {stopped[0]}", file=sys.stderr)
        return EXIT_STOPPED
    if failure:
        print(f"hil-sim restbus: {failure}", file=sys.stderr)
        return EXIT_ERROR
    try:
        new = read_recording(cfg.out_dir / "recording.mcap", require_truth=False)
    except RecordingError as exc:
        print(f"hil-sim restbus: {exc}", file=sys.stderr)
        return EXIT_ERROR
    live_nodes = {NODE_OF[x] for x in cfg.live}
    horizon = min(cfg.scenario.duration_s, float(rec.frames.t_s[-1]) if len(rec.frames) else 0.0)
    diffs = compare_outputs(live_outputs(rec, live_nodes), live_outputs(new, live_nodes), db,
                            start_s=0.0, end_s=horizon, faults=fault_windows(rec, db),
                            include_wallclock=args.include_wallclock)
    identical = bool(diffs) and all(d.ok for d in diffs)
    summary = {"recording": str(cfg.recording), "live": list(cfg.live), "replayed_nodes": list(cfg.replayed_nodes),
               "excluded_nodes": list(cfg.excluded_nodes), "identical": identical, "wall_s": round(wall, 2),
               "sim_time_s": horizon, "frames": len(new.frames),
               "messages": [{"name": d.name, "recorded": d.recorded, "replayed": d.replayed,
                             "identical": d.identical, "compared": d.compared, "missing": d.missing,
                             "extra": d.extra, "under_fault": d.under_fault,
                             "first_difference_s": d.first_mismatch_s,
                             "max_abs_diff": d.max_abs_diff} for d in diffs]}
    (cfg.out_dir / "restbus.json").write_text(json.dumps(summary, indent=2) + "\n")
    if cfg.quiet:
        print("outputs identical to the recording" if identical else "OUTPUTS DIFFER from the recording")
    else:
        print_diffs(f"restbus: live {', '.join(cfg.live)} against {cfg.recording.name} up to t = {horizon:.3f} s "
                    f"({wall:.1f} s wall, {len(new.frames)} frames recorded in {cfg.out_dir})", diffs, identical)
    return EXIT_OK if identical else EXIT_FAIL
