"""In-process links to a bus server: the nodes of a bench as greenlets of the server's thread.

`LocalServer` is the `BusServer` (same medium, clock, routing, faults, statistics, same
Unix socket for outside clients) with a second kind of connection: a node that runs in
the server's own thread, as a greenlet (a "task", `HostedTask`), opens the ordinary
python-can client (`HilSimBus`), whose ``_connect`` gets a `LocalSocket` instead of a
Unix socket (`connect_local`). The records are those of hil_sim/bus/protocol.py, handled
by the same server code: what the client sends is handled by the server at once
(`BusServer._feed`), what the server sends lands in the link's buffer. CAN frames take a
structured lane (``lane``, the default): the client hands the server the checked fields
``(id, flags, dlc, data)`` and each receiver gets ``(timestamp_s, id, flags, dlc, sender,
data)``, the fields the FRAME record would carry, and the clock's records are their integer
(``DONE``: the next wake, ``TICK``: the tick's time), in the same order among the other
records (which stay bytes), so no frame is packed and parsed twice per receiver; sockets (outside
clients, the 5-process bench) keep the wire format. ``lane=False``: bytes only. A client that waits for data (``clock_wait``
for its TICK) switches to the server's loop greenlet (the hub), which resumes it once
data has arrived. So a tick costs no system call and no process wake-up, and the node
code cannot tell the difference: only the transport under the client changed.

Process-like tasks: `HostedTask.kill` drops the task's connections as a dead process's
socket would close and never resumes it (its state is gone with it); `deliver_signal`
runs the newest handler the task installed (its ``handlers``: the in-process bench makes
them the node's signal host, hil_sim/core/signals.py) at the point where it
waits, as the interpreter runs a signal handler in a process; without one the task is
killed (the default action of SIGTERM). The loop polls the outside clients' sockets every
`POLL_S` of wall time, or blocks in them when no task can run.
"""
from __future__ import annotations

import errno
import gc
import heapq
import logging
import os
import socket
import threading
import time
import traceback
from collections import deque
from typing import Callable

import greenlet

from .server import BusServer

POLL_S = 0.005          # outside clients are served at least this often (wall seconds) while tasks run
_DONTWAIT = int(socket.MSG_DONTWAIT)    # a plain int: ``IntFlag & x`` runs Python code on every recv

LANE = True             # in-process links carry frames as tuples (tests switch it off to compare)
_SERVERS: dict[str, "LocalServer"] = {}      # socket path -> the in-process server that serves it
_LOCK = threading.Lock()


def connect_local(path) -> "LocalSocket | None":
    """The in-process link to the server on ``path`` when the caller runs in that server's thread
    (one of its tasks, or its loop); else None (connect through the socket)."""
    with _LOCK:
        srv = _SERVERS.get(str(path))
    if srv is None or srv.hub is None or threading.current_thread() is not srv._loop_thread:
        return None
    return LocalSocket(srv, lane=LANE)


class LinkClosed(BrokenPipeError):
    """The other end of an in-process link is gone."""


class _ServerEnd:
    """What the server's `Peer` writes to: the link's receive buffer."""

    def __init__(self, link: "LocalSocket") -> None:
        self.link = link

    def fileno(self) -> int:
        return -1

    def send(self, data) -> int:
        link = self.link
        if link.gone:
            raise LinkClosed(errno.EPIPE, "in-process link closed by the client")
        link.inbox.append(bytes(data))
        link.wake()
        return len(data)

    def sendall(self, data) -> None:
        self.send(data)

    def send_items(self, items: list) -> None:
        """The structured lane: records (bytes) and frame tuples, as the `Peer` queued them."""
        link = self.link
        if link.gone:
            raise LinkClosed(errno.EPIPE, "in-process link closed by the client")
        if link.inbox:
            link.inbox.extend(items)
        else:
            link.inbox = items
        link.wake()

    def setblocking(self, flag: bool) -> None:
        pass

    def settimeout(self, t) -> None:
        pass

    def close(self) -> None:
        self.link.eof = True
        self.link.wake()


class LocalSocket:
    """The client end of an in-process link (what `HilSimBus` uses instead of a socket)."""

    def __init__(self, server: "LocalServer", lane: bool = True) -> None:
        self.server = server
        self.lane = lane             # frames as tuples both ways (see the module docstring)
        self.inbox: list = []        # bytes records (and, on the lane, frame tuples) from the server
        self.eof = False             # the server closed the connection
        self.gone = False            # the client closed it (or its task was killed)
        self.waiter = None           # the greenlet waiting for data
        self._wait_id = 0
        self.task = server.task_of(greenlet.getcurrent())
        # the same process, so the same user by construction: its own credentials stand for the
        # SO_PEERCRED of a socket and go through the same admission (peer check, client limit);
        # HELLO, roles, token and record limits then apply to the link's bytes as to a socket's
        peer = server._add_peer(_ServerEnd(self), os.getpid(), os.geteuid(), os.getegid(), register=False)
        if peer is None:
            raise ConnectionRefusedError(errno.ECONNREFUSED, "refused by the bus server (see its log)")
        self.peer = peer
        peer.lane = lane
        if self.task is not None:
            self.task.links.append(self)

    def fileno(self) -> int:
        return -1

    # -- client -> server: handled at once
    def sendall(self, data) -> None:
        srv, peer = self.server, self.peer
        if self.gone or self.eof or peer.cid not in srv._clients:
            raise LinkClosed(errno.EPIPE, "in-process bus connection closed")
        srv._feed(peer, bytes(data))
        srv._flush_all()             # replies (WELCOME, REPLY) are readable at once

    def send(self, data) -> int:
        self.sendall(data)
        return len(data)

    def send_items(self, items: list) -> None:
        """The structured lane: records (bytes) and frames as tuples ``(id, flags, dlc, data)``,
        checked by the client, handled in this order (`BusServer._feed_items`)."""
        srv, peer = self.server, self.peer
        if self.gone or self.eof or peer.cid not in srv._clients:
            raise LinkClosed(errno.EPIPE, "in-process bus connection closed")
        srv._feed_items(peer, items)
        srv._flush_all()

    # -- server -> client
    def recv(self, n: int, flags: int = 0):
        """What the server sent: its bytes joined, or on the lane the list of records and frame
        tuples as they came; b"" at the end of the connection."""
        if not self.inbox:
            if self.eof or self.gone:
                return b""
            if int(flags) & _DONTWAIT:
                raise BlockingIOError(errno.EAGAIN, "no data")
            self._wait(None)
            if not self.inbox:
                return b""
        inbox = self.inbox
        self.inbox = []
        if self.lane:
            return inbox
        return inbox[0] if len(inbox) == 1 else b"".join(inbox)

    def poll(self, timeout: float | None) -> bool:
        """Data (or the end of the connection) within ``timeout`` wall seconds."""
        if self.inbox or self.eof:
            return True
        if timeout is not None and timeout <= 0:
            return False
        self._wait(timeout)
        return bool(self.inbox) or self.eof

    def wake(self) -> None:
        g = self.waiter
        if g is not None:
            self.waiter = None
            self.server.schedule(g)

    def _wait(self, timeout: float | None) -> None:
        srv = self.server
        g = greenlet.getcurrent()
        if g is srv.hub or srv.hub is None:
            raise RuntimeError("in-process bus: a blocking read in the server loop itself")
        self._wait_id += 1
        self.waiter = g
        if timeout is not None:
            srv.add_timer(timeout, self, self._wait_id)
        try:
            srv.hub.switch()
        finally:
            self.waiter = None
        task = srv.task_of(g)
        if task is not None and task.signals:
            task.run_signal_handlers()

    def setblocking(self, flag: bool) -> None:
        pass

    def settimeout(self, t) -> None:
        pass

    def shutdown(self, how: int = socket.SHUT_RDWR) -> None:
        self.close()

    def close(self) -> None:
        if self.gone:
            return
        self.gone = True
        srv = self.server
        c = srv._clients.get(self.peer.cid)
        if c is self.peer:
            srv._drop(c, "disconnected", clean=True)      # as a closed socket's EOF


class HostedTask:
    """One node (plant, VCU, MCU, fault timer) as a greenlet of the server's thread.

    ``fn()`` is the node's main; its return value (or SystemExit code) is ``exit_code``; an
    exception ends it with exit code 1 and the traceback in ``error`` (as an uncaught
    exception ends a process)."""

    def __init__(self, server: "LocalServer", name: str, fn: Callable[[], int | None],
                 setup: Callable[["HostedTask"], None] | None = None) -> None:
        self.server = server
        self.name = name
        self.fn = fn
        self.setup = setup           # run first in the task's greenlet (its context: signal host...)
        self.exit_code: int | None = None
        self.error: str | None = None
        self.done = False
        self.killed = False
        self.done_wall: float | None = None
        self.done_cpu: float | None = None
        self.handlers: list = []     # stop handlers the node installed (the host's list: `setup`)
        self.signals: deque = deque()
        self.links: list[LocalSocket] = []
        self.greenlet = greenlet.greenlet(self._main, parent=server.hub)
        server._tasks[self.greenlet] = self

    def _main(self) -> None:
        try:
            if self.setup is not None:
                self.setup(self)
            code = self.fn()
            self.exit_code = int(code or 0)
        except SystemExit as exc:
            code = exc.code
            self.exit_code = code if isinstance(code, int) else (0 if code is None else 1)
        except greenlet.GreenletExit:
            self.exit_code = -9
        except BaseException:  # noqa: BLE001 - a node's crash is its exit status, as for a process
            self.error = traceback.format_exc()
            logging.getLogger("hil_sim.inprocess").error("task %s failed:\n%s", self.name, self.error)
            self.exit_code = 1
        finally:
            self.done = True
            self.done_wall = time.monotonic()
            self.done_cpu = time.process_time()
            for link in self.links:
                link.close()
            self.server.changed.set()

    @property
    def alive(self) -> bool:
        return not self.done and not self.killed

    def kill(self) -> None:
        """SIGKILL: the connections close, the task never runs again."""
        if self.done or self.killed:
            return
        self.killed = True
        self.exit_code = -9
        self.done = True
        self.done_wall = time.monotonic()
        for link in self.links:
            link.close()
            link.waiter = None
        self.server.graveyard.append(self.greenlet)
        self.server.changed.set()

    def deliver_signal(self, signum: int) -> None:
        """Run the task's newest stop handler where it waits (default: kill)."""
        if not self.alive:
            return
        if not self.handlers:
            self.kill()
            return
        self.signals.append(signum)
        for link in self.links:
            if link.waiter is self.greenlet:
                link.waiter = None
        self.server.schedule(self.greenlet)

    def run_signal_handlers(self) -> None:
        while self.signals:
            signum = self.signals.popleft()
            if self.handlers:
                self.handlers[-1](signum, None)


