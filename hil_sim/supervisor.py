"""The bench supervisor: start, watch and stop the bench's processes.

One `Bench` runs one scenario: the bus server (hilsim only), the recorder
thread, and the plant, VCU and MCU processes, each with its log file in
``<out>/logs``. A process that dies unexpectedly stops the bench with a message
naming it and its last log lines; Ctrl-C / SIGTERM stop everything within 2 s
and still finalise the recording. Process faults (kill, pause, restart) are
applied here: on the virtual clock kill/restart from the command line at their exact
time by a clocked participant (`hil_sim.process_faults`), else (wall clock, or
`hil-sim inject` at run time) when the supervisor sees their time pass.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from hil_sim.core.jsonsafe import json_default
from hil_sim.core.config import to_builtins
from hil_sim.core.exitcodes import EXIT_ERROR, EXIT_FAIL, EXIT_OK, EXIT_STOPPED
from plant.setup import write_setup

PARTICIPANTS = ("plant", "vcu", "mcu-front", "mcu-rear")
END_MARGIN_S = 0.05   # the virtual clock stops here after the manoeuvre: a deterministic trace end
RESTART_JOIN_TIMEOUT_S = 30.0    # a restarted participant must rejoin the virtual clock within this
PARTICIPANT_TIMEOUT_S = 45.0     # the server's per-tick limit while a restart fault is pending (default 10)
PLANT_SETUP_FILE = "plant_setup.json"   # the plant's part of the scenario, in the run folder
NODE_OF = {"plant": "PLANT", "vcu": "VCU", "mcu-front": "MCU_F", "mcu-rear": "MCU_R"}


def _die_with_parent() -> None:
    """Child side of fork (Linux): get SIGTERM when the bench process dies, even by SIGKILL,
    so that no bus server or ECU outlives a bench that was killed."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class BenchFailure(RuntimeError):
    """The bench itself failed (a process died, the bus went away, a timeout)."""


@dataclass
class Child:
    name: str
    argv: list
    log_path: Path
    proc: subprocess.Popen | None = None
    log_file: object = None
    expected_exit: bool = False
    restarting: bool = False        # a restart fault is between kill and the new process
    restarts: int = 0

    def start(self, env: dict) -> None:
        prof_dir = env.get("HILSIM_PROFILE_DIR")    # developer aid: cProfile every child
        if prof_dir and self.argv[1] == "-m" and "cProfile" not in self.argv:
            self.argv = self.argv[:1] + ["-m", "cProfile", "-o", str(Path(prof_dir) / f"{self.name}.prof"), "-m"] + \
                self.argv[2:]
        self.log_file = open(self.log_path, "ab", buffering=0)
        self.log_file.write(f"--- start: {' '.join(self.argv)}\n".encode())
        self.proc = subprocess.Popen(self.argv, stdout=self.log_file, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                     preexec_fn=_die_with_parent)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig) -> None:
        if self.alive():
            try:
                os.kill(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout_s: float = 1.0) -> None:
        if self.proc is None:
            return
        if self.alive():
            self.signal(signal.SIGCONT)
            self.signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.proc.wait(1.0)
        if self.log_file:
            self.log_file.close()
            self.log_file = None

    def tail(self, n: int = 8) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + ln for ln in lines[-n:])


