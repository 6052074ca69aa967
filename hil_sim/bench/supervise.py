"""Supervising one bench run: start it (`hil_sim.bench.launch`), watch it, stop it, score it.

A process that dies unexpectedly stops the bench with a message naming it and its
last log lines; a wall-clock timeout does too; Ctrl-C / SIGTERM stop everything
within 2 s and still finalise the recording. Process faults (kill, pause, restart)
are applied here: on the virtual clock kill/restart, from the command line or sent with
`hil-sim inject` while the bench runs, at their exact time by a clocked participant
(`hil_sim.process_faults`), else (wall clock) by the watch loop at their time on the vehicle's
clock (`Launch.vehicle_time_s`): from the zero the bus server counts medium faults from, the
plant's time 0 it found (``--fault-origin plant``, its ``fault_origin`` event), else from the start
gate's opening. Each fault event records its act on the bus line too (``bus_t_s``), which the
recording's checks take onto the vehicle's line by the server's final zero.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time

from hil_sim.bench.launch import NODE_OF, BenchFailure, Child, Launch
from hil_sim.bench.summary import score
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_FAIL, EXIT_OK, EXIT_STOPPED
from hil_sim.core.jsonsafe import json_default

RESTART_JOIN_TIMEOUT_S = 30.0    # a restarted participant must rejoin the virtual clock within this
WATCH_PERIOD_S = 0.05            # how often the watch loop looks


class Bench:
    """One scenario on the bench: ``Bench(cfg).run()`` returns the exit status."""

    mode = "processes"             # hil_sim.inprocess.InProcessBench: "in-process"
    launch_class = Launch

    def __init__(self, cfg):
        self.cfg = cfg
        self.launch = self.launch_class(cfg)
        self.launch.stop_event = self.stop_event = threading.Event()     # a stop ends the start wait too
        self.out = self.launch.out
        self.stop_reason: str | None = None
        self.signal_name: str | None = None        # SIGINT / SIGTERM when one stopped the bench
        self.stopping = False                      # the bench stops: process faults no longer apply
        self.sim_time_s = 0.0
        self.injected: list = []                   # process faults from `hil-sim inject`, for the watch loop
        self.t_run_start: float | None = None      # wall time of the first simulated tick
        self.t_run_end: float | None = None
        self.cpu_run_s: float | None = None        # in-process: CPU of the run itself (summary)
        self.recording = None                      # after `run`: the recording as scored (or None)

    # -------------------------------------------------------------------- run
    def run(self) -> int:
        from hil_sim.bench.claim import ChannelBusy, ChannelClaim, ChannelClaimError

        claim = ChannelClaim(self.cfg.interface, self.cfg.channel)
        try:
            claim.acquire()       # before anything of this bench starts (issue 16 item 5)
        except ChannelBusy as exc:
            print(f"hil-sim bench: {exc}", file=sys.stderr)
            return EXIT_ERROR
        except ChannelClaimError as exc:
            print(f"hil-sim bench: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            return self._run_claimed()
        finally:
            claim.release()

    def _run_claimed(self) -> int:
        from hil_sim.report_console import print_summary

        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self.launch.logs.mkdir(exist_ok=True)
            (self.out / "scenario.json").write_text(json.dumps(self.cfg.scenario.to_dict(), indent=2,
                                                               default=json_default) + "\n")
            self.launch.write_plant_setup()
        except OSError as exc:
            print(f"hil-sim bench: --out {self.out}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        old_handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        for s in old_handlers:
            signal.signal(s, self._on_signal)
        t_wall0 = time.monotonic()
        import resource

        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu0 = time.process_time()
        failure = None
        try:
            self.launch.start(self._apply_process_fault, self._on_side)
            self._watch()
        except BenchFailure as exc:
            failure = str(exc)
        except KeyboardInterrupt:
            self.stop_reason = self.stop_reason or "interrupted"
        finally:
            wall = time.monotonic() - t_wall0
            self._stop_all(fast=self.signal_name is not None)
            for s, h in old_handlers.items():
                signal.signal(s, h)
        run_wall = None
        if self.t_run_start is not None:
            run_wall = (self.t_run_end or time.monotonic()) - self.t_run_start
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        summary, self.recording = score(
            self.cfg, self.out, wall_s=wall, run_wall_s=run_wall, failure=failure, stop_reason=self.stop_reason,
            cpu_processes_s=(ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
            cpu_recorder_s=time.process_time() - cpu0,       # recorder thread + supervision
            signal_name=self.signal_name, sim_time_s=self.sim_time_s, mode=self.mode, cpu_run_s=self.cpu_run_s,
            recorder=getattr(self.launch, "recorder", None))                    # a signal: no scoring, stop at once
        print_summary(summary, quiet=self.cfg.quiet)
        if failure:
            print(f"hil-sim bench: {failure}", file=sys.stderr)
            return EXIT_ERROR
        if self.stop_reason:
            print(f"hil-sim bench: stopped ({self.stop_reason}); recording finalised in {self.out}",
                  file=sys.stderr)
            return EXIT_STOPPED
        return EXIT_OK if summary.get("passed") else EXIT_FAIL

    def _on_signal(self, signum, frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self.stop_reason = f"signal {self.signal_name}"
        self.stop_event.set()

    def _stop_all(self, fast: bool = False) -> None:
        self.stopping = True          # first: no process fault applies while the bench stops
        self.launch.stop(fast=fast)

    # ------------------------------------------------------------------ watch
    def _watch(self) -> None:
        from hil_sim.progress import Progress
        from hil_sim.recording import TOPIC_TRUTH

        launch = self.launch
        duration = self.cfg.scenario.duration_s
        deadline = time.monotonic() + self.cfg.timeout_s
        process_faults = [] if launch.fault_timer is not None else \
            sorted((f for f in self.cfg.faults if f.domain == "process"), key=lambda f: f.start_s)
        pending = [(f.start_s, "start", f) for f in process_faults]
        pending += [(f.end_s, "end", f) for f in process_faults if f.kind == "pause" and not math.isinf(f.end_s)]
        pending.sort(key=lambda item: item[0])
        with Progress(duration, label=f"{self.cfg.scenario.name} [{self.cfg.controller}]",
                      enabled=not self.cfg.quiet) as progress:
            while not self.stop_event.is_set():
                self.sim_time_s = launch.rec_thread.sim_time_s
                # the run starts with the plant's first truth record (its time 0): on the wall
                # clock the bus time runs from the server's start, so the first nonzero bus time
                # (the recorder's own connection event) counted the plant's start-up as run time
                if self.t_run_start is None and launch.rec_thread.side.get(TOPIC_TRUTH, 0) > 0:
                    self.t_run_start = time.monotonic() - WATCH_PERIOD_S
                progress.update(self.sim_time_s)
                while self.injected:
                    f = self.injected.pop(0)
                    pending.append((f.start_s, "start", f))
                    if f.kind == "pause" and not math.isinf(f.end_s):
                        pending.append((f.end_s, "end", f))
                    pending.sort(key=lambda item: item[0])
                now_s = self._fault_clock_s()
                while pending and now_s is not None and now_s >= pending[0][0]:
                    _, phase, fault = pending.pop(0)
                    self._apply_process_fault(fault, phase)
                plant = launch.children["plant"]
                if not plant.alive() and not plant.restarting:
                    code = plant.proc.returncode
                    if code == 0:
                        self.t_run_end = time.monotonic()
                        break  # manoeuvre finished
                    if plant.expected_exit:
                        raise BenchFailure(f"process 'plant' was killed by a fault at t = {self.sim_time_s:.2f} s: "
                                           f"the manoeuvre cannot finish")
                    raise BenchFailure(f"process 'plant' died unexpectedly (exit {code}); last log lines:\n"
                                       + plant.tail())
                for name, child in launch.children.items():
                    if name != "plant" and not child.alive() and not child.expected_exit:
                        if child.proc.returncode == 0 and self.cfg.clock == "virtual":
                            child.expected_exit = True      # reached --until: the run's end
                            continue
                        raise BenchFailure(f"process '{name}' died unexpectedly (exit {child.proc.returncode}) at "
                                           f"t = {self.sim_time_s:.2f} s; last log lines:\n" + child.tail())
                if launch.server is not None and not launch.server.alive():
                    raise BenchFailure("the bus server died unexpectedly; last log lines:\n" + launch.server.tail())
                self._check_round(deadline, duration)
                now_s = self._fault_clock_s()
                due_in = pending[0][0] - now_s if pending and now_s is not None else WATCH_PERIOD_S
                time.sleep(min(WATCH_PERIOD_S, max(0.0, due_in)))    # a fault acts at its time
            progress.update(launch.rec_thread.sim_time_s)
        self._check_fault_timer(duration)

    def _fault_clock_s(self) -> float | None:
        """The time the watch loop's process faults count on: the vehicle's (wall clock with the
        start gate: `Launch.vehicle_time_s`; None before it opened), else the recording's bus time."""
        if self.launch.wall_start_gate():
            return self.launch.vehicle_time_s()
        return self.sim_time_s

    def _check_round(self, deadline: float, duration_s: float) -> None:
        """The checks of every watch round that both bench modes share: the recorder, the fault
        timer, the wall-clock limit."""
        launch = self.launch
        if launch.rec_thread.error:
            raise BenchFailure(f"the recorder failed: {launch.rec_thread.error}")
        if launch.fault_timer is not None and launch.fault_timer.error:
            raise BenchFailure(f"a process fault failed: {launch.fault_timer.error}")
        if time.monotonic() > deadline:
            raise BenchFailure(f"timeout: the run did not finish within {self.cfg.timeout_s:g} s wall time "
                               f"(simulation reached {self.sim_time_s:.2f} s of {duration_s:g} s)")

    def _check_fault_timer(self, duration_s: float) -> None:
        """After a completed run: every timed process fault inside the run was applied."""
        timer = self.launch.fault_timer
        if timer is None or self.stop_reason:
            return
        if timer.error:
            raise BenchFailure(f"a process fault failed: {timer.error}")
        due = [f for f in timer.faults if f.start_s <= duration_s]
        if len(timer.applied) < len(due):
            missed = ", ".join(f.format() for f in due[len(timer.applied):])
            why = f" ({timer.bus_error})" if timer.bus_error else ""
            raise BenchFailure(f"process fault(s) not applied: {missed}{why}")

    # ----------------------------------------------------------- process faults
    def _on_side(self, topic: str, t_s, payload) -> None:
        """Recorder thread: process faults that `hil-sim inject` published on ``/faults``; the bus
        server's ``fault_origin`` events (the vehicle's time 0 the wall clock's faults count from)."""
        if topic == "/events":
            if isinstance(payload, dict) and payload.get("kind") == "fault_origin" and payload.get("source") == "bus":
                self.launch.take_fault_origin(payload)
            return
        if topic != "/faults" or not isinstance(payload, dict):
            return
        from hil_sim.core.faults import FaultSpec
        from hil_sim.process_faults import ProcessFaultError, check_virtual_clock_faults

        for item in payload.get("faults", []):
            try:
                spec = FaultSpec.from_dict(item)
            except (KeyError, TypeError, ValueError):
                continue
            if spec.domain != "process":
                continue
            try:
                if self.cfg.clock == "virtual":
                    check_virtual_clock_faults([spec])
                if self.launch.fault_timer is not None:
                    due_s = self.launch.fault_timer.add(spec)    # at its exact virtual time
                    self.launch.recorder.write_side("/events", t_s, {"kind": "fault_injected", "fault": spec.to_dict(),
                                                                     "t_s": t_s, "due_s": due_s})
                    continue
            except ProcessFaultError as exc:     # a pause would hold the virtual clock
                self.launch.recorder.write_side("/events", t_s, {"kind": "fault_rejected",
                                                                 "fault": spec.to_dict(),
                                                                 "reason": str(exc), "t_s": t_s})
                continue
            self.injected.append(spec)

    def _apply_process_fault(self, fault, phase: str, t_s: float | None = None) -> None:
        """Apply a process fault now; ``t_s``: its simulation time when known exactly (the
        virtual-clock timer), else the time the watch loop saw. Returns when a killed
        process has exited."""
        launch = self.launch
        child = launch.children.get(fault.target)
        if child is None or self.stopping:
            return
        wall = t_s is None and launch.wall_start_gate()
        vehicle_t_s = self._fault_clock_s() if wall else None
        bus_t_s = launch.bus_time_s() if wall else None
        t_s = self.sim_time_s if t_s is None else t_s
        event = {"kind": "fault", "fault": fault.to_dict(), "phase": phase, "t_s": t_s}
        if vehicle_t_s is not None:       # wall clock: when it acted on the vehicle's time line
            event["vehicle_t_s"] = round(vehicle_t_s, 6)
        if bus_t_s is not None:           # ... and on the bus line (hil_sim.campaign.expect: less the final zero)
            event["bus_t_s"] = round(bus_t_s, 6)
        if fault.kind == "kill":
            child.expected_exit = True
            child.signal(signal.SIGKILL)
            try:
                child.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                pass
        elif fault.kind == "pause":
            child.signal(signal.SIGSTOP if phase == "start" else signal.SIGCONT)
        elif fault.kind == "restart":
            child.expected_exit = child.restarting = True
            child.signal(signal.SIGKILL)
            try:
                child.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                pass
            child.restarts += 1
            child.log_file.close()
            child.start(launch.env(), extra_argv=launch.restart_argv(fault.target))
            child.expected_exit = child.restarting = False   # only now: the watch loop must not see the old one die
            if launch.fault_timer is not None and threading.current_thread() is launch.fault_timer:
                self._wait_clocked(child)       # hold the barrier until the new process has joined
        launch.recorder.write_side("/events", t_s, event)

    def _wait_clocked(self, child: Child, timeout_s: float = RESTART_JOIN_TIMEOUT_S) -> None:
        """Virtual clock: wait until a (re)started participant is a clocked client of the server,
        so that the barrier waits for its first tick instead of running on while it boots.
        The timer holds its tick meanwhile: the server's participant timeout must be longer."""
        from hil_sim.bus.control import Control

        node = NODE_OF[child.name]
        deadline = time.monotonic() + timeout_s
        with Control(self.cfg.channel) as ctl:
            while time.monotonic() < deadline:
                pid = child.proc.pid
                if any(c.get("pid") == pid and c.get("clocked") for c in ctl.stats()["clients"]):
                    return
                if not child.alive():
                    raise BenchFailure(f"process '{child.name}' ({node}) exited while restarting; last log lines:\n"
                                       + child.tail())
                time.sleep(0.02)
        raise BenchFailure(f"process '{child.name}' ({node}) did not rejoin the bus within {timeout_s:g} s")
