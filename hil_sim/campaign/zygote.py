"""A fork server (zygote) for the campaign's in-process runs: the start-up paid once per worker.

A fresh interpreter per run (`hil_sim.campaign.execute.run_job` without it) spends seconds of
CPU before the bench's first tick: importing numpy, cantools, casadi, numba and the bench,
loading the DBC, the fuzzy lookup tables and the compiled plant. A zygote is one fresh
interpreter per campaign worker (a subprocess, so Dask's daemonic workers may start it) that
does all of that once (`warm`: it starts no thread), then forks one child per run
(``os.fork``). Each run is still its own process, as a fresh interpreter's: a crash or a kill
is that run's row and the zygote serves the next run; the child's memory is a copy of the
zygote's warmed state, so nothing one run does reaches another (the zygote never runs a
bench itself). The same run gives the same ``trace_sha256`` as in a fresh interpreter
(tests/campaign/test_zygote.py).

Protocol: one JSON object a line. The zygote writes ``{"ready": PID}`` (or ``{"error": ...}``)
when warm; the campaign writes ``{"run": [job, run_dir, channel, processes], "log": PATH}``; the
zygote forks and writes ``{"started": PID}``; the campaign may write ``{"signal": N}`` while
the run goes on (the zygote signals its child: no PID is reused before the zygote reaps
it); the zygote writes ``{"exit": CODE}`` (``-N``: killed by signal N). End of input (the
campaign ended, even by SIGKILL): the zygote stops its child with SIGTERM and exits; the
child gets SIGTERM when its zygote dies (``PR_SET_PDEATHSIG``). The zygote ignores SIGINT
(a terminal's Ctrl-C reaches the run itself, whose bench stops on it, and the campaign,
which stops the runs); SIGTERM stops its child and then the zygote.

``HILSIM_CAMPAIGN_FORK=0`` (or a platform without ``os.fork``): every run in a fresh
interpreter, as before.
"""
from __future__ import annotations

import atexit
import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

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
    """The campaign's handle on one zygote process; serves one run at a time (`start_run`)."""

    def __init__(self) -> None:
        code = "from hil_sim.campaign.zygote import serve; serve()"
        env = dict(os.environ)
        env[RESTORE_ENV] = json.dumps({k: os.environ.get(k) for k in ONE_THREAD_ENV})
        env.update(ONE_THREAD_ENV)
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, bufsize=0, env=env)
        self._write_lock = threading.Lock()
        msg = self._read(READY_TIMEOUT_S)
        if msg is None or "ready" not in msg:
            why = (msg or {}).get("error", "it exited at start" if self.proc.poll() is not None else "no answer")
            self.close()
            raise ZygoteError(f"the campaign's fork server did not start: {why}")

    def alive(self) -> bool:
        return self.proc.poll() is None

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

    def send(self, msg: dict) -> bool:
        with self._write_lock:
            try:
                self.proc.stdin.write((json.dumps(msg) + "\n").encode())
                return True
            except (BrokenPipeError, OSError, ValueError):
                return False

    def start_run(self, args: list, log_path: str) -> "ForkedRun | None":
        """Fork the run's child; returns its handle (``pid``, ``terminate``, ``kill``, ``wait``),
        or None when the zygote could not fork it (the zygote is then of no further use)."""
        if not self.send({"run": args, "log": log_path}):
            return None
        msg = self._read(START_TIMEOUT_S)
        if msg is None or "started" not in msg:
            return None
        run = ForkedRun(self)
        run.pid = int(msg["started"])
        return run

    def close(self) -> None:
        """End of input: the zygote stops its child (if any) and exits."""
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

    def __init__(self, zygote: Zygote) -> None:
        self.zygote = zygote
        self.pid: int | None = None
        self.returncode: int | None = None          # None once done: the zygote died first
        self._done = threading.Event()

    def finish(self, code) -> None:
        self.returncode = code
        self._done.set()

    def follow(self) -> int | None:
        """In the run's thread: read the zygote's messages until the child has ended; its exit
        code (None: the zygote died first)."""
        while not self._done.is_set():
            msg = self.zygote._read()
            if msg is None:
                self.finish(None)
            elif "exit" in msg:
                self.finish(int(msg["exit"]))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if not self._done.is_set() and self.pid is not None:
            self.zygote.send({"signal": int(sig)})

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int | None:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(f"run pid {self.pid}", timeout)
        return self.returncode


