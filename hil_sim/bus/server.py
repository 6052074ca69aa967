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
arbitrated and delivered at the modelled end of their transmission. With
``fault_origin="plant"`` (the bench's wall clock) medium fault times are the
vehicle's: they count from the plant's time 0 (its first ``/plant/truth`` record's
stamp minus its ``plant_t_s``; a ``fault_origin`` event), and no fault acts before it.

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

import logging
import math
import os
import selectors
import socket
import threading
import time
from collections import deque

from . import protocol as P
from .admission import HELLO_TIMEOUT_S, ROLES, AdmissionMixin, BusSecurityError, BusServerError
from .barrier import BarrierMixin
from .clock import GRID_NS, VirtualClock
from .delivery import MAX_ROUTES, DeliveryMixin
from .medium import BusStats, Medium
from .paths import socket_path as _socket_path
from .peer import Peer
from .requests import RequestsMixin
from .security import SocketSecurityError, group_id, remove_token
from .sessions import (LAZY_FLUSH_S, LAZY_MAX_RECORDS, LOSSLESS_FACTOR, LOSSLESS_HARD_MIN, SIDE_QUEUE_BYTES,
                       SessionMixin)

DEFAULT_MAX_QUEUE = 10_000
DEFAULT_MAX_TOTAL_QUEUE = 200_000   # records queued over all clients
DEFAULT_MAX_CLIENTS = 64            # connections at once
DEFAULT_MAX_PENDING = 200_000       # frames queued on the medium (beyond: dropped and counted)
MAX_BITRATE = 10_000_000            # bit/s (CAN FD data phases reach 8 Mbit/s)
MAX_TIMEOUT_S = 3600.0              # participant, join and stall timeouts
MAX_PACE = 1000.0
TRUTH_TOPIC = "/plant/truth"        # the plant's ground truth (plant.truth.TRUTH_TOPIC)
# where medium fault times count from: "start" the bus time (the virtual clock's is the vehicle's
# time); "plant" (wall clock) the vehicle's time 0, the plant's first truth record minus its time
FAULT_ORIGINS = ("start", "plant")
ORIGIN_RECORDS = 100                # "plant": the vehicle's time 0 from the earliest of this many truth records
_LOG = logging.getLogger("hil_sim.bus")

__all__ = ["BusServer", "BusServerError", "BusSecurityError", "MAX_PACE", "ROLES", "HELLO_TIMEOUT_S",
           "LOSSLESS_FACTOR", "LOSSLESS_HARD_MIN", "SIDE_QUEUE_BYTES", "LAZY_FLUSH_S", "LAZY_MAX_RECORDS",
           "MAX_ROUTES", "GRID_NS", "P"]


def _check_range(name: str, value, lo: float, hi: float, unit: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise ValueError(f"{name} {value!r}: expected {lo:g}..{hi:g}{unit}")


class BusServer(AdmissionMixin, SessionMixin, BarrierMixin, DeliveryMixin, RequestsMixin):
    """A virtual CAN bus on one channel; see the module docstring. Its parts: admission
    (:mod:`.admission`), client sessions and queues (:mod:`.sessions`), the clock and barrier
    (:mod:`.barrier`), delivery of the medium's frames (:mod:`.delivery`), client records and
    control requests (:mod:`.requests`); here: configuration, lifecycle and the main loop."""

    def __init__(self, channel: str = "eawd0", bitrate: int = 500_000, clock: str = "virtual",
                 pace: float | None = None, socket_path=None, participant_timeout_s: float = 10.0,
                 log: logging.Logger | None = None, *, join_timeout_s: float | None = None,
                 expect_participants: int = 0, max_queue: int = DEFAULT_MAX_QUEUE,
                 faults=(), name_to_id: dict | None = None, end_s: float | None = None,
                 allow_group: str | None = None, max_clients: int = DEFAULT_MAX_CLIENTS,
                 max_total_queue: int = DEFAULT_MAX_TOTAL_QUEUE, max_pending: int = DEFAULT_MAX_PENDING,
                 stall_timeout_s: float | None = None, hello_timeout_s: float = HELLO_TIMEOUT_S,
                 truth_node: str = "PLANT", fault_origin: str = "start") -> None:
        if clock not in ("virtual", "wall"):
            raise ValueError(f"clock {clock!r}: expected 'virtual' or 'wall'")
        if fault_origin not in FAULT_ORIGINS:
            raise ValueError(f"fault origin {fault_origin!r}: expected one of {', '.join(FAULT_ORIGINS)}")
        if fault_origin == "plant" and clock != "wall":     # the virtual clock's bus time is the vehicle's
            raise ValueError("fault origin 'plant': wall clock only (the virtual clock's faults count from "
                             "its time 0, the plant's)")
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
        self.truth_topic = TRUTH_TOPIC
        # the bus time medium fault times count from: 0, or (wall clock, "plant") the vehicle's
        # time 0, unknown (None) until the plant's first truth record (`_take_fault_origin`)
        self.fault_origin = fault_origin
        self._fault_origin_ns: int | None = None if self.fault_origin == "plant" else 0
        self._fault_items: list | None = None      # the medium faults given (kept while they wait)
        self._origin_records = ORIGIN_RECORDS if self.fault_origin == "plant" else 0   # truth records still read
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
        # clients with something queued to send, as ordered sets (dicts of None): `_flush_all` hands
        # out their queues, and so wakes the in-process tasks, in the order they were marked (a tick's
        # participants in the order they joined), not in the order of their hashes (memory addresses)
        self._dirty: dict[Peer, None] = {}
        self._lazy: dict[Peer, None] = {}     # virtual clock: non-clocked clients, flushed in batches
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
                    self._dirty[data] = None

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
