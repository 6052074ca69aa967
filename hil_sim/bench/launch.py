"""Launching the bench and taking it down again: the bus server (hilsim only), the
recorder (in this process, a lossless monitor client), the virtual-clock process-fault
timer, and the plant, VCU and MCU processes, each with its log file in ``<out>/logs``.
"""
from __future__ import annotations

import functools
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
from typing import Callable

from hil_sim.core.childenv import PACKAGE_ROOT as ROOT, child_env
from hil_sim.core.config import to_builtins
from plant.setup import write_setup

PARTICIPANTS = ("plant", "vcu", "mcu-front", "mcu-rear")
END_MARGIN_S = 0.05   # the virtual clock stops here after the manoeuvre: a deterministic trace end
PARTICIPANT_TIMEOUT_S = 45.0     # the server's per-tick limit on the virtual clock: a restart may come (default 10)
STOP_FAST_WAIT_S = 0.5          # a stop by signal: how long the processes get to exit after SIGTERM
# the run's end: how long the ECUs get to publish their task_stats / process_stop and exit after
# SIGTERM (milliseconds normally; on a loaded 2-core machine 1 s was not always enough, and the
# SIGKILL then lost an ECU's task statistics from the recording)
STOP_WAIT_S = 5.0
# wall clock: every node up within this of the launch (`Launch._wait_until_up`); a VCU took 40.4 s
# to come up beside a pytest run on the 2 loaded cores, so 60 s was tight
START_TIMEOUT_S = 120.0
# wall clock: the gate opens this long after the last node came up. A test run (dlc-high-mu, load 6)
# that started the moment the last one was up had every ECU's frames 33-50 ms apart in the plant's
# first 10 ms (the processes' first second after their imports): DTCs at the run's start
START_SETTLE_S = 1.0
PLANT_SETUP_FILE = "plant_setup.json"   # the plant's part of the scenario, in the run folder
NODE_OF = {"plant": "PLANT", "vcu": "VCU", "mcu-front": "MCU_F", "mcu-rear": "MCU_R"}


@functools.lru_cache(maxsize=1)
def package_versions() -> dict:
    """Python's and the main packages' versions (for ``/bench/meta``), read once per process."""
    import platform

    from importlib.metadata import PackageNotFoundError, version

    versions = {"python": platform.python_version()}
    # from the installed distributions' metadata: importing casadi, scipy, skfuzzy here
    # only for their versions cost seconds at start and again at exit (module teardown)
    for key, dist in (("can", "python-can"), ("cantools", "cantools"), ("numpy", "numpy"),
                      ("scipy", "scipy"), ("mcap", "mcap"), ("casadi", "casadi"),
                      ("skfuzzy", "scikit-fuzzy"), ("eawd-hil-sim", "eawd-hil-sim")):
        try:
            versions[key] = version(dist)
        except (PackageNotFoundError, ValueError):
            pass
    return versions


class BenchFailure(RuntimeError):
    """The bench itself failed (a process died, the bus went away, a timeout)."""


def _die_with_parent() -> None:
    """Child side of fork (Linux): get SIGTERM when the bench process dies, even by SIGKILL,
    so that no bus server or ECU outlives a bench that was killed."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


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

    def start(self, env: dict, extra_argv=(), pass_fds=()) -> None:
        """Start the process; ``extra_argv``/``pass_fds`` for this start only (a restart after
        a fault starts it without them)."""
        prof_dir = env.get("HILSIM_PROFILE_DIR")    # developer aid: cProfile every child
        if prof_dir and self.argv[1] == "-m" and "cProfile" not in self.argv:
            Path(prof_dir).mkdir(parents=True, exist_ok=True)      # cProfile writes it at exit
            self.argv = self.argv[:1] + ["-m", "cProfile", "-o", str(Path(prof_dir) / f"{self.name}.prof"), "-m"] + \
                self.argv[2:]
        self.log_file = open(self.log_path, "ab", buffering=0)
        argv = list(self.argv) + list(extra_argv)
        self.log_file.write(f"--- start: {' '.join(argv)}\n".encode())
        self.proc = subprocess.Popen(argv, pass_fds=tuple(pass_fds), stdout=self.log_file, stderr=subprocess.STDOUT,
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


class Launch:
    """What one bench run starts, in order (`start`), and stops again (`stop`).
    ``participants``: the processes (`child_argv` names), each a clocked participant
    on the virtual clock (`hil_sim.restbus` runs another set)."""

    participants: tuple = PARTICIPANTS

    def __init__(self, cfg):
        self.cfg = cfg
        self.out = Path(cfg.out_dir)
        self.logs = self.out / "logs"
        self.children: dict[str, Child] = {}
        self.server: Child | None = None
        self.recorder = None
        self.rec_bus = None
        self.rec_stop = threading.Event()
        self.rec_thread = None
        self.fault_timer = None                    # virtual clock: kill/restart at their exact time
        self.stop_event = None                     # set by the supervisor: a stop ends the start wait
        self.nodes_seen: dict[str, float] = {}     # wall clock: ECU -> when the recorder saw its first frame
        self.plant_ready = False                   # wall clock: the plant said ready at its gate
        self.t_plant_ready: float | None = None    # ... when (monotonic)
        self.t_launch: float | None = None         # when the participants were started (monotonic)
        self.t_start_gate: float | None = None     # wall clock: when the gate opened (monotonic)
        self.t_run_origin: float | None = None     # wall clock: the run's start, no later than the plant's
                                                   # time 0 (monotonic, taken just before GO; `restart_argv`)
        self.fault_origin_bus_s: float | None = None   # wall clock, hilsim: the vehicle's time 0 on the bus
                                                   # line, the bus server's latest ``fault_origin`` event
        self._gate = None
        self._recorder_sender_of = None            # wall clock: the recorder's sender_of, unwrapped
        self._last_frame_t_s = 0.0                 # wall clock: bus time of the latest frame recorded

    # ------------------------------------------------------------------ argv
    def env(self) -> dict:
        env = child_env()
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

    def child_argv(self, name: str) -> list:
        cfg, sc = self.cfg, self.cfg.scenario
        py = [sys.executable, "-m"]
        common = self._bus_argv() + ["--clock", cfg.clock]
        if name != "plant" and cfg.clock == "virtual":
            # the run ends for the ECUs at the plant's last step, in the same tick: nobody
            # outlives the plant and logs its silence as lost communication (a clean run
            # stores no DTC); on the wall clock the supervisor stops them
            common += ["--until", repr(cfg.scenario.duration_s)]
        elif name != "plant":
            # wall clock: the ECUs start before the plant and outlive it; their run is the
            # manoeuvre's duration from the vehicle's first frame, and they monitor only within
            # it (ecu.common.diagnostics.RunWindow): a clean run stores no DTC here either
            common += ["--run-duration", repr(cfg.scenario.duration_s)]
        if name == "plant":          # the plant's part of the scenario, written by write_plant_setup()
            argv = py + ["plant", "--setup", str(self.out / PLANT_SETUP_FILE)] + common
            for f in cfg.faults:
                if f.domain == "plant":
                    argv += ["--fault", f.text or f.format()]
            return argv
        if name == "vcu":            # the scenario's [ecu] table, whole
            return py + ["ecu.vcu"] + common + ["--scenario-ecu", json.dumps(to_builtins(sc.ecu))]
        axle = "front" if name == "mcu-front" else "rear"
        return py + ["ecu.mcu", "--axle", axle] + common

    def restart_argv(self, name: str) -> list:
        """What a restart of ``name`` (a process fault, both bench modes) adds to its `child_argv`.
        Wall clock, an ECU, the run under way: the run's start (``--run-start-monotonic``, the
        bench's `t_run_origin`), so that the new process's window (its ``--run-duration``,
        ecu.common.diagnostics.RunWindow) ends where the run's does, not that long after its
        restart, past the plant's end. Nothing on the virtual clock (the ECUs' ``--until`` is
        the run's end on the bus's clock already) nor before the run began (the new process
        finds the vehicle's first frame as the first one does)."""
        if name == "plant" or self.cfg.clock != "wall" or self.t_run_origin is None:
            return []
        return ["--run-start-monotonic", repr(self.t_run_origin)]

    def bus_time_s(self) -> float | None:
        """The recording's (bus) time now: the hilsim recorder connection's clock (None: another
        interface, or no recorder yet)."""
        now_s = getattr(self.rec_bus, "now_s", None) if self.cfg.interface == "hilsim" else None
        return None if now_s is None else now_s()

    def take_fault_origin(self, event: dict) -> None:
        """The bus server's ``fault_origin`` event (the recorder thread passes it on): the
        vehicle's time 0 on the bus line, as the server found it from the plant's first truth
        records; its latest estimate is the one the recording's checks use
        (`hil_sim.recording.vehicle_origin_s`)."""
        origin = event.get("origin_s")
        if isinstance(origin, (int, float)) and math.isfinite(origin):
            self.fault_origin_bus_s = float(origin)

    def vehicle_time_s(self) -> float | None:
        """Wall clock: the vehicle's time now, what process fault times count from: on the bus
        line from the bus server's ``fault_origin`` (the plant's time 0, the zero its medium
        faults and the recording's checks count from) once it sent one; before that (or
        without a hilsim server) seconds since the start gate opened (`t_run_origin`, taken
        just before GO: earlier than the plant's time 0 by its wake-up); None before it opened."""
        if self.fault_origin_bus_s is not None:
            now_s = self.bus_time_s()
            if now_s is not None:
                return now_s - self.fault_origin_bus_s
        return None if self.t_run_origin is None else time.monotonic() - self.t_run_origin

    def write_plant_setup(self) -> None:
        """The plant's part of the scenario into the run folder (the plant process reads it)."""
        write_setup(self.cfg.scenario.plant_setup(), self.out / PLANT_SETUP_FILE)

    def _wait_recorder_caught_up(self, timeout_s: float = 10.0) -> None:
        """hilsim: wait until the recorder has taken every frame the server delivered to it.
        The ECUs leave with the plant (``--until``), so nothing else holds the bench open
        while a loaded recorder thread is still behind the bus."""
        if self.cfg.interface != "hilsim" or self.server is None or not self.server.alive():
            return
        from hil_sim.bus.control import Control

        deadline = time.monotonic() + timeout_s
        try:
            with Control(self.cfg.channel, connect_timeout_s=0.5) as ctl:
                while time.monotonic() < deadline:
                    st = ctl.stats()
                    rec = [c for c in st.get("clients", []) if c.get("node") == "RECORDER"]
                    if not rec or (not st.get("pending_frames") and not rec[0].get("queued")
                                   and self.rec_thread.frames >= rec[0].get("rx_frames", 0)):
                        return
                    time.sleep(0.02)
        except Exception:  # noqa: BLE001 - best effort; the drain still runs
            return

    def uses_fault_timer(self) -> bool:
        """Virtual clock on the hilsim bus: process faults, given or sent while the bench runs,
        act at their exact time through a clocked participant (`ProcessFaultTimer`)."""
        return self.cfg.clock == "virtual" and self.cfg.interface == "hilsim"

    def timed_process_faults(self) -> list:
        """Process faults the virtual clock applies at their exact time (`ProcessFaultTimer`)."""
        if not self.uses_fault_timer():
            return []
        return [f for f in self.cfg.faults if f.domain == "process"]

    # ----------------------------------------------------------------- start
    def start(self, apply_fault: Callable, on_side: Callable) -> None:
        """Server (with its medium faults), recorder, fault timer, then the participants.
        ``apply_fault(fault, phase, t_s)``: what the fault timer calls; ``on_side(topic,
        t_s, payload)``: every side-channel record the recorder sees."""
        env = self.env()
        cfg = self.cfg
        timed = self.timed_process_faults()      # empty unless virtual clock on hilsim
        if cfg.interface == "hilsim":
            from hil_sim.bus.paths import socket_path_for

            sock = socket_path_for(cfg.channel)
            if self._server_answers():
                raise BenchFailure(f"channel {cfg.channel!r} is in use: a hilsim bus server (another bench?) "
                                   f"is already running on it; choose another with -c")
            argv = [sys.executable, "-m", "hil_sim", "bus", "-c", cfg.channel,
                    "--bitrate", str(cfg.bitrate), "--clock", cfg.clock,
                    "--expect-participants", str(len(self.participants) + (1 if self.uses_fault_timer() else 0)),
                    "--end", repr(cfg.scenario.duration_s + END_MARGIN_S)]
            if self.uses_fault_timer():    # the timer holds a tick while a restarted process boots
                argv += ["--participant-timeout", repr(PARTICIPANT_TIMEOUT_S)]
            if cfg.pace:
                argv += ["--pace", str(cfg.pace)]
            if self.wall_start_gate():     # medium fault times are the vehicle's, as on the virtual clock
                argv += ["--fault-origin", "plant"]
            self.server = Child("bus", argv, self.logs / "bus.log")
            self.server.start(env)
            self._wait_for_socket(sock)
            medium = [f.to_medium() for f in cfg.faults if f.domain == "medium"]
            if medium:
                from hil_sim.bus.control import Control

                with Control(cfg.channel) as ctl:
                    ctl.set_faults(medium)
        self._start_recorder(on_side)
        if self.uses_fault_timer():
            self._start_fault_timer(timed, apply_fault)      # joins the barrier before the first tick
        # Wall clock: every process at once, the plant behind the start gate (`wall_start_gate`):
        # its time 0 comes when every node is up (virtual clock: the server's barrier starts
        # everybody at tick 0)
        gate = self.wall_start_gate()
        self.t_launch = time.monotonic()
        for name in self.start_order():
            child = Child(name, self.child_argv(name), self.logs / f"{name}.log")
            self.children[name] = child
            if gate and name == "plant":
                self._start_gated(child, env)
            else:
                child.start(env)
        if gate:
            self._open_start_gate()

    def start_order(self) -> list[str]:
        """The participants in start order (`hil_sim.inprocess` spawns its tasks in it): all at
        once on either clock, the wall clock's start gate holding the plant's time 0."""
        return list(self.participants)

    def wall_start_gate(self) -> bool:
        """The wall clock's start barrier applies: a plant among the participants (any interface).
        Every process starts at once, the plant with ``--start-gate`` (`_start_gated`); its time 0
        comes when every node is up (`_open_start_gate`)."""
        return self.cfg.clock == "wall" and "plant" in self.participants

    def _start_gated(self, child: Child, env: dict) -> None:
        """Start the plant with ``--start-gate READY,GO`` (hil_sim.core.start_gate): it says
        ready once built and on the bus, and starts its time 0 on GO. A restart (a fault)
        starts it without the gate (`Child.start` keeps no extra arguments)."""
        r_ready, w_ready = os.pipe()
        r_go, w_go = os.pipe()
        try:
            child.start(env, extra_argv=["--start-gate", f"{w_ready},{r_go}"], pass_fds=(w_ready, r_go))
        except BaseException:
            os.close(r_ready)
            os.close(w_go)
            raise
        finally:
            os.close(w_ready)
            os.close(r_go)
        self._gate = (r_ready, w_go)

    def start_waiting(self) -> list[str]:
        """The nodes the start still waits for: each ECU until its frames are on the bus (the
        recorder saw one of the messages the DBC has it send: any interface), the plant until
        it said ready."""
        waiting = [node for node in self._gate_ecus() if node not in self.nodes_seen]
        if not self.plant_ready:
            waiting.append("PLANT")
        return waiting

    def _gate_ecus(self) -> list[str]:
        """The ECU nodes (DBC names) the start gate waits for, in participant order."""
        return [NODE_OF[n] for n in self.participants if n != "plant" and n in NODE_OF]

    def start_late(self, timeout_s: float) -> str:
        """The start timeout's one line: the nodes not up within ``timeout_s`` of the launch, each
        with the rule it failed (an ECU: no frame of a message the DBC has it send; the plant: no
        ready at its start gate)."""
        waiting = self.start_waiting()
        ecus = [n for n in waiting if n != "PLANT"]
        rules = []
        if ecus:
            rules.append(f"no frame from {', '.join(ecus)} (a message the DBC has {'it' if len(ecus) == 1 else 'each'} "
                         "send) on the bus")
        if "PLANT" in waiting:
            rules.append("the plant did not say ready at its start gate (built and on the bus)")
        return f"start: {', '.join(waiting)} not up within {timeout_s:g} s of the launch: {'; '.join(rules)}"

    def _open_start_gate(self) -> None:
        """Wait until every node is up (`_wait_until_up`), then let the plant start (its time 0,
        `_let_plant_go`); the gate's pipe ends are closed either way (the plant sees GO closed
        without a byte when the run does not start)."""
        r_ready, w_go = self._gate
        try:
            if self._wait_until_up(r_ready):
                self._let_plant_go(w_go)
        finally:
            os.close(r_ready)
            os.close(w_go)
            self._gate = None

    def _wait_until_up(self, r_ready: int) -> bool:
        """Poll until every node is up (`start_waiting`) and ``START_SETTLE_S`` has passed since the
        last came up (the last processes' first second). False: a stop (signal). A process that
        exits meanwhile, or the start timeout (``--start-timeout``, counted from the launch like
        the nodes' up times) without every node up: `BenchFailure` naming the node(s)."""
        timeout_s = float(self.cfg.start_timeout_s or START_TIMEOUT_S)
        deadline = self.t_launch + timeout_s
        while True:
            if not self.plant_ready and self._plant_said_ready(r_ready):
                self.t_plant_ready = time.monotonic()
            if not self.start_waiting() and \
                    time.monotonic() >= max(self.t_plant_ready, *self.nodes_seen.values()) + START_SETTLE_S:
                return True
            self._check_alive_at_start()
            if self.stop_event is not None and self.stop_event.is_set():
                return False                # a signal: the supervisor stops (the plant sees GO closed)
            if time.monotonic() > deadline:
                raise BenchFailure(self.start_late(timeout_s))
            time.sleep(0.02)

    def _check_alive_at_start(self) -> None:
        """`BenchFailure` naming a process that exited before the run began, with its last log lines."""
        for name, child in self.children.items():
            if not child.alive():
                raise BenchFailure(f"process '{name}' exited at start (code {child.proc.returncode}) "
                                   f"before the run began; last log lines:\n" + child.tail())

    def _plant_said_ready(self, r_ready: int) -> bool:
        """The plant's ready byte, if it is there (a read of b"": it exited, `_wait_until_up` says)."""
        import select

        if not select.select([r_ready], [], [], 0.0)[0]:
            return False
        self.plant_ready = os.read(r_ready, 1) == b"r"
        return self.plant_ready

    def _let_plant_go(self, w_go: int) -> None:
        """Open the gate (the plant's time 0), record when each node was up and when the gate opened
        (a ``start_gate`` event, seconds since the launch), and give the recorder its own
        ``sender_of`` back. A plant that exited since it said ready (its end of the pipe closed):
        `BenchFailure` naming it, as a process that exits during the wait."""
        t_origin = time.monotonic()          # before GO: the plant's time 0 is no earlier
        try:
            os.write(w_go, b"g")
        except BrokenPipeError:
            plant = self.children.get("plant")
            if plant is not None and plant.proc is not None:
                try:
                    plant.proc.wait(1.0)            # closed its end: it is exiting
                except subprocess.TimeoutExpired:
                    pass
            self._check_alive_at_start()
            raise BenchFailure("start: the plant closed its start gate (GO) before the run began") from None
        self.t_start_gate = time.monotonic()
        self.t_run_origin = t_origin
        t0 = self.t_launch
        up = {node: round(t - t0, 3) for node, t in self.nodes_seen.items()}
        up["PLANT"] = round(self.t_plant_ready - t0, 3)
        # on the recording's time line: the latest frame's bus time (the ECUs' events carry their
        # own clocks' times)
        t_bus = self._last_frame_t_s
        self.recorder.write_side("/events", t_bus, {"kind": "start_gate", "t_s": t_bus, "up_s": up,
                                                    "go_s": round(self.t_start_gate - t0, 3)})
        # every node seen: the recorder's own sender_of again, from its next round
        # (`RecorderThread._pump`), not a wrapper call per frame for the whole run
        self.rec_thread.sender_of = self._recorder_sender_of

    def _see_senders(self, sender_of: Callable) -> Callable:
        """The recorder's ``sender_of``, noting which ECUs the bus has carried frames from (by
        the DBC senders of the frame IDs: any interface) until every one was seen."""
        from hil_sim.core.dbc import load_dbc

        want = set(self._gate_ecus())
        node_of_id = {m.frame_id: node for m in load_dbc().messages for node in (m.senders or ()) if node in want}
        seen = self.nodes_seen

        def sender(msg):
            self._last_frame_t_s = msg.timestamp
            if len(seen) < len(want):
                node = node_of_id.get(msg.arbitration_id)
                if node is not None and node not in seen:
                    seen[node] = time.monotonic()
            return sender_of(msg)

        return sender

    def _start_fault_timer(self, faults: list, apply_fault: Callable) -> None:
        import can

        from hil_sim.process_faults import ProcessFaultError, ProcessFaultTimer, task_slot_s
        from hil_sim.core.dbc import load_dbc

        def bus_factory():
            # a clocked participant that receives no frames (one filter on an ID nobody sends)
            return can.Bus(interface="hilsim", channel=self.cfg.channel, node="FAULTS", clocked=True,
                           can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])

        try:
            self.fault_timer = ProcessFaultTimer(faults, bus_factory, apply_fault,
                                                 slot_s=task_slot_s(load_dbc()))
        except ProcessFaultError as exc:
            raise BenchFailure(str(exc)) from None
        self.fault_timer.start()

    def _server_answers(self) -> bool:
        import can

        # one attempt, no wait: a server that answers has its socket file, and a bench on the
        # same channel is kept out by the channel claim before this (the 0.2 s the client would
        # wait for a socket to appear was every run's start-up)
        try:
            can.Bus(interface="hilsim", channel=self.cfg.channel, node="BENCH-PROBE",
                    connect_timeout_s=0.0).shutdown()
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

    def _start_recorder(self, on_side: Callable) -> None:
        import can

        from hil_sim.recording import Recorder, RecorderThread
        from hil_sim.core.dbc import load_dbc

        self.recorder = Recorder(self.out / "recording.mcap", load_dbc(), channel=self.cfg.channel, decode="deferred",
                                 keep=True)        # scored from its own copy (hil_sim/recording/kept.py)
        self.recorder.write_meta(self.meta())
        kwargs = {}
        if self.cfg.interface == "hilsim":
            kwargs = dict(node="RECORDER", monitor=True, lossless=True)
        from hil_sim.core.busargs import parse_bus_kwargs

        kwargs.update(parse_bus_kwargs(self.cfg.bus_args))
        if self.cfg.interface != "hilsim":
            kwargs.setdefault("bitrate", self.cfg.bitrate)
        self.rec_bus = can.Bus(interface=self.cfg.interface, channel=self.cfg.channel, **kwargs)
        self.rec_thread = RecorderThread(self.rec_bus, self.recorder, self.rec_stop)
        if self.wall_start_gate():
            self._recorder_sender_of = self.rec_thread.sender_of      # back once the gate opens
            self.rec_thread.sender_of = self._see_senders(self._recorder_sender_of)
        self.rec_thread.on_side = on_side
        self.rec_thread.start()

    def meta(self) -> dict:
        """The ``/bench/meta`` record: scenario, calibration, versions, command line."""
        versions = package_versions()
        cal_path = ROOT / "ecu" / "data" / "calibration.toml"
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
            "versions": dict(versions),
            "command": sys.argv,
        }

    # ------------------------------------------------------------------ stop
    def stop(self, fast: bool = False) -> None:
        """The fault timer first (no fault may fire while the bench stops: with the ECUs gone
        it would be the only participant left and the clock would race to its faults),
        then the ECUs (the plant has normally exited), the server, the recorder.
        ``fast`` (a signal): the recorder closes without writing the deferred decoded
        topics (the reader decodes the raw frames), so the stop takes no longer after a
        long run than after a short one."""
        if self.fault_timer is not None:
            self.fault_timer.cancel()
        for child in self.children.values():
            child.signal(signal.SIGTERM)
            child.signal(signal.SIGCONT)
        # a signal: the processes have said goodbye to the bus within a few ms of SIGTERM;
        # what follows is their interpreter's teardown, which a stop by signal does not wait for
        t_end = time.monotonic() + (STOP_FAST_WAIT_S if fast else STOP_WAIT_S)
        for child in self.children.values():
            if child.proc is not None:
                try:
                    child.proc.wait(max(0.05, t_end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    child.signal(signal.SIGKILL)
            child.stop(0.05 if fast else 0.2)
        if self.fault_timer is not None:
            self.fault_timer.release()          # the processes it restarted are gone
        if self.rec_thread is not None:
            self._wait_recorder_caught_up()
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
            self.recorder.close(decode_deferred=not fast)
