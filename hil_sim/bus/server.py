"""The hilsim virtual CAN bus server: one Unix socket per channel, the medium, the clock.

A single-threaded selector loop serves every client, so delivery order is a
function of the inputs only. Clients are python-can buses
(:class:`hil_sim.bus.client.HilSimBus`) or control clients
(:class:`hil_sim.bus.control.Control`).

Virtual clock (the simulation master; integer nanoseconds, ticks on a 1 ms
grid): clocked participants report ``DONE(next_wake)``; when none is
outstanding the server opens the tick ``t`` = earliest requested wake
(rounded up to the grid, and later than the last tick); it first runs the
medium up to ``t`` and delivers every frame that ended at or before ``t``
(stamped with its end time), then sends ``TICK(t)`` to the participants due at
``t`` and waits for their ``DONE``. Frames sent meanwhile are queued at ``t``.
A participant that disconnects leaves the barrier at once; one that does not
answer within ``participant_timeout_s`` wall seconds (``join_timeout_s`` for
its first answer) is dropped and reported. A participant may ask for no wake
(``DONE(-1)``): it does not drive the clock but runs in every tick that
opens. With no participant asking for a wake, the clock follows the medium:
frames are delivered as soon as the bus has carried them. ``expect_participants=N``
holds time 0 until N participants have joined, so that a run starts the same
way whatever order the processes come up in; ``end_s`` opens no tick after that
virtual time, so a run also ends the same way (participants then wait in
``clock_wait`` until they are stopped). ``pace=X`` keeps virtual time <= X * wall time elapsed.

Wall clock: bus time is ``time.monotonic()`` seconds since the server started
(the same clock in every process on the host); frames are queued on arrival,
arbitrated and delivered at the modelled end of their transmission.

Every client has a bounded queue of outgoing frames (``max_queue``, and at
most ``max_total_queue`` over all clients); a frame that does not fit is
dropped for that client and counted as its RX overrun, so a slow client never
stalls the others. Monitor clients that ask for ``lossless`` (the recorder)
are kept lossless by backpressure instead: while one's queue is full the
virtual clock opens no tick; one that stays full for ``stall_timeout_s`` is
dropped (wall clock: frames beyond LOSSLESS_FACTOR x its limit are dropped and
counted). Side-channel records go to monitor clients only; the server's own
events go there on topic ``/events``.

Security (see :mod:`hil_sim.bus.security`): the socket folder is checked
(owner, mode, no symlink) and the socket made 0600; every peer's uid is
checked (``SO_PEERCRED``: this user, or members of ``allow_group``); the role
a client names in HELLO (participant, monitor, recorder, control) is fixed for
the connection. SHUTDOWN and FAULTS need the control role, and side-channel
records (``/events``, ``/faults``...) a connection that presented the token the
server wrote next to its socket; ``/plant/...`` comes only from the node
``truth_node``. Node names are unique. Every record is validated
(:mod:`hil_sim.bus.protocol`); a bad one closes that client with a logged
reason.
"""
from __future__ import annotations

import errno
import logging
import math
import os
import selectors
import socket
import threading
import time
from collections import deque

from . import protocol as P
from .clock import GRID_NS, VirtualClock
from .frame import BusFrame
from .medium import BusStats, Medium
from .medium_faults import FaultSet, MediumFault, MediumFaultError
from .paths import socket_path as _socket_path
from .peer import Peer
from .security import (SocketSecurityError, check_dir, check_socket_file, group_id, peer_allowed,
                       peer_credentials, remove_token, token_matches, write_token)

DEFAULT_MAX_QUEUE = 10_000
DEFAULT_MAX_TOTAL_QUEUE = 200_000   # records queued over all clients
DEFAULT_MAX_CLIENTS = 64            # connections at once
DEFAULT_MAX_PENDING = 200_000       # frames queued on the medium (beyond: dropped and counted)
LOSSLESS_FACTOR = 4                 # a lossless client's hard limit, in multiples of its queue limit,
LOSSLESS_HARD_MIN = 100_000         # ... and at least this (a burst of reads delivered at once)
SIDE_QUEUE_BYTES = 8 << 20          # side-channel bytes queued per client
HELLO_TIMEOUT_S = 5.0               # a connection must say HELLO within this time
MAX_BITRATE = 10_000_000            # bit/s (CAN FD data phases reach 8 Mbit/s)
MAX_TIMEOUT_S = 3600.0              # participant, join and stall timeouts
MAX_PACE = 1000.0
ROLES = ("participant", "monitor", "recorder", "control")
_RECV_SIZE = 1 << 16        # larger recv() buffers cost an mmap per call
_LOG = logging.getLogger("hil_sim.bus")


LAZY_FLUSH_S = 0.02        # virtual clock: batch period for non-clocked clients (monitors, dump, ...)
LAZY_MAX_RECORDS = 2000    # ... or as soon as a queue holds this many records
MAX_ROUTES = 4096          # cached receiver lists per (id, flags, sender); cleared when full


class BusServerError(RuntimeError):
    """The server cannot start (socket in use, bad configuration)."""


class BusSecurityError(BusServerError):
    """The socket folder or file is not safe to use (one line; nothing was touched)."""


def _check_range(name: str, value, lo: float, hi: float, unit: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise ValueError(f"{name} {value!r}: expected {lo:g}..{hi:g}{unit}")


class BusServer:
    """A virtual CAN bus on one channel; see the module docstring."""

    def __init__(self, channel: str = "eawd0", bitrate: int = 500_000, clock: str = "virtual",
                 pace: float | None = None, socket_path=None, participant_timeout_s: float = 10.0,
                 log: logging.Logger | None = None, *, join_timeout_s: float | None = None,
                 expect_participants: int = 0, max_queue: int = DEFAULT_MAX_QUEUE,
                 faults=(), name_to_id: dict | None = None, end_s: float | None = None,
                 allow_group: str | None = None, max_clients: int = DEFAULT_MAX_CLIENTS,
                 max_total_queue: int = DEFAULT_MAX_TOTAL_QUEUE, max_pending: int = DEFAULT_MAX_PENDING,
                 stall_timeout_s: float | None = None, hello_timeout_s: float = HELLO_TIMEOUT_S,
                 truth_node: str = "PLANT") -> None:
        if clock not in ("virtual", "wall"):
            raise ValueError(f"clock {clock!r}: expected 'virtual' or 'wall'")
        if pace is not None and not (isinstance(pace, (int, float)) and math.isfinite(pace)
                                     and 0 < pace <= MAX_PACE):
            raise ValueError(f"pace {pace}: expected a positive real-time factor up to {MAX_PACE:g}")
        _check_range("bitrate", bitrate, 0, MAX_BITRATE, " bit/s (0 = unlimited)")
        _check_range("participant timeout", participant_timeout_s, 1e-3, MAX_TIMEOUT_S, " s")
        for name, v in (("join timeout", join_timeout_s), ("stall timeout", stall_timeout_s)):
            if v is not None:
                _check_range(name, v, 1e-3, MAX_TIMEOUT_S, " s")
        _check_range("HELLO timeout", hello_timeout_s, 1e-3, MAX_TIMEOUT_S, " s")
        _check_range("max clients", max_clients, 1, 4096)
        _check_range("expected participants", expect_participants, 0, max_clients)
        for name, v in (("max_queue", max_queue), ("max_total_queue", max_total_queue),
                        ("max_pending", max_pending)):
            _check_range(name, v, 1, 100_000_000, " records")
        if end_s is not None:
            _check_range("end", end_s, 0, P.MAX_TIME_NS / 1e9, " s")
        if allow_group is not None:
            try:
                self._group_gid = group_id(allow_group)
            except SocketSecurityError as exc:
                raise ValueError(str(exc)) from None
        else:
            self._group_gid = None
        self.allow_group = allow_group
        self.max_clients = int(max_clients)
        self.max_total_queue = int(max_total_queue)
        self.stall_timeout_s = float(stall_timeout_s if stall_timeout_s is not None else participant_timeout_s)
        self.hello_timeout_s = float(hello_timeout_s)
        self.truth_node = truth_node
        self._token: str | None = None
        self._names: dict[str, Peer] = {}          # node name -> its connection (unique)
        self._lossless: list[Peer] = []
        self._held_since: float | None = None      # wall time a lossless client began to hold the clock
        self._accept_paused_until: float | None = None
        self._accept_backoff_s = 0.0
        self._log_times: dict[str, list] = {}      # rate-limited log lines: key -> [last time, suppressed]
        self._next_housekeeping = 0.0
        self._reads_paused = False                 # backpressure: non-clocked senders are not read
        self.refused_connections = 0
        self.channel = channel
        self.bitrate = int(bitrate)
        self.clock = clock
        self.pace = pace
        self._pace_origin_ns: int | None = None   # wall time of the first tick: pace counts from there
        self.path = _socket_path(channel, socket_path)
        self.participant_timeout_s = float(participant_timeout_s)
        self.join_timeout_s = float(join_timeout_s if join_timeout_s is not None
                                    else max(60.0, participant_timeout_s))
        self.expect_participants = int(expect_participants)
        self.max_queue = int(max_queue)
        self.log = log or _LOG
        self._name_to_id = name_to_id
        self._node_ids: dict = {}
        self.stats = BusStats()
        self.medium = Medium(self.bitrate, stats=self.stats, max_pending=int(max_pending))
        self.end_s = end_s
        self.vclock = VirtualClock(GRID_NS, self.expect_participants, self.participant_timeout_s,
                                   self.join_timeout_s, None if end_s is None else int(round(end_s * 1e9)))
        self._arrival_ns = 0
        self._clients: dict[int, Peer] = {}
        self._monitors: list[Peer] = []
        self._can_clients: list[Peer] = []
        self._routes: dict[tuple[int, int, int], tuple] = {}   # (id, flags, sender) -> receivers: _route
        self._next_cid = 1
        self._nodes: dict[int, str] = {0xFFFF: "babble"}
        self._dirty: set[Peer] = set()
        self._lazy: set[Peer] = set()     # virtual clock: non-clocked clients, flushed in batches
        self._lazy_t = time.monotonic()
        self._events: deque = deque(maxlen=1000)
        self._dropped: list[dict] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sel: selectors.BaseSelector | None = None
        self._listener: socket.socket | None = None
        self._wake_r = self._wake_w = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._mono0_ns = time.monotonic_ns()
        self._inode = None
        self._loop_thread: threading.Thread | None = None
        self._calls: deque = deque()     # (fn, done Event, result list) posted by other threads
        if faults:
            self.set_faults(list(faults))

    # ---------------------------------------------------------------- lifecycle
    def _bind(self) -> None:
        path = self.path
        try:
            check_dir(path.parent, create=True, group=self.allow_group)
            exists = check_socket_file(path, server=True)
        except (SocketSecurityError, FileNotFoundError) as exc:
            raise BusSecurityError(str(exc)) from None
        if exists:
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            probe.settimeout(0.5)
            try:
                probe.connect(str(path))
            except (ConnectionRefusedError, FileNotFoundError):      # nobody listens: a dead server's
                self.log.info("removing stale socket %s", path)
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
            except OSError as exc:
                probe.close()
                raise BusServerError(f"socket {path} exists and cannot be probed: "
                                     f"{exc.strerror or exc}") from None
            else:
                raise BusServerError(f"a hilsim bus server is already running on channel "
                                     f"'{self.channel}' (socket {path})")
            finally:
                probe.close()
        lst = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            lst.bind(str(path))
        except OSError as exc:
            lst.close()
            raise BusServerError(f"cannot bind hilsim socket {path}: {exc.strerror or exc}") from None
        try:
            os.chmod(path, 0o660 if self._group_gid is not None else 0o600)
            if self._group_gid is not None:
                os.chown(path, -1, self._group_gid)
            self._inode = os.stat(path).st_ino
            self._token = write_token(path)
        except OSError as exc:
            lst.close()
            raise BusServerError(f"cannot secure hilsim socket {path}: {exc.strerror or exc}") from None
        lst.listen(128)
        lst.setblocking(False)
        self._listener = lst
        # select(2) has microsecond timeouts (epoll: milliseconds), which the wall clock needs
        # to deliver a frame at the end of its transmission; a bus has few clients.
        self._sel = selectors.SelectSelector() if self.clock == "wall" else selectors.DefaultSelector()
        self._sel.register(lst, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._mono0_ns = time.monotonic_ns()
        self.log.info("hilsim bus '%s' on %s: %s clock, %s", self.channel, path, self.clock,
                      f"{self.bitrate} bit/s" if self.bitrate else "unlimited bitrate")

    def serve_forever(self) -> None:
        """Serve until :meth:`stop` (or a SHUTDOWN record); removes the socket file at the end."""
        try:
            self._bind()
        except BaseException as exc:
            self._start_error = exc
            self._ready.set()
            raise
        self._ready.set()
        try:
            self._loop()
        finally:
            self._close()

    def start_thread(self) -> "BusServer":
        """Serve in a daemon thread; returns once the socket accepts connections."""
        self._thread = threading.Thread(target=self._serve_quiet, name=f"hilsim-bus-{self.channel}",
                                        daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._start_error is not None:
            raise self._start_error
        return self

    def _serve_quiet(self) -> None:
        try:
            self.serve_forever()
        except BusServerError:
            pass

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving (from any thread or a signal handler)."""
        self._stop.set()
        self._wake()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)

    def __enter__(self) -> "BusServer":
        return self.start_thread()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _close(self) -> None:
        bye = P.pack(P.BYE)
        deadline = time.monotonic() + 1.0        # clients that do not read cannot hold the stop up
        for c in list(self._clients.values()):
            try:
                c.sock.setblocking(True)
                c.sock.settimeout(max(0.01, min(0.2, deadline - time.monotonic())))
                self._flush(c, final=True)
                c.sock.sendall(bye)
            except OSError:
                pass
            c.sock.close()
        self._clients.clear()
        if self._sel is not None:
            self._sel.close()
        if self._listener is not None:
            self._listener.close()
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_w = None
        try:
            if self._inode is not None and os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)
        except FileNotFoundError:
            pass
        if self._token is not None:
            remove_token(self.path, self._token)
        self.log.info("hilsim bus '%s' stopped", self.channel)

    # ---------------------------------------------------------------- time
    def wall_ns(self) -> int:
        return time.monotonic_ns() - self._mono0_ns

    def bus_time_ns(self) -> int:
        return self.now_ns if self.clock == "virtual" else self.wall_ns()

    # ---------------------------------------------------------------- main loop
    def _loop(self) -> None:
        self._loop_thread = threading.current_thread()
        while not self._stop.is_set():
            self._run_calls()
            self._poll(self._timeout())
            self._step()

    def _run_calls(self) -> None:
        """Run the functions other threads posted (`_in_loop`)."""
        while self._calls:
            fn, done, result = self._calls.popleft()
            try:
                result.append((True, fn()))
            except Exception as exc:
                result.append((False, exc))
            done.set()

    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for the sockets and handle what they have."""
        for key, mask in self._sel.select(timeout):
            data = key.data
            if data is None:
                self._accept()
            elif data == "wake":
                try:
                    self._wake_r.recv(4096)
                except OSError:
                    pass
            elif data.cid in self._clients:
                if mask & selectors.EVENT_READ:
                    self._read(data)
                if mask & selectors.EVENT_WRITE and data.cid in self._clients:
                    data.blocked = False
                    self._dirty.add(data)

    def _step(self) -> None:
        """Open the ticks that can open, drop late participants, hand out what is queued."""
        self._advance()
        if self.vclock.n_outstanding and time.monotonic() >= self.vclock.next_deadline:
            self._check_deadlines()
            self._advance()
        self._flush_lazy(force=not self.vclock.n_outstanding)
        self._flush_all()
        if self._lossless and self.clock == "virtual":
            self._pause_reads(self._held())
        elif self._reads_paused:
            self._pause_reads(False)
        now = time.monotonic()
        if now >= self._next_housekeeping:
            self._housekeeping(now)
        if self._held_since is not None and self._held() and now - self._held_since > self.stall_timeout_s:
            self._drop_stalled(now)
            self._advance()

    def _timeout(self) -> float:
        cands = [0.5, self._next_housekeeping - time.monotonic()]
        if self.vclock.n_outstanding:
            cands.append(self.vclock.next_deadline - time.monotonic())
        if self._held_since is not None:
            cands.append(self._held_since + self.stall_timeout_s - time.monotonic() + 1e-3)
        if self.clock == "wall":
            nxt = self.medium.next_event_ns()
            if nxt is not None:
                cands.append((nxt - self.wall_ns()) / 1e9)
        elif self.pace is not None and self.vclock.barrier_free():
            t = self.vclock.next_tick()
            if t is not None:
                cands.append(t / self.pace / 1e9 - self._paced_wall_ns() / 1e9)
        return max(0.0, min(cands))

    def _log_limited(self, key: str, msg: str, *args) -> None:
        """A warning at most once a second per ``key`` (with the count of the ones left out)."""
        now = time.monotonic()
        entry = self._log_times.setdefault(key, [-1e9, 0])
        if now - entry[0] >= 1.0:
            more = f" ({entry[1]} more like it)" if entry[1] else ""
            self.log.warning(msg + more, *args)
            entry[0], entry[1] = now, 0
        else:
            entry[1] += 1

    def _housekeeping(self, now: float) -> None:
        """Twice a second: connections that never said HELLO, a paused accept loop."""
        self._next_housekeeping = now + 0.5
        for c in [c for c in self._clients.values() if not c.hello and now > c.hello_deadline]:
            self._drop(c, f"no HELLO within {self.hello_timeout_s:g} s")
        self._resume_accept(now)

    def _resume_accept(self, now: float) -> None:
        if self._accept_paused_until is not None and now >= self._accept_paused_until:
            self._accept_paused_until = None
            self._sel.register(self._listener, selectors.EVENT_READ, None)

    def _pause_accept(self, exc: OSError) -> None:
        """Out of file descriptors (or memory): stop accepting for a while instead of spinning."""
        self._accept_backoff_s = min(1.0, max(0.05, 2 * self._accept_backoff_s))
        self._log_limited("accept", "accept failed (%s): not accepting for %.2f s", exc.strerror or exc,
                          self._accept_backoff_s)
        self._sel.unregister(self._listener)
        self._accept_paused_until = time.monotonic() + self._accept_backoff_s
        self._next_housekeeping = min(self._next_housekeeping, self._accept_paused_until)

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    self._pause_accept(exc)
                else:
                    self._log_limited("accept-other", "accept failed: %s", exc)
                return
            self._accept_backoff_s = 0.0
            try:
                pid, uid, gid = peer_credentials(sock)
            except OSError:
                sock.close()
                continue
            sock.setblocking(False)
            self._add_peer(sock, pid, uid, gid)

    def _add_peer(self, sock, pid: int, uid: int, gid: int, register: bool = True) -> Peer | None:
        """Admit a new connection (None when refused: the socket is closed): a socket from the
        listener with its ``SO_PEERCRED`` credentials, or (``register=False``) the server end of
        an in-process link (:mod:`hil_sim.bus.local`), which the selector never sees and whose
        credentials are this process's own. Both pass the same checks: peer, client limit, HELLO
        deadline; roles, token and record limits follow in `_feed`/`_on_hello` for both alike."""
        if not peer_allowed(uid, gid, self._group_gid):
            self.refused_connections += 1
            self._log_limited("peer", "refused a connection from uid %d (pid %d): not this user%s",
                              uid, pid, f" nor group {self.allow_group}" if self.allow_group else "")
            sock.close()
            return None
        if len(self._clients) >= self.max_clients:
            self.refused_connections += 1
            self._log_limited("clients", "refused a connection (pid %d): %d clients already (max_clients)",
                              pid, len(self._clients))
            sock.close()
            return None
        cid = self._next_cid
        while cid in self._clients:            # ids wrap after 65534 connections
            cid = (cid % 0xFFFE) + 1
        self._next_cid = (cid % 0xFFFE) + 1
        c = Peer(sock, cid)
        c.uid, c.pid = uid, pid
        c.hello_deadline = time.monotonic() + self.hello_timeout_s
        self._next_housekeeping = min(self._next_housekeeping, c.hello_deadline + 1e-3)
        self._clients[cid] = c
        if register and not self._reads_paused:
            self._sel.register(sock, selectors.EVENT_READ, c)
        return c

    def _read(self, c: Peer) -> None:
        try:
            chunk = c.sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(c, f"socket error: {exc}")
            return
        if not chunk:
            if c.reader.pending:
                self._drop(c, f"disconnected mid-record ({c.reader.pending} bytes pending)")
            else:
                self._drop(c, "disconnected", clean=True)
            return
        self._feed(c, chunk)

    def _feed(self, c: Peer, chunk: bytes) -> None:
        """Handle the bytes a client sent (from its socket, or from an in-process link)."""
        # the time the frames of this read are queued at: the open tick (virtual clock), or their
        # arrival (wall clock: the frames of one read arrived together and compete as such)
        self._arrival_ns = self.wall_ns() if self.clock == "wall" else self.now_ns
        try:
            records = c.reader.feed(chunk)
            for rtype, body in records:
                if c.cid not in self._clients:
                    return
                self._handle(c, rtype, body)
            if c.reader.error:
                raise P.ProtocolError(c.reader.error)
        except P.ProtocolError as exc:
            self._drop(c, f"protocol error: {exc}")
        except Exception as exc:  # any malformed content (wrong JSON types...) drops only this client
            self._drop(c, f"bad record: {type(exc).__name__}: {exc}")

    # ---------------------------------------------------------------- records
    def _handle(self, c: Peer, rtype: int, body: bytes) -> None:
        if rtype == P.FRAME:
            if not c.hello:
                raise P.ProtocolError("frame before HELLO")
            if c.role == "control":
                raise P.ProtocolError("frame from a control connection")
            _, can_id, flags, dlc, _, data = P.unpack_frame(body)
            c.seq += 1
            c.tx_frames += 1
            frame = BusFrame(can_id, flags & ~P.F_OWN, dlc, data, c.cid, c.node, c.seq)
            self.medium.enqueue(frame, self._arrival_ns)    # _read set it: the open tick, or arrival
            return
        if rtype == P.DONE:
            self._on_done(c, P.unpack_done(body))
            return
        if rtype == P.HELLO:
            if c.hello:
                raise P.ProtocolError("second HELLO")
            self._on_hello(c, P.unpack_json(body))
            return
        if not c.hello:
            raise P.ProtocolError(f"{P.TYPE_NAMES.get(rtype, rtype)} before HELLO")
        if rtype == P.SIDE:
            topic, t_ns, payload = P.unpack_side(body)
            P.check_side(topic, t_ns, payload)
            if not c.trusted:
                raise P.ProtocolError(f"side-channel record on {topic} from a connection without the "
                                      "channel's control token")
            if topic.startswith("/plant/") and c.node != self.truth_node:
                raise P.ProtocolError(f"{topic} comes only from the plant ({self.truth_node}), not {c.node}")
            rec = P.repack_side_time(body, self.bus_time_ns() if t_ns < 0 else t_ns)
            for m in self._monitors:
                if m is not c or m.receive_own:
                    self._push_side(m, rec)
        elif rtype == P.FILTERS:
            if c.role == "control":
                raise P.ProtocolError("FILTERS from a control connection")
            c.filters = P.parse_filters(P.unpack_json(body))
            self._routes.clear()
            self._reply(c, {"ok": True})
        elif rtype == P.STATS:
            self._reply(c, {"ok": True, "stats": self.snapshot()})
        elif rtype == P.EVENTS:
            self._reply(c, {"ok": True, "events": list(self._events)})
        elif rtype == P.FAULTS:
            if c.role != "control":
                raise P.ProtocolError(f"FAULTS from a {c.role} connection (control only)")
            raw = P.unpack_json(body) or []
            try:
                if not isinstance(raw, list):
                    raise MediumFaultError("FAULTS: expected a JSON list of medium faults")
                self.set_faults(raw)
            except (MediumFaultError, ValueError, TypeError) as exc:
                self.log.warning("faults from %s refused: %s", c.node, exc)
                self._reply(c, {"ok": False, "error": str(exc)})
            else:
                self._reply(c, {"ok": True})
        elif rtype == P.SHUTDOWN:
            if c.role != "control":
                raise P.ProtocolError(f"SHUTDOWN from a {c.role} connection (control only)")
            self.log.info("shutdown requested by %s", c.node)
            self._reply(c, {"ok": True})
            self._stop.set()
        elif rtype == P.BYE:
            self._drop(c, "said goodbye", clean=True)
        else:
            raise P.ProtocolError(f"unexpected {P.TYPE_NAMES.get(rtype, rtype)} record from a client")

    def _reply(self, c: Peer, obj) -> None:
        self._push_control(c, P.pack_json(P.REPLY, obj))

    def _push_control(self, c: Peer, rec: bytes) -> None:
        """Queue a record the client must not miss (REPLY, NODE...): a client whose queue is past
        its hard limit (records, or bytes of records other than frames) does not read and is dropped."""
        budget = LOSSLESS_FACTOR * SIDE_QUEUE_BYTES
        if len(c.chunks) >= c.hard or c.side_bytes + len(rec) > budget:
            self._flush(c)
            if c.cid in self._clients and (len(c.chunks) >= c.hard or c.side_bytes + len(rec) > budget):
                self._drop(c, f"not reading: {len(c.chunks)} records, {c.side_bytes} bytes queued")
                return
        if c.cid not in self._clients:
            return
        c.chunks.append(rec)
        c.side_bytes += len(rec)
        self._dirty.add(c)

    def _push_side(self, m: Peer, rec: bytes) -> None:
        """Queue a side-channel record for a monitor within its limits (else an overrun)."""
        n = len(m.chunks)
        if m.side_bytes + len(rec) > (LOSSLESS_FACTOR * SIDE_QUEUE_BYTES if m.lossless else SIDE_QUEUE_BYTES) \
                or n >= (m.hard if m.lossless else m.limit):
            self._flush(m)
            if m.cid not in self._clients:
                return
            if m.side_bytes + len(rec) > (LOSSLESS_FACTOR * SIDE_QUEUE_BYTES if m.lossless
                                          else SIDE_QUEUE_BYTES) or len(m.chunks) >= (m.hard if m.lossless
                                                                                      else m.limit):
                m.overruns += 1
                return
        m.chunks.append(rec)
        m.side_bytes += len(rec)
        self._mark(m)

    def _refuse(self, c: Peer, reason: str) -> None:
        """Answer a HELLO with an error (the client shows it as one line) and close."""
        c.chunks.append(P.pack_json(P.REPLY, {"ok": False, "error": reason}))
        self._flush(c)
        self._drop(c, f"refused: {reason}")

    def _update_limits(self) -> None:
        """Per-client queue limits: ``max_queue``, shared so that all clients stay within
        ``max_total_queue``."""
        n = max(1, sum(1 for c in self._clients.values() if c.hello))
        limit = max(1, min(self.max_queue, self.max_total_queue // n))
        for c in self._clients.values():
            c.limit = limit
            c.hard = max(LOSSLESS_FACTOR * limit, LOSSLESS_HARD_MIN) if c.lossless else LOSSLESS_FACTOR * limit

    def _pausable(self, c: Peer) -> bool:
        return not c.lossless and not c.clocked

    def _pause_reads(self, paused: bool) -> None:
        """Backpressure of a full lossless queue (virtual clock): stop reading the clients that are
        not clocked (their frames would queue without bound); clocked participants wait for a tick
        anyway. Their sockets fill and their sends block, as on a busy bus."""
        if paused == self._reads_paused:
            return
        self._reads_paused = paused
        sel = self._sel
        for c in self._clients.values():
            if not self._pausable(c) or c.fd < 0:     # fd -1: an in-process link, not in the selector
                continue
            try:
                if paused:
                    sel.unregister(c.sock)
                else:
                    sel.register(c.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if c.wreg else 0), c)
            except (KeyError, ValueError, OSError):
                pass

    def _on_hello(self, c: Peer, h: dict) -> None:
        if not isinstance(h, dict):
            raise P.ProtocolError("HELLO body is not an object")
        flags = {}
        for key in ("clocked", "monitor", "lossless", "receive_own"):
            v = h.get(key, False)
            if not isinstance(v, bool):
                raise P.ProtocolError(f"HELLO {key}: expected true or false")
            flags[key] = v
        pid = h.get("pid")
        if pid is not None and (type(pid) is not int or not 0 < pid < 2**31):
            raise P.ProtocolError("HELLO pid: expected a process id")
        role = h.get("role", "can")
        if role not in ROLES and role != "can":
            raise P.ProtocolError(f"HELLO role {str(role)[:20]!r}: expected one of {', '.join(ROLES)}")
        monitor, lossless, clocked = flags["monitor"], flags["lossless"], flags["clocked"]
        if role == "can":                    # the flags say what the client is
            role = ("recorder" if monitor and lossless and not clocked else "participant" if clocked
                    else "monitor" if monitor else "participant")
        elif role == "monitor":
            monitor, lossless, clocked = True, False, False
        elif role == "recorder":
            monitor, lossless, clocked = True, True, False
        c.trusted = token_matches(self._token, h.get("token"))
        c.role = role
        c.pid = pid if pid is not None else c.pid
        filters = P.parse_filters(h.get("filters"))
        name = h.get("node") or None
        if name is not None:
            P.check_node_name(name)
        if role == "control":
            if not c.trusted:
                self._refuse(c, "a control connection needs the channel's token (readable by the "
                                "server's user only)")
                return
            c.node = f"{name or 'control'}#{c.cid}"
        else:
            if name is None:
                name = f"client-{c.pid}" if c.pid else f"conn-{c.cid}"
                if name in self._names:
                    name = f"{name}-{c.cid}"
            old = self._names.get(name)
            if old is not None and old.cid in self._clients and old.fd >= 0:   # an in-process link has no backlog
                arrival = self._arrival_ns
                self._read(old)              # a goodbye or disconnect it sent is read first
                self._arrival_ns = arrival
            if name in self._names:
                self._refuse(c, f"node name {name!r} is in use on channel '{self.channel}'")
                return
            c.node = name
            self._names[name] = c
        c.hello = True
        c.monitor = monitor and role != "control"
        c.lossless = lossless and c.monitor
        c.receive_own = flags["receive_own"]
        c.clocked = clocked and role != "control"
        c.filters = filters
        self._update_limits()
        welcome = {"channel": self.channel, "clock": self.clock, "bitrate": self.bitrate, "id": c.cid,
                   "node": c.node, "role": role, "control": c.trusted, "t_ns": self.bus_time_ns(),
                   "mono0_ns": self._mono0_ns, "version": 1}
        c.chunks.append(P.pack_json(P.WELCOME, welcome))
        if role != "control":
            self._nodes[c.cid] = c.node
            rec = P.pack(P.NODE, P.U16.pack(c.cid) + c.node.encode())
            for other in self._can_clients:
                self._push_control(other, rec)
            for cid, name in self._nodes.items():
                c.chunks.append(P.pack(P.NODE, P.U16.pack(cid) + name.encode()))
            self._can_clients.append(c)
            self._routes.clear()
            if c.monitor:
                self._monitors.append(c)
            if c.lossless:
                self._lossless.append(c)
            if c.clocked and self.clock == "virtual":
                self.vclock.join(c.cid, time.monotonic())
        self._dirty.add(c)
        self.log.info("client %s connected (%s%s%s%s)", c.node, role, ", clocked" if c.clocked else "",
                      ", monitor" if c.monitor else "", ", control token" if c.trusted else "")
        self.event("client_connected", node=c.node, client=c.cid, role=role, clocked=c.clocked,
                   monitor=c.monitor)

    def _on_done(self, c: Peer, next_wake_ns: int) -> None:
        if not c.clocked:
            raise P.ProtocolError("DONE from a client that is not clocked")
        if self.clock != "virtual":
            return
        self.vclock.done(c.cid, None if next_wake_ns < 0 else next_wake_ns)

    # ---------------------------------------------------------------- clock
    @property
    def now_ns(self) -> int:
        """Virtual time: the last tick opened (or the end of the last frame while idle)."""
        return self.vclock.now_ns

    @property
    def ticks(self) -> int:
        return self.vclock.ticks

    def _advance(self) -> None:
        if self.clock == "wall":
            now = self.wall_ns()
            self._fault_transitions(now)
            self._deliver(self.medium.run_until(now, inclusive=True))
            return
        vc = self.vclock
        if self._lossless and self._held():
            return
        while len(vc) and vc.barrier_free():
            t = vc.next_tick()
            if t is None:
                break
            if self.pace is not None and t > self._paced_wall_ns() * self.pace:
                return
            self._open_tick(t)
            if self._lossless and self._held():
                return
        if not len(vc) or (vc.barrier_free() and vc.next_tick() is None):
            # nobody waits for a wake: the clock follows the medium
            if self.medium.pending and not (self.medium.faults and self.medium.faults.has_babble()):
                delivered = self.medium.run_until(1 << 62, inclusive=True)
                if delivered:
                    vc.now_ns = max(vc.now_ns, delivered[-1][0])
                self._deliver(delivered)

    def _paced_wall_ns(self) -> int:
        """Wall time since the first tick (so start-up does not count against --pace)."""
        now = self.wall_ns()
        if self._pace_origin_ns is None:
            return 0
        return now - self._pace_origin_ns

    def _open_tick(self, t: int) -> None:
        if self._pace_origin_ns is None:
            self._pace_origin_ns = self.wall_ns() - (int(t / self.pace) if self.pace else 0)
        self._fault_transitions(t)
        self._deliver(self.medium.run_until(t))
        rec = P.pack_i64(P.TICK, t)
        for cid in self.vclock.open(t, time.monotonic()):
            c = self._clients[cid]
            c.chunks.append(rec)
            self._dirty.add(c)

    def _check_deadlines(self) -> None:
        for cid, joined in self.vclock.expired(time.monotonic()):
            c = self._clients.get(cid)
            if c is None:
                self.vclock.leave(cid)
                continue
            what = f"DONE for tick {self.now_ns / 1e9:.3f} s" if joined else "its first clock_wait"
            self.event("participant_timeout", node=c.node, client=c.cid,
                       waited_s=self.participant_timeout_s if joined or self.vclock.opened
                       else self.join_timeout_s)
            self._drop(c, f"participant timeout: no {what}")

    # ---------------------------------------------------------------- backpressure (lossless clients)
    def _held(self) -> bool:
        """Whether a lossless client's queue is full: the virtual clock then waits for it."""
        for c in self._lossless:
            if len(c.chunks) >= c.limit or c.side_bytes >= SIDE_QUEUE_BYTES:
                if self._held_since is None:
                    self._held_since = time.monotonic()
                return True
        self._held_since = None
        return False

    def _drop_stalled(self, now: float) -> None:
        for c in list(self._lossless):
            if len(c.chunks) >= c.limit or c.side_bytes >= SIDE_QUEUE_BYTES:
                self.event("monitor_timeout", node=c.node, client=c.cid, waited_s=self.stall_timeout_s,
                           queued=len(c.chunks))
                self._drop(c, f"stalled: its full queue held the clock for {self.stall_timeout_s:g} s")
        self._held_since = None

    # ---------------------------------------------------------------- delivery
    def _deliver(self, delivered) -> None:
        if not delivered:
            return
        routes = self._routes
        pack = P.FRAME_HEAD.pack
        size = P.FRAME_BODY.size
        virtual = self.clock == "virtual"
        dirty, lazy = self._dirty, self._lazy
        for end_ns, f in delivered:
            key = (f.can_id, f.flags, f.sender)
            route = routes.get(key)
            if route is None:
                if len(routes) >= MAX_ROUTES:        # e.g. a sender sweeping extended IDs
                    routes.clear()
                route = routes[key] = self._route(*key)
            if not route:
                continue
            data = f.data
            rec = own = None
            for c, is_own in route:
                if is_own:
                    if own is None:
                        own = pack(size + len(data), P.FRAME, end_ns / 1e9, f.can_id, f.flags | P.F_OWN,
                                   f.dlc, f.sender) + data
                    r = own
                else:
                    if rec is None:
                        rec = pack(size + len(data), P.FRAME, end_ns / 1e9, f.can_id, f.flags, f.dlc,
                                   f.sender) + data
                    r = rec
                if len(c.chunks) >= c.limit and (not c.lossless or len(c.chunks) >= c.hard):
                    if not c.blocked:
                        self._flush(c)       # hand what we can to the kernel first
                    if c.cid not in self._clients or len(c.chunks) >= (c.hard if c.lossless else c.limit):
                        c.overruns += 1
                        continue
                c.chunks.append(r)
                c.rx_frames += 1
                # self._mark(c), inline (once per frame and receiver)
                if not virtual or len(c.chunks) >= LAZY_MAX_RECORDS:
                    dirty.add(c)
                elif not c.clocked:
                    lazy.add(c)

    def _route(self, can_id: int, flags: int, sender: int) -> tuple[tuple[Peer, bool], ...]:
        """The CAN clients a frame goes to, in order, each with whether it gets the sender's own
        copy (``receive_own``). Cached in ``_routes``; a change of the CAN clients or of a
        filter clears the cache."""
        out = []
        for c in self._can_clients:
            is_own = c.cid == sender
            if is_own and not c.receive_own:
                continue
            if c.filters is not None and not c.matches(can_id, flags):
                continue
            out.append((c, is_own))
        return tuple(out)

    def _mark(self, c: Peer) -> None:
        """Schedule a client's queue for sending.

        Virtual clock: a clocked participant gets its frames with its next TICK
        (nothing it could do with them earlier), other clients in batches every
        LAZY_FLUSH_S of wall time; this keeps the number of socket writes, and so
        of process wake-ups, per event rather than per frame. Order and content
        of what each client receives are unchanged. Wall clock: at once."""
        if self.clock != "virtual" or len(c.chunks) >= LAZY_MAX_RECORDS:
            self._dirty.add(c)
        elif not c.clocked:
            self._lazy.add(c)

    def _flush_lazy(self, force: bool = False) -> None:
        now = time.monotonic()
        if self._lazy and (force or now - self._lazy_t >= LAZY_FLUSH_S):
            self._dirty |= self._lazy
            self._lazy = set()
            self._lazy_t = now

    def _flush_all(self) -> None:
        if not self._dirty:
            return
        dirty, self._dirty = self._dirty, set()
        for c in dirty:
            if c.cid in self._clients and not c.blocked:
                self._flush(c)

    def _flush(self, c: Peer, final: bool = False) -> None:
        try:
            done = c.write()
        except OSError as exc:
            if final:
                return
            if isinstance(exc, (BrokenPipeError, ConnectionResetError)):
                pending = c.reader.pending
                self._drop(c, "disconnected" + (f" mid-record ({pending} bytes pending)" if pending else ""),
                           clean=not pending)
            else:
                self._drop(c, f"send failed: {exc.strerror or exc}")
            return
        if final:
            return
        if not done and not c.wreg:
            c.wreg = True
            if not (self._reads_paused and self._pausable(c)):
                self._sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, c)
        elif done and c.wreg:
            c.wreg = False
            if not (self._reads_paused and self._pausable(c)):
                try:
                    self._sel.modify(c.sock, selectors.EVENT_READ, c)
                except (KeyError, ValueError):
                    pass

    def _drop(self, c: Peer, reason: str, clean: bool = False) -> None:
        if self._clients.pop(c.cid, None) is None:
            return
        if c.hello or not clean:
            (self.log.info if clean else self.log.warning)("client %s dropped: %s", c.node, reason)
        try:
            self._sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()
        self.vclock.leave(c.cid)
        if self._names.get(c.node) is c:
            del self._names[c.node]
        self._nodes.pop(c.cid, None)
        if c in self._lossless:
            self._lossless.remove(c)
        if c.hello:
            self._update_limits()
        if c in self._monitors:
            self._monitors.remove(c)
        if c in self._can_clients:
            self._can_clients.remove(c)
            self._routes.clear()
        self._dirty.discard(c)
        self._lazy.discard(c)
        self._dropped.append({"node": c.node, "reason": reason, "overruns": c.overruns})
        del self._dropped[:-100]
        if c.hello or not clean:         # a bare connect-and-close is a probe, not a client
            self.event("client_dropped", node=c.node, client=c.cid, reason=reason)

    # ---------------------------------------------------------------- events, faults, stats
    def event(self, kind: str, t_ns: int | None = None, **fields) -> None:
        """Publish a bus event on ``/events`` to the monitors (and keep it for ``Control.events``)."""
        t = self.bus_time_ns() if t_ns is None else t_ns
        payload = {"source": "bus", "kind": kind, "t_s": t / 1e9, **fields}
        self._events.append(payload)
        if self._monitors:
            rec = P.pack_side("/events", t, payload)
            for m in self._monitors:
                self._push_side(m, rec)

    def _fault_transitions(self, t_ns: int) -> None:
        faults = self.medium.faults
        if faults:
            for fault, what in faults.transitions(t_ns):
                self.event(f"fault_{what}", t_ns=t_ns, fault=str(fault), spec=fault.to_dict())

    def _resolve_names(self) -> tuple[dict, dict]:
        """DBC message name -> ID and node name -> IDs it transmits (loaded once, when needed)."""
        if self._name_to_id is None:
            self._name_to_id, self._node_ids = {}, {}
            try:
                from hil_sim.core.dbc import load_dbc
                for m in load_dbc().messages:
                    self._name_to_id[m.name] = m.frame_id
                    for node in m.senders or ():
                        self._node_ids.setdefault(node, set()).add(m.frame_id)
            except Exception as exc:  # the DBC is optional for numeric targets
                self.log.warning("cannot load the DBC for fault targets: %s", exc)
        return self._name_to_id, self._node_ids

    def _in_loop(self, fn):
        """Run ``fn`` in the server loop (thread-safe entry for other threads); returns its result."""
        t = self._loop_thread
        if t is None or t is threading.current_thread() or not t.is_alive() or self._stop.is_set():
            return fn()
        done, result = threading.Event(), []
        self._calls.append((fn, done, result))
        self._wake()
        if not done.wait(10.0):
            raise BusServerError(f"hilsim bus '{self.channel}' loop did not answer within 10 s")
        ok, value = result[0]
        if not ok:
            raise value
        return value

    def _wake(self) -> None:
        w = self._wake_w
        if w is not None:
            try:
                w.send(b"x")
            except OSError:
                pass

    def set_faults(self, faults) -> None:
        """Replace the active medium faults (list of MediumFault, dicts or FaultSpec-like objects).

        Safe to call from any thread."""
        items = [MediumFault.from_obj(f) for f in faults]
        self._in_loop(lambda: self._set_faults(items))

    def _set_faults(self, items: list[MediumFault]) -> None:
        needs_names = any(isinstance(f.target, str) and not f.target.lower().startswith("0x")
                          and not f.target.isdigit() for f in items)
        names, nodes = self._resolve_names() if needs_names else ({}, {})
        fs = FaultSet(items, names, nodes)
        self.medium.set_faults(fs)
        self.event("faults_set", faults=[str(f) for f in items])
        self._fault_transitions(self.bus_time_ns())

    def snapshot(self) -> dict:
        """Statistics: bus load, per-ID and per-sender counts, clients and overruns, bus time.

        Safe to call from any thread."""
        return self._in_loop(self._snapshot)

    def _snapshot(self) -> dict:
        t = self.bus_time_ns()
        return {
            "channel": self.channel, "clock": self.clock, "bitrate": self.bitrate, "pace": self.pace,
            "time_s": t / 1e9, "ticks": self.ticks, "wall_s": self.wall_ns() / 1e9,
            "end_s": self.end_s,
            "participants": len(self.vclock),
            "participants_joined": self.vclock.joined,
            "clients": [c.info() for c in self._clients.values() if c.hello],
            "overruns": {c.node: c.overruns for c in self._clients.values() if c.overruns},
            "dropped_clients": list(self._dropped[-100:]),
            "bus": self.stats.snapshot(t),
            "faults": self.medium.faults.counts() if self.medium.faults else [],
            "busoff_error_frames": dict(self.medium.faults.error_frames) if self.medium.faults else {},
            "pending_frames": self.medium.pending,
            "medium_dropped": self.medium.dropped,
            "refused_connections": self.refused_connections,
        }