class LocalServer(BusServer):
    """A bus server whose loop also runs in-process tasks; see the module docstring."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.hub = None
        self._runq: deque = deque()
        self._runq_set: set = set()
        self._timers: list = []
        self._timer_seq = 0
        self._tasks: dict = {}
        self.graveyard: list = []
        self.pollers: list[Callable[[], None]] = []
        self.first_tick_wall: float | None = None
        self.first_tick_cpu: float | None = None       # process CPU time at the first tick [s]
        self._unfreeze = False                         # `_freeze_start_up` froze the heap: `_close` thaws it
        self._gc_deferred = False                      # `defer_gc`: the collector is off until the first tick
        self.error: str | None = None
        self._looping = threading.Event()
        # set when a task ends or the loop fails: a supervisor waits on it instead of polling
        # (a thread that wakes often takes the GIL from the loop, which costs most on a busy machine)
        self.changed = threading.Event()

    # -- registry
    def _bind(self) -> None:
        super()._bind()
        with _LOCK:
            _SERVERS[str(self.path)] = self

    def _close(self) -> None:
        try:
            with _LOCK:
                if _SERVERS.get(str(self.path)) is self:
                    del _SERVERS[str(self.path)]
            for task in list(self._tasks.values()):
                if task.alive:
                    task.kill()
            super()._close()
            self.graveyard.clear()
        finally:
            # thawed whatever the close met (an error removing the socket file, a task that
            # would not die): a process that runs on (pytest, a campaign) keeps no frozen bench
            if self._unfreeze:
                self._unfreeze = False
                gc.unfreeze()
            self._gc_resume()               # no first tick (a node failed at start): on again

    def defer_gc(self) -> None:
        """The cyclic collector off from now until the first tick (`_freeze_start_up`), or the
        close: the nodes' start-up (imports, controllers, codecs: ~140 000 objects that live for
        the whole run) runs without the collections that walk them again and again (in a
        12 s dlc-high-mu bench ~250 ms of CPU before the first tick, two full collections among
        them), and leaves almost no cyclic garbage (~60 objects). Nothing changes when the
        collector is off already; reference counting frees objects as always, and no output
        depends on when the collector runs."""
        if gc.isenabled() and not self._gc_deferred:
            gc.disable()
            self._gc_deferred = True

    def _gc_resume(self) -> None:
        if self._gc_deferred:
            self._gc_deferred = False
            gc.enable()

    def start_thread(self) -> "LocalServer":
        try:
            super().start_thread()
        except BaseException:
            self._gc_resume()                # a bind that failed never reaches `_close`: on again
            raise
        self._looping.wait(10.0)
        return self

    def _serve_quiet(self) -> None:
        prof_dir = os.environ.get("HILSIM_PROFILE_DIR")    # developer aid: the whole in-process bench
        try:
            if prof_dir:
                import cProfile
                from pathlib import Path

                # HILSIM_PROFILE_CLOCK=cpu: the process's CPU time instead of wall time (on a loaded
                # machine wall time is charged to wherever the thread was preempted)
                cpu = os.environ.get("HILSIM_PROFILE_CLOCK", "").strip().lower() == "cpu"
                prof = cProfile.Profile(time.process_time) if cpu else cProfile.Profile()
                try:
                    prof.runcall(self.serve_forever)
                finally:
                    Path(prof_dir).mkdir(parents=True, exist_ok=True)
                    prof.dump_stats(str(Path(prof_dir) / "inprocess.prof"))
            else:
                self.serve_forever()
        except Exception:  # noqa: BLE001 - reported to the bench
            self.error = traceback.format_exc()
            self._looping.set()
        finally:
            self.changed.set()

    # -- tasks
    def task_of(self, g) -> HostedTask | None:
        return self._tasks.get(g)

    @property
    def tasks(self) -> list[HostedTask]:
        return list(self._tasks.values())

    def spawn(self, name: str, fn: Callable[[], int | None],
              setup: Callable[[HostedTask], None] | None = None) -> HostedTask:
        """Start a task (call in the loop: `_in_loop`); it runs at the loop's next round."""
        task = HostedTask(self, name, fn, setup)
        self.schedule(task.greenlet)
        return task

    def schedule(self, g) -> None:
        if g not in self._runq_set and not g.dead:
            self._runq_set.add(g)
            self._runq.append(g)

    def yield_now(self) -> None:
        """From a task: let the other ready tasks (and the loop) run, then go on."""
        self.schedule(greenlet.getcurrent())
        self.hub.switch()

    def add_timer(self, timeout_s: float, link: LocalSocket, wait_id: int) -> None:
        self._timer_seq += 1
        heapq.heappush(self._timers, (time.monotonic() + timeout_s, self._timer_seq, link, wait_id))

    def _fire_timers(self) -> None:
        now = time.monotonic()
        timers = self._timers
        while timers and timers[0][0] <= now:
            _, _, link, wait_id = heapq.heappop(timers)
            if link.waiter is not None and link._wait_id == wait_id:
                link.wake()

    def _run_ready(self) -> None:
        ready, ready_set = self._runq, self._runq_set
        while ready:
            g = ready.popleft()
            ready_set.discard(g)
            task = self._tasks.get(g)
            if g.dead or (task is not None and task.killed):
                continue
            g.switch()

    def _can_open(self) -> bool:
        vc = self.vclock
        return bool(len(vc)) and self.pace is None and vc.barrier_free() and vc.next_tick() is not None

    def _open_tick(self, t: int) -> None:
        if self.first_tick_wall is None:
            # every node has started (a numba host's plant has loaded it): the medium's compiled
            # frame length, part of the start-up (`hil_sim.bus.timing_compiled`)
            self.medium.use_compiled_bits()
            self.first_tick_wall = time.monotonic()
            self.first_tick_cpu = time.process_time()
            self._freeze_start_up()
        super()._open_tick(t)

    def _freeze_start_up(self) -> None:
        """At the first tick: what the process holds by then (the nodes' controllers, DBC, codecs,
        numpy and casadi objects...) goes to the cyclic collector's permanent generation
        (`gc.freeze`), so that the run's full collections no longer walk it (one costs ~55 ms of
        a 12 s run's ~1.7 CPU-s in one process; each process of the 5-process bench walks only its
        own heap). `_close` gives it back (`gc.unfreeze`), unless something in the process had
        frozen objects before (a campaign's fork server: those stay as it left them). Reference
        counting frees objects as before; no output depends on when the collector runs."""
        self._unfreeze = gc.get_freeze_count() == 0
        gc.freeze()
        self._gc_resume()                   # after the freeze: the start-up is not collected young

    # -- loop
    def _loop(self) -> None:
        self._loop_thread = threading.current_thread()
        self.hub = greenlet.getcurrent()
        self._looping.set()
        last_poll = 0.0
        while not self._stop.is_set():
            self._run_calls()
            self._step()
            self._run_ready()
            if self._timers:
                self._fire_timers()
            for fn in self.pollers:
                fn()
            if self._runq:
                continue
            now = time.monotonic()
            if not self._can_open():
                timeout = self._timeout()
                if self._timers:
                    timeout = min(timeout, max(0.0, self._timers[0][0] - now))
                self._poll(timeout)
                last_poll = now
            elif now - last_poll >= POLL_S:
                self._poll(0.0)
                last_poll = now