class ZygotePool:
    """Idle zygotes of this process (one per concurrent run); `take` one, `give` it back."""

    def __init__(self) -> None:
        self._idle: list[Zygote] = []
        self._all: list[Zygote] = []
        self._lock = threading.Lock()
        self.broken: str | None = None        # why no zygote starts here: runs use fresh interpreters

    def take(self) -> Zygote | None:
        dead: list[Zygote] = []
        with self._lock:
            while self._idle:
                z = self._idle.pop()
                if z.alive():
                    break
                self._all.remove(z)
                dead.append(z)
            else:
                z = None
        for d in dead:                      # reaped, its pipes closed (it has exited: at once)
            d.close()
        if z is not None:
            return z
        with self._lock:
            if self.broken:
                return None
        try:
            z = Zygote()
        except (ZygoteError, OSError) as exc:
            with self._lock:
                self.broken = str(exc)
            return None
        with self._lock:
            self._all.append(z)
        return z

    def give(self, z: Zygote) -> None:
        if not z.alive():
            self.discard(z)
            return
        with self._lock:
            self._idle.append(z)

    def discard(self, z: Zygote) -> None:
        with self._lock:
            if z in self._idle:
                self._idle.remove(z)
            if z in self._all:
                self._all.remove(z)
        z.close()

    def close(self) -> None:
        """Stop every zygote of this pool (the campaign's end)."""
        with self._lock:
            zs, self._all, self._idle = list(self._all), [], []
        for z in zs:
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
    buf = b""

    def next_line(timeout_s: float | None, also=()) -> bytes | None:
        """A line; b"" at end of input or on SIGTERM; None when none came within ``timeout_s``
        or one of ``also`` (the child's pidfd) is readable."""
        nonlocal buf
        while b"\n" not in buf:
            if stop:
                return b""
            ready, _, _ = select.select([rfd, wake_r, *also], [], [], timeout_s)
            if wake_r in ready:
                try:
                    os.read(wake_r, 512)
                except BlockingIOError:
                    pass
                continue
            if rfd not in ready:
                return None
            chunk = os.read(rfd, 65536)
            if not chunk:
                return b""
            buf += chunk
        line, buf = buf.split(b"\n", 1)
        return line

    while not stop:
        line = next_line(None)
        if line == b"":
            break
        try:
            req = json.loads(line)
        except ValueError:
            continue
        if "run" not in req:
            continue                     # a signal for a run that has ended
        sys.stdout.flush()
        sys.stderr.flush()
        # no stop signal between the fork and the child's own handlers (it unblocks them)
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            pid = os.fork()
        except OSError as exc:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
            say({"fork_error": str(exc)})
            continue
        if pid == 0:
            _run_child(req["run"], req["log"], zygote_pid, own_fds)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        say({"started": pid})
        say({"exit": _follow_child(pid, next_line, stop)})


def _follow_child(pid: int, next_line, stop: list) -> int:
    """Wait for the child ``pid``, passing on the signals the campaign sends for it; end of
    input or SIGTERM: SIGTERM to the child, SIGKILL after `STOP_CHILD_WAIT_S`."""
    try:
        pidfd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        pidfd = None
    stopping_since = None
    try:
        while True:
            got, status = os.waitpid(pid, os.WNOHANG)
            if got == pid:
                return os.waitstatus_to_exitcode(status)
            if stop and stopping_since is None:
                stopping_since = time.monotonic()
                _signal(pid, signal.SIGTERM)
            if stopping_since is not None:
                if time.monotonic() - stopping_since > STOP_CHILD_WAIT_S:
                    _signal(pid, signal.SIGKILL)
                time.sleep(POLL_S)
                continue
            line = next_line(POLL_S if pidfd is None else None, () if pidfd is None else (pidfd,))
            if line is None:
                continue
            if line == b"":                    # the campaign is gone, or SIGTERM
                stop.append(True)
                continue
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "signal" in msg:
                _signal(pid, int(msg["signal"]))
    finally:
        if pidfd is not None:
            os.close(pidfd)


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass
