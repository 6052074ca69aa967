"""A fork server (zygote) for the campaign's in-process runs: the start-up paid once per campaign.

A fresh interpreter per run (`hil_sim.campaign.execute.run_job` without it) spends seconds of
CPU before the bench's first tick: importing numpy, cantools, casadi, numba and the bench,
loading the DBC, the fuzzy lookup tables and the compiled plant. A zygote is one fresh
interpreter per campaign process (a subprocess, so Dask's daemonic workers may start it) that
does all of that once (`warm`: it starts no thread), then forks one child per run
(``os.fork``), as many at a time as the campaign has workers. Each run is still its own
process, as a fresh interpreter's: a crash or a kill is that run's row and the zygote serves
the next run; the child's memory is a copy of the zygote's warmed state, so nothing one run
does reaches another (the zygote never runs a bench itself). The same run gives the same
``trace_sha256`` as in a fresh interpreter (tests/campaign/test_zygote.py).

Protocol: one JSON object a line; ``ID`` is the campaign's tag of one run. The zygote writes
``{"ready": PID}`` (or ``{"error": ...}``) when warm; the campaign writes ``{"run": [job,
run_dir, channel, processes], "log": PATH, "id": ID}``; the zygote forks and writes
``{"started": PID, "id": ID}`` (``{"fork_error": ..., "id": ID}``); the campaign may write
``{"signal": N, "id": ID}`` while the run goes on (the zygote signals that child: no PID is
reused before the zygote reaps it); the zygote writes ``{"exit": CODE, "id": ID}`` (``-N``:
killed by signal N). End of input (the campaign ended, even by SIGKILL): the zygote stops its
children with SIGTERM (SIGKILL after `STOP_CHILD_WAIT_S`) and exits; a child gets SIGTERM when
its zygote dies (``PR_SET_PDEATHSIG``). The zygote ignores SIGINT (a terminal's Ctrl-C reaches
the runs themselves, whose benches stop on it, and the campaign, which stops the runs);
SIGTERM stops its children and then the zygote.

``HILSIM_CAMPAIGN_FORK=0`` (or a platform without ``os.fork``): every run in a fresh
interpreter, as before.
"""
from __future__ import annotations

import atexit
import gc
import itertools
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

from hil_sim.core.childenv import child_env

ENV_SWITCH = "HILSIM_CAMPAIGN_FORK"
READY_TIMEOUT_S = 300.0        # warming up: imports, tables, the compiled plant (a cold numba cache: ~15 s)
START_TIMEOUT_S = 30.0         # a fork takes milliseconds: a zygote that does not answer is given up
STOP_CHILD_WAIT_S = 10.0       # the zygote stopping: how long its child gets after SIGTERM
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# numpy's and scipy's OpenBLAS start a thread pool when they load: one thread each in the
# zygote (so it has no thread to fork), the campaign's own values back in os.environ after
ONE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
RESTORE_ENV = "HILSIM_ZYGOTE_ENV"
POLL_S = 0.05                  # without pidfd: how often the zygote looks whether its child ended


def fork_available() -> bool:
    """Whether campaign runs fork from a zygote: POSIX fork, not switched off by ``HILSIM_CAMPAIGN_FORK=0``."""
    if os.environ.get(ENV_SWITCH, "1").strip().lower() in ("0", "no", "off", "false"):
        return False
    return hasattr(os, "fork") and sys.platform.startswith("linux")


class ZygoteError(RuntimeError):
    """The zygote could not be started or warmed (the run falls back to a fresh interpreter)."""