class Bench:
    def __init__(self, cfg):
        self.cfg = cfg
        self.out = Path(cfg.out_dir)
        self.logs = self.out / "logs"
        self.children: dict[str, Child] = {}
        self.server: Child | None = None
        self.stop_event = threading.Event()
        self.stop_reason: str | None = None
        self.recorder = None
        self.rec_thread = None
        self.fault_timer = None                    # virtual clock: kill/restart at their exact time
        self.stopping = False                      # _stop_all runs: process faults no longer apply
        self.sim_time_s = 0.0
        self.events: list = []
        self.t_run_start: float | None = None     # wall time of the first simulated tick
        self.t_run_end: float | None = None
        self.rec_bus = None                        # the recorder's monitor connection
        self.rec_stop = threading.Event()
        self.injected: list = []                   # process faults from `hil-sim inject`, applied by _supervise
        self.cpu_children_s = 0.0                  # CPU of the child processes in this run
        self.cpu_bench_s = 0.0                     # CPU of this process: recorder thread + supervision

    # ------------------------------------------------------------------ setup
    def _env(self) -> dict:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("PYTHONUNBUFFERED", "1")
        env["HILSIM_RUN_DIR"] = str(self.out)
        return env

    def _bus_argv(self) -> list:
        argv = ["-i", self.cfg.interface, "-c", self.cfg.channel]
        if self.cfg.interface != "hilsim":
            argv += ["--bitrate", str(self.cfg.bitrate)]
        for item in self.cfg.bus_args:
            argv += ["--bus-arg", item]
        return argv

    def _child_argv(self, name: str) -> list:
        cfg, sc = self.cfg, self.cfg.scenario
        py = [sys.executable, "-m"]
        common = self._bus_argv() + ["--clock", cfg.clock]
        if name == "plant":          # the plant's part of the scenario, written by run()
            argv = py + ["plant", "--setup", str(self.out / PLANT_SETUP_FILE)] + common
            for f in cfg.faults:
                if f.domain == "plant":
                    argv += ["--fault", f.text or f.format()]
            return argv
        if name == "vcu":            # the scenario's [ecu] table, whole
            return py + ["ecu.vcu"] + common + ["--scenario-ecu", json.dumps(to_builtins(sc.ecu))]
        axle = "front" if name == "mcu-front" else "rear"
        return py + ["ecu.mcu", "--axle", axle] + common

    # -------------------------------------------------------------------- run
    def run(self) -> int:
        from hil_sim.report_console import print_summary

        self.out.mkdir(parents=True, exist_ok=True)
        self.logs.mkdir(exist_ok=True)
        (self.out / "scenario.json").write_text(json.dumps(self.cfg.scenario.to_dict(), indent=2,
                                                           default=json_default) + "\n")
        write_setup(self.cfg.scenario.plant_setup(), self.out / PLANT_SETUP_FILE)
        old_handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        for s in old_handlers:
            signal.signal(s, self._on_signal)
        t_wall0 = time.monotonic()
        import resource

        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu0 = time.process_time()
        status = EXIT_ERROR
        failure = None
        try:
            self._start_all()
            self._supervise()
        except BenchFailure as exc:
            failure = str(exc)
        except KeyboardInterrupt:
            self.stop_reason = self.stop_reason or "interrupted"
        finally:
            wall = time.monotonic() - t_wall0
            self._stop_all()
            for s, h in old_handlers.items():
                signal.signal(s, h)
        run_wall = None
        if self.t_run_start is not None:
            run_wall = (self.t_run_end or time.monotonic()) - self.t_run_start
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        self.cpu_children_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        self.cpu_bench_s = time.process_time() - cpu0       # recorder thread + supervision
        summary = self._finish(wall, failure, run_wall)
        print_summary(summary, quiet=self.cfg.quiet)
        if failure:
            print(f"hil-sim bench: {failure}", file=sys.stderr)
            return EXIT_ERROR
        if self.stop_reason:
            print(f"hil-sim bench: stopped ({self.stop_reason}); recording finalised in {self.out}",
                  file=sys.stderr)
            return EXIT_STOPPED
        status = EXIT_OK if summary.get("passed") else EXIT_FAIL
        return status

    def _on_signal(self, signum, frame) -> None:
        self.stop_reason = f"signal {signal.Signals(signum).name}"
        self.stop_event.set()

    def _start_all(self) -> None:
        env = self._env()
        cfg = self.cfg
        timed = self._timed_process_faults()      # empty unless virtual clock on hilsim
        if cfg.interface == "hilsim":
            from hil_sim.bus.paths import socket_path_for

            sock = socket_path_for(cfg.channel)
            if self._server_answers():
                raise BenchFailure(f"channel {cfg.channel!r} is in use: a hilsim bus server (another bench?) "
                                   f"is already running on it; choose another with -c")
            argv = [sys.executable, "-m", "hil_sim", "bus", "-c", cfg.channel,
                    "--bitrate", str(cfg.bitrate), "--clock", cfg.clock,
                    "--expect-participants", str(len(PARTICIPANTS) + (1 if timed else 0)),
                    "--end", repr(cfg.scenario.duration_s + END_MARGIN_S)]
            if any(f.kind == "restart" for f in timed):    # the timer holds a tick while the process boots
                argv += ["--participant-timeout", repr(PARTICIPANT_TIMEOUT_S)]
            if cfg.pace:
                argv += ["--pace", str(cfg.pace)]
            self.server = Child("bus", argv, self.logs / "bus.log")
            self.server.start(env)
            self._wait_for_socket(sock)
            medium = [f.to_medium() for f in cfg.faults if f.domain == "medium"]
            if medium:
                from hil_sim.bus.control import Control

                with Control(cfg.channel) as ctl:
                    ctl.set_faults(medium)
        self._start_recorder()
        if timed:
            self._start_fault_timer(timed)      # joins the barrier before the first tick
        # Wall clock: the ECUs first, the plant once they are on the bus. The plant starts its
        # manoeuvre (time 0) when it starts; under load a Python ECU takes seconds to import,
        # so started together the pedal was pressed before the VCU ran (virtual clock: the
        # barrier starts everybody at tick 0, the order does not matter).
        order = PARTICIPANTS[1:] + PARTICIPANTS[:1] if self._wall_start_gate() else PARTICIPANTS
        for name in order:
            if name == "plant" and order[-1] == "plant":
                self._wait_ecus_on_bus()
            child = Child(name, self._child_argv(name), self.logs / f"{name}.log")
            self.children[name] = child
            child.start(env)

    def _wall_start_gate(self) -> bool:
        return self.cfg.clock == "wall" and self.cfg.interface == "hilsim"

    def _wait_ecus_on_bus(self, timeout_s: float = 60.0) -> None:
        """Wall clock: wait until the VCU and both MCUs are clients of the bus server."""
        from hil_sim.bus.control import Control

        want = {NODE_OF[n] for n in PARTICIPANTS if n != "plant"}
        deadline = time.monotonic() + timeout_s
        with Control(self.cfg.channel) as ctl:
            while time.monotonic() < deadline:
                nodes = {c.get("node") for c in ctl.stats()["clients"]}
                if want <= nodes:
                    return
                for name, child in self.children.items():
                    if not child.alive():
                        raise BenchFailure(f"process '{name}' exited at start (code {child.proc.returncode}); "
                                           f"last log lines:\n" + child.tail())
                time.sleep(0.05)
        raise BenchFailure(f"the ECUs did not join the bus within {timeout_s:g} s")

    def _timed_process_faults(self) -> list:
        """Process faults the virtual clock applies at their exact time (`ProcessFaultTimer`)."""
        if self.cfg.clock != "virtual" or self.cfg.interface != "hilsim":
            return []
        return [f for f in self.cfg.faults if f.domain == "process"]

    def _start_fault_timer(self, faults: list) -> None:
        import can

        from hil_sim.process_faults import ProcessFaultError, ProcessFaultTimer, task_slot_s
        from hil_sim.core.dbc import load_dbc

        def bus_factory():
            # a clocked participant that receives no frames (one filter on an ID nobody sends)
            return can.Bus(interface="hilsim", channel=self.cfg.channel, node="FAULTS", clocked=True,
                           can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])

        try:
            self.fault_timer = ProcessFaultTimer(faults, bus_factory, self._apply_process_fault,
                                                 slot_s=task_slot_s(load_dbc()))
        except ProcessFaultError as exc:
            raise BenchFailure(str(exc)) from None
        self.fault_timer.start()

    def _server_answers(self) -> bool:
        import can

        try:
            can.Bus(interface="hilsim", channel=self.cfg.channel, node="BENCH-PROBE",
                    connect_timeout_s=0.2).shutdown()
            return True
        except can.CanError:
            return False

    def _wait_for_socket(self, sock: Path, timeout_s: float = 10.0) -> None:
        import can

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.server.alive():
                raise BenchFailure(f"the bus server exited at start (code {self.server.proc.returncode}):\n"
                                   + self.server.tail())
            if Path(sock).exists():
                try:
                    bus = can.Bus(interface="hilsim", channel=self.cfg.channel, node="BENCH-PROBE")
                    bus.shutdown()
                    return
                except can.CanError:
                    pass
            time.sleep(0.02)
        raise BenchFailure(f"the bus server did not come up on channel {self.cfg.channel!r} within {timeout_s:g} s")

    def _start_recorder(self) -> None:
        import can

        from hil_sim.recording import Recorder, RecorderThread
        from hil_sim.core.dbc import load_dbc

        self.recorder = Recorder(self.out / "recording.mcap", load_dbc(), channel=self.cfg.channel, decode="deferred")
        self.recorder.write_meta(self._meta())
        kwargs = {}
        if self.cfg.interface == "hilsim":
            kwargs = dict(node="RECORDER", monitor=True, lossless=True)
        from hil_sim.core.busargs import parse_bus_kwargs

        kwargs.update(parse_bus_kwargs(self.cfg.bus_args))
        if self.cfg.interface != "hilsim":
            kwargs.setdefault("bitrate", self.cfg.bitrate)
        self.rec_bus = can.Bus(interface=self.cfg.interface, channel=self.cfg.channel, **kwargs)
        self.rec_thread = RecorderThread(self.rec_bus, self.recorder, self.rec_stop)
        self.rec_thread.on_side = self._on_side
        self.rec_thread.start()

    def _meta(self) -> dict:
        import platform

        versions = {"python": platform.python_version()}
        for mod in ("can", "cantools", "numpy", "scipy", "mcap", "casadi", "skfuzzy"):
            try:
                versions[mod] = __import__(mod).__version__
            except Exception:  # noqa: BLE001 - version probing only
                pass
        try:
            from importlib.metadata import version

            versions["eawd-hil-sim"] = version("eawd-hil-sim")
        except Exception:  # noqa: BLE001
            pass
        cal_path = Path(__file__).resolve().parents[1] / "ecu" / "data" / "calibration.toml"
        return {
            "scenario": self.cfg.scenario.to_dict(),
            "scenario_file": str(self.cfg.scenario_path),
            "controller": self.cfg.controller,
            "clock": self.cfg.clock,
            "pace": self.cfg.pace,
            "interface": self.cfg.interface,
            "channel": self.cfg.channel,
            "faults": [f.to_dict() for f in self.cfg.faults],
            "calibration": cal_path.read_text() if cal_path.exists() else None,
            "versions": versions,
            "command": sys.argv,
        }

    # ---------------------------------------------------------------- watch
    def _supervise(self) -> None:
        from hil_sim.progress import Progress
        from hil_sim.recording import TOPIC_TRUTH

        duration = self.cfg.scenario.duration_s
        deadline = time.monotonic() + self.cfg.timeout_s
        process_faults = [] if self.fault_timer is not None else \
            sorted((f for f in self.cfg.faults if f.domain == "process"), key=lambda f: f.start_s)
        pending = [(f.start_s, "start", f) for f in process_faults]
        pending += [(f.end_s, "end", f) for f in process_faults if f.kind == "pause" and not math.isinf(f.end_s)]
        pending.sort(key=lambda item: item[0])
        with Progress(duration, label=f"{self.cfg.scenario.name} [{self.cfg.controller}]",
                      enabled=not self.cfg.quiet) as progress:
            while not self.stop_event.is_set():
                self.sim_time_s = self.rec_thread.sim_time_s
                # the run starts with the plant's first truth record (its time 0): on the wall
                # clock the bus time runs from the server's start, so the first nonzero bus time
                # (the recorder's own connection event) counted the plant's start-up as run time
                if self.t_run_start is None and self.rec_thread.side.get(TOPIC_TRUTH, 0) > 0:
                    self.t_run_start = time.monotonic() - 0.05   # polled every 50 ms
                progress.update(self.sim_time_s)
                while self.injected:
                    f = self.injected.pop(0)
                    pending.append((f.start_s, "start", f))
                    if f.kind == "pause" and not math.isinf(f.end_s):
                        pending.append((f.end_s, "end", f))
                    pending.sort(key=lambda item: item[0])
                while pending and self.sim_time_s >= pending[0][0]:
                    _, phase, fault = pending.pop(0)
                    self._apply_process_fault(fault, phase)
                plant = self.children["plant"]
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
                for name, child in self.children.items():
                    if name != "plant" and not child.alive() and not child.expected_exit:
                        raise BenchFailure(f"process '{name}' died unexpectedly (exit {child.proc.returncode}) at "
                                           f"t = {self.sim_time_s:.2f} s; last log lines:\n" + child.tail())
                if self.server is not None and not self.server.alive():
                    raise BenchFailure("the bus server died unexpectedly; last log lines:\n" + self.server.tail())
                if self.rec_thread.error:
                    raise BenchFailure(f"the recorder failed: {self.rec_thread.error}")
                if self.fault_timer is not None and self.fault_timer.error:
                    raise BenchFailure(f"a process fault failed: {self.fault_timer.error}")
                if time.monotonic() > deadline:
                    raise BenchFailure(f"timeout: the run did not finish within {self.cfg.timeout_s:g} s wall time "
                                       f"(simulation reached {self.sim_time_s:.2f} s of {duration:g} s)")
                time.sleep(0.05)
            progress.update(self.rec_thread.sim_time_s)
        self._check_fault_timer(duration)

    def _check_fault_timer(self, duration_s: float) -> None:
        """After a completed run: every timed process fault inside the run was applied."""
        timer = self.fault_timer
        if timer is None or self.stop_reason:
            return
        if timer.error:
            raise BenchFailure(f"a process fault failed: {timer.error}")
        due = [f for f in timer.faults if f.start_s <= duration_s]
        if len(timer.applied) < len(due):
            missed = ", ".join(f.format() for f in due[len(timer.applied):])
            why = f" ({timer.bus_error})" if timer.bus_error else ""
            raise BenchFailure(f"process fault(s) not applied: {missed}{why}")

    def _on_side(self, topic: str, t_s, payload) -> None:
        """Recorder thread: process faults that `hil-sim inject` published on ``/faults``."""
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
            if self.cfg.clock == "virtual":
                try:
                    check_virtual_clock_faults([spec])
                except ProcessFaultError as exc:     # a pause would hold the virtual clock
                    self.recorder.write_side("/events", t_s, {"kind": "fault_rejected", "fault": spec.to_dict(),
                                                              "reason": str(exc), "t_s": t_s})
                    continue
            self.injected.append(spec)

    def _apply_process_fault(self, fault, phase: str, t_s: float | None = None) -> None:
        """Apply a process fault now; ``t_s``: its simulation time when known exactly (the
        virtual-clock timer), else the time the supervisor saw. Returns when a killed
        process has exited."""
        child = self.children.get(fault.target)
        if child is None or self.stopping:
            return
        t_s = self.sim_time_s if t_s is None else t_s
        event = {"kind": "fault", "fault": fault.to_dict(), "phase": phase, "t_s": t_s}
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
            child.start(self._env())
            child.expected_exit = child.restarting = False   # only now: the watch loop must not see the old one die
            if self.fault_timer is not None and threading.current_thread() is self.fault_timer:
                self._wait_clocked(child)       # hold the barrier until the new process has joined
        self.recorder.write_side("/events", t_s, event)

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

    # ----------------------------------------------------------------- stop
    def _stop_all(self) -> None:
        # The fault timer first (no fault may fire while the bench stops: with the ECUs gone
        # it would be the only participant left and the clock would race to its faults),
        # then the ECUs (the plant has normally exited), the server, the recorder.
        self.stopping = True
        if self.fault_timer is not None:
            self.fault_timer.cancel()
        for child in self.children.values():
            child.signal(signal.SIGTERM)
            child.signal(signal.SIGCONT)
        t_end = time.monotonic() + 1.0
        for child in self.children.values():
            if child.proc is not None:
                try:
                    child.proc.wait(max(0.05, t_end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    child.signal(signal.SIGKILL)
            child.stop(0.2)
        if self.fault_timer is not None:
            self.fault_timer.release()          # the processes it restarted are gone
        if self.rec_thread is not None:
            self.rec_thread.drain(timeout_s=0.5)
            self.rec_stop.set()
            self.rec_thread.join(1.0)
            try:
                self.rec_bus.shutdown()
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        if self.server is not None:
            self.server.stop(0.5)
        if self.recorder is not None:
            self.recorder.close()

    # --------------------------------------------------------------- report
    def _finish(self, wall_s: float, failure: str | None, run_wall_s: float | None = None) -> dict:
        from hil_sim.metrics import check_pass, compute_metrics
        from hil_sim.recording import RecordingError, read_recording

        sc = self.cfg.scenario
        summary = {
            "scenario": sc.name,
            "controller": self.cfg.controller,
            "clock": self.cfg.clock,
            "sim_time_s": None,
            "wall_time_s": round(run_wall_s if run_wall_s else wall_s, 3),
            "startup_s": round(wall_s - run_wall_s, 3) if run_wall_s else None,
            "total_wall_s": round(wall_s, 3),
            # CPU seconds of the bus server, plant and ECU processes (start-up included) and of
            # this process (recorder, supervision): a load-independent cost figure
            "cpu_processes_s": round(self.cpu_children_s, 3),
            "cpu_recorder_s": round(self.cpu_bench_s, 3),
            "realtime_factor": None,
            "completed": False,
            "passed": False,
            "faults": [f.format() for f in self.cfg.faults],
            "out_dir": str(self.out),
            "recording": str(self.out / "recording.mcap"),
            "failure": failure,
            "stopped": self.stop_reason,
        }
        metrics = {}
        rows = []
        try:
            rec = read_recording(self.out / "recording.mcap")
            metrics = compute_metrics(rec, sc)
            sim_t = metrics.get("sim_time_s") or rec.sim_time_s
            summary["sim_time_s"] = round(sim_t, 4) if sim_t else sim_t
            if sim_t and summary["wall_time_s"] > 0:
                # simulated time over the wall time of the simulation itself (first tick to
                # the plant's end); start-up and reporting are in startup_s / total_wall_s
                summary["realtime_factor"] = round(sim_t / summary["wall_time_s"], 2)
            summary["task_timing"] = _task_timing(rec.events)
            passed, rows = check_pass(metrics, sc.pass_criteria)
            summary["completed"] = bool(metrics.get("completed"))
            summary["passed"] = bool(passed) and failure is None and self.stop_reason is None
            if self.cfg.plots:
                from hil_sim.plots import make_plots

                summary["plots"] = [str(p) for p in make_plots(rec, self.out)]
        except RecordingError as exc:
            summary["failure"] = summary["failure"] or f"recording unreadable: {exc}"
        summary.update({k: v for k, v in metrics.items() if k not in summary})
        summary["criteria"] = rows
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2, default=json_default) + "\n")
        return summary


def _task_timing(events) -> dict:
    """Per ECU task: runs, p99 execution time, start jitter, deadline misses (from the
    ``task_stats`` events the ECUs publish when they stop)."""
    out = {}
    for e in events:
        if e.get("kind") != "task_stats" or not isinstance(e.get("tasks"), dict):
            continue
        for name, st in e["tasks"].items():
            def ms(v):
                return None if v is None or v != v else round(v * 1e3, 3)

            out[f"{e.get('node')}.{name}"] = {
                "runs": st.get("runs"), "p99_ms": ms(st.get("p99_s")), "max_ms": ms(st.get("max_s")),
                "cpu_p99_ms": ms(st.get("cpu_p99_s")), "jitter_p99_ms": ms(st.get("jitter_p99_s")),
                "deadline_misses": st.get("deadline_misses"), "skipped": st.get("skipped")}
    return out
