"""The in-process lockstep bench: bus, clock, plant, VCU, both MCUs and the recorder in one OS process.

`InProcessBench` is the bench (`hil_sim.bench.supervise.Bench`: the same configuration,
recorder, process faults, summary) with its launch (`InProcessLaunch`, a
`hil_sim.bench.launch.Launch`) replaced: the processes become tasks of one `LocalServer`
(hil_sim/bus/local.py) running in one thread: each node runs its own ``main(argv)`` with
the argument list the process bench gives it (`Launch.child_argv`), in the environment
it gives it (``HILSIM_RUN_DIR``: the ECUs' NVM files), on the ordinary
``hilsim`` python-can client over an in-process link; the server's medium model, virtual
clock, arbitration and faults are the process bench's code. Nothing of a node's logic is
copied and nothing in a node knows the mode, so a run gives the same frames, timestamps,
``/plant/truth`` and metrics as the 5-process bench (tests/bench/test_inprocess.py).
Outside clients (hil-sim dump / inject, python-can tools) attach to the same Unix socket.
The recorder is a lossless monitor on an in-process link whose frames go from the link's
structured lane straight to the MCAP writer (`HilSimBus.set_frame_sink`).

Process faults: ``kill`` drops the task's connections and never runs it again (its state
is gone); ``restart`` then runs the node's main afresh, so its state is rebuilt as a new
process's. Stopping delivers SIGTERM to each node through its own handler
(hil_sim/core/signals.py), so the ECUs publish their ``task_stats`` as processes do.

Python API (campaigns, the ``hil_bench`` fixture): `hil_sim.campaign.runs.run_bench` runs
this bench by default (``processes=True``: the 5-process bench).
"""
from __future__ import annotations

import importlib
import logging
import signal
import threading
import time
from pathlib import Path

from hil_sim.bench.launch import (END_MARGIN_S, NODE_OF, PARTICIPANT_TIMEOUT_S, BenchFailure,
                                  Launch)
from hil_sim.bench.supervise import RESTART_JOIN_TIMEOUT_S, Bench

LOG = logging.getLogger("hil_sim.inprocess")
STOP_WAIT_S = 2.0          # wall time the nodes get to stop on SIGTERM before they are killed


class _TaskLogs(logging.Handler):
    """Routes every log record to the log file of the task it comes from (``logs/<name>.log``,
    the process bench's files), or to ``logs/bench.log``."""

    def __init__(self, logs: Path, server) -> None:
        super().__init__(logging.INFO)
        self.logs = logs
        self.server = server
        self.files: dict[str, object] = {}
        self.formats: dict[str, logging.Formatter] = {}

    def _file(self, name: str):
        f = self.files.get(name)
        if f is None:
            f = self.files[name] = open(self.logs / f"{name}.log", "a", buffering=1)
            node = NODE_OF.get(name, name.upper())
            self.formats[name] = logging.Formatter(f"%(asctime)s {node} %(levelname)s %(message)s")
        return f

    def emit(self, record: logging.LogRecord) -> None:
        import greenlet

        task = self.server.task_of(greenlet.getcurrent()) if self.server is not None else None
        name = task.name if task is not None else "bench"
        try:
            f = self._file(name)
            f.write(self.formats[name].format(record) + "\n")
        except Exception:  # noqa: BLE001 - logging never stops the bench
            self.handleError(record)

    def close(self) -> None:
        for f in self.files.values():
            f.close()
        self.files.clear()
        super().close()


def _node_main(argv: list[str]):
    """``[python, -m, module, args...]`` -> the function the module's process runs, bound to args."""
    module = argv[2]
    main = importlib.import_module(f"{module}.process").main
    args = list(argv[3:])
    return lambda: main(args)


class InProcessLaunch(Launch):
    """What an in-process bench starts (`start`) and stops (`stop`): one `LocalServer` in a
    thread of this process, the recorder on an in-process link pumped by the server's loop,
    the fault timer and the four nodes as the loop's tasks."""

    def __init__(self, cfg):
        super().__init__(cfg)
        self.local = None              # the LocalServer (Launch.server is a Child there)
        self.tasks: dict = {}          # participant name -> HostedTask
        self.expected_exit: set[str] = set()
        self.restarting: set[str] = set()
        self.stopping = False
        self._log_handler = None
        self._old_level = None
        self._old_env: dict[str, str | None] = {}
        self._old_numba_host: bool | None = None
        self._pump_recorder = None

    # ------------------------------------------------------------------ start
    def start(self, apply_fault, on_side) -> None:
        from hil_sim.bus.local import LocalServer
        from hil_sim.bus.server import BusServerError

        cfg = self.cfg
        if cfg.interface != "hilsim" or cfg.clock != "virtual":
            raise BenchFailure("the in-process bench runs on the hilsim virtual clock only")
        if self._server_answers():
            raise BenchFailure(f"channel {cfg.channel!r} is in use: a hilsim bus server (another bench?) "
                               f"is already running on it; choose another with -c")
        timed = self.timed_process_faults()
        use_timer = self.uses_fault_timer()     # as the process bench: process faults at their exact time
        try:
            self.local = LocalServer(
                channel=cfg.channel, bitrate=cfg.bitrate, clock="virtual", pace=cfg.pace,
                participant_timeout_s=PARTICIPANT_TIMEOUT_S if use_timer else 10.0,
                expect_participants=len(self.participants) + (1 if use_timer else 0),
                end_s=cfg.scenario.duration_s + END_MARGIN_S)
        except BusServerError as exc:
            raise BenchFailure(str(exc)) from None
        self._set_env()
        self._start_logging()
        self.local.defer_gc()           # the collector waits for the first tick (the nodes' start-up)
        try:
            self.local.start_thread()
        except BusServerError as exc:
            raise BenchFailure(str(exc)) from None
        if self.local.error:
            raise BenchFailure(f"the in-process bus failed at start:\n{self.local.error}")
        try:
            medium = [f.to_medium() for f in cfg.faults if f.domain == "medium"]
            if medium:
                self.local.set_faults(medium)
            self._start_local_recorder(on_side)
            if use_timer:
                self._start_local_fault_timer(timed, apply_fault)
            self.local._in_loop(self._spawn_nodes)
        except BusServerError as exc:
            raise BenchFailure(str(exc)) from None

    def _set_env(self) -> None:
        """The variables the process bench gives its children (`Launch.env`) that a node reads
        itself: ``HILSIM_RUN_DIR`` (the ECUs' NVM files). Restored at `stop`."""
        import os

        from hil_sim.core.numba_jit import set_numba_host
        from plant.model.fast import compiled_default as plant_compiled

        for key, value in (("HILSIM_RUN_DIR", str(self.out)),):
            self._old_env[key] = os.environ.get(key)
            os.environ[key] = value
        # the compiled plant runs in this process: the VCU's optional compiled step costs no
        # numba start-up here (ecu/control/coo_fx_compiled.py compiled_default); restored at stop
        self._old_numba_host = set_numba_host(plant_compiled())

    def _restore_env(self) -> None:
        import os

        from hil_sim.core.numba_jit import set_numba_host

        if self._old_numba_host is not None:
            set_numba_host(self._old_numba_host)
            self._old_numba_host = None
        for key, old in self._old_env.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old
        self._old_env.clear()

    def _start_logging(self) -> None:
        root = logging.getLogger()
        self._log_handler = _TaskLogs(self.logs, self.local)
        root.addHandler(self._log_handler)
        self._old_level = root.level
        root.setLevel(logging.INFO)

    def _spawn_nodes(self) -> None:
        # the process bench's order (`Launch.start_order`); the in-process bench runs on the
        # virtual clock only, whose barrier starts every participant at tick 0, so the plant
        # never waits for the ECUs here (no `_wait_ecus_on_bus`: it would block the loop)
        for name in self.start_order():
            self.spawn(name)

    def spawn(self, name: str, extra_argv=()):
        """Start (or start again) the node ``name`` as a task (in the loop's thread); ``extra_argv``:
        for this start only (a restart's `restart_argv`, as the process bench's `Child.start`)."""
        from hil_sim.core.signals import HOST

        argv = self.child_argv(name) + list(extra_argv)
        self.logs.mkdir(exist_ok=True)
        with open(self.logs / f"{name}.log", "a") as f:
            f.write(f"--- start (in-process): {' '.join(argv[2:])}\n")
        task = self.local.spawn(name, _node_main(argv), setup=lambda t: HOST.set(t.handlers))
        self.tasks[name] = task
        return task

    def _start_local_recorder(self, on_side) -> None:
        """The recorder as a lossless monitor on an in-process link (opened in the loop), pumped by
        the loop after every round."""
        import can

        from hil_sim.core.dbc import load_dbc
        from hil_sim.recording import Recorder, RecorderThread

        self.recorder = Recorder(self.out / "recording.mcap", load_dbc(), channel=self.cfg.channel,
                                 decode="deferred", keep=True)
        self.recorder.write_meta(self.meta())
        self.rec_bus = self.local._in_loop(lambda: can.Bus(interface="hilsim", channel=self.cfg.channel,
                                                           node="RECORDER", monitor=True, lossless=True))
        self.rec_thread = RecorderThread(self.rec_bus, self.recorder, self.rec_stop)   # pumped, not started
        self.rec_thread.on_side = on_side
        link = self.rec_bus._sock
        rec = self.rec_thread
        self.rec_bus.set_frame_sink(rec.take_frames, many=True)   # frames straight to the recorder, no messages

        def pump() -> None:
            if link.inbox and rec.error is None:
                try:
                    while rec._pump(0.0):
                        pass
                except Exception as exc:  # noqa: BLE001 - reported by the watch loop
                    rec.error = exc
        self._pump_recorder = pump
        self.local.pollers.append(pump)

    def _start_local_fault_timer(self, faults: list, apply_fault) -> None:
        import can

        from hil_sim.core.dbc import load_dbc
        from hil_sim.process_faults import ProcessFaultError, ProcessFaultTimer, task_slot_s

        def bus_factory():
            return can.Bus(interface="hilsim", channel=self.cfg.channel, node="FAULTS", clocked=True,
                           can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])

        slot_s = task_slot_s(load_dbc())

        def start() -> None:
            try:
                self.fault_timer = ProcessFaultTimer(faults, bus_factory, apply_fault, slot_s=slot_s)
            except ProcessFaultError as exc:
                raise BenchFailure(str(exc)) from None
            self.fault_timer.release()           # no processes to outlive: the task may end at once
            self.local.spawn("faults", self.fault_timer.run)
        self.local._in_loop(start)

    def meta(self) -> dict:
        meta = super().meta()
        meta["mode"] = InProcessBench.mode
        return meta

    # ------------------------------------------------------------------ process faults
    def kill(self, name: str) -> None:
        """SIGKILL for the node's task (in the loop's thread)."""
        self.expected_exit.add(name)
        self.tasks[name].kill()

    def restart(self, name: str, wait: bool) -> None:
        """Kill the node's task and run its main afresh (in the loop's thread); ``wait``: from
        the fault timer's task, hold the barrier until the new node has joined."""
        self.restarting.add(name)
        self.tasks[name].kill()
        new = self.spawn(name, self.restart_argv(name))       # [] on the virtual clock
        self.restarting.discard(name)
        if wait:
            self._wait_joined(new)

    def _wait_joined(self, task, timeout_s: float = RESTART_JOIN_TIMEOUT_S) -> None:
        """From the fault timer's task: let the restarted node run until it is a clocked client."""
        srv = self.local
        deadline = time.monotonic() + timeout_s
        while not any(link.peer.clocked and link.peer.cid in srv._clients for link in task.links):
            if task.done:
                raise BenchFailure(f"process '{task.name}' ({NODE_OF[task.name]}) exited while restarting; "
                                   f"last log lines:\n" + self.tail(task.name))
            if time.monotonic() > deadline:
                raise BenchFailure(f"process '{task.name}' did not rejoin the bus within {timeout_s:g} s")
            srv.yield_now()

    def tail(self, name: str, n: int = 8) -> str:
        try:
            lines = (self.logs / f"{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + ln for ln in lines[-n:])

    def wait_clock_end(self, timeout_s: float = 5.0) -> None:
        """After the plant's end: let the ECUs run on to the clock's end (``end_s``), so the trace
        ends at the same virtual time in every run, as on the process bench."""
        srv = self.local
        vc = srv.vclock

        def finished() -> bool:
            return not srv._runq and vc.barrier_free() and vc.next_tick() is None

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not srv._in_loop(finished):
            time.sleep(0.002)

    # ------------------------------------------------------------------ stop
    def stop(self, fast: bool = False) -> None:
        """SIGTERM to every task through its own handler, then what is left is killed; the
        monitors' last records go to the recorder; the server stops; the recording closes
        (``fast``, a signal: without the deferred decoded topics, as `Launch.stop`)."""
        self.stopping = True
        srv = self.local
        try:
            if srv is not None:
                self._stop_tasks(srv)
                srv.stop(STOP_WAIT_S)
                if srv._thread is not None and srv._thread.is_alive():
                    self._remove_socket()
            if self.recorder is not None:
                self.recorder.close(decode_deferred=not fast)
        finally:
            self._stop_logging()
            self._restore_env()

    def _stop_tasks(self, srv) -> None:
        alive = srv._thread is not None and srv._thread.is_alive() and not srv._stop.is_set()
        if not alive:
            return

        def term() -> None:
            if self.fault_timer is not None:
                self.fault_timer._cancelled.set()
            for task in srv.tasks:
                task.deliver_signal(signal.SIGTERM)

        def finish() -> None:
            for task in srv.tasks:
                if task.alive:
                    task.kill()
            if self.rec_thread is not None:
                srv._flush_lazy(force=True)      # the monitors' batched records (task_stats...)
                srv._flush_all()
                self._pump_recorder()
                self.rec_bus.shutdown()
        # the loop may be busy in a node's start-up (building a controller takes seconds):
        # then it is not waited for, as a process bench does not wait for a booting process
        if self._post(term, STOP_WAIT_S):
            t_end = time.monotonic() + STOP_WAIT_S
            while time.monotonic() < t_end and any(t.alive for t in srv.tasks):
                time.sleep(0.005)
            self._post(finish, STOP_WAIT_S)

    def _post(self, fn, timeout_s: float) -> bool:
        """Run ``fn`` in the loop's thread; False when the loop did not get to it in ``timeout_s``."""
        srv = self.local
        done, result = threading.Event(), []
        srv._calls.append((fn, done, result))
        srv._wake()
        if not done.wait(timeout_s):
            LOG.warning("in-process bench: the loop did not answer within %g s while stopping", timeout_s)
            return False
        if result and not result[0][0]:
            LOG.warning("in-process bench: stopping: %s", result[0][1])
        return True

    def _remove_socket(self) -> None:
        """The loop is still busy at exit: remove the socket file it would remove (if it is ours)."""
        import os

        srv = self.local
        try:
            if srv._inode is not None and os.stat(srv.path).st_ino == srv._inode:
                os.unlink(srv.path)
        except OSError:
            pass

    def _stop_logging(self) -> None:
        if self._log_handler is not None:
            root = logging.getLogger()
            root.removeHandler(self._log_handler)
            self._log_handler.close()
            self._log_handler = None
            if self._old_level is not None:
                root.setLevel(self._old_level)


class InProcessBench(Bench):
    """The bench with its nodes as tasks of one in-process server; see the module docstring."""

    mode = "in-process"
    launch_class = InProcessLaunch

    # ------------------------------------------------------------------ process faults
    def _apply_process_fault(self, fault, phase: str, t_s: float | None = None) -> None:
        """kill / restart a node task (in the loop's thread: the fault timer's task or `_in_loop`)."""
        launch = self.launch
        if fault.target not in launch.tasks or self.stopping or launch.stopping:
            return
        t_s = self.sim_time_s if t_s is None else t_s
        event = {"kind": "fault", "fault": fault.to_dict(), "phase": phase, "t_s": t_s}
        if fault.kind == "kill":
            launch.kill(fault.target)
        elif fault.kind == "pause":
            raise BenchFailure(f"{fault.format()}: pause needs the process bench on the wall clock")
        elif fault.kind == "restart":
            launch.restart(fault.target, wait=launch.fault_timer is not None
                           and launch.local.task_of(_current_greenlet()) is not None)
        launch.recorder.write_side("/events", t_s, event)

    # ------------------------------------------------------------------ watch
    def _watch(self) -> None:
        from hil_sim.progress import Progress

        launch = self.launch
        duration = self.cfg.scenario.duration_s
        deadline = time.monotonic() + self.cfg.timeout_s
        srv = launch.local
        rec = launch.rec_thread
        pending: list = []
        with Progress(duration, label=f"{self.cfg.scenario.name} [{self.cfg.controller}] in-process",
                      enabled=not self.cfg.quiet) as progress:
            while not self.stop_event.is_set():
                self.sim_time_s = rec.sim_time_s
                if self.t_run_start is None and srv.first_tick_wall is not None:
                    self.t_run_start = srv.first_tick_wall
                progress.update(self.sim_time_s)
                while self.injected:
                    f = self.injected.pop(0)
                    pending.append((f.start_s, "start", f))
                    pending.sort(key=lambda item: item[0])
                while pending and self.sim_time_s >= pending[0][0]:
                    _, phase, fault = pending.pop(0)
                    srv._in_loop(lambda f=fault, p=phase: self._apply_process_fault(f, p))
                plant = launch.tasks.get("plant")
                if plant is not None and plant.done and "plant" not in launch.restarting:
                    if plant.exit_code == 0 and not plant.killed:
                        self.t_run_end = plant.done_wall
                        if srv.first_tick_cpu is not None and plant.done_cpu is not None:
                            self.cpu_run_s = plant.done_cpu - srv.first_tick_cpu
                        launch.wait_clock_end()
                        break
                    if "plant" in launch.expected_exit:
                        raise BenchFailure(f"process 'plant' was killed by a fault at t = {self.sim_time_s:.2f} s: "
                                           f"the manoeuvre cannot finish")
                    raise BenchFailure(f"process 'plant' died unexpectedly (exit {plant.exit_code}); "
                                       f"last log lines:\n" + launch.tail("plant"))
                for name, task in launch.tasks.items():
                    if name != "plant" and task.done and name not in launch.expected_exit \
                            and name not in launch.restarting:
                        if task.exit_code == 0:
                            launch.expected_exit.add(name)      # reached --until: the run's end
                            continue
                        raise BenchFailure(f"process '{name}' died unexpectedly (exit {task.exit_code}) at "
                                           f"t = {self.sim_time_s:.2f} s; last log lines:\n" + launch.tail(name))
                if srv.error or (srv._thread is not None and not srv._thread.is_alive()):
                    raise BenchFailure(f"the in-process bus loop failed:\n{srv.error or 'it stopped'}")
                self._check_round(deadline, duration)
                srv.changed.wait(0.01 if pending or self.injected else 0.25 if not self.cfg.quiet else 1.0)
                srv.changed.clear()
            progress.update(rec.sim_time_s)
        self._check_fault_timer(duration)


def _current_greenlet():
    import greenlet

    return greenlet.getcurrent()


__all__ = ["InProcessBench", "InProcessLaunch"]