# ---------------------------------------------------------------------- the campaign's side
class Zygote:
    """The campaign's handle on one zygote process, which serves several runs at a time
    (`start_run`): a thread reads its messages and hands each run its own."""

    def __init__(self, wait: bool = True) -> None:
        """Start the zygote; ``wait``: until it is warm (`await_ready`), else it warms meanwhile
        and the first `ZygotePool.take` waits for it."""
        code = "from hil_sim.campaign.zygote import serve; serve()"
        env = child_env()
        env[RESTORE_ENV] = json.dumps({k: os.environ.get(k) for k in ONE_THREAD_ENV})
        env.update(ONE_THREAD_ENV)
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, bufsize=0, env=env)
        self._write_lock = threading.Lock()
        self._runs: dict[int, ForkedRun] = {}       # tag -> the run, until it has ended
        self._runs_lock = threading.Lock()
        self._tags = itertools.count(1)
        self._gone = False                          # its messages ended: it died or was closed
        self.ready = False                          # it said it is warm (`await_ready`)
        if wait:
            self.await_ready()

    def await_ready(self) -> None:
        """Wait until the zygote is warm, then follow its messages; `ZygoteError` if it is not."""
        msg = self._read(READY_TIMEOUT_S)
        if msg is None or "ready" not in msg:
            why = (msg or {}).get("error", "it exited at start" if self.proc.poll() is not None else "no answer")
            self.close()
            raise ZygoteError(f"the campaign's fork server did not start: {why}")
        self.ready = True
        threading.Thread(target=self._dispatch, name="zygote-messages", daemon=True).start()

    def alive(self) -> bool:
        return not self._gone and self.proc.poll() is None

    def _read(self, timeout_s: float | None = None) -> dict | None:
        """The next message, or None at end of input (the zygote died) or after ``timeout_s``."""
        out = self.proc.stdout
        if timeout_s is not None:
            ready, _, _ = select.select([out], [], [], timeout_s)
            if not ready:
                return None
        line = out.readline()
        if not line:
            return None
        try:
            return json.loads(line)
        except ValueError:
            return None

    def _dispatch(self) -> None:
        """The zygote's messages to their runs; at end of input every run still going ends with
        None (the zygote died first)."""
        while True:
            try:
                msg = self._read()
            except (OSError, ValueError):
                msg = None
            if msg is None:
                break
            if not isinstance(msg, dict):
                continue
            with self._runs_lock:
                run = self._runs.get(msg.get("id"))
            if run is None:
                continue
            if "started" in msg:
                run.pid = int(msg["started"])
                run.started.set()
            elif "fork_error" in msg:
                self._forget(run)
                run.started.set()
            elif "exit" in msg:
                self._forget(run)
                run.finish(int(msg["exit"]))
        self._gone = True
        with self._runs_lock:
            runs, self._runs = list(self._runs.values()), {}
        for run in runs:
            run.started.set()
            run.finish(None)

    def _forget(self, run: "ForkedRun") -> None:
        with self._runs_lock:
            self._runs.pop(run.tag, None)

    def send(self, msg: dict) -> bool:
        with self._write_lock:
            try:
                self.proc.stdin.write((json.dumps(msg) + "\n").encode())
                return True
            except (BrokenPipeError, OSError, ValueError):
                return False

    def start_run(self, args: list, log_path: str) -> "ForkedRun | None":
        """Fork the run's child; returns its handle (``pid``, ``terminate``, ``kill``, ``wait``),
        or None when the zygote did not fork it."""
        run = ForkedRun(self, next(self._tags))
        with self._runs_lock:
            if self._gone:
                return None
            self._runs[run.tag] = run
        if not self.send({"run": args, "log": log_path, "id": run.tag}) or \
                not run.started.wait(START_TIMEOUT_S) or run.pid is None:
            self._forget(run)
            if run.pid is not None:          # started after all, too late: not this campaign's run
                run.kill()
            return None
        return run

    def close(self) -> None:
        """End of input: the zygote stops its children (if any) and exits; one still warming up
        (it has no children) is killed."""
        if not self.ready and self.proc.poll() is None:
            self.proc.kill()
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(STOP_CHILD_WAIT_S + 2.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class ForkedRun:
    """A run forked by a zygote, with the interface of `subprocess.Popen` that
    `hil_sim.campaign.execute.stop_running` uses (``terminate``, ``kill``, ``wait``)."""

    def __init__(self, zygote: Zygote, tag: int) -> None:
        self.zygote = zygote
        self.tag = tag
        self.pid: int | None = None
        self.returncode: int | None = None          # None once done: the zygote died first
        self.started = threading.Event()            # the zygote answered the request
        self._done = threading.Event()

    def finish(self, code) -> None:
        self.returncode = code
        self._done.set()

    def follow(self) -> int | None:
        """The run's exit code once it has ended (None: the zygote died first)."""
        self._done.wait()
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if not self._done.is_set() and self.pid is not None:
            self.zygote.send({"signal": int(sig), "id": self.tag})

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int | None:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(f"run pid {self.pid}", timeout)
        return self.returncode


class ZygotePool:
    """This process's zygote, one for all its concurrent runs: warmed once (the first `take`
    starts it; the others wait for it), replaced when it has died."""

    def __init__(self) -> None:
        self._zygote: Zygote | None = None      # the one zygote of this process (None: none yet, or it died)
        self._lock = threading.Lock()
        self.broken: str | None = None        # why no zygote starts here: runs use fresh interpreters

    @property
    def current(self) -> Zygote | None:
        return self._zygote

    def prestart(self) -> None:
        """Start this process's zygote now without waiting for its warm-up (the campaign, before
        it reads its matrix): the first `take` waits for it; `close` kills it if still warming."""
        with self._lock:
            if self._zygote is None and not self.broken:
                try:
                    self._zygote = Zygote(wait=False)
                except OSError as exc:
                    self.broken = str(exc)

    def take(self) -> Zygote | None:
        with self._lock:
            z = self._zygote
            if z is not None and not z.ready:       # started by `prestart`: warm it up to the end
                try:
                    z.await_ready()
                except (ZygoteError, OSError) as exc:
                    self.broken = str(exc)
                    self._zygote = None
                    return None
                return z
            if z is not None and z.alive():
                return z
            dead, z, self._zygote = z, None, None
            if not self.broken:
                try:
                    z = Zygote()
                except (ZygoteError, OSError) as exc:
                    self.broken = str(exc)
                else:
                    self._zygote = z
        if dead is not None:                # reaped, its pipes closed (it has exited: at once)
            dead.close()
        return z

    def give(self, z: Zygote) -> None:
        """A run of ``z`` has ended (the zygote stays for the next; a dead one is let go)."""
        if not z.alive():
            self.discard(z)

    def discard(self, z: Zygote) -> None:
        """``z`` is of no further use: closed (a run it serves ends with it)."""
        with self._lock:
            if self._zygote is z:
                self._zygote = None
        z.close()

    def close(self) -> None:
        """Stop every zygote of this pool (the campaign's end)."""
        with self._lock:
            z, self._zygote = self._zygote, None
        if z is not None:
            z.close()


POOL = ZygotePool()
atexit.register(POOL.close)          # a Dask worker or a script that called run_job: no zygote left behind


# ---------------------------------------------------------------------- the zygote's side
def warm() -> None:
    """Import and build, once, what every run needs and no run changes: the modules of the
    campaign, the bench (both launch paths), the recorder, the metrics, the nodes; the
    parsed DBC; the bench's argument parser; every shipped fuzzy lookup table; the plant's
    parameters and its compiled integrator. Starts no thread (checked before any fork)."""
    import hil_sim.bench.supervise  # noqa: F401
    import hil_sim.campaign.expect  # noqa: F401
    import hil_sim.inprocess  # noqa: F401
    import hil_sim.metrics  # noqa: F401
    import hil_sim.recording  # noqa: F401
    import hil_sim.report_console  # noqa: F401
    from hil_sim.campaign.runs import _parser
    from hil_sim.core.dbc import load_dbc

    import mcap.reader  # noqa: F401
    import mcap.writer  # noqa: F401
    import hil_sim.recording.writer  # noqa: F401
    from hil_sim.bench.launch import package_versions

    load_dbc()
    _parser()
    package_versions()
    import ecu.mcu.process  # noqa: F401
    import ecu.vcu.process  # noqa: F401
    import plant.process  # noqa: F401
    from ecu.control.fuzzy import load_table, shipped_rule_sets

    for name in shipped_rule_sets():
        load_table(name)
    from plant.model.fast import compiled_default, make_stepper
    from plant.params import load_params

    if compiled_default():
        make_stepper(load_params())     # numba's compiled code loaded from its cache (or compiled)
        from hil_sim.bus.timing_compiled import compiled_frame_bits

        # the medium's compiled frame length, loaded and checked: the forks' in-process benches
        # declare themselves numba hosts (the plant's compiled path on) and take it
        compiled_frame_bits(True)
    _warm_node_start_up(numba_host=compiled_default())


def _warm_node_start_up(numba_host: bool) -> None:
    """What each run's nodes would otherwise do first in every forked child, done once here
    with the shipped files (each is kept by content or constants, so a run with other files
    does its own as before): the calibration's and the UDS tables' parses (`parse_toml`), the
    package version the UDS nodes report, every DBC message's codec and one-pass encoder
    (`hil_sim.core.tx.prepare`), and a VCU built on the shipped calibration (``numba_host``, the
    plant's compiled path on: its compiled tyre-force observer step and that step's check
    against the numpy form on these constants, `ecu.control.coo_fx_compiled`)."""
    from ecu.common.uds.node import software_version
    from ecu.common.uds.tables import load_uds_tables
    from ecu.control.calibration import load_calibration
    from ecu.vcu.process import build_controller, build_parser

    from hil_sim.core.dbc import load_dbc
    from hil_sim.core.tx import prepare

    from hil_sim.core.numba_jit import set_numba_host

    load_calibration()
    load_uds_tables()
    software_version()
    # as a fork's in-process bench declares it (`hil_sim.inprocess`), so that the VCU built here
    # takes the compiled step its runs will take; the declaration withdrawn after
    old = set_numba_host(numba_host)
    try:
        build_controller(build_parser().parse_args([]))
    finally:
        set_numba_host(old)
    prepare(load_dbc())                 # every message's codec and one-pass encoder


def _restore_env() -> None:
    """The campaign's values of `ONE_THREAD_ENV` back (the runs see the campaign's environment)."""
    try:
        old = json.loads(os.environ.pop(RESTORE_ENV, "{}"))
    except ValueError:
        return
    for key, value in old.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def os_threads() -> int:
    """Threads of this process as the kernel counts them (Linux), else Python's count."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _die_with_parent() -> None:
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


_CHILD_SIGINT = signal.default_int_handler


def _run_child(args: list, log_path: str, zygote_pid: int, proto_fds: tuple) -> None:
    """In the forked child: become a run process as a fresh interpreter would be one, run, exit."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGINT, _CHILD_SIGINT)     # as a fresh interpreter would have it
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        _die_with_parent()
        if os.getppid() != zygote_pid:          # the zygote died before prctl
            os._exit(1)
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        for fd in (log, null) + tuple(proto_fds):
            if fd > 2:
                os.close(fd)
        print(f"--- run forked from the campaign's fork server (pid {zygote_pid})", flush=True)
        from hil_sim.campaign.execute import _child

        sys.argv = ["-c", json.dumps(args)]     # what a fresh interpreter's run sees (/bench/meta)
        _child(*args)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - a crash of the run: its row says so
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            atexit._run_exitfuncs()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def serve() -> None:
    """The zygote's main: warm, then fork a child per request until end of input."""
    stop: list = []
    global _CHILD_SIGINT
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        _CHILD_SIGINT = signal.SIG_IGN          # started ignoring SIGINT (a background job): so is a run
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    # the protocol's ends on their own descriptors: nothing the warm-up prints reaches them
    rfd, wfd = os.dup(sys.stdin.fileno()), os.dup(sys.stdout.fileno())
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(null, 0)
    os.dup2(null, 1)
    os.close(null)
    wake_r, wake_w = os.pipe()          # SIGTERM wakes the select (PEP 475 would resume it)
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    own_fds = (rfd, wfd, wake_r, wake_w)

    def say(msg: dict) -> None:
        os.write(wfd, (json.dumps(msg) + "\n").encode())

    try:
        warm()
    except BaseException as exc:  # noqa: BLE001 - reported, the campaign falls back
        say({"error": f"warm-up failed: {type(exc).__name__}: {exc}".splitlines()[0]})
        return
    _restore_env()
    # the warmed objects to the permanent generation: a child's collections do not walk them
    # (nor write to their pages, which the child would then copy)
    gc.collect()
    gc.freeze()
    n = os_threads()
    if n != 1:
        say({"error": f"{n} threads after the warm-up: forking is not safe"})
        return
    zygote_pid = os.getpid()
    say({"ready": zygote_pid})
    _serve_runs(rfd, wake_r, own_fds, zygote_pid, say, stop)
    # every child reaped and reported: exit without tearing the warmed interpreter down (its
    # module and object teardown, ~0.15 s, is on the campaign's path to its report)
    os._exit(0)


class _Child:
    """A run this zygote forked: its campaign tag, its pidfd (None without), when it was told to stop."""

    __slots__ = ("tag", "pidfd", "term_since")

    def __init__(self, tag, pid: int) -> None:
        self.tag = tag
        try:
            self.pidfd = os.pidfd_open(pid)
        except (AttributeError, OSError):
            self.pidfd = None
        self.term_since: float | None = None


def _serve_runs(rfd: int, wake_r: int, own_fds: tuple, zygote_pid: int, say, stop: list) -> None:
    """Fork a child per ``run`` request, several at a time, and report each one's end; pass on
    the campaign's signals to the child they name. End of input or SIGTERM: SIGTERM to every
    child, SIGKILL after `STOP_CHILD_WAIT_S`, and the zygote returns once all have ended."""
    children: dict[int, _Child] = {}
    buf = b""
    eof = False
    while children or not (stop or eof):
        if stop or eof:
            now = time.monotonic()
            for pid, c in children.items():
                if c.term_since is None:
                    c.term_since = now
                    _signal(pid, signal.SIGTERM)
                elif now - c.term_since > STOP_CHILD_WAIT_S:
                    _signal(pid, signal.SIGKILL)
        pidfds = [c.pidfd for c in children.values() if c.pidfd is not None]
        polling = stop or eof or len(pidfds) < len(children)
        ready, _, _ = select.select(([] if eof else [rfd]) + [wake_r] + pidfds, [], [], POLL_S if polling else None)
        if wake_r in ready:
            try:
                os.read(wake_r, 512)
            except BlockingIOError:
                pass
        for pid in list(children):              # every ended child reaped and reported
            try:
                got, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                got, status = pid, 0
            if got == pid:
                c = children.pop(pid)
                if c.pidfd is not None:
                    os.close(c.pidfd)
                say({"exit": os.waitstatus_to_exitcode(status), "id": c.tag})
        if eof or rfd not in ready:
            continue
        chunk = os.read(rfd, 65536)
        if not chunk:
            eof = True                          # the campaign is gone: stop every child
            continue
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            try:
                req = json.loads(line)
            except ValueError:
                continue
            if not isinstance(req, dict):
                continue
            tag = req.get("id")
            if "signal" in req:
                for pid, c in children.items():
                    if c.tag == tag:
                        _signal(pid, int(req["signal"]))
                continue
            if "run" not in req or stop:
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            # no stop signal between the fork and the child's own handlers (it unblocks them)
            signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            try:
                pid = os.fork()
            except OSError as exc:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
                say({"fork_error": str(exc), "id": tag})
                continue
            if pid == 0:
                for c in children.values():     # the siblings' descriptors are not the child's
                    if c.pidfd is not None:
                        os.close(c.pidfd)
                _run_child(req["run"], req["log"], zygote_pid, own_fds)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
            children[pid] = _Child(tag, pid)
            say({"started": pid, "id": tag})


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass
