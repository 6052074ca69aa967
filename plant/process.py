"""The plant process: `python -m plant --setup FILE [-i I -c CH] [--clock virtual|wall]
[--fault SPEC ...]`, a clocked participant of the bench.

FILE: the plant's setup (`plant.setup.PlantSetup`: duration, seed, road, driver, sensors,
initial state) as the bench writes it (``<run>/plant_setup.json``), or a scenario TOML file
(its plant tables).

Loop (both clocks): wake at the next TX time (the gcd of the plant's DBC cycle times: every
10 ms); take every command frame delivered since the last wake-up; integrate the 1 ms steps
up to now in one batch, handing each command to its inverter at its delivery timestamp
rounded to the 1 ms grid (so a command delivered at 12.3 ms acts from the step starting at
12 ms); then sample the sensors and send the frames due, and publish the ground truth on the
side channel "/plant/truth" (every 10 ms; never on the CAN bus). At `duration_s` it
publishes the last truth record with done = 1 and exits 0.

Virtual clock: `bus.clock_wait(t)` is the only wait; the plant is woken 100 times per second.
Wall clock: the same schedule on the monotonic clock, frames stamped on arrival; a late
wake-up integrates the missed steps (late wake-ups are counted and logged; the largest lateness
and its plant time go to a ``plant_stats`` event of node PLANT at the end, task ``step``, shaped
as the ECUs' ``task_stats``: hil_sim/bench/realtime.py judges both).

Plant faults (`--fault`, grammar of hil_sim/core/faults.py): sensor stuck / bias / noise on the
sensor channels of plant/sensors.py and motor derate (factor = torque fraction left) / trip
on INV_F / INV_R, each active between its start and end time.

Exit status (`hil_sim.core.exitcodes`): 0 done (or bus gone, logged), 2 bad input (setup,
bus, options: one line on stderr), 3 the plant itself failed, 4 stopped by SIGTERM/SIGINT.
"""
from __future__ import annotations

import argparse
import logging
import math
import sys
import time

import can

from hil_sim.core.busargs import add_bus_arguments, open_bus
from hil_sim.core.clock import BusLostError, make_clock
from hil_sim.core.drain import FrameDrain
from hil_sim.core.dbc import load_dbc
from hil_sim.core.exitcodes import EXIT_ERROR, EXIT_OK
from hil_sim.core.faults import FaultSpec
from hil_sim.core.process import CommandError, run_main

log = logging.getLogger("plant")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--setup", required=True, metavar="FILE",
                        help="plant setup: JSON as the bench writes it, or a scenario TOML file")
    add_bus_arguments(parser)
    parser.add_argument("--clock", choices=("virtual", "wall"), default="virtual",
                        help="virtual: clocked participant of the hilsim barrier; wall: free running")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="plant fault, e.g. stuck:yaw_rate@3.0, bias:ay@2.0,value=0.5, "
                             "derate:INV_R@2.0,factor=0.5, trip:INV_F@3.0 (repeatable)")
    parser.add_argument("--start-gate", metavar="READY,GO", default=None,
                        help="wall clock: say ready on fd READY once built, start time 0 when the bench "
                             "writes GO (hil_sim.core.start_gate; the bench passes it)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


class PlantFaults:
    """Sensor and motor faults with activation windows, applied to a PlantSim."""

    def __init__(self, specs):
        self.specs = list(specs)
        self.active: set[int] = set()

    def apply(self, sim, t_s: float) -> list:
        """Activate/deactivate faults at t_s; returns [(spec, active)] changes."""
        changes = []
        for i, f in enumerate(self.specs):
            on = f.start_s <= t_s + 1e-9 and t_s < f.end_s - 1e-9
            if on == (i in self.active):
                continue
            (self.active.add if on else self.active.discard)(i)
            changes.append((f, on))
            if f.kind in ("stuck", "bias", "noise"):
                if on:
                    value = {"stuck": f.params.get("value"), "bias": f.params.get("value", 0.0),
                             "noise": f.params.get("std", 0.0)}[f.kind]
                    sim.sensors.set_fault(f.target, f.kind, value)
                else:
                    sim.sensors.clear_fault(f.target)
            elif f.kind in ("derate", "trip"):
                inv = sim.inverters["F" if f.target == "INV_F" else "R"]
                if f.kind == "derate":
                    inv.derate(100.0 * (1.0 - float(f.params.get("factor", 0.5))) if on else 0.0)
                elif on:
                    inv.trip()
                else:
                    inv.tripped = False
        return changes

    def boundaries(self) -> list[float]:
        out = set()
        for f in self.specs:
            out.add(f.start_s)
            if math.isfinite(f.end_s):
                out.add(f.end_s)
        return sorted(out)


def parse_faults(texts) -> list:
    out = []
    for text in texts:
        spec = FaultSpec.parse(text)
        if spec.kind not in ("stuck", "bias", "noise", "derate", "trip"):
            raise ValueError(f"--fault {text}: kind {spec.kind!r} is not a plant fault "
                             f"(stuck, bias, noise, derate, trip)")
        out.append(spec)
    return out


class PlantProcess:
    """The plant participant's loop, separate from argument parsing (testable with any bus)."""

    def __init__(self, scenario, bus, clock, db, faults=(), seed: int | None = None):
        """``scenario``: a `plant.setup.PlantSetup` (or anything with its fields, e.g. a scenario)."""
        from plant.io import PlantIO
        from plant.sim import PlantSim
        from plant.truth import TRUTH_PERIOD_S, TRUTH_TOPIC

        self.scenario = scenario
        self.bus = bus
        self.clock = clock
        self.sim = PlantSim(scenario, seed=seed)
        self.io = PlantIO(db, bus, self.sim)
        bus.set_filters(self.io.can_filters())     # only the inverter commands (server-side filter)
        self.faults = PlantFaults(faults)
        self.truth_topic = TRUTH_TOPIC
        self.truth_period_ms = int(round(TRUTH_PERIOD_S * 1000))
        self.h = self.sim.h
        self.pending: list = []          # (k_apply, seq, axle, trac, tv, mode, ok)
        self._seq = 0
        self.late_wakeups = 0
        self.late_max_s: float | None = None      # wall: the largest wake-up lateness ...
        self.late_max_at_s: float | None = None   # ... and the plant time of that wake-up
        self.wakeups = 0
        self.truth_records = 0
        self.has_side = hasattr(bus, "publish_side")
        self._frames = FrameDrain(bus)   # each wake-up takes every command frame that has arrived
        self.t0 = 0.0                    # clock time of plant time 0 (wall clock: the start)
        self._inv_dtcs: dict[tuple[str, str], bool] = {}   # (axle, "lost"|"invalid") -> active

    # -- frames -------------------------------------------------------------------------------
    def _take(self, msg) -> None:
        cmd = self.io.decode_command(msg)
        if cmd is None:
            return
        self.io.frames_rx += 1
        if not cmd[4]:
            self.io.frames_bad += 1
        t = self.clock.frame_time(msg) - self.t0
        k = int(round(t / self.h))
        self._seq += 1
        self.pending.append((k, self._seq) + cmd)

    def _drain(self) -> None:
        take = self._take
        for msgs in self._frames.batches():
            for msg in msgs:
                take(msg)

    def _wait(self, t_s: float) -> float:
        """Wait until plant time t_s (clock time t0 + t_s); returns the plant time reached."""
        if self.clock.kind == "virtual":
            return self.clock.wait_until(t_s + self.t0) - self.t0
        while True:                       # wall: receive until the deadline
            remaining = t_s + self.t0 - self.clock.now_s()
            if remaining <= 0.0:
                return self.clock.now_s() - self.t0
            msg = self.bus.recv(remaining)
            if msg is not None:
                self._take(msg)

    # -- integration ----------------------------------------------------------------------------
    def advance_to(self, k_target: int) -> None:
        """Integrate to step k_target, applying commands and fault changes on the way."""
        sim = self.sim
        self.pending.sort()
        bounds = [int(round(b / self.h)) for b in self.faults.boundaries()]
        while sim.k < k_target:
            k_next = k_target
            if self.pending and self.pending[0][0] <= sim.k:
                while self.pending and self.pending[0][0] <= sim.k:
                    _k, _s, axle, trac, tv, mode, ok = self.pending.pop(0)
                    sim.inverters[axle].receive(sim.k * self.h, trac, tv, mode, ok)
            if self.pending:
                k_next = min(k_next, self.pending[0][0])
            for b in bounds:
                if sim.k < b < k_next:
                    k_next = b
            self._fault_events(self.faults.apply(sim, sim.t_s))
            sim.step(max(1, k_next - sim.k))
        while self.pending and self.pending[0][0] <= sim.k:     # arrived exactly now: apply
            _k, _s, axle, trac, tv, mode, ok = self.pending.pop(0)
            sim.inverters[axle].receive(sim.k * self.h, trac, tv, mode, ok)
        self._fault_events(self.faults.apply(sim, sim.t_s))
        self._inverter_dtcs()

    def _inverter_dtcs(self) -> None:
        """The simulated inverters' fault memory: a ``dtc`` event (node INV_x, code from the
        bench's DTC table) when an inverter's command supervision sees invalid or lost
        MCU_x_InvCmd frames, at the time that began; cleared when it ends."""
        dtcs = self._inv_dtcs
        for axle, inv in self.sim.inverters.items():
            for what, began in inv.command_faults().items():
                active = began is not None
                key = (axle, what)
                if dtcs.get(key, False) == active:       # no change (every wake-up): nothing to import
                    continue
                from hil_sim.core.dtc_table import dtc_description, node_code

                dtcs[key] = active
                node = f"INV_{axle}"
                code = node_code(node, "U04" if what == "invalid" else "U01")
                t = began if active else self.sim.t_s
                log.warning("%s DTC %s %s at t=%.3f s", node, code, "active" if active else "cleared", t)
                if self.has_side:
                    self.bus.publish_side("/events", {"source": "plant", "node": node, "kind": "dtc", "t_s": t,
                                                      "code": code, "description": dtc_description(code),
                                                      "active": active},
                                          t_s=t + self.t0 if self.clock.kind == "virtual" else None)

    def _fault_events(self, changes) -> None:
        """Every plant fault (de)activation is an event in the recording."""
        for spec, on in changes:
            log.info("fault %s %s at t=%.3f s", spec.format(), "activated" if on else "deactivated", self.sim.t_s)
            if self.has_side:
                self.bus.publish_side("/events", {"source": "plant", "kind": "fault_activated" if on else
                                                  "fault_deactivated", "t_s": self.sim.t_s,
                                                  "fault": spec.format(), "spec": spec.to_dict()},
                                      t_s=self.sim.t_s + self.t0 if self.clock.kind == "virtual" else None)

    def publish_stats(self) -> None:
        """Wall clock: the wake-up loop's timing as a ``plant_stats`` event (node PLANT, task
        ``step``: period, wake-ups, late ones, the largest lateness and its plant time, which
        is the run's time: ``run_start_s`` 0)."""
        if not self.has_side:
            return
        period = self.io.next_tx_time(0.0) or 0.01
        self.bus.publish_side("/events", {
            "source": "plant", "node": "PLANT", "kind": "plant_stats", "clock": "wall",
            "t_s": self.sim.t_s, "run_start_s": 0.0,
            "tasks": {"step": {"period_s": period, "runs": self.wakeups, "late_wakeups": self.late_wakeups,
                               "late_max_s": self.late_max_s, "late_max_at_s": self.late_max_at_s}}})

    def publish_truth(self, done: bool = False) -> None:
        if not self.has_side:
            return
        rec = self.sim.truth(done=done)
        if self.clock.kind == "wall":
            # on the recording's time line: the server stamps the record with bus time, as it
            # stamps the frames (virtual clock: plant time is bus time); plant time 0 is when
            # the plant started, seconds after the bus server: the manoeuvre time goes to
            # "plant_t_s" and the reader takes the stamp (t_s null)
            rec["plant_t_s"] = rec["t_s"]
            rec["t_s"] = None
        self.bus.publish_side(self.truth_topic, rec,
                              t_s=self.sim.t_s + self.t0 if self.clock.kind == "virtual" else None)
        self.truth_records += 1

    # -- main loop -------------------------------------------------------------------------------
    def run(self) -> int:
        duration = self.scenario.duration_s
        k_end = int(round(duration / self.h))
        wall = self.clock.kind == "wall"
        if wall:
            self.t0 = self.clock.now_s()  # plant time starts now (the process started earlier)
        t = self._wait(0.0)               # virtual: registers with the barrier; first tick
        next_wake = 0.0
        while True:
            self.wakeups += 1
            self._drain()
            self._take_injected_faults()
            k_now = min(int(round(t / self.h)), k_end)
            if wall:
                if k_now > int(round(next_wake / self.h)):
                    self.late_wakeups += 1
                if self.late_max_s is None or t - next_wake > self.late_max_s:
                    self.late_max_s, self.late_max_at_s = max(0.0, t - next_wake), t
            self.advance_to(k_now)
            # the frames of the TX time we woke for (wall: a late wake-up still sends them,
            # sampled now; virtual: t is exactly that time)
            t_tx = next_wake if wall else self.sim.t_s
            if self.sim.k >= k_end:
                if self._on_grid(t_tx):
                    self.io.send_due(t_tx)
                self.publish_truth(done=True)
                if wall:
                    self.publish_stats()
                return EXIT_OK
            if self._on_grid(t_tx):
                self.io.send_due(t_tx)
                if int(round(t_tx * 1000)) % self.truth_period_ms == 0:
                    self.publish_truth()
            next_wake = self.io.next_tx_time(max(t_tx, self.sim.t_s - 1e-9))
            t = self._wait(next_wake)

    def _take_injected_faults(self) -> None:
        """Plant faults sent by `hil-sim inject` on the side channel topic ``/faults``."""
        recv_side = getattr(self.bus, "recv_side", None)
        if recv_side is None:
            return
        while True:
            try:
                rec = recv_side(0.0)
            except Exception:  # noqa: BLE001 - not a monitor client: no side records
                return
            if rec is None:
                return
            topic, _t, payload = rec
            if topic != "/faults" or not isinstance(payload, dict):
                continue
            for item in payload.get("faults", []):
                try:
                    spec = FaultSpec.from_dict(item)
                except (KeyError, TypeError, ValueError):
                    log.warning("ignored a malformed injected fault: %r", item)
                    continue
                if spec.domain == "plant":
                    self.faults.specs.append(spec)
                    log.info("fault injected at t=%.3f s: %s", self.sim.t_s, spec.format())

    @staticmethod
    def _on_grid(t_s: float) -> bool:
        return abs(t_s * 1000.0 - round(t_s * 1000.0)) < 1e-6


def run(args: argparse.Namespace) -> int:
    """The plant process; bad input raises `CommandError` (one line, exit 2 through `run_main`)."""
    from plant.setup import SetupError, load_setup

    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s PLANT %(levelname)s %(message)s")
    try:
        setup = load_setup(args.setup)
        faults = parse_faults(args.fault)
    except (SetupError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    try:
        db = load_dbc()
    except Exception as exc:  # noqa: BLE001 - a broken install is bad input, one line
        raise CommandError(f"cannot load the DBC: {exc}") from None
    bus = open_bus(args, node="PLANT", clocked=(args.clock == "virtual"), monitor=True)
    try:
        try:
            clock = make_clock(args.clock, bus)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        proc = PlantProcess(setup, bus, clock, db, faults=faults)
        log.info("plant up: setup %s (%g s), clock %s, %s:%s", args.setup, setup.duration_s,
                 clock.kind, args.interface, args.channel)
        if args.start_gate is not None and not _pass_start_gate(args.start_gate):
            log.warning("plant: the bench went away before the start")
            return EXIT_ERROR
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        try:
            status = proc.run()
        except BusLostError as exc:
            log.warning("plant: bus lost at t=%.3f s: %s", proc.sim.t_s, exc)
            return EXIT_OK
        except (can.CanError, OSError, EOFError) as exc:
            log.warning("plant: bus error at t=%.3f s: %s", proc.sim.t_s, exc)
            return EXIT_OK
        except Exception:  # noqa: BLE001 - a plant bug: traceback, exit 3
            log.exception("plant failed at t=%.3f s", proc.sim.t_s)
            return EXIT_ERROR
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        log.info("plant done: %.3f s simulated in %.3f s wall (x%.1f; plant CPU %.3f s: x%.1f), %d wake-ups "
                 "(%d late), %d frames tx, %d rx (%d bad), %d truth records", proc.sim.t_s, wall,
                 proc.sim.t_s / wall if wall > 0 else float("inf"), cpu,
                 proc.sim.t_s / cpu if cpu > 0 else float("inf"), proc.wakeups, proc.late_wakeups,
                 proc.io.frames_tx, proc.io.frames_rx, proc.io.frames_bad, proc.truth_records)
        return status
    finally:
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001
            pass


def _pass_start_gate(text: str) -> bool:
    """The wall clock's start barrier (hil_sim.core.start_gate): time 0 once every node is up."""
    from hil_sim.core.start_gate import StartGateError, pass_gate

    try:
        return pass_gate(text)
    except StartGateError as exc:
        raise CommandError(str(exc)) from None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant", description="eAWD vehicle plant (replaces CarSim)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run_main("plant", lambda: run(args))
